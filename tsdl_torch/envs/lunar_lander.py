"""Lunar Lander with deterministic transitions."""

from __future__ import annotations

from tsdl_torch._extras import missing

if missing("Box2D"):  # gymnasium's own message points to gymnasium[box2d]; ours to our extra
    raise ImportError("tsdl/LunarLander-v0 needs Box2D, which is not installed: "
                      "pip install 'tsdl_torch[box2d]'")
from gymnasium.envs.box2d.lunar_lander import LunarLander  # noqa: E402


class _ZeroDispersion:
    """Stand-in rng for ``LunarLander.step``: its only draws are the engine dispersion, fixed at 0.

    Any other rng method is deliberately missing, so a future gymnasium step() that
    draws something else fails loudly instead of silently becoming non-deterministic.
    """

    @staticmethod
    def uniform(low=0.0, high=1.0, size=None):
        return 0.0


class DeterministicLunarLander(LunarLander):
    """Discrete LunarLander (no wind) whose transitions are a deterministic function of (state, action).

    Stock ``step()`` draws ``dispersion = [np_random.uniform(-1, 1) / SCALE] * 2`` each
    step to jitter where the engine impulses act. Here ``step()`` runs the parent's
    step with the env rng temporarily replaced by ``_ZeroDispersion``, so the dispersion
    is 0 (the engines push at their nominal points) and the real rng is never advanced.
    ``reset()`` stays random (terrain and initial push come from the seed); its final
    no-op step is deterministic too. Particles (render only) draw no random numbers.
    """

    def __init__(self, render_mode: str | None = None, gravity: float = -10.0):
        super().__init__(render_mode=render_mode, continuous=False, gravity=gravity, enable_wind=False)

    def step(self, action):
        """Parent step with the engine dispersion fixed at 0."""
        if not self.action_space.contains(action):
            raise ValueError(f"invalid action {action!r}: expected an integer in [0, 3]")
        rng = self._np_random
        self._np_random = _ZeroDispersion()
        try:
            return super().step(action)
        finally:
            self._np_random = rng
