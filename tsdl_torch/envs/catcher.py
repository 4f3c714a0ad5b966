"""Catcher (PyGame Learning Environment) re-implemented in numpy, one fruit drop per episode."""

from __future__ import annotations

import numpy as np
import gymnasium
from gymnasium import spaces

SCREEN = 64  # square screen, px
FPS = 30
FRUIT_SIZE = 4  # px square
PADDLE_W = 13
PADDLE_H = 3
PADDLE_Y = SCREEN - PADDLE_H - 3  # paddle centre y (constant)
PADDLE_SPEED = 0.021 * SCREEN  # 1.344 px per step of acceleration
FRICTION = 0.9
MAX_VEL = PADDLE_SPEED * FRICTION / (1.0 - FRICTION)  # 12.096, |vel| stays strictly below
FALL = 0.00095 * SCREEN * (1000.0 / FPS)  # 2.0267 px per step
FRUIT_XS = np.arange(FRUIT_SIZE * 2, SCREEN - FRUIT_SIZE * 2, FRUIT_SIZE)  # 8, 12, ..., 52
FRUIT_YS = np.arange(FRUIT_SIZE, SCREEN // 2, FRUIT_SIZE)  # start heights above screen: 4, ..., 28
PADDLE_X_MAX = SCREEN - PADDLE_W  # PLE clamps the paddle *centre* to [0, 51]
ACCEL = (-PADDLE_SPEED, PADDLE_SPEED, 0.0)  # action 0 left, 1 right, 2 no-op


class CatcherEnv(gymnasium.Env):
    """PLE Catcher on a 64x64 screen with one fruit drop per episode (the thesis's variant).

    Rules and constants follow PLE's ``catcher.py``: each step first checks a miss
    (fruit centre y >= 64: reward -1), then a catch (paddle and fruit rectangles
    overlap: reward +1); either terminates the episode. Then the paddle
    (``vel = (vel + dx) * 0.9; x += vel``, clamped to the walls with vel = 0) and the
    fruit (falls 2.0267 px) are updated, also on the terminal step, so the next state is
    always the same function of (state, action). As in PLE the paddle's ``x`` is its
    rectangle centre although the wall clamp treats it like a left edge, so
    x is in [0, 51]. PLE's pygame rects hold integer coordinates; here they are floats
    (a smooth version of the same game), and rectangle overlap is strict as in pygame.

    Observation (float32): ``[paddle_x / 64, paddle_vel / 12.096, fruit_x / 64, fruit_y / 64]``.
    Positions are divided by the screen size and the velocity by the paddle's limiting
    speed ``1.344 * 0.9 / (1 - 0.9)``, so all features are O(1) and comparable, which
    makes the thesis's epsilon = 0.19 meaningful. Bounds: paddle x in [0, 51/64],
    velocity in [-1, 1], fruit x in [8/64, 52/64], fruit y in [-28/64, (64 + 2 * 2.0267)/64]
    (it starts above the screen and the last observation lies one update past the
    first y >= 64). Actions: 0 left, 1 right, 2 no-op.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": FPS}

    def __init__(self, render_mode: str | None = None):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"unsupported render_mode {render_mode!r}; use None or 'rgb_array'")
        self.render_mode = render_mode
        self.action_space = spaces.Discrete(3)
        low = np.array([0.0, -1.0, FRUIT_XS[0] / SCREEN, -FRUIT_YS[-1] / SCREEN], dtype=np.float32)
        high = np.array(
            [PADDLE_X_MAX / SCREEN, 1.0, FRUIT_XS[-1] / SCREEN, (SCREEN + 2 * FALL) / SCREEN], dtype=np.float32
        )
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self._state: np.ndarray | None = None  # [paddle x, paddle vel, fruit x, fruit y] in px

    def _obs(self) -> np.ndarray:
        x, vel, fx, fy = self._state
        return np.array([x / SCREEN, vel / MAX_VEL, fx / SCREEN, fy / SCREEN], dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Centre the paddle at rest and drop one fruit from a random column and height."""
        super().reset(seed=seed)
        fx = float(FRUIT_XS[self.np_random.integers(len(FRUIT_XS))])
        fy = -float(FRUIT_YS[self.np_random.integers(len(FRUIT_YS))])
        self._state = np.array([SCREEN / 2 - PADDLE_W / 2, 0.0, fx, fy])
        return self._obs(), {}

    def step(self, action):
        """Score (miss, then catch) on the current state, then move paddle and fruit."""
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        if not self.action_space.contains(action):
            raise ValueError(f"invalid action {action!r}: expected 0 (left), 1 (right) or 2 (no-op)")
        x, vel, fx, fy = self._state
        reward, terminated = 0.0, False
        if fy >= SCREEN:
            reward, terminated = -1.0, True
        elif (
            abs(fx - x) < (PADDLE_W + FRUIT_SIZE) / 2 and abs(fy - PADDLE_Y) < (PADDLE_H + FRUIT_SIZE) / 2
        ):
            reward, terminated = 1.0, True
        vel = (vel + ACCEL[int(action)]) * FRICTION
        x += vel
        if x <= 0:
            vel, x = 0.0, 0.0
        if x + PADDLE_W >= SCREEN:
            vel, x = 0.0, float(PADDLE_X_MAX)
        self._state = np.array([x, vel, fx, fy + FALL])
        return self._obs(), reward, terminated, False, {}

    def render(self):
        """Return a 64x64x3 uint8 frame (black background, white paddle, red fruit), or None."""
        if self.render_mode != "rgb_array":
            return None
        frame = np.zeros((SCREEN, SCREEN, 3), dtype=np.uint8)
        if self._state is None:
            return frame
        x, _, fx, fy = self._state
        for cx, cy, w, h, colour in (
            (x, PADDLE_Y, PADDLE_W, PADDLE_H, (255, 255, 255)),
            (fx, fy, FRUIT_SIZE, FRUIT_SIZE, (255, 60, 60)),
        ):
            r0, r1 = int(np.clip(round(cy - h / 2), 0, SCREEN)), int(np.clip(round(cy + h / 2), 0, SCREEN))
            c0, c1 = int(np.clip(round(cx - w / 2), 0, SCREEN)), int(np.clip(round(cx + w / 2), 0, SCREEN))
            frame[r0:r1, c0:c1] = colour
        return frame
