"""The parts of the PPO and TRPO baselines that need Stable-Baselines3 (the ``[experiments]``
extra): the episode budget and the final update of an interrupted rollout."""
from __future__ import annotations

import gymnasium as gym
import numpy as np

from .._extras import require

require("stable_baselines3", "the ppo and trpo methods")
from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402


class EpisodeBudget(BaseCallback):
    """SB3 callback: stop training at the step on which the n-th episode (of any env) ends."""

    def __init__(self, n_episodes, log=None):
        super().__init__()
        self.n_episodes = n_episodes
        self.log = log
        self.episodes = 0
        self.final = None  # the locals of the stopping step, for the final update

    def _on_step(self):
        dones, infos = self.locals["dones"], self.locals["infos"]
        for i in np.flatnonzero(dones):
            self.episodes += 1
            ep = infos[i].get("episode")  # from Monitor: the unnormalised return
            if ep is not None and self.log is not None:
                self.log.scalar("train/episode_return", ep["r"], self.episodes)
                self.log.scalar("train/episode_length", ep["l"], self.episodes)
        if self.episodes >= self.n_episodes:
            self.final = {k: self.locals[k] for k in ("new_obs", "rewards", "dones", "infos",
                                                      "actions", "values", "log_probs")}
            return False
        return True


def final_update(model, final):
    """Add the stopping step to the interrupted rollout and train the policy on it once.

    This mirrors what SB3's ``collect_rollouts`` does after each step (time-limit bootstrap,
    buffer add, returns and advantages from the last values) and then calls ``train``.
    """
    import torch as th
    from stable_baselines3.common.utils import obs_as_tensor

    buf = model.rollout_buffer
    rewards = np.array(final["rewards"], dtype=np.float32)
    for i, done in enumerate(final["dones"]):
        info = final["infos"][i]
        if done and info.get("terminal_observation") is not None and info.get(
                "TimeLimit.truncated", False):
            obs = model.policy.obs_to_tensor(info["terminal_observation"])[0]
            with th.no_grad():
                rewards[i] += model.gamma * float(model.policy.predict_values(obs)[0])
    actions = final["actions"]
    if isinstance(model.action_space, gym.spaces.Discrete):
        actions = actions.reshape(-1, 1)
    buf.add(model._last_obs, actions, rewards, model._last_episode_starts, final["values"],
            final["log_probs"])
    n = buf.pos
    if n * buf.n_envs < 2:  # advantages are normalised by their std: two samples at least
        return False
    for name in ("observations", "actions", "rewards", "returns", "episode_starts", "values",
                 "log_probs", "advantages"):
        setattr(buf, name, getattr(buf, name)[:n])
    buf.buffer_size, buf.full = n, True
    with th.no_grad():
        last = model.policy.predict_values(obs_as_tensor(final["new_obs"], model.device))
    buf.compute_returns_and_advantage(last_values=last, dones=final["dones"])
    model.train()
    return True
