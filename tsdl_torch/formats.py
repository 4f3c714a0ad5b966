"""Transitions in the field's dataset formats: OGBench ``.npz`` files and Minari datasets.

:class:`~tsdl_torch.Transitions` reaches these through ``from_ogbench`` / ``to_ogbench`` and
``from_minari`` / ``to_minari``; their docstrings describe what each format keeps. Minari (and
its h5py) is imported only when a Minari function runs, so ``import tsdl_torch`` stays light.

Both writers store whole trajectories (states, then one final next state), so they need a batch
that chains: inside each trajectory, every ``next_observations`` row is the next row's
``observations``. :func:`trajectories` finds the trajectories and checks that.
"""
from __future__ import annotations

import inspect
import shutil
import warnings
import zipfile
import zlib
from pathlib import Path

import numpy as np

from ._io import atomic_path

_OGBENCH_KEYS = ("observations", "actions", "terminals")
# Arguments of to_minari that are ours, not passed through to minari.create_dataset_from_buffers.
_OWN_MINARI_ARGS = {"dataset_id", "buffer", "env", "observation_space", "action_space"}


# --------------------------------------------------------------------------------------------
# Shared: trajectories of a batch


def trajectories(transitions, writer):
    """``(starts, stops)``: the row ranges of the trajectories of ``transitions``.

    A trajectory is a run of rows with the same ``episodes`` label when the batch has labels,
    else the rows up to and including each ``terminated | truncated`` row (and the rows after the
    last such one). Raises ``ValueError`` (worded for ``writer``) when an episode's rows are not
    consecutive or a trajectory does not chain.
    """
    t = transitions
    n = len(t)
    if t.episodes is not None:
        starts = np.r_[0, np.flatnonzero(t.episodes[1:] != t.episodes[:-1]) + 1]
        labels = t.episodes[starts]
        if len(np.unique(labels)) < len(labels):
            seen = set()
            for s, label in zip(starts.tolist(), labels.tolist()):
                if label in seen:
                    raise ValueError(
                        f"{writer} needs each episode's rows to be consecutive; episode {label} "
                        f"starts again at row {s}. Sort the batch first: "
                        f"transitions.subset(np.argsort(transitions.episodes, kind='stable'))")
                seen.add(label)
    else:
        starts = np.r_[0, np.flatnonzero((t.terminated | t.truncated)[:-1]) + 1]
    stops = np.r_[starts[1:], n]
    inside = np.ones(n - 1, bool)  # row i and row i + 1 are in the same trajectory
    inside[stops[:-1] - 1] = False
    _check_chain(inside, t.observations, t.next_observations, writer, "observations")
    return starts, stops


def _check_chain(inside, states, next_states, writer, name):
    """Raise unless ``next_states[i] == states[i + 1]`` wherever ``inside[i]``."""
    rows = lambda a: a.reshape(len(a), -1)  # noqa: E731
    broken = inside & (rows(next_states)[:-1] != rows(states)[1:]).any(axis=1)
    if broken.any():
        i = int(np.argmax(broken))
        raise ValueError(
            f"{writer} needs transitions that chain: inside a trajectory each next_{name} row "
            f"must equal the following {name} row; row {i} has next_{name} "
            f"{next_states[i].tolist()} but row {i + 1} has {name} {states[i + 1].tolist()}. "
            f"Mark trajectory ends with episodes, terminated or truncated.")


def _rows(arr):
    """``arr`` as one row per leading index (a 1-D array becomes one column)."""
    return arr.reshape(len(arr), int(np.prod(arr.shape[1:])))


def _with_source(source, build):
    """Run ``build()``; prefix the ``ValueError`` of a bad array with where it came from."""
    try:
        return build()
    except ValueError as exc:
        raise ValueError(f"{source}: {exc}") from exc


# --------------------------------------------------------------------------------------------
# OGBench


