"""Batches of transitions: validated arrays, ``.npz`` save/load, and random-policy collection.

Actions are discrete (integers of shape ``(N,)``) or continuous (floats of shape
``(N, action_dim)``); the graph and every distance ignore them, DkNN needs discrete ones.
"""
from __future__ import annotations

import numbers
from pathlib import Path

import numpy as np

from ._checks import check_scalar, check_states
from ._io import atomic_path

_FIELDS = ("observations", "actions", "rewards", "next_observations", "terminated", "truncated")
# names an info cannot take: the batch's fields, the other keys of save's and to_ogbench's files
_RESERVED = _FIELDS + ("terminals", "n_actions", "episodes")


class Transitions:
    """A batch of ``N`` transitions ``(s, a, r, s', terminated, truncated)``.

    Parameters
    ----------
    observations, next_observations : array of shape (N, d), finite floats
    actions : array of shape (N,) or (N, action_dim)
        Discrete actions: a 1-D array of non-negative integers (integral floats are accepted).
        Continuous actions: a 2-D array of finite floats, one row per transition (a 1-D
        continuous action has shape ``(N, 1)``).
    rewards : array of shape (N,), finite floats
    terminated, truncated : array of shape (N,), booleans (0/1 accepted). ``terminated`` means
        ``s'`` is terminal (DkNN does not bootstrap from it); ``truncated`` means the episode was
        cut by a time limit after this step (DkNN does bootstrap).
    n_actions : int, optional
        Size of a discrete action space; defaults to ``max(actions) + 1``. Actions must be below
        it. Not allowed with continuous actions.
    episodes : array of shape (N,), optional
        Episode index of every transition (``collect`` fills it; it defines held-out trajectories).
    infos, next_infos : dict of str to array of shape (N, ...), optional
        More per-row facts of the state ``s`` (``infos``) and of ``s'`` (``next_infos``), with
        the same keys, shapes and dtypes: the simulator state that the observation does not
        hold (OGBench's ``qpos``, ``qvel``, ``button_states``). Kept by :meth:`subset`,
        :meth:`concatenate`, :meth:`save` / :meth:`load` and :meth:`to_ogbench` /
        :meth:`from_ogbench` (as the file's keys of those names); the distances ignore them,
        and checkpoints that embed a batch (DkNN, GoalReacher) and Minari datasets leave them
        out. Numbers or booleans, finite; kept in their dtype.

    Every array is checked when the batch is made; bad input raises ``ValueError`` naming the
    field and the offending value.

    Attributes
    ----------
    discrete : bool
        Whether the actions are discrete.
    n_actions : int or None
        Size of the discrete action space (``None`` for continuous actions).
    action_dim : int or None
        Length of a continuous action (``None`` for discrete actions).
    infos, next_infos : dict
        Empty when none were given.
    """

    def __init__(self, observations, actions, rewards, next_observations, terminated, truncated,
                 *, n_actions=None, episodes=None, infos=None, next_infos=None):
        obs = _states(observations, "observations")
        n, d = obs.shape
        if n == 0:
            raise ValueError("observations must hold at least one transition; got an empty batch")
        nxt = _states(next_observations, "next_observations", dim=d)
        if len(nxt) != n:
            raise ValueError(f"next_observations must have the same length as observations ({n}); "
                             f"got {len(nxt)}")
        self.observations = obs
        self.next_observations = nxt
        self.actions, self.n_actions = _actions(actions, n, n_actions)
        self.rewards = _float_vector(rewards, "rewards", n)
        self.terminated = _bool_vector(terminated, "terminated", n)
        self.truncated = _bool_vector(truncated, "truncated", n)
        self.episodes = None if episodes is None else _int_vector(episodes, "episodes", n)
        self.infos, self.next_infos = _infos(infos, next_infos, n)

    def __len__(self):
        return len(self.actions)

    @property
    def discrete(self):
        return self.actions.ndim == 1

    @property
    def action_dim(self):
        return None if self.discrete else self.actions.shape[1]

    @property
    def state_dim(self):
        return self.observations.shape[1]

    @property
    def n_episodes(self):
        if self.episodes is not None:
            return int(len(np.unique(self.episodes)))
        return int((self.terminated | self.truncated).sum())

    def __repr__(self):
        acts = (f"n_actions={self.n_actions}" if self.discrete else
                f"action_dim={self.action_dim}")
        infos = f", infos={sorted(self.infos)}" if self.infos else ""
        return (f"Transitions(n={len(self)}, state_dim={self.state_dim}, {acts}, "
                f"n_episodes={self.n_episodes}{infos})")

    def subset(self, index):
        """The transitions at ``index`` (a mask or integer array), as a new batch."""
        index = np.asarray(index)
        return Transitions(*(getattr(self, f)[index] for f in _FIELDS), n_actions=self.n_actions,
                           episodes=None if self.episodes is None else self.episodes[index],
                           infos={k: v[index] for k, v in self.infos.items()},
                           next_infos={k: v[index] for k, v in self.next_infos.items()})

    @classmethod
    def concatenate(cls, batches):
        """One batch of the rows of ``batches`` in order. They must agree in kind (discrete or
        continuous actions, dimensions, whether they carry episodes, the infos' keys); a
        discrete batch gets the largest ``n_actions``."""
        batches = list(batches)
        if not batches:
            raise ValueError("batches must hold at least one Transitions; got none")
        first = batches[0]
        for i, b in enumerate(batches[1:], 1):
            if ((b.discrete, b.state_dim, b.action_dim, b.episodes is None, sorted(b.infos))
                    != (first.discrete, first.state_dim, first.action_dim,
                        first.episodes is None, sorted(first.infos))):
                raise ValueError(f"batches must agree in action kind, dimensions, episodes and "
                                 f"infos; batch {i} is {b!r}, batch 0 {first!r}")
        cat = {f: np.concatenate([getattr(b, f) for b in batches]) for f in _FIELDS}
        return cls(**cat, n_actions=None if not first.discrete else
                   max(b.n_actions for b in batches),
                   episodes=None if first.episodes is None else
                   np.concatenate([b.episodes for b in batches]),
                   **{which: {k: np.concatenate([getattr(b, which)[k] for b in batches])
                              for k in first.infos} for which in ("infos", "next_infos")})

    def save(self, path):
        """Write the batch to ``path`` (``.npz``), atomically."""
        arrays = {f: getattr(self, f) for f in _FIELDS}
        if self.discrete:
            arrays["n_actions"] = np.int64(self.n_actions)
        if self.episodes is not None:
            arrays["episodes"] = self.episodes
        for which in ("infos", "next_infos"):
            arrays.update({f"{which}/{k}": v for k, v in getattr(self, which).items()})
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as fh:  # a file object stops numpy appending a second ".npz"
                np.savez_compressed(fh, **arrays)

    @classmethod
    def load(cls, path):
        """Read a batch written by :meth:`save`; the arrays are validated again."""
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {f: z[f] for f in z.files}
        except (OSError, EOFError, ValueError) as exc:  # missing, torn or not an .npz at all
            raise ValueError(f"cannot read transitions from {path}: {exc}") from exc
        missing = [f for f in _FIELDS if f not in arrays]
        if missing:
            raise ValueError(f"{path} is not a Transitions file: missing {missing}")
        n_actions = int(arrays.pop("n_actions")) if "n_actions" in arrays else None
        episodes = arrays.pop("episodes", None)
        infos = {which: {k.split("/", 1)[1]: v for k, v in arrays.items()
                         if k.startswith(which + "/")} for which in ("infos", "next_infos")}
        arrays = {f: arrays[f] for f in _FIELDS}
        return cls(**arrays, n_actions=n_actions, episodes=episodes, **infos)

    def _payload(self):
        """The batch as plain data for a checkpoint (the objects that embed it: DkNN,
        GoalReacher)."""
        from .checkpoint import tensors
        return tensors(dict({f: getattr(self, f) for f in _FIELDS}, n_actions=self.n_actions,
                            episodes=self.episodes))

    @classmethod
    def _from_payload(cls, data):
        from .checkpoint import arrays
        b = arrays(data)
        n_actions, episodes = b.pop("n_actions"), b.pop("episodes")
        return cls(**b, n_actions=n_actions, episodes=episodes)

    # The format code lives in tsdl_torch.formats, imported on use: minari (and h5py) load only
    # when a Minari dataset is read or written.

    @classmethod
    def from_ogbench(cls, path, infos=None):
        """Read an OGBench dataset file (``.npz``).

        The file holds flat arrays ``observations``, ``actions`` and ``terminals``. Each
        trajectory's rows are consecutive and ``terminals`` is 1 on its last row; that row has
        no next state, so a trajectory of ``T`` rows gives ``T - 1`` transitions (the layout of
        ``ogbench.utils.load_dataset``). Other keys with one row per file row, such as ``qpos``,
        ``qvel`` and ``button_states``, become ``infos`` (their row of each transition's state)
        and ``next_infos`` (the next state's), in the file's dtype.

        OGBench files hold no rewards: ``rewards`` are read as zeros. Trajectory ends are time
        limits, not terminal states: ``truncated`` is True on each trajectory's last transition
        and ``terminated`` is False everywhere. ``episodes`` numbers the trajectories from 0.
        Observations are float64 of the file's values (exact for float32 and uint8 files; more
        than 2-D arrays are flattened per row). Integer 1-D actions are discrete (``n_actions``
        is the largest action plus 1); other actions are continuous rows (1-D ones become
        ``(N, 1)``). Published datasets come with a ``-val.npz`` validation file beside the
        training one; this reads exactly the file given.

        Parameters
        ----------
        path : str or Path
            The ``.npz`` file.
        infos : list of str, optional
            The other keys to read (each must be in the file); default: all of them (an empty
            list reads none).

        Returns
        -------
        Transitions

        Raises
        ------
        ValueError
            Naming the file and the key: not an ``.npz``, a missing key, lengths that differ,
            NaN or inf, ``terminals`` not 0/1 or not 1 on the last row, a one-row trajectory.
        """
        from .formats import read_ogbench
        return read_ogbench(cls, path, infos)

    def to_ogbench(self, path):
        """Write the batch as an OGBench dataset file (``.npz``), atomically.

        The batch must chain: inside each trajectory (the rows of one ``episodes`` label, which
        must be consecutive; without labels, the rows up to each ``terminated | truncated``
        row), every ``next_observations`` row equals the next row's ``observations``. Each
        trajectory is written as its states plus its final next state, with ``terminals`` 1 on
        that last row; the last row's action has no transition and is written as zeros.
        Observations and continuous actions are float64, discrete actions int64, ``terminals``
        bool. Each key of ``infos`` is written as a key of that name, in its dtype: ``infos``'
        rows, and ``next_infos``' row for each trajectory's final state (they must chain like
        the observations). ``numpy`` does not add ``.npz`` to ``path``.

        The layout holds no rewards and no done flags: :meth:`from_ogbench` gives back the same
        observations, actions, next observations and trajectories (``episodes`` renumbered 0, 1,
        ... in order), zero rewards, ``terminated`` False and ``truncated`` True exactly on each
        trajectory's last transition. The file is still written when the batch differs from
        that (nonzero rewards, terminated flags, other truncated flags), since dropping rewards
        is the usual reason to convert to a reward-free format; a ``UserWarning`` lists what
        was dropped.

        Parameters
        ----------
        path : str or Path
            The file to write.

        Returns
        -------
        Path
            ``path``.

        Raises
        ------
        ValueError
            If the batch does not chain (naming the first offending row) or an episode's rows
            are not consecutive.
        """
        from .formats import write_ogbench
        return write_ogbench(self, path)

    @classmethod
    def from_minari(cls, dataset, observation_key=None):
        """Read a Minari dataset.

        Each episode (``T + 1`` observations, ``T`` actions, rewards, terminations and
        truncations) becomes ``T`` transitions; rewards, ``terminated``, ``truncated`` and
        ``episodes`` (Minari's episode ids) are kept. A ``Discrete`` action space (starting at
        0) gives discrete actions with its ``n_actions``; a ``Box`` gives continuous rows.
        ``Box`` observations are flattened per row to float64.

        Parameters
        ----------
        dataset : minari.MinariDataset or str
            A dataset, or the id of a local one (``"name-v0"`` or ``"namespace/name-v0"``, under
            ``MINARI_DATASETS_PATH`` or ``~/.minari/datasets``). Nothing is downloaded.
        observation_key : str or list of str, optional
            Only for ``Dict`` observation spaces (such as the PointMaze datasets'
            ``observation`` / ``achieved_goal`` / ``desired_goal``), where it is required: one
            key, or a list of keys whose rows are concatenated in that order (the sorted keys
            give ``gymnasium.spaces.flatten``'s order).

        Returns
        -------
        Transitions

        Raises
        ------
        ValueError
            If the id is malformed or not local (the message lists the local ids and how to
            download), if a ``Dict`` observation space has no or a wrong ``observation_key``
            (naming the keys), or if a space is not supported.
        """
        from .formats import read_minari
        return read_minari(cls, dataset, observation_key)

    def to_minari(self, dataset_id, *, observation_space=None, action_space=None, env=None,
                  overwrite=False, **metadata):
        """Write the batch as a local Minari dataset, with ``minari.create_dataset_from_buffers``.

        The batch must chain, as for :meth:`to_ogbench`; each trajectory becomes one episode
        (ids 0, 1, ... in order) with its rewards, terminations and truncations, so
        :meth:`from_minari` gives the batch back. The dataset goes under Minari's
        ``MINARI_DATASETS_PATH`` (default ``~/.minari/datasets``). Arrays are stored in the
        spaces' dtypes, so the values must fit them exactly; values outside a ``Box``'s bounds
        warn, as Minari's own collector does.

        Parameters
        ----------
        dataset_id : str
            ``"name-v0"`` or ``"namespace/name-v0"`` (Minari's id form, with the version).
        observation_space : gymnasium.spaces.Box, optional
            Of the observations' size; required unless ``env`` is given.
        action_space : gymnasium.spaces.Discrete or gymnasium.spaces.Box, optional
            ``Discrete`` for discrete actions, a ``Box`` of ``action_dim`` entries for
            continuous ones; required unless ``env`` is given.
        env : gymnasium.Env, str or EnvSpec, optional
            The environment the data came from: supplies the spaces not given, and is recorded
            by Minari so that ``dataset.recover_environment()`` works.
        overwrite : bool, default False
            Replace an existing dataset of that id (deleted with ``minari.delete_dataset``
            after every check has passed); otherwise an existing id is refused.
        **metadata
            Passed to ``minari.create_dataset_from_buffers`` (``author``, ``description``,
            ``algorithm_name``, ``code_permalink``, ``eval_env``, ...). ``jpeg_encoding``
            defaults to False here: Minari's JPEG storage of image spaces is lossy.

        Returns
        -------
        minari.MinariDataset

        Raises
        ------
        ValueError
            If the id is malformed or exists (without ``overwrite``), the spaces are missing or
            do not fit the data, a metadata keyword is unknown, or the batch does not chain.
        """
        from .formats import write_minari
        return write_minari(self, dataset_id, observation_space=observation_space,
                            action_space=action_space, env=env, overwrite=overwrite, **metadata)


