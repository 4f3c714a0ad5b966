"""Tests for the five TSDL gymnasium domains (tsdl_torch.envs)."""

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # check_env renders "human" modes
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.classic_control.pendulum import PendulumEnv
from gymnasium.utils.env_checker import check_env

import tsdl_torch.envs
from tsdl_torch.envs import DOMAINS, TORQUES, register_envs
from tsdl_torch.envs import catcher as C

pytestmark = pytest.mark.filterwarnings("ignore:builtin type .* has no __module__:DeprecationWarning")

EXPECTED = {  # id -> (n actions, observation dim)
    "tsdl/CartPole-v0": (2, 4),
    "tsdl/Catcher-v0": (3, 4),
    "tsdl/Acrobot-v1": (3, 6),
    "tsdl/Pendulum-v1": (5, 3),
    "tsdl/LunarLander-v0": (4, 8),
}
IDS = list(EXPECTED)


# ---------------------------------------------------------------- registration


def test_domains_dict():
    assert DOMAINS == {
        "cartpole": "tsdl/CartPole-v0",
        "catcher": "tsdl/Catcher-v0",
        "acrobot": "tsdl/Acrobot-v1",
        "pendulum": "tsdl/Pendulum-v1",
        "lunarlander": "tsdl/LunarLander-v0",
    }
    for env_id in DOMAINS.values():
        assert env_id in gym.envs.registry


def test_register_is_idempotent():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        register_envs()
        register_envs()
    assert tsdl_torch.envs.DOMAINS is DOMAINS


def test_step_limits():
    limits = {"tsdl/CartPole-v0": 200, "tsdl/Catcher-v0": 1000, "tsdl/Acrobot-v1": 500,
              "tsdl/Pendulum-v1": 200, "tsdl/LunarLander-v0": 1000}
    for env_id, limit in limits.items():
        assert gym.spec(env_id).max_episode_steps == limit


# ---------------------------------------------------------------- every domain


@pytest.mark.parametrize("env_id", IDS)
def test_check_env_unwrapped(env_id):
    env = gym.make(env_id)
    with warnings.catch_warnings():
        # stock CartPole's infinite velocity bounds are gymnasium's own design
        warnings.filterwarnings("ignore", message=".*Box observation space m.*infinity.*")
        if env_id != "tsdl/CartPole-v0":
            warnings.filterwarnings("error", message=".*WARN.*")
        check_env(env.unwrapped)
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_check_env_wrapped(env_id):
    env = gym.make(env_id)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env)
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_spaces_and_seeded_reset(env_id):
    n, dim = EXPECTED[env_id]
    env = gym.make(env_id)
    assert isinstance(env.action_space, gym.spaces.Discrete) and env.action_space.n == n
    assert isinstance(env.observation_space, gym.spaces.Box) and env.observation_space.shape == (dim,)
    for seed in (0, 7, 12345):
        a, _ = env.reset(seed=seed)
        b, _ = env.reset(seed=seed)
        np.testing.assert_array_equal(a, b)
        assert env.observation_space.contains(a)
    env.close()


# ---------------------------------------------------------------- CartPole


def test_cartpole_truncates_at_200():
    env = gym.make("tsdl/CartPole-v0")
    obs, _ = env.reset(seed=0)
    total, steps = 0.0, 0
    while True:
        x, xd, th, thd = obs
        obs, r, terminated, truncated, _ = env.step(int(th + 0.5 * thd + 0.01 * x + 0.1 * xd > 0))
        total += r
        steps += 1
        if terminated or truncated:
            break
    assert (steps, total, terminated, truncated) == (200, 200.0, False, True)


# ---------------------------------------------------------------- Pendulum


def test_pendulum_torques():
    np.testing.assert_array_equal(TORQUES, [-2.0, -1.0, 0.0, 1.0, 2.0])
    env = gym.make("tsdl/Pendulum-v1")
    ref = PendulumEnv()
    for i, torque in enumerate(TORQUES):
        obs, _ = env.reset(seed=i)
        ref_obs, _ = ref.reset(seed=i)
        np.testing.assert_array_equal(obs, ref_obs)
        for _ in range(3):
            obs, r, *_ = env.step(i)
            ref_obs, ref_r, *_ = ref.step(np.array([torque]))
            np.testing.assert_array_equal(obs, ref_obs)
            assert r == ref_r
        assert env.unwrapped.last_u == torque


def test_pendulum_extreme_torques_differ():
    """Actions 0 and 4 reach the full +-2 torque, unlike bin-centre discretisation."""
    env = gym.make("tsdl/Pendulum-v1")
    ref = PendulumEnv()
    env.reset(seed=3)
    ref.reset(seed=3)
    obs, *_ = env.step(4)
    ref_obs, *_ = ref.step(np.array([1.6]))
    assert not np.array_equal(obs, ref_obs)


# ---------------------------------------------------------------- Lunar Lander