def read_ogbench(cls, path, infos=None):
    """Read an OGBench ``.npz`` file as a ``cls`` (``Transitions``, which passes itself: this
    module does not import it); see :meth:`Transitions.from_ogbench`."""
    # The arrays are read here with np.load rather than ogbench.utils.load_dataset: that loader
    # casts observations and actions to float32 (we keep the file's values exactly, e.g. float64
    # or integer actions), reads the file a second time for nothing it adds but the row shift
    # below, and on a file whose last row is not terminal it silently misaligns states and next
    # states. Its layout is followed exactly, and tests check that it agrees with us.
    path = Path(path)
    try:
        z = np.load(path, allow_pickle=False)
    except (OSError, EOFError, ValueError, zipfile.BadZipFile) as exc:
        raise ValueError(f"cannot read an OGBench dataset from {path}: {exc}") from exc
    if not isinstance(z, np.lib.npyio.NpzFile):
        raise ValueError(f"{path} is not an OGBench dataset: it holds a single array, not an "
                         f".npz archive with keys {list(_OGBENCH_KEYS)}")
    with z:
        missing = [k for k in _OGBENCH_KEYS if k not in z.files]
        if missing:
            raise ValueError(f"{path} is not an OGBench dataset: missing key(s) {missing} "
                             f"(it holds {sorted(z.files)})")
        if infos is not None:
            if isinstance(infos, str):
                raise ValueError(f"infos must be a list of key names; got the string {infos!r}")
            absent = [k for k in infos if k in _OGBENCH_KEYS or k not in z.files]
            if absent:
                raise ValueError(f"infos must name other keys of {path}; {absent} are not "
                                 f"among them ({sorted(set(z.files) - set(_OGBENCH_KEYS))})")
        arrays = {k: _npz_member(z, k, path) for k in _OGBENCH_KEYS}
        terminals = _ogbench_terminals(arrays["terminals"], path)
        n = len(terminals)
        extra = {}
        for k in (z.files if infos is None else infos):
            if k in _OGBENCH_KEYS:
                continue
            if infos is not None:
                arr = _npz_member(z, k, path)
                if arr.ndim == 0 or len(arr) != n:
                    raise ValueError(f"{path}: key '{k}' must have {n} rows like 'terminals'; "
                                     f"got shape {arr.shape}")
            else:  # all of them: the per-row facts; a key of another length or kind is not one
                arr = _npz_member(z, k, path, lenient=True)
                if arr is None or arr.ndim == 0 or len(arr) != n:
                    continue
            extra[k] = arr
    obs, actions = arrays["observations"], arrays["actions"]
    for key, arr in (("observations", obs), ("actions", actions)):
        if arr.ndim == 0 or len(arr) != n:
            raise ValueError(f"{path}: key '{key}' must have {n} rows like 'terminals'; got "
                             f"shape {arr.shape}")
        bad = ~np.isfinite(_rows(arr)).all(axis=1) if arr.dtype.kind == "f" else [False]
        if np.any(bad):
            i = int(np.argmax(bad))
            raise ValueError(f"{path}: key '{key}' must be finite; row {i} is "
                             f"{_rows(arr)[i].tolist()} ({int(bad.sum())} rows with NaN or inf)")

    # Row r is a state; unless it ends its trajectory its next state is row r + 1 (the last row's
    # action has no next state and is dropped).
    has_next = ~terminals
    is_next = np.r_[False, has_next[:-1]]
    states = _rows(obs).astype(np.float64)  # exact: float64 holds every float32 and uint8 value
    if np.issubdtype(actions.dtype, np.integer) and actions.ndim == 1:
        acts = actions[has_next]  # discrete (OGBench powderworld stores int actions)
    else:
        acts = _rows(actions).astype(np.float64)[has_next]
    trajectory = np.r_[0, np.cumsum(terminals)[:-1]]
    m = int(has_next.sum())
    return _with_source(path, lambda: cls(
        states[has_next], acts, np.zeros(m), states[is_next], np.zeros(m, bool),
        terminals[1:][has_next[:-1]], episodes=trajectory[has_next],
        infos={k: v[has_next] for k, v in extra.items()},
        next_infos={k: v[is_next] for k, v in extra.items()}))


def _npz_member(z, key, path, lenient=False):
    """The array ``z[key]``; a ``ValueError`` if it cannot be read or is not numbers (None
    instead where ``lenient``)."""
    try:
        arr = z[key]
    except (OSError, EOFError, ValueError, zipfile.BadZipFile, zlib.error) as exc:
        if lenient:
            return None
        raise ValueError(f"{path}: cannot read key '{key}': {exc}") from exc
    if arr.dtype.kind not in "biuf":
        if lenient:
            return None
        raise ValueError(f"{path}: key '{key}' must hold real numbers or booleans; got dtype "
                         f"{arr.dtype}")
    return arr


