"""Pendulum-v1 with five discrete torques."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from gymnasium.envs.classic_control.pendulum import PendulumEnv

#: Torque applied by each discrete action: [-2, -1, 0, 1, 2].
TORQUES = np.linspace(-2.0, 2.0, 5)


class DiscretePendulumEnv(PendulumEnv):
    """Gymnasium's PendulumEnv with ``Discrete(5)`` actions, action i -> torque ``TORQUES[i]``.

    gymnasium's ``DiscretizeAction`` wrapper uses bin centres and never reaches the
    +-2 torque limits, hence this subclass. Dynamics, reward and reset are unchanged.
    """

    def __init__(self, render_mode: str | None = None, g: float = 10.0):
        super().__init__(render_mode=render_mode, g=g)
        self.action_space = spaces.Discrete(len(TORQUES))

    def step(self, action):
        """Apply torque ``TORQUES[action]`` for one step of the parent dynamics."""
        if not self.action_space.contains(action):
            raise ValueError(f"invalid action {action!r}: expected an integer in [0, {len(TORQUES) - 1}]")
        return super().step(np.array([TORQUES[int(action)]], dtype=np.float64))