def _lander_actions(n=100, seed=0):
    """Random actions with plenty of engine firings (1-3)."""
    return np.random.default_rng(seed).integers(0, 4, size=n)


def _rollout(env, actions):
    out = []
    for a in actions:
        obs, r, terminated, truncated, _ = env.step(int(a))
        out.append((obs.copy(), r, terminated))
        if terminated or truncated:
            break
    return out


def _assert_same(run_a, run_b):
    assert len(run_a) == len(run_b)
    for (oa, ra, ta), (ob, rb, tb) in zip(run_a, run_b):
        assert oa.tobytes() == ob.tobytes() and ra == rb and ta == tb


def test_lander_same_seed_same_trajectory():
    actions = _lander_actions()
    assert set(actions[:20].tolist()) >= {1, 2, 3}
    a, b = gym.make("tsdl/LunarLander-v0"), gym.make("tsdl/LunarLander-v0")
    for seed in (0, 1):
        oa, _ = a.reset(seed=seed)
        ob, _ = b.reset(seed=seed)
        assert oa.tobytes() == ob.tobytes()
        _assert_same(_rollout(a, actions), _rollout(b, actions))


def _diverged_rng_runs(env_id, actions, seed=5):
    """Reset two envs alike, then advance one env's rng with unrelated draws, then step both."""
    a, b = gym.make(env_id), gym.make(env_id)
    a.reset(seed=seed)
    b.reset(seed=seed)
    b.unwrapped.np_random.uniform(size=17)
    return _rollout(a, actions), _rollout(b, actions)


def test_lander_transitions_ignore_rng_state():
    actions = _lander_actions(seed=1)
    run_a, run_b = _diverged_rng_runs("tsdl/LunarLander-v0", actions)
    _assert_same(run_a, run_b)


def test_stock_lander_is_stochastic():
    """The same procedure on gymnasium's LunarLander-v3 diverges once the engines fire."""
    actions = _lander_actions(seed=1)
    run_a, run_b = _diverged_rng_runs("LunarLander-v3", actions)
    n = min(len(run_a), len(run_b))
    assert any(run_a[i][0].tobytes() != run_b[i][0].tobytes() for i in range(n))


def test_lander_step_does_not_touch_rng():
    env = gym.make("tsdl/LunarLander-v0")
    env.reset(seed=2)
    before = env.unwrapped.np_random.bit_generator.state
    _rollout(env, _lander_actions(30))
    assert env.unwrapped.np_random.bit_generator.state == before


def test_lander_reset_still_random():
    env = gym.make("tsdl/LunarLander-v0")
    a, _ = env.reset(seed=0)
    b, _ = env.reset(seed=1)
    assert a.tobytes() != b.tobytes()


# ---------------------------------------------------------------- Catcher


def _episode(env, policy, seed):
    obs, _ = env.reset(seed=seed)
    rewards, observations = [], [obs]
    while True:
        obs, r, terminated, truncated, _ = env.step(policy(obs))
        rewards.append(r)
        observations.append(obs)
        if terminated or truncated:
            return rewards, observations, terminated


def _tracking(obs):
    """Move toward the fruit, aiming the paddle's coasting stop point (x + 9 vel) at it."""
    x, vel, fx, _ = obs
    err = (fx - x) * C.SCREEN - 9 * vel * C.MAX_VEL
    return 1 if err > 2 else 0 if err < -2 else 2


def test_catcher_constants():
    assert C.FALL == pytest.approx(2.0267, abs=1e-4)
    assert C.MAX_VEL == pytest.approx(12.096)
    assert C.PADDLE_SPEED == pytest.approx(1.344)
    assert list(C.FRUIT_XS) == list(range(8, 56, 4))
    assert list(C.FRUIT_YS) == list(range(4, 32, 4))


def test_catcher_reset_layout_and_seeding():
    env = gym.make("tsdl/Catcher-v0")
    starts = set()
    for seed in range(300):
        obs, _ = env.reset(seed=seed)
        assert obs[0] == np.float32((32 - 6.5) / 64) and obs[1] == 0.0
        starts.add((round(float(obs[2]) * 64), round(float(obs[3]) * 64)))
    assert {x for x, _ in starts} == set(range(8, 56, 4))
    assert {y for _, y in starts} == {-y for y in range(4, 32, 4)}


def test_catcher_fruit_falls_at_fixed_rate():
    env = gym.make("tsdl/Catcher-v0")
    obs, _ = env.reset(seed=3)
    ys = [env.unwrapped._state[3]]
    prev = obs
    for _ in range(10):
        obs, r, terminated, *_ = env.step(2)
        assert r == 0.0 and not terminated
        assert obs[3] - prev[3] == pytest.approx(2.0267 / 64, abs=1e-5)
        assert obs[2] == prev[2]
        ys.append(env.unwrapped._state[3])
        prev = obs
    np.testing.assert_allclose(np.diff(ys), C.FALL, rtol=1e-12)


