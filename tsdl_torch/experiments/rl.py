"""The policy-gradient baselines: PPO (stable-baselines3) and TRPO (sb3-contrib).

Data budget. A cell with ``n_episodes = n`` lets the agent interact (and explore) for ``n``
episodes in total. :class:`EpisodeBudget` counts finished episodes (``dones`` of the vectorised
env, so time-limit truncations count) and stops training at the very step the n-th one ends: with
one env (the thesis setting) the agent has then taken exactly the steps of its n episodes; with
several envs (the zoo setting) a few episodes may end on that same step, and the other envs'
unfinished episodes are interaction too; ``train_episodes`` and ``train_env_steps`` record what was used.
SB3 drops an interrupted rollout, which would waste up to a whole rollout of the budget, so the
rollout in progress (including the final step) gets one last policy update
(:func:`~tsdl_torch.experiments.sb3.final_update`, ``final_update=True``).

The pieces that need Stable-Baselines3 live in :mod:`.sb3` (the ``[experiments]`` extra), which
is imported when a PPO or TRPO cell runs, not when the methods are registered.

Hyperparameters (``preset``):

* ``"thesis"``: two hidden layers of 8 units (32 for Lunar Lander), learning rate 0.01, one env,
  ``n_steps`` of about five random episodes of the domain (the thesis updated every 10 or 20
  episodes); everything else is the SB3 default.
* ``"zoo"``: the RL Baselines3 Zoo's tuned values (``hyperparams/ppo.yml``, ``trpo.yml``) for
  CartPole-v1, Acrobot-v1, LunarLander (v2 for PPO, v3 for TRPO) and Pendulum-v1, with the SB3
  default network (64, 64). Changes: the zoo's linear schedules (CartPole PPO) are constants, since
  the budget in steps is not known in advance; gSDE (continuous Pendulum) is dropped, our Pendulum
  has five discrete torques; Catcher has no zoo entry and gets the SB3 defaults, as the zoo does
  for unlisted envs.

Action permutations. The thesis averages PPO and TRPO over all permutations of the action
indices (untrained networks favour some indices). With ``permute_actions=True`` a cell trains and
tests on the environment seen through :class:`PermuteActions` with permutation number
``seed mod n_actions!`` (lexicographic order), so seeds 0..A!-1 cover every permutation once and
more seeds cycle through them evenly.
"""
from __future__ import annotations

import functools
import math
import time

import gymnasium as gym
import numpy as np

from .methods import register_method, run_test_episodes

ALGOS = ("ppo", "trpo")
PRESETS = ("thesis", "zoo")

RL_PARAMS = dict(preset="thesis", permute_actions=True, final_update=True, hparams=None,
                 device="cpu")

# Steps per rollout of the thesis preset: about five random episodes of each domain.
_THESIS_N_STEPS = dict(cartpole=128, catcher=256, acrobot=2048, pendulum=1024, lunarlander=512)
_THESIS_HIDDEN = dict(lunarlander=32)  # 8 elsewhere

# RL Baselines3 Zoo tuned values, by our domain name (see the module docstring for the changes).
_ZOO = {
    "ppo": dict(
        cartpole=dict(n_envs=8, n_steps=32, batch_size=256, gae_lambda=0.8, gamma=0.98,
                      n_epochs=20, ent_coef=0.0, learning_rate=1e-3, clip_range=0.2),
        acrobot=dict(normalize=True, n_envs=16, n_steps=256, gae_lambda=0.94, gamma=0.99,
                     n_epochs=4, ent_coef=0.0),
        lunarlander=dict(n_envs=16, n_steps=1024, batch_size=64, gae_lambda=0.98, gamma=0.999,
                         n_epochs=4, ent_coef=0.01),
        pendulum=dict(n_envs=4, n_steps=1024, gae_lambda=0.95, gamma=0.9, n_epochs=10,
                      ent_coef=0.0, learning_rate=1e-3, clip_range=0.2),
    ),
    "trpo": dict(
        cartpole=dict(n_envs=2, n_steps=512, batch_size=512, cg_damping=1e-3, gae_lambda=0.98,
                      gamma=0.99, learning_rate=1e-3, n_critic_updates=20),
        acrobot=dict(normalize=True, n_envs=2, n_steps=1024),
        lunarlander=dict(n_envs=2, n_steps=512, cg_damping=0.01, gae_lambda=0.98, gamma=0.99,
                         learning_rate=1e-3, n_critic_updates=15),
        pendulum=dict(n_envs=2, n_steps=1024, gamma=0.9, n_critic_updates=15),
    ),
}


def hyperparameters(algo, domain, preset, overrides=None):
    """The constructor arguments for ``algo`` on ``domain``, plus ``n_envs`` and ``normalize``."""
    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {list(ALGOS)}; got {algo!r}")
    if preset not in PRESETS:
        raise ValueError(f"preset must be one of {list(PRESETS)}; got {preset!r}")
    if preset == "thesis":
        h = _THESIS_HIDDEN.get(domain, 8)
        hp = dict(n_envs=1, normalize=False, learning_rate=0.01,
                  n_steps=_THESIS_N_STEPS.get(domain, 512),
                  policy_kwargs=dict(net_arch=dict(pi=[h, h], vf=[h, h])))
    else:
        hp = dict(dict(n_envs=1, normalize=False), **_ZOO[algo].get(domain, {}))
    for key, value in (overrides or {}).items():
        if not isinstance(key, str):
            raise ValueError(f"hparams keys must be strings; got {key!r}")
        hp[key] = value
    return hp


