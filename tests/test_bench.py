"""Smoke tests: every benchmark runs on small data and prints its figures."""
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

BENCHES = {
    "exact_distances": (["--episodes", "3", "--ref-sources", "5", "--test-episodes", "1"],
                        ["speed-up", "identical neighbours", "peak memory"]),
    "experiment_cells": (["--domains", "cartpole", "--methods", "tsdl", "ppo", "--sizes", "3",
                          "--test-episodes", "1"], ["train cpu s", "cartpole     tsdl"]),
    "quasimetric": (["--minutes", "0.1", "--heads", "iqe", "--episodes", "8", "--dknn",
                     "--dknn-minutes", "0.05", "--dknn-episodes", "5", "10", "--test-episodes",
                     "1", "--pools", "16", "64", "--plot", "{tmp}/q.png", "--out", "{tmp}/q.json",
                     "steps=30", "eval_every=15", "eval_sources=20"],
                    ["median_rel_error", "landmark extension", '"pool_recall"',
                     '"ms_per_query"', "written"]),
    "manipulation_collection": (["--envs", "puzzle-3x3-v0", "--episodes", "1", "--steps", "30"],
                                ["puzzle-3x3-play-v0", "min/core/100k"]),
    "maze_epsilon": (["--data", "{tmp}/maze.npz", "--epsilons", "0.1", "0.2", "--sources", "3",
                      "--targets", "30"], ["edges/node", "dataset: spearman"]),
    "goal_policy": (["--sizes", "16x1"], ["GoalPolicy 16x1", "batch of 256"]),
    "quasimetric_step": (["--repeat", "1", "--episodes", "5"],
                         ["IQE inference", "IQE components", "Acrobot training step"]),
}


@pytest.mark.slow  # each starts a process that fits and evaluates
@pytest.mark.parametrize("name", sorted(BENCHES))
def test_benchmark_runs_on_small_data(name, tmp_path):
    args, expected = BENCHES[name]
    if name == "maze_epsilon":
        from tsdl_torch import mazes
        mazes.collect_dataset("pointmaze-medium-v0", "navigate", 3, 100).to_ogbench(
            tmp_path / "maze.npz")
    cmd = [sys.executable, str(ROOT / "bench" / f"{name}.py"),
           *(a.format(tmp=tmp_path) for a in args)]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    for text in expected:
        assert text in r.stdout, (text, r.stdout[-3000:])


def test_benchmarks_use_the_public_api_only():
    """bench/ checks claims of the docs as a user would: no private names."""
    import re
    private = re.compile(r"import _[A-Za-z]|tsdl_torch(\.[a-z_]+)*\._[a-z]|\._[a-z][a-z_]*\(")
    for path in sorted((ROOT / "bench").glob("*.py")):
        hits = [line for line in path.read_text().splitlines() if private.search(line)]
        assert not hits, (path.name, hits)
