"""The five TSDL domains, registered with gymnasium under the ``tsdl/`` namespace.

Importing this package registers the ids (idempotently), so
``gymnasium.make(DOMAINS["catcher"])`` works after ``import tsdl_torch.envs``.
Entry points are strings, so Box2D is only imported when Lunar Lander is made.
"""

from __future__ import annotations

import gymnasium

from tsdl_torch.envs.catcher import CatcherEnv
from tsdl_torch.envs.pendulum import TORQUES, DiscretePendulumEnv

__all__ = ["DOMAINS", "THESIS_EPSILON", "CatcherEnv", "DiscretePendulumEnv", "TORQUES",
           "register_envs"]

#: Short domain name -> gymnasium env id.
DOMAINS: dict[str, str] = {
    "cartpole": "tsdl/CartPole-v0",
    "catcher": "tsdl/Catcher-v0",
    "acrobot": "tsdl/Acrobot-v1",
    "pendulum": "tsdl/Pendulum-v1",
    "lunarlander": "tsdl/LunarLander-v0",
}

#: The thesis's epsilon per domain (chapter 6): the default radius of the graph's
#: epsilon-neighbourhoods in every job and experiment.
THESIS_EPSILON: dict[str, float] = dict(cartpole=0.25, catcher=0.19, acrobot=0.13, pendulum=0.06,
                                        lunarlander=0.05)

_SPECS: dict[str, dict] = {
    "tsdl/CartPole-v0": dict(
        entry_point="gymnasium.envs.classic_control.cartpole:CartPoleEnv",
        max_episode_steps=200,  # the thesis's 200-step limit
        reward_threshold=195.0,
    ),
    "tsdl/Catcher-v0": dict(
        entry_point="tsdl_torch.envs.catcher:CatcherEnv",
        max_episode_steps=1000,  # safety net only: one drop ends in < 50 steps
    ),
    "tsdl/Acrobot-v1": dict(
        entry_point="gymnasium.envs.classic_control.acrobot:AcrobotEnv",
        max_episode_steps=500,
        reward_threshold=-100.0,
    ),
    "tsdl/Pendulum-v1": dict(
        entry_point="tsdl_torch.envs.pendulum:DiscretePendulumEnv",
        max_episode_steps=200,
    ),
    "tsdl/LunarLander-v0": dict(
        entry_point="tsdl_torch.envs.lunar_lander:DeterministicLunarLander",
        max_episode_steps=1000,
        reward_threshold=200.0,
    ),
}


def register_envs() -> None:
    """Register every TSDL domain not yet in gymnasium's registry (safe to call repeatedly)."""
    for env_id, kwargs in _SPECS.items():
        if env_id not in gymnasium.envs.registry:
            gymnasium.register(id=env_id, **kwargs)


register_envs()