def action_permutation(n_actions, index):
    """Permutation number ``index mod n_actions!`` of ``range(n_actions)``, lexicographic order."""
    if isinstance(n_actions, bool) or not isinstance(n_actions, int) or n_actions < 1:
        raise ValueError(f"n_actions must be an integer >= 1; got {n_actions!r}")
    index %= math.factorial(n_actions)
    pool, perm = list(range(n_actions)), []
    for i in range(n_actions, 0, -1):  # Lehmer code: no enumeration of all n! permutations
        q, index = divmod(index, math.factorial(i - 1))
        perm.append(pool.pop(q))
    return np.asarray(perm, dtype=np.int64)


class PermuteActions(gym.ActionWrapper):
    """Gymnasium ActionWrapper: the agent's action ``a`` is the environment's ``permutation[a]``."""

    def __init__(self, env, permutation):
        super().__init__(env)
        if not isinstance(env.action_space, gym.spaces.Discrete):
            raise ValueError(f"PermuteActions needs a Discrete action space; got "
                             f"{env.action_space}")
        perm = np.asarray(permutation)
        n = int(env.action_space.n)
        if perm.shape != (n,) or sorted(perm.tolist()) != list(range(n)):
            raise ValueError(f"permutation must be a permutation of range({n}); got "
                             f"{perm.tolist()}")
        self.permutation = perm.astype(np.int64)

    def action(self, action):
        return int(self.permutation[int(action)])


def make_rl_env(env_id, n_envs, seed, permutation, normalize):
    """The vectorised training env: ``n_envs`` x Monitor(PermuteActions(env))."""
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    def make():
        def thunk():
            env = gym.make(env_id)
            if permutation is not None:
                env = PermuteActions(env, permutation)
            return Monitor(env)
        return thunk

    venv = DummyVecEnv([make() for _ in range(n_envs)])
    venv.seed(seed)
    if normalize:
        venv = VecNormalize(venv)
    return venv


def run_rl(cell, log, *, algo):
    """Train ``algo`` for the cell's episode budget, then test the deterministic policy."""
    from .._extras import require
    from .sb3 import EpisodeBudget, final_update

    p = cell.params
    hp = hyperparameters(algo, cell.domain, p["preset"], p["hparams"])
    n_envs, normalize = int(hp.pop("n_envs")), bool(hp.pop("normalize"))
    if algo == "ppo":
        Algo = require("stable_baselines3", "the ppo method").PPO
    else:
        Algo = require("sb3_contrib", "the trpo method").TRPO

    probe = gym.make(cell.env_id)
    n_actions = int(probe.action_space.n)
    max_steps = probe.spec.max_episode_steps or 100_000
    probe.close()
    perm = action_permutation(n_actions, cell.seed) if p["permute_actions"] else None

    t0 = time.perf_counter()
    venv = make_rl_env(cell.env_id, n_envs, cell.seed, perm, normalize)
    model = Algo("MlpPolicy", venv, seed=cell.seed, device=p["device"], verbose=0, **hp)
    from stable_baselines3.common.logger import Logger, configure
    # Without a logger of our own SB3 makes an empty /tmp/SB3-<time> folder for every model.
    model.set_logger(configure(str(log.dir), ["tensorboard"]) if log.dir is not None
                     else Logger(folder=None, output_formats=[]))
    budget = EpisodeBudget(cell.n_episodes, log)
    # An upper bound only: the callback stops training when the budget is spent.
    cap = (cell.n_episodes + 1) * max_steps * n_envs + model.n_steps * n_envs
    model.learn(total_timesteps=cap, callback=budget)
    if budget.final is None:
        raise RuntimeError(f"{algo} stopped before its budget of {cell.n_episodes} episodes "
                           f"({budget.episodes} finished in {model.num_timesteps} steps)")
    final = bool(p["final_update"]) and final_update(model, budget.final)
    train_s = time.perf_counter() - t0
    log.scalar("train/env_steps", model.num_timesteps)

    def act(obs):  # one observation -> an int, a batch of them -> an int array
        if normalize:
            obs = venv.normalize_obs(obs)
        a = np.asarray(model.predict(obs, deterministic=True)[0])
        a = a if perm is None else perm[a]
        return int(a) if a.ndim == 0 else a.astype(np.int64)

    res = run_test_episodes(act, cell, log)
    venv.close()
    return dict(res, train_env_steps=int(model.num_timesteps), train_episodes=budget.episodes,
                train_seconds=train_s, final_update=final,
                permutation="" if perm is None else ",".join(map(str, perm)), n_envs=n_envs)


for _algo in ALGOS:  # one registration per algorithm; the presets are a parameter
    register_method(_algo, RL_PARAMS, dict(preset=PRESETS))(functools.partial(run_rl, algo=_algo))