# numpy counts complex numbers and time deltas as numbers and would cast them to float64 with a
# warning at most (dropping the imaginary part, reading seconds as values): refuse them instead.
_NOT_REAL = "cmM"


def _check_real(arr, name):
    if arr.dtype.kind in _NOT_REAL:
        raise ValueError(f"{name} must be real numbers; got dtype {arr.dtype}")


def _states(X, name, dim=None):
    try:
        arr = np.asarray(X)
    except Exception:  # ragged lists and the like: check_states words the error
        return check_states(X, name, dim=dim)
    _check_real(arr, name)
    return check_states(arr, name, dim=dim)


def _vector(x, name, n):
    arr = np.asarray(x)
    if arr.ndim != 1 or len(arr) != n:
        raise ValueError(f"{name} must have shape ({n},) like observations; got shape {arr.shape}")
    if arr.dtype == object or not (np.issubdtype(arr.dtype, np.number) or arr.dtype == bool):
        raise ValueError(f"{name} must be numeric; got dtype {arr.dtype}")
    _check_real(arr, name)
    return arr


def _actions(x, n, n_actions):
    """(actions, n_actions): discrete actions as int64 ``(n,)`` with their space's size, or
    continuous ones as float64 ``(n, action_dim)`` with ``None``."""
    try:
        arr = np.asarray(x)
    except Exception as exc:  # ragged lists and the like
        raise ValueError(f"actions must be an array of shape ({n},) (discrete) or ({n}, "
                         f"action_dim) (continuous); got {type(x).__name__}") from exc
    if arr.ndim == 2:
        if n_actions is not None:
            raise ValueError(f"n_actions is only for discrete actions (shape ({n},)); got "
                             f"n_actions={n_actions!r} with continuous actions of shape "
                             f"{arr.shape}")
        if len(arr) != n:
            raise ValueError(f"actions must have {n} rows like observations; got shape "
                             f"{arr.shape}")
        if arr.shape[1] == 0:
            raise ValueError(f"continuous actions must have at least one coordinate; got shape "
                             f"{arr.shape}")
        if arr.dtype == object or not (np.issubdtype(arr.dtype, np.number) or arr.dtype == bool):
            raise ValueError(f"actions must be numeric; got dtype {arr.dtype}")
        _check_real(arr, "actions")
        arr = np.ascontiguousarray(arr, dtype=np.float64)
        bad = ~np.isfinite(arr)
        if bad.any():
            row = int(np.argwhere(bad)[0][0])
            raise ValueError(f"actions must be finite; row {row} is {arr[row].tolist()}")
        return arr, None
    if arr.ndim != 1:
        raise ValueError(f"actions must have shape ({n},) (discrete) or ({n}, action_dim) "
                         f"(continuous); got shape {arr.shape}")
    actions = _int_vector(arr, "actions", n)
    if (actions < 0).any():
        raise ValueError(f"actions must be >= 0; got {int(actions.min())}")
    if n_actions is None:
        n_actions = int(actions.max()) + 1
    n_actions = check_scalar(n_actions, "n_actions", numbers.Integral, low=1)
    if (actions >= n_actions).any():
        raise ValueError(f"actions must be in [0, {n_actions - 1}] (n_actions={n_actions}); got "
                         f"{int(actions.max())}")
    return actions, n_actions