def _ogbench_terminals(terminals, path):
    """``terminals`` as booleans, checked: 0/1, the last row terminal, no one-row trajectory."""
    if terminals.ndim != 1 or len(terminals) == 0:
        raise ValueError(f"{path}: key 'terminals' must be a non-empty 1-D array; got shape "
                         f"{terminals.shape}")
    bad = (terminals != 0) & (terminals != 1)
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(f"{path}: key 'terminals' must be 0 or 1; row {i} is "
                         f"{terminals[i].item()!r}")
    terminals = terminals.astype(bool)
    if not terminals[-1]:
        raise ValueError(f"{path}: key 'terminals' must be 1 on the last row, which ends the last "
                         f"trajectory; got 0 (a cut file, or not the OGBench layout)")
    ends = np.flatnonzero(terminals)
    single = ends == np.r_[0, ends[:-1] + 1]
    if single.any():
        j = int(np.argmax(single))
        raise ValueError(f"{path}: key 'terminals' ends trajectory {j} on its first row "
                         f"({ends[j]}); a trajectory needs at least 2 rows to hold a transition")
    return terminals


def write_ogbench(transitions, path):
    """Write an OGBench ``.npz`` file; see :meth:`Transitions.to_ogbench`."""
    t = transitions
    starts, stops = trajectories(t, "to_ogbench")
    ends = stops - 1
    inside = np.ones(len(t) - 1, bool)
    inside[ends[:-1]] = False
    for k in t.infos:
        _check_chain(inside, t.infos[k], t.next_infos[k], "to_ogbench", f"infos[{k!r}]")
    read_back = np.zeros(len(t), bool)
    read_back[ends] = True
    lost = [what for what, dropped in (
        ("nonzero rewards (read back as 0)", t.rewards.any()),
        ("terminated flags (read back as False)", t.terminated.any()),
        ("truncated flags (read back as True on each trajectory's last transition only)",
         (t.truncated != read_back).any())) if dropped]
    if lost:
        warnings.warn(f"to_ogbench: the OGBench layout holds no rewards or done flags; dropping "
                      f"{', '.join(lost)}", UserWarning, stacklevel=3)
    arrays = dict(observations=np.insert(t.observations, stops, t.next_observations[ends], axis=0),
                  actions=np.insert(t.actions, stops, 0, axis=0),
                  terminals=np.zeros(len(t) + len(stops), bool))
    arrays["terminals"][stops + np.arange(len(stops))] = True  # where the final states went
    arrays.update({k: np.insert(v, stops, t.next_infos[k][ends], axis=0)
                   for k, v in t.infos.items()})
    path = Path(path)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:  # a file object stops numpy appending a second ".npz"
            np.savez_compressed(fh, **arrays)
    return path


# --------------------------------------------------------------------------------------------
# Minari


def _check_dataset_id(dataset_id, name="dataset_id"):
    """Refuse ids Minari cannot use: it needs ``(namespace/)name-v<version>``."""
    from minari.dataset.minari_dataset import DATASET_ID_RE

    # Minari's pattern makes the version optional, but an id without one breaks its
    # create_dataset_from_buffers and list_local_datasets, so it is required here.
    match = DATASET_ID_RE.fullmatch(dataset_id) if isinstance(dataset_id, str) else None
    if match is None or match.group("version") is None:
        raise ValueError(f"{name} must look like 'name-v0' or 'namespace/name-v0' (letters, "
                         f"digits, '-' and '_'; a namespace of 2 characters or more; the "
                         f"version required); got {dataset_id!r}")
    return dataset_id