def test_catcher_episodes_end_with_single_outcome():
    env = gym.make("tsdl/Catcher-v0")
    rng = np.random.default_rng(0)
    for seed in range(50):
        rewards, observations, terminated = _episode(env, lambda o: int(rng.integers(3)), seed)
        assert terminated and len(rewards) <= 50
        nonzero = [r for r in rewards if r != 0.0]
        assert len(nonzero) == 1 and nonzero[0] in (-1.0, 1.0) and rewards[-1] == nonzero[0]
        for obs in observations:
            assert obs.dtype == np.float32 and env.observation_space.contains(obs), obs


def test_catcher_observation_bounds_are_tight_enough():
    """Fruit y goes above the screen at the start and a little past 1 at the end of a miss."""
    env = gym.make("tsdl/Catcher-v0")
    low, high = env.observation_space.low, env.observation_space.high
    np.testing.assert_allclose(low, [0, -1, 8 / 64, -28 / 64], rtol=1e-6)
    np.testing.assert_allclose(high, [51 / 64, 1, 52 / 64, (64 + 2 * C.FALL) / 64], rtol=1e-6)
    max_y = max(max(o[3] for o in _episode(env, lambda o: 2, s)[1]) for s in range(30))
    min_y = min(env.reset(seed=s)[0][3] for s in range(100))
    assert 1.0 < max_y <= high[3] and min_y == low[3]


def test_catcher_tracking_policy_catches():
    env = gym.make("tsdl/Catcher-v0")
    outcomes = [_episode(env, _tracking, seed)[0][-1] for seed in range(20)]
    assert outcomes == [1.0] * 20


def test_catcher_always_left_misses_right_fruit():
    env = gym.make("tsdl/Catcher-v0")
    right = 0
    for seed in range(40):
        fx = env.reset(seed=seed)[0][2]
        if fx * 64 >= 32:
            right += 1
            rewards, observations, _ = _episode(env, lambda o: 0, seed)
            assert rewards[-1] == -1.0
            assert observations[-2][3] >= 1.0  # ended by the miss check
    assert right >= 5


def test_catcher_paddle_dynamics_and_walls():
    env = gym.make("tsdl/Catcher-v0")
    u = env.unwrapped
    rng = np.random.default_rng(1)
    for seed in range(20):
        env.reset(seed=seed)
        done = False
        while not done:
            x, vel = u._state[0], u._state[1]
            a = int(rng.integers(3))
            _, _, done, _, _ = env.step(a)
            new_vel = (vel + (-1.344, 1.344, 0.0)[a]) * 0.9
            new_x = x + new_vel
            if new_x <= 0:
                assert (u._state[0], u._state[1]) == (0.0, 0.0)
            elif new_x + 13 >= 64:
                assert (u._state[0], u._state[1]) == (51.0, 0.0)
            else:
                assert u._state[1] == pytest.approx(new_vel, abs=1e-12)
                assert u._state[0] == pytest.approx(new_x, abs=1e-12)
    for action, wall in ((0, 0.0), (1, 51.0)):
        env.reset(seed=0)
        for _ in range(15):
            obs, *_ = env.step(action)
        assert obs[0] == np.float32(wall / 64) and obs[1] == 0.0


def test_catcher_catch_geometry():
    """Catch iff the 13x3 paddle and 4x4 fruit rectangles overlap (strictly, as in pygame)."""
    env = C.CatcherEnv()
    env.reset(seed=0)
    # paddle centre (20, 58); fruit centre 8.5 px to the side touches but does not overlap
    for fx, fy, reward in ((20.0, 58.0, 1.0), (28.4, 55.0, 1.0), (28.5, 58.0, 0.0), (20.0, 54.5, 0.0)):
        env._state = np.array([20.0, 0.0, fx, fy])
        assert env.step(2)[1] == reward
    env._state = np.array([20.0, 0.0, 20.0, 64.0])  # miss is checked first
    assert env.step(2)[1] == -1.0


def test_catcher_invalid_action_and_order():
    env = C.CatcherEnv()
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0)
    env.reset(seed=0)
    for bad in (3, -1, 1.5, "left"):
        with pytest.raises(ValueError, match="invalid action"):
            env.step(bad)
    env.step(np.int64(1))  # numpy integers are fine


def test_catcher_render():
    env = gym.make("tsdl/Catcher-v0", render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(10):
        env.step(2)
    frame = env.render()
    assert frame.shape == (64, 64, 3) and frame.dtype == np.uint8
    assert (frame[..., 0] == 255).any() and frame[:, :, 1].sum() > 0
    assert C.CatcherEnv().render() is None
    with pytest.raises(ValueError, match="render_mode"):
        C.CatcherEnv(render_mode="human")


def test_invalid_actions_other_envs():
    for env_id in ("tsdl/Pendulum-v1", "tsdl/LunarLander-v0"):
        env = gym.make(env_id).unwrapped
        env.reset(seed=0)
        with pytest.raises(ValueError, match="invalid action"):
            env.step(7)
