"""Test episodes of a policy."""
from __future__ import annotations

import numbers
import time

import numpy as np

from ._checks import check_scalar


def evaluate(policy, env_id, n_episodes, seed, *, progress=False):
    """Run ``n_episodes`` of ``policy`` in ``env_id`` and summarise the cumulative rewards.

    ``policy`` is a callable ``obs -> action`` or an object with ``act(obs)``. The environment is
    reset with ``seed`` once, so the test episodes are the same for every policy given one seed.

    Returns a dict: ``mean``, ``std``, ``max``, ``min`` of the returns, ``returns`` (list),
    ``steps`` (list of episode lengths), ``episode_seconds`` (list), ``seconds_per_episode`` and
    ``seconds_per_step`` (wall time including the environment).
    """
    import gymnasium as gym
    from tqdm.auto import tqdm

    act = getattr(policy, "act", policy)
    if not callable(act):
        raise ValueError(f"policy must be callable or have act(obs); got {type(policy).__name__}")
    check_scalar(n_episodes, "n_episodes", numbers.Integral, low=1)
    check_scalar(seed, "seed", numbers.Integral, low=0)
    env = gym.make(env_id)
    returns, steps, times = [], [], []
    obs, _ = env.reset(seed=seed)
    for ep in tqdm(range(n_episodes), desc=f"test {env_id}", leave=False, disable=not progress):
        if ep:
            obs, _ = env.reset()
        t0, total, n, done = time.perf_counter(), 0.0, 0, False
        while not done:
            obs, r, term, trunc, _ = env.step(int(act(obs)))
            total += float(r)
            n += 1
            done = term or trunc
        times.append(time.perf_counter() - t0)
        returns.append(total)
        steps.append(n)
    env.close()
    r = np.asarray(returns)
    return dict(mean=float(r.mean()), std=float(r.std()), max=float(r.max()), min=float(r.min()),
                returns=returns, steps=steps, episode_seconds=times,
                seconds_per_episode=float(np.mean(times)),
                seconds_per_step=float(np.sum(times) / np.sum(steps)))