def read_minari(cls, dataset, observation_key=None):
    """Read a Minari dataset as a ``cls`` (``Transitions``); see :meth:`Transitions.from_minari`."""
    import minari

    if isinstance(dataset, str):
        _check_dataset_id(dataset, "dataset")
        try:
            dataset = minari.load_dataset(dataset)  # local only: download=False
        except FileNotFoundError as exc:
            raise ValueError(
                f"dataset {dataset!r} is not a local Minari dataset (under MINARI_DATASETS_PATH "
                f"or ~/.minari/datasets); local ids: {sorted(minari.list_local_datasets())}. "
                f"Get it with `minari download {dataset}` or minari.download_dataset("
                f"{dataset!r})") from exc
    elif not isinstance(dataset, minari.MinariDataset):
        raise ValueError(f"dataset must be a minari.MinariDataset or the id of a local one; got "
                         f"{type(dataset).__name__}")
    source = f"Minari dataset {dataset.id!r}"
    select = _observation_selector(dataset.observation_space, observation_key, source)
    discrete = _minari_discrete(dataset.action_space, source)
    cols = {k: [] for k in ("obs", "actions", "rewards", "nxt", "term", "trunc", "episodes")}
    for ep in dataset.iterate_episodes():
        steps = len(ep.rewards)
        obs = select(ep.observations)
        actions = np.asarray(ep.actions)
        for key, arr, rows in (("observations", obs, steps + 1), ("actions", actions, steps),
                               ("terminations", ep.terminations, steps),
                               ("truncations", ep.truncations, steps)):
            if len(arr) != rows:
                raise ValueError(f"{source}: episode {ep.id} has {steps} rewards, so '{key}' "
                                 f"must have {rows} rows; got {len(arr)}")
        for key, value in (("obs", obs[:-1]), ("nxt", obs[1:]), ("rewards", ep.rewards),
                           ("actions", actions if discrete else _rows(actions)),
                           ("term", ep.terminations), ("trunc", ep.truncations),
                           ("episodes", np.full(steps, ep.id))):
            cols[key].append(value)
    if not sum(map(len, cols["rewards"])):
        raise ValueError(f"{source} holds no transitions")
    c = {k: np.concatenate(v) for k, v in cols.items()}
    return _with_source(source, lambda: cls(
        c["obs"], c["actions"], c["rewards"], c["nxt"], c["term"], c["trunc"],
        n_actions=int(dataset.action_space.n) if discrete else None, episodes=c["episodes"]))


def _observation_selector(space, key, source):
    """A function from one episode's observations to float64 rows ``(T + 1, d)``."""
    from gymnasium import spaces

    if isinstance(space, spaces.Box):
        if key is not None:
            raise ValueError(f"observation_key is only for Dict observation spaces; {source} has "
                             f"{space}; got observation_key={key!r}")
        return lambda obs: _rows(np.asarray(obs)).astype(np.float64)
    if not isinstance(space, spaces.Dict):
        raise ValueError(f"{source} has observation space {space}; only Box and Dict (of Box) "
                         f"spaces are supported")
    keys = list(space.spaces)
    if key is None:
        raise ValueError(
            f"{source} has Dict observations with keys {keys}; pass observation_key: one key, or "
            f"a list of keys whose rows are concatenated in that order (observation_key="
            f"{sorted(keys)} matches gymnasium.spaces.flatten)")
    names = [key] if isinstance(key, str) else key
    if not isinstance(names, (list, tuple)) or not names:
        raise ValueError(f"observation_key must be a key or a non-empty list of keys of {keys}; "
                         f"got {key!r}")
    for k in names:
        if k not in keys:
            raise ValueError(f"observation_key must be one of {keys} (or a list of them) for "
                             f"{source}; got {k!r}")
        if not isinstance(space[k], spaces.Box):
            raise ValueError(f"observation_key {k!r} of {source} is {space[k]}; only Box "
                             f"entries are supported")
    return lambda obs: np.concatenate([_rows(np.asarray(obs[k])).astype(np.float64)
                                       for k in names], axis=1)


def _minari_discrete(space, source):
    """Whether the action ``space`` is discrete; refuse what Transitions cannot hold."""
    from gymnasium import spaces

    if isinstance(space, spaces.Discrete):
        if int(space.start) != 0:
            raise ValueError(f"{source} has action space {space}; discrete actions must start "
                             f"at 0")
        return True
    if isinstance(space, spaces.Box):
        return False
    raise ValueError(f"{source} has action space {space}; only Discrete and Box are supported")


