"""The experiments subpackage: sweeps, resumption, backends, the RL baselines, configs."""
import json
import os
import signal
import subprocess
import sys
import time
import uuid
import warnings
from pathlib import Path

import numpy as np
import pytest

from tsdl_torch.config import load_config
from tsdl_torch.experiments import (Cell, ExperimentConfig, Table61Config, action_permutation,
                                    get_method, plan, register_method, run_sweep, run_table61)
from tsdl_torch.experiments.backends import execute_cell
from tsdl_torch.experiments.config import check
from tsdl_torch.experiments.rl import EpisodeBudget, PermuteActions, make_rl_env
from tsdl_torch.experiments.sweep import choose


# -- a method that counts its calls (marker files: the workers are other processes) -----------
def count_cell(cell, log):
    """Test method: one marker file per call; fails while <marker>/FAIL exists; may sleep."""
    marker = Path(cell.params["marker"])
    (marker / f"{cell.id}.{uuid.uuid4().hex}").touch()
    if (marker / "FAIL").exists() and cell.seed % 2 == 1:
        raise RuntimeError("failing on purpose")
    time.sleep(cell.params["sleep"])
    r = float(cell.n_episodes + cell.seed + cell.params["bonus"])
    return dict(mean=r, std=0.0, max=r, min=r, returns=[r], train_env_steps=10 * cell.n_episodes,
                train_episodes=cell.n_episodes)


register_method("count_cell", dict(marker="", sleep=0.0, bonus=0.0))(count_cell)


def calls(marker):
    return len([p for p in Path(marker).iterdir() if p.name != "FAIL"])


def config(tmp_path, *overrides):
    base = [f"results_root={tmp_path / 'results'}", f"run_root={tmp_path / 'runs'}",
            "profile=tiny", "progress=false"]
    return load_config(ExperimentConfig, overrides=base + list(overrides))


def counting(tmp_path, *overrides, sleep=0.0):
    marker = tmp_path / "marker"
    marker.mkdir(exist_ok=True)
    return config(tmp_path, "methods=[count_cell]", "tensorboard=false", "plots=false",
                  f"method_params={{count_cell: {{marker: '{marker}', sleep: {sleep}}}}}",
                  *overrides), marker


