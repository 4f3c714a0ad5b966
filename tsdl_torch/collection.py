"""Datasets in OGBench's layout made in seeded, resumable, parallel chunks of episodes.

What the OGBench collectors (:func:`tsdl_torch.mazes.collect_dataset`,
:func:`tsdl_torch.manipulation.collect_dataset`) share:

* :func:`episode_seeds` and :func:`global_numpy_state`: each episode draws from seeds that are a
  pure function of ``(seed, episode)``, so episodes can be made in any chunks, in any order, on
  any worker, and the data does not depend on how.
* :func:`collect_chunks`: chunks of episodes in this process, on spawned worker processes or on
  Ray.
* :func:`make_dataset`: chunk files under ``<folder>/<stem>/``, kept as they are made (a killed
  collection resumes from them), then OGBench's ``<stem>.npz`` and ``<stem>-val.npz`` (a tenth
  more episodes, made after the training episodes, as OGBench's generators do).
* :func:`data_dir` and :func:`dataset_stem`: where dataset files go and their names, keyed by
  everything that changes the data.

A *collector* is a function, importable by name (workers import it), called as
``collect(**kwargs, n_episodes=n, first_episode=k, progress=...)``, that returns the
``Transitions`` of episodes ``k, ..., k + n - 1`` with their ``episodes`` labels.
"""
from __future__ import annotations

import contextlib
import numbers
import os
from pathlib import Path

import numpy as np

from ._checks import check_choice, check_scalar
from ._parallel import BACKENDS, imap
from .data import Transitions

__all__ = ["BACKENDS", "episode_seeds", "global_numpy_state", "data_dir", "dataset_stem",
           "collect_chunks", "collect_episodes", "make_dataset"]


def episode_seeds(seed, episode, attempt=0):
    """``(agent_rng, global_seed, env_seed, action_space_seed)`` of one episode.

    All from ``np.random.SeedSequence(seed, spawn_key=(episode,))``: its first child is the
    collector's own generator (oracle choices, noise), its second gives four words that seed
    numpy's global generator (which OGBench's environments and oracles draw from) and two seeds
    for the environment and its action space. A retried episode (``attempt`` >= 1, as scene's
    unhealthy episodes are) takes ``spawn_key=(episode, 1 + attempt)``, apart from the first
    attempt's children ``(episode, 0)`` and ``(episode, 1)``.
    """
    check_scalar(attempt, "attempt", numbers.Integral, low=0)
    key = (episode,) if attempt == 0 else (episode, 1 + attempt)
    agent_seq, env_seq = np.random.SeedSequence(seed, spawn_key=key).spawn(2)
    words = env_seq.generate_state(6)
    return np.random.default_rng(agent_seq), words[:4], int(words[4]), int(words[5])


@contextlib.contextmanager
def global_numpy_state():
    """Restore numpy's global generator on exit: a collector that seeds it per episode leaves
    the caller's stream as it found it."""
    saved = np.random.get_state()
    try:
        yield
    finally:
        np.random.set_state(saved)


def data_dir(folder=None):
    """The datasets' folder: ``folder``, else ``$TSDL_DATA_DIR``, else ``./data``."""
    return Path(folder or os.environ.get("TSDL_DATA_DIR") or "data")


def dataset_stem(name, seed=0, size=None, recipe=None, noise=None, recipe_noise=None):
    """The file stem of a dataset, keyed by everything that changes its data.

    OGBench's ``name`` for its recipe at seed 0 (``pointmaze-medium-navigate-v0``); then
    ``-<n_episodes>x<episode_steps>`` where ``size`` is not the ``recipe``, ``-noise<noise>``
    where the noise is not ``recipe_noise``, and ``-seed<seed>`` for another seed:
    ``pointmaze-medium-navigate-v0-50x1001-seed2``.
    """
    stem = name
    if size is not None and tuple(size) != tuple(recipe):
        stem += f"-{size[0]}x{size[1]}"
    if noise is not None and float(noise) != float(recipe_noise):
        stem += f"-noise{float(noise)!r}"  # repr: the shortest string that gives the float back
    if seed:
        stem += f"-seed{seed}"
    return stem


def _chunk(collect, kwargs, first, stop):
    return collect(**kwargs, n_episodes=stop - first, first_episode=first, progress=False)