def _float_vector(x, name, n):
    arr = _vector(x, name, n).astype(np.float64)
    bad = ~np.isfinite(arr)
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(f"{name} must be finite; entry {i} is {arr[i]}")
    return arr


def _int_vector(x, name, n):
    arr = _vector(x, name, n)
    if not np.issubdtype(arr.dtype, np.integer):
        f = arr.astype(np.float64)
        bad = ~np.isfinite(f) | (f != np.round(f))
        if bad.any():
            i = int(np.argmax(bad))
            raise ValueError(f"{name} must be integers; entry {i} is {arr[i].item()!r}")
        big = np.abs(f) >= 2.0 ** 63
    elif np.issubdtype(arr.dtype, np.unsignedinteger):
        big = arr > np.iinfo(np.int64).max
    else:
        big = np.zeros(len(arr), bool)
    if big.any():  # would wrap around in int64
        i = int(np.argmax(big))
        raise ValueError(f"{name} must be integers below 2**63; entry {i} is {arr[i].item()!r}")
    return arr.astype(np.int64)


def _infos(infos, next_infos, n):
    """``(infos, next_infos)`` as two dicts of checked ``(n, ...)`` arrays with the same keys,
    shapes and dtypes."""
    out = []
    for which, d in (("infos", infos), ("next_infos", next_infos)):
        if d is None:
            d = {}
        if not isinstance(d, dict):
            raise ValueError(f"{which} must be a dict of arrays; got {type(d).__name__}")
        out.append(d)
    if sorted(out[0]) != sorted(out[1]):
        raise ValueError(f"infos and next_infos must hold the same keys; got {sorted(out[0])} "
                         f"and {sorted(out[1])}")
    checked = ({}, {})
    for key in out[0]:
        if not isinstance(key, str) or not key or "/" in key or key in _RESERVED:
            raise ValueError(f"infos keys must be names without '/' other than "
                             f"{list(_RESERVED)}; got {key!r}")
        for which, d, c in zip(("infos", "next_infos"), out, checked):
            name = f"{which}[{key!r}]"
            arr = np.ascontiguousarray(d[key])
            if arr.ndim == 0 or len(arr) != n:
                raise ValueError(f"{name} must have {n} rows like observations; got shape "
                                 f"{arr.shape}")
            if arr.dtype == object or not (np.issubdtype(arr.dtype, np.number)
                                           or arr.dtype == bool):
                raise ValueError(f"{name} must be numeric; got dtype {arr.dtype}")
            _check_real(arr, name)
            if arr.dtype.kind == "f" and not np.isfinite(arr).all():
                row = int(np.argmax(~np.isfinite(arr.reshape(n, -1)).all(axis=1)))
                raise ValueError(f"{name} must be finite; row {row} is {arr[row].tolist()}")
            c[key] = arr
        a, b = checked[0][key], checked[1][key]
        if (a.shape, a.dtype) != (b.shape, b.dtype):
            raise ValueError(f"infos[{key!r}] and next_infos[{key!r}] must have the same shape "
                             f"and dtype; got {a.shape} {a.dtype} and {b.shape} {b.dtype}")
    return checked