# -- sweeps -------------------------------------------------------------------------------------
def test_tiny_sweep_process_pool_writes_csv_figures_and_events(tmp_path):
    cfg = config(tmp_path, "backend=process", "n_workers=2")
    summary = run_sweep(cfg)
    assert summary["ran"] == 8 and summary["skipped"] == 0 and not summary["failed"]
    root = tmp_path / "results" / "cartpole"
    import csv
    rows = list(csv.DictReader(open(root / "runs.csv")))
    assert len(rows) == 8 and {r["label"] for r in rows} == {"tsdl", "l2"}
    assert all(r["chosen"] == "True" for r in rows)  # one setting per series
    for r in rows:
        assert 1 <= float(r["mean_return"]) <= 200 and int(r["train_env_steps"]) > 0
        assert r["param_k"] == "3" and float(r["wall_seconds"]) > 0
    assert {r["param_epsilon"] for r in rows if r["label"] == "tsdl"} == {"0.25"}
    for name in ("learning_curve.png", "learning_curve_steps.png", "max_return.png"):
        assert (root / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(list((root / "cells").glob("*.json"))) == 8

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    tsdl = next(r for r in rows if r["label"] == "tsdl")["cell_id"]
    acc = EventAccumulator(str(tmp_path / "runs" / "cartpole" / tsdl)).Reload()
    assert {"test/mean", "test/return", "dknn/value_iteration_residual",
            "train/graph_nodes"} <= set(acc.Tags()["scalars"])


def test_rerun_skips_finished_cells(tmp_path):
    cfg, marker = counting(tmp_path, "backend=process", "n_workers=1")
    assert run_sweep(cfg)["ran"] == 4 and calls(marker) == 4
    summary = run_sweep(cfg)
    assert (summary["ran"], summary["skipped"]) == (0, 4)
    assert calls(marker) == 4  # no cell function ran again
    cfg.resume, cfg.backend = False, "serial"
    assert run_sweep(cfg)["ran"] == 4 and calls(marker) == 8


def test_failed_cells_are_reported_and_retried(tmp_path):
    cfg, marker = counting(tmp_path, "backend=serial")
    (marker / "FAIL").touch()
    with pytest.warns(RuntimeWarning, match="2 cell"):
        summary = run_sweep(cfg)
    assert len(summary["failed"]) == 2 and "failing on purpose" in summary["failed"][0]["error"]
    root = tmp_path / "results" / "cartpole"
    assert len(list((root / "cells").glob("*.json"))) == 2
    assert len(list((root / "failed").glob("*.txt"))) == 2
    assert len(open(root / "runs.csv").readlines()) == 3  # header + the finished cells
    (marker / "FAIL").unlink()
    summary = run_sweep(cfg)
    assert (summary["ran"], summary["skipped"], summary["failed"]) == (2, 2, [])
    assert calls(marker) == 6 and not list((root / "failed").glob("*.txt"))


_KILL_SCRIPT = """
import sys
sys.path.insert(0, {tests!r})
import test_experiments as t
from pathlib import Path
cfg, _ = t.counting(Path({tmp!r}), "backend=process", "n_workers=1", "sizes=[2, 3, 4]",
                    sleep=0.5)
t.run_sweep(cfg)
"""


def test_sigkill_midway_loses_only_running_cells(tmp_path):
    script = _KILL_SCRIPT.format(tests=str(Path(__file__).parent), tmp=str(tmp_path))
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    cells = tmp_path / "results" / "cartpole" / "cells"
    deadline = time.monotonic() + 45
    while not (cells.exists() and list(cells.glob("*.json"))):
        assert proc.poll() is None, proc.stderr.read().decode()
        assert time.monotonic() < deadline, "no cell finished in time"
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done = list(cells.glob("*.json"))
    assert 1 <= len(done) < 6
    for p in done:
        json.loads(p.read_text())  # whole files only (atomic writes)
    time.sleep(0.5)  # the worker dies with its driver (PR_SET_PDEATHSIG)
    cfg, marker = counting(tmp_path, "backend=serial", "sizes=[2, 3, 4]", sleep=0.5)
    before = calls(marker)
    summary = run_sweep(cfg)
    assert summary["skipped"] == len(done) and summary["ran"] == 6 - len(done)
    assert calls(marker) - before == 6 - len(done)
    assert len(list(cells.glob("*.json"))) == 6


def test_ray_backend_runs_a_tiny_sweep(tmp_path):
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    try:
        cfg = config(tmp_path, "backend=ray", "methods=[l2]", "sizes=[2]", "tensorboard=false")
        summary = run_sweep(cfg)
        assert ray.is_initialized()  # a running instance is used, not shut down
    finally:
        ray.shutdown()
    assert summary["ran"] == 2 and not summary["failed"]
    assert len(open(tmp_path / "results" / "cartpole" / "runs.csv").readlines()) == 3


def test_choose_picks_the_best_complete_setting():
    rows = [dict(label="tsdl", setting=s, mean_return=r) for s, r in
            [("e=1", 10), ("e=1", 20), ("e=2", 30), ("e=2", 40), ("e=3", 99)]]
    rows += [dict(label="l2", setting="k=5", mean_return=1.0)]
    assert choose(rows) == {("tsdl", "e=2"), ("l2", "k=5")}  # e=3 has one cell of two


def test_plan_grid_ids_and_ablation(tmp_path):
    cfg = config(tmp_path, "domain=lunarlander", "epsilon_factors=[1.0, 2.0]", "ks=[3, 5]",
                 "methods=[tsdl, tsdl_binary_undirected, l2]", "sizes=[2]", "n_seeds=1")
    entries = plan(cfg, "lunarlander")
    assert len(entries) == 4 + 4 + 2
    binary = [e.cell.params for e in entries if e.label == "tsdl_binary_undirected"]
    assert {(p["epsilon"], p["k"]) for p in binary} == {(0.05, 3), (0.05, 5), (0.1, 3), (0.1, 5)}
    assert all(p["weighting"] == "binary" and not p["directed"] for p in binary)
    again = plan(cfg, "lunarlander")
    assert [e.cell.id for e in entries] == [e.cell.id for e in again]  # deterministic
    assert len({e.cell.id for e in entries}) == len(entries)


def test_table61_unsparsified_vs_sparsified(tmp_path):
    cfg = load_config(Table61Config, overrides=[
        f"results_root={tmp_path}", "tensorboard=false", "progress=false", "backend=serial",
        "n_episodes=2", "test_episodes=1", "eta=0.3"])
    out = run_table61(cfg)
    rows = {r["variant"]: r for r in out["rows"]}
    assert rows["sparsified"]["states"] < rows["unsparsified"]["states"]
    assert rows["unsparsified"]["learn_seconds_mean"] > 0
    md = (tmp_path / "acrobot" / "table61.md").read_text()
    assert "Learning time (s)" in md and "4074.53" in md
    assert (tmp_path / "acrobot" / "table61.csv").exists()


def test_cli_quick_flag_and_errors(tmp_path, capsys):
    from train import experiments as cli
    args = ["--domain", "cartpole", "--quick", "methods=[l2]", "sizes=[2]", "n_seeds=1",
            "test_episodes=1", "backend=serial", "progress=false", "tensorboard=false",
            f"results_root={tmp_path}"]
    assert cli.main(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["ran"] == 1 and out["domains"]["cartpole"]["cells"] == 1
    assert cli.main(["sizes=[0]", f"results_root={tmp_path}"]) == 2
    assert "'sizes'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["--table61", "eta=-1"])


@pytest.mark.parametrize("overrides,match", [
    (["profile=huge"], r"'profile' must be one of"),
    (["backend=dask"], r"'backend' must be one of \['process', 'ray', 'serial'\]"),
    (["domain=pong"], r"'domain' must be one of"),
    (["n_workers=0"], r"'n_workers' must be >= 1; got 0"),
    (["sizes=[0, 5]"], r"'sizes' must be a list of integers >= 1; got \[0, 5\]"),
    (["ks=[1.5]"], r"'ks' must be a list of integers >= 1"),
    (["epsilon_factors=[0]"], r"'epsilon_factors' must be a list of numbers > 0"),
    (["methods=[sarsa]"], r"unknown method 'sarsa' in 'methods'"),
    (["ray_address=auto"], r"'ray_address' needs backend='ray'"),
    (["methods=[tsdl]", "method_params={tsdl: {alpha: 1}}"], r"unknown parameter.*'alpha'"),
    (["methods=[ppo]", "method_params={ppo: {preset: fancy}}"],
     r"parameter 'preset' of method 'ppo' must be one of \['thesis', 'zoo'\]; got 'fancy'"),
    (["methods=[tsdl]", "method_params={tsdl: {k: 2.5}}"], r"parameter 'k' .* type int"),
    (["methods=[l2]", "method_params={ppo: {preset: zoo}}"], r"'method_params' names series"),
])
def test_bad_config_values_name_the_key(tmp_path, overrides, match):
    with pytest.raises(ValueError, match=match):
        cfg = config(tmp_path, *overrides)
        check(cfg)
        plan(cfg, cfg.domain)


# -- the RL baselines --------------------------------------------------------------------------
def test_action_permutations():
    perms = {tuple(action_permutation(3, i)) for i in range(6)}
    assert len(perms) == 6 and tuple(action_permutation(3, 0)) == (0, 1, 2)
    assert np.array_equal(action_permutation(3, 6), action_permutation(3, 0))
    assert tuple(action_permutation(3, 5)) == (2, 1, 0)

    import gymnasium as gym
    base, wrapped = gym.make("tsdl/Acrobot-v1"), PermuteActions(gym.make("tsdl/Acrobot-v1"),
                                                                [2, 0, 1])
    base.reset(seed=3)
    wrapped.reset(seed=3)
    for a in [0, 1, 2, 2, 0]:
        o1 = base.step([2, 0, 1][a])[0]
        o2 = wrapped.step(a)[0]
        assert np.array_equal(o1, o2)
    with pytest.raises(ValueError, match="permutation must be a permutation of range"):
        PermuteActions(gym.make("tsdl/Acrobot-v1"), [0, 0, 1])


def test_episode_budget_is_exact_and_the_last_rollout_is_trained_on():
    from stable_baselines3 import PPO
    import torch
    from tsdl_torch.experiments.rl import _final_update

    venv = make_rl_env("tsdl/CartPole-v0", 1, 0, np.array([1, 0]), False)
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=32, n_epochs=1, seed=0)
    budget = EpisodeBudget(7)
    model.learn(10**6, callback=budget)
    lengths = venv.envs[0].get_episode_lengths()  # Monitor: the episodes that finished
    assert budget.episodes == 7 and len(lengths) == 7
    assert model.num_timesteps == sum(lengths)  # not a step more
    before = [p.detach().clone() for p in model.policy.parameters()]
    assert _final_update(model, budget.final)
    assert any(not torch.equal(a, b) for a, b in zip(before, model.policy.parameters()))


@pytest.mark.parametrize("method,preset", [("ppo", "thesis"), ("trpo", "zoo")])
def test_rl_cells_respect_the_budget(tmp_path, method, preset):
    m = get_method(method)
    cell = Cell("cartpole", method, 3, 1, m.resolve(dict(preset=preset)), 2, 10_000)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        status, res = execute_cell(cell, m, tmp_path / "tb", limit=False)
    assert status == "ok", res
    n_envs = res["n_envs"]
    assert 3 <= res["train_episodes"] <= 3 + n_envs - 1
    assert res["permutation"] == "1,0"  # seed 1 of 2! permutations
    assert res["final_update"] and len(res["returns"]) == 2 and res["train_env_steps"] > 0
    if n_envs == 1:
        assert res["train_episodes"] == 3


def test_shipped_experiment_configs_and_thesis_epsilons():
    import yaml
    from tsdl_torch.experiments import THESIS_EPSILON
    root = Path(__file__).parents[1] / "configs"
    for domain, eps in THESIS_EPSILON.items():
        assert yaml.safe_load((root / f"{domain}.yaml").read_text())["epsilon"] == eps
    for path in sorted((root / "experiments").glob("*.yaml")):
        cfg = check(load_config(ExperimentConfig, path))
        assert plan(cfg, cfg.domain)