def write_minari(transitions, dataset_id, *, observation_space=None, action_space=None, env=None,
                 overwrite=False, **kwargs):
    """Write a Minari dataset; see :meth:`Transitions.to_minari`."""
    import gymnasium as gym
    import minari
    from minari.data_collector import EpisodeBuffer
    from minari.storage.datasets_root_dir import get_dataset_path

    t = transitions
    _check_dataset_id(dataset_id)
    allowed = set(inspect.signature(minari.create_dataset_from_buffers).parameters)
    allowed -= _OWN_MINARI_ARGS
    unknown = sorted(set(kwargs) - allowed)
    if unknown:
        raise ValueError(f"to_minari's keyword arguments beyond its own go to "
                         f"minari.create_dataset_from_buffers, which takes {sorted(allowed)}; got "
                         f"{unknown}")
    starts, stops = trajectories(t, "to_minari")
    if observation_space is None or action_space is None:
        if env is None:
            raise ValueError("to_minari needs the dataset's spaces: pass observation_space= and "
                             "action_space= (gymnasium spaces), or env= (a gymnasium.Env, an env "
                             "id or an EnvSpec) to take them from")
        made = env if isinstance(env, gym.Env) else gym.make(env)
        if observation_space is None:
            observation_space = made.observation_space
        if action_space is None:
            action_space = made.action_space
        if made is not env:
            made.close()
    obs = _fit_space(t.observations, observation_space, "observations", "observation_space")
    nxt = _fit_space(t.next_observations, observation_space, "next_observations",
                     "observation_space")
    actions = _fit_actions(t, action_space)

    root = get_dataset_path(dataset_id)
    if root.exists():
        if not overwrite:
            raise ValueError(f"a Minari dataset {dataset_id!r} already exists at {root}; pass "
                             f"overwrite=True to replace it, or another dataset_id")
        minari.delete_dataset(dataset_id)  # only now: every check above has passed
    buffers = [EpisodeBuffer(id=i, observations=np.concatenate([obs[a:b], nxt[b - 1:b]]),
                             actions=actions[a:b], rewards=t.rewards[a:b],
                             terminations=t.terminated[a:b], truncations=t.truncated[a:b])
               for i, (a, b) in enumerate(zip(starts.tolist(), stops.tolist()))]
    # Minari JPEG-encodes image spaces by default, which is lossy; transitions must stay exact.
    kwargs.setdefault("jpeg_encoding", False)
    try:
        return minari.create_dataset_from_buffers(
            dataset_id, buffers, env=env, observation_space=observation_space,
            action_space=action_space, **kwargs)
    except BaseException:
        shutil.rmtree(root, ignore_errors=True)  # leave no half-written dataset behind
        raise


def _fit_space(X, space, name, space_name):
    """Rows ``X`` (float64) shaped and typed for the Box ``space``; the values must not change."""
    from gymnasium import spaces

    if not isinstance(space, spaces.Box):
        raise ValueError(f"{space_name} must be a gymnasium Box (Transitions hold flat rows); got "
                         f"{space}")
    if int(np.prod(space.shape)) != X.shape[1]:
        raise ValueError(f"{space_name} must have {X.shape[1]} entries like {name}; got {space} "
                         f"(shape {space.shape})")
    out = X.reshape(len(X), *space.shape).astype(space.dtype)
    changed = (_rows(out).astype(np.float64) != X).any(axis=1)
    if changed.any():
        i = int(np.argmax(changed))
        raise ValueError(f"{name} must fit {space_name}'s dtype {space.dtype} exactly; row {i} "
                         f"{X[i].tolist()} would be stored as {_rows(out)[i].tolist()}. Pass a "
                         f"Box with dtype float64")
    # Minari's own DataCollector warns (does not refuse) on values outside the space.
    outside = (_rows(out) < space.low.ravel()) | (_rows(out) > space.high.ravel())
    if outside.any():
        i = int(np.argmax(outside.any(axis=1)))
        warnings.warn(f"to_minari: {name} row {i} {X[i].tolist()} is outside {space_name} "
                      f"{space}", UserWarning, stacklevel=4)
    return out


def _fit_actions(t, space):
    from gymnasium import spaces

    if isinstance(space, spaces.Discrete):
        if not t.discrete:
            raise ValueError(f"action_space is {space} but the actions are continuous (shape "
                             f"{t.actions.shape}); pass a Box action_space")
        top = int(t.actions.max())
        if int(space.start) != 0 or top >= int(space.n):
            raise ValueError(f"action_space must hold the actions 0..{top}; got {space}")
        return t.actions.astype(space.dtype)
    if t.discrete:
        raise ValueError(f"action_space must be Discrete for discrete actions (n_actions="
                         f"{t.n_actions}); got {space}")
    return _fit_space(t.actions, space, "actions", "action_space")