def _bool_vector(x, name, n):
    arr = _vector(x, name, n)
    if arr.dtype != bool:
        bad = (arr != 0) & (arr != 1)
        if bad.any():
            i = int(np.argmax(bad))
            raise ValueError(f"{name} must be booleans (or 0/1); entry {i} is {arr[i].item()!r}")
    return arr.astype(bool)


def collect(env_id, n_episodes, seed, *, progress=False):
    """Run ``n_episodes`` of a uniform random policy in ``env_id`` and return the transitions.

    The action space is ``Discrete`` (integer actions) or a ``Box`` (continuous actions, one row
    each). Reproducible: the environment is reset with ``seed`` once and the action sampler is
    seeded with ``seed``, so the same arguments give the same batch.
    """
    import gymnasium as gym
    from tqdm.auto import tqdm

    check_scalar(n_episodes, "n_episodes", numbers.Integral, low=1)
    check_scalar(seed, "seed", numbers.Integral, low=0)
    env = gym.make(env_id)
    space = env.action_space
    discrete = isinstance(space, gym.spaces.Discrete)
    if not (discrete or isinstance(space, gym.spaces.Box)):
        env.close()
        raise ValueError(f"env_id must have a Discrete or Box action space; {env_id} has {space}")
    space.seed(seed)
    cols = {f: [] for f in _FIELDS}
    episodes = []
    obs, _ = env.reset(seed=seed)
    for ep in tqdm(range(n_episodes), desc=f"collect {env_id}", disable=not progress, leave=False):
        if ep:
            obs, _ = env.reset()
        done = False
        while not done:
            a = int(space.sample()) if discrete else np.asarray(space.sample(), np.float64).ravel()
            nxt, r, term, trunc, _ = env.step(a)
            for f, v in zip(_FIELDS, (obs, a, r, nxt, term, trunc)):
                cols[f].append(v)
            episodes.append(ep)
            obs, done = nxt, term or trunc
    env.close()
    return Transitions(np.asarray(cols["observations"], dtype=np.float64),
                       np.asarray(cols["actions"]), np.asarray(cols["rewards"], dtype=np.float64),
                       np.asarray(cols["next_observations"], dtype=np.float64),
                       np.asarray(cols["terminated"]), np.asarray(cols["truncated"]),
                       n_actions=int(space.n) if discrete else None,
                       episodes=np.asarray(episodes))