def collect_chunks(collect, kwargs, chunks, workers=1, backend="process", progress=False):
    """Yield ``(i, transitions)`` for each ``chunks[i] = (first, stop)`` as it is made.

    ``workers=1`` with ``backend="process"`` makes the chunks here, one after the other, in
    order (with the collector's own progress bar); otherwise on ``workers`` spawned processes,
    or as Ray tasks (``backend="ray"``: on the running Ray instance, else on a local one of
    ``workers`` CPUs), in any order. A failed chunk raises ``RuntimeError`` naming its episodes.
    """
    check_scalar(workers, "workers", numbers.Integral, low=1)
    check_choice(backend, "backend", BACKENDS)
    chunks = [(int(a), int(b)) for a, b in chunks]
    if workers == 1 and backend == "process":
        for i, (a, b) in enumerate(chunks):
            yield i, collect(**kwargs, n_episodes=b - a, first_episode=a, progress=progress)
        return
    from tqdm.auto import tqdm
    tasks = [(collect, kwargs, a, b) for a, b in chunks]
    with tqdm(total=len(tasks), disable=not progress, desc="chunks", leave=False) as bar, \
            contextlib.closing(imap(_chunk, tasks, workers, backend)) as done:
        for i, error, tr in done:
            if error is not None:
                a, b = chunks[i]
                raise RuntimeError(f"the chunk of episodes {a} to {b - 1} failed: "
                                   f"{type(error).__name__}: {error}") from error
            bar.update()
            yield i, tr


def _spans(first, stop, chunk_episodes):
    return [(a, min(stop, a + chunk_episodes)) for a in range(first, stop, chunk_episodes)]


def collect_episodes(collect, kwargs, n_episodes, first_episode=0, workers=1,
                     backend="process", chunk_episodes=None, progress=False):
    """Episodes ``first_episode, ..., first_episode + n_episodes - 1`` of ``collect`` in one
    batch, made in chunks of ``chunk_episodes`` (default: an even split over the workers) by
    :func:`collect_chunks`; equal to one call of the collector, whatever the workers."""
    check_scalar(n_episodes, "n_episodes", numbers.Integral, low=1)
    check_scalar(first_episode, "first_episode", numbers.Integral, low=0)
    check_scalar(workers, "workers", numbers.Integral, low=1)
    check_choice(backend, "backend", BACKENDS)
    stop = first_episode + n_episodes
    if chunk_episodes is None:
        chunk_episodes = -(-n_episodes // workers)
    check_scalar(chunk_episodes, "chunk_episodes", numbers.Integral, low=1)
    spans = _spans(first_episode, stop, chunk_episodes)
    parts = [None] * len(spans)
    for i, tr in collect_chunks(collect, kwargs, spans, workers, backend, progress):
        parts[i] = tr
    return parts[0] if len(parts) == 1 else Transitions.concatenate(parts)


def make_dataset(collect, kwargs, n_episodes, folder, stem, chunk_episodes=50, workers=1,
                 backend="process", progress=False):
    """A dataset in OGBench's layout: ``(train, val)``, the paths of ``<folder>/<stem>.npz``
    and ``<folder>/<stem>-val.npz``.

    Files that exist are returned as they are. Otherwise the training episodes
    ``0, ..., n_episodes - 1`` and the validation episodes after them (``max(1, n_episodes //
    10)``) are made in chunks of ``chunk_episodes`` (:func:`collect_chunks`), each saved under
    ``<folder>/<stem>/`` (``train_<first>_<stop>.npz``) as soon as it is made; chunk files
    already there are reused (a chunk is a pure function of the collector's arguments and its
    episodes). The chunks are then joined and written by ``Transitions.to_ogbench``.
    """
    check_scalar(n_episodes, "n_episodes", numbers.Integral, low=1)
    check_scalar(chunk_episodes, "chunk_episodes", numbers.Integral, low=1)
    root = Path(folder)
    train, val, chunk_dir = root / f"{stem}.npz", root / f"{stem}-val.npz", root / stem
    if train.exists() and val.exists():
        return train, val
    n_val = max(1, n_episodes // 10)
    parts = {split: [(a, b, chunk_dir / f"{split}_{a:06d}_{b:06d}.npz")
                     for a, b in _spans(first, first + count, chunk_episodes)]
             for split, first, count in (("train", 0, n_episodes), ("val", n_episodes, n_val))}
    todo = [(a, b, path) for split in parts.values() for a, b, path in split
            if not path.exists()]
    if todo:
        chunk_dir.mkdir(parents=True, exist_ok=True)
    for i, tr in collect_chunks(collect, kwargs, [(a, b) for a, b, _ in todo], workers,
                                backend, progress):
        tr.save(todo[i][2])
    for split, path in (("train", train), ("val", val)):
        Transitions.concatenate(Transitions.load(p) for _, _, p in parts[split]).to_ogbench(path)
    return train, val
