"""The collectors' shared module: seeds, file names, resumable chunks, workers."""
import sys

import numpy as np
import pytest

import tsdl_torch as T
from tsdl_torch import collection, mazes

MAZE = dict(env_name="pointmaze-medium-v0", dataset_type="navigate", episode_steps=30, seed=3)
FIELDS = ("observations", "actions", "next_observations", "truncated", "episodes")


def assert_same(a, b):
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)


def test_dataset_stem_keys_everything_that_changes_the_data():
    name, size = "pointmaze-medium-navigate-v0", (1000, 1001)
    assert collection.dataset_stem(name, 0, size, size, 0.5, 0.5) == name  # OGBench's name
    assert collection.dataset_stem(name, 2, size, size, 0.5, 0.5) == f"{name}-seed2"
    assert collection.dataset_stem(name, 0, (50, 1001), size) == f"{name}-50x1001"
    assert (collection.dataset_stem(name, 1, (50, 201), size, 0.3, 0.5)
            == f"{name}-50x201-noise0.3-seed1")
    assert collection.dataset_stem(name, 0, size, size, 0.1 + 0.2, 0.3) != name  # not 0.3


def test_episode_seeds_are_pure_and_retries_differ():
    rng, words, env_seed, space_seed = collection.episode_seeds(7, 4)
    # the seeds the maze datasets were made with
    agent, env = np.random.SeedSequence(7, spawn_key=(4,)).spawn(2)
    np.testing.assert_array_equal(words, env.generate_state(6)[:4])
    assert rng.random() == np.random.default_rng(agent).random()
    again = collection.episode_seeds(7, 4)
    assert (again[2], again[3]) == (env_seed, space_seed)
    seeds = {collection.episode_seeds(7, 4, a)[2] for a in range(5)}
    seeds |= {collection.episode_seeds(7, 5, a)[2] for a in range(5)}
    assert len(seeds) == 10


def test_global_numpy_state_is_restored():
    np.random.seed(5)
    before = np.random.get_state()[1].copy()
    with collection.global_numpy_state():
        np.random.seed(1)
        np.random.rand(3)
    np.testing.assert_array_equal(np.random.get_state()[1], before)


def test_data_dir(monkeypatch, tmp_path):
    monkeypatch.delenv("TSDL_DATA_DIR", raising=False)
    assert str(collection.data_dir()) == "data"
    monkeypatch.setenv("TSDL_DATA_DIR", str(tmp_path))
    assert collection.data_dir() == tmp_path and str(collection.data_dir("x")) == "x"


def test_chunked_dataset_equals_one_call_and_resumes(tmp_path):
    train, val = collection.make_dataset(mazes.collect_dataset, MAZE, 5, tmp_path, "m",
                                         chunk_episodes=2)
    assert (train.name, val.name) == ("m.npz", "m-val.npz")
    chunks = sorted(p.name for p in (tmp_path / "m").iterdir())
    assert chunks == ["train_000000_000002.npz", "train_000002_000004.npz",
                      "train_000004_000005.npz", "val_000005_000006.npz"]
    whole = mazes.collect_dataset(n_episodes=6, **MAZE)  # validation episodes come after
    got = T.Transitions.from_ogbench(train)
    np.testing.assert_array_equal(got.observations, whole.observations[:5 * 30])
    np.testing.assert_array_equal(got.actions, whole.actions[:5 * 30])
    np.testing.assert_array_equal(T.Transitions.from_ogbench(val).observations,
                                  whole.observations[5 * 30:])
    # a killed collection: one chunk and the final files missing; the rest is reused
    saved = train.read_bytes()
    kept = (tmp_path / "m" / "train_000000_000002.npz").stat().st_mtime_ns
    for p in (train, val, tmp_path / "m" / "train_000002_000004.npz"):
        p.unlink()
    collection.make_dataset(mazes.collect_dataset, MAZE, 5, tmp_path, "m", chunk_episodes=2)
    assert train.read_bytes() == saved
    assert (tmp_path / "m" / "train_000000_000002.npz").stat().st_mtime_ns == kept


def test_a_dataset_of_another_size_does_not_reuse_the_recipes_file(tmp_path):
    from tsdl_torch.jobs.config import MazeJobConfig
    from tsdl_torch.jobs.datasets import dataset_files, make_dataset
    name = "pointmaze-medium-navigate-v0"
    for suffix in ("", "-val"):  # a checkout that holds the 1M dataset
        (tmp_path / f"{name}{suffix}.npz").write_bytes(b"the 1M dataset")
    cfg = MazeJobConfig(n_episodes=3, episode_steps=20, data_dir=str(tmp_path), chunk_episodes=2)
    path = make_dataset(cfg)
    assert path == tmp_path / f"{name}-3x20.npz" and path.exists()
    assert T.Transitions.from_ogbench(path).n_episodes == 3
    assert (tmp_path / f"{name}.npz").read_bytes() == b"the 1M dataset"
    recipe = MazeJobConfig(data_dir=str(tmp_path))
    assert dataset_files(recipe)[1] == tmp_path / f"{name}.npz"  # the recipe keeps its name
    assert dataset_files(MazeJobConfig(seed=2, noise=0.2, data_dir=str(tmp_path)))[1].name == \
        f"{name}-noise0.2-seed2.npz"


def test_workers_do_not_change_the_data():
    one = collection.collect_episodes(mazes.collect_dataset, MAZE, 4)
    two = collection.collect_episodes(mazes.collect_dataset, MAZE, 4, workers=2)
    assert_same(one, two)
    assert_same(one, mazes.collect_dataset(n_episodes=4, **MAZE))


@pytest.mark.slow  # starts a local Ray instance (~10 s)
def test_ray_backend_gives_the_same_data():
    pytest.importorskip("ray")
    ray = collection.collect_episodes(mazes.collect_dataset, MAZE, 3, workers=2, backend="ray")
    assert_same(ray, mazes.collect_dataset(n_episodes=3, **MAZE))


def test_ray_missing_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # as if it were not installed
    with pytest.raises(ImportError, match=r"pip install 'tsdl_torch\[ray\]'"):
        collection.collect_episodes(mazes.collect_dataset, MAZE, 2, backend="ray")


@pytest.mark.parametrize("kwargs,match", [
    (dict(workers=0), "workers must be >= 1; got 0"),
    (dict(backend="dask"), r"backend must be one of \['process', 'ray'\]"),
    (dict(chunk_episodes=0), "chunk_episodes must be >= 1"),
])
def test_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        collection.collect_episodes(mazes.collect_dataset, MAZE, 2, **kwargs)
