"""The experiments subpackage: sweeps, resumption, backends, the RL baselines, configs."""
import csv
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
from tsdl_torch.experiments.rl import PermuteActions, make_rl_env
from tsdl_torch.experiments.sb3 import EpisodeBudget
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


def k_cell(cell, log):
    """Test method with a k: its return peaks at k = ``best_k`` (and grows with n and x)."""
    p = cell.params
    r = float(cell.n_episodes + p["x"] - abs(p["k"] - p["best_k"]))
    return dict(mean=r, std=0.0, max=r, min=r, returns=[r], train_env_steps=1, train_episodes=1)


register_method("k_cell", dict(k=5, best_k=5, x=0))(k_cell)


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
@pytest.mark.slow  # worker processes or training runs in subprocesses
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


@pytest.mark.slow  # worker processes or training runs in subprocesses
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


@pytest.mark.slow  # worker processes or training runs in subprocesses
def test_sigkill_midway_loses_only_running_cells(tmp_path):
    script = _KILL_SCRIPT.format(tests=str(Path(__file__).parent), tmp=str(tmp_path))
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    cells = tmp_path / "results" / "cartpole" / "cells"

    def finished():  # pathlib's glob also matches the writer's hidden temporary files
        return [p for p in cells.glob("*.json") if not p.name.startswith(".")]

    deadline = time.monotonic() + 45
    while not (cells.exists() and finished()):
        assert proc.poll() is None, proc.stderr.read().decode()
        assert time.monotonic() < deadline, "no cell finished in time"
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done = finished()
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


@pytest.mark.slow  # worker processes or training runs in subprocesses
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


@pytest.mark.parametrize("best_k, runs", [(5, 8 + 4), (10, 8 + 4 + 6)])
def test_k_is_chosen_at_one_size_then_used_at_every_size(tmp_path, best_k, runs):
    """Stage 1: the middle k over x at every size; stage 2: k = 3 and 10 at n = 3 with the best
    x there; stage 3 (only if another k won): that k over x at every other size."""
    cfg = config(tmp_path, "methods=[k_cell]", "ks=[3, 5, 10]", "k_size=3", "sizes=[2, 3]",
                 "backend=serial", "tensorboard=false", "plots=false",
                 f"method_params={{k_cell: {{best_k: {best_k}, x: [0, 1]}}}}")
    assert run_sweep(cfg)["ran"] == runs
    rows = list(csv.DictReader(open(tmp_path / "results" / "cartpole" / "runs.csv")))
    tried = {(r["param_k"], r["param_x"], r["n_episodes"]) for r in rows}
    assert {("3", "1", "3"), ("10", "1", "3")} <= tried  # stage 2 at the best x of stage 1
    assert ("3", "0", "3") not in tried and ("3", "1", "2") not in tried
    chosen = {(r["param_k"], r["param_x"]) for r in rows if r["chosen"] == "True"}
    assert chosen == {(str(best_k), "1")}
    losers = {r["param_k"] for r in rows if r["competes"] == "False"}
    assert losers == ({"3", "10"} if best_k == 5 else {"3", "5"})
    assert run_sweep(cfg)["ran"] == 0  # resumed: every stage is planned again from the results
    assert len(plan(check(cfg), "cartpole")) == 12  # an estimate plans stages 1 and 2


def test_a_clone_without_cell_files_resumes_from_runs_csv(tmp_path):
    import shutil
    cfg, marker = counting(tmp_path, "backend=serial")
    run_sweep(cfg)
    root = tmp_path / "results" / "cartpole"
    before = list(csv.DictReader(open(root / "runs.csv")))
    shutil.rmtree(root / "cells")  # what a fresh clone has: runs.csv only
    summary = run_sweep(cfg)
    assert (summary["ran"], summary["skipped"], calls(marker)) == (0, 4, 4)
    after = list(csv.DictReader(open(root / "runs.csv")))
    assert [(r["cell_id"], r["mean_return"], r["chosen"]) for r in after] == [
        (r["cell_id"], r["mean_return"], r["chosen"]) for r in before]
    rec = json.loads(next((root / "cells").iterdir()).read_text())
    assert rec["imported"] == "runs.csv" and isinstance(rec["result"]["mean"], float)
    (root / "runs.csv").unlink()  # --tables: the table again from the cells, none runs
    from tsdl_torch.experiments.sweep import write_tables
    assert write_tables(cfg)["domains"]["cartpole"]["rows"] == 4 and calls(marker) == 4
    assert len(list(csv.DictReader(open(root / "runs.csv")))) == 4
    cfg.resume = False  # nothing is imported: every cell runs again
    assert run_sweep(cfg)["ran"] == 4 and calls(marker) == 8


def test_choose_picks_the_best_complete_setting():
    rows = [dict(label="tsdl", setting=s, mean_return=r) for s, r in
            [("e=1", 10), ("e=1", 20), ("e=2", 30), ("e=2", 40), ("e=3", 99)]]
    rows += [dict(label="l2", setting="k=5", mean_return=1.0)]
    assert choose(rows) == {("tsdl", "e=2"), ("l2", "k=5")}  # e=3 has one cell of two
    rows += [dict(label="l2", setting="k=3", mean_return=9.0, competes=False)]
    assert choose(rows) == {("tsdl", "e=2"), ("l2", "k=5")}  # a k-stage loser never wins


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
    from tsdl_torch.experiments.sb3 import final_update as _final_update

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


def test_rl_cell_without_tensorboard_leaves_no_sb3_folder(tmp_path, monkeypatch):
    import tempfile
    monkeypatch.delenv("SB3_LOGDIR", raising=False)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # where SB3 would make SB3-<time>
    m = get_method("ppo")
    cell = Cell("cartpole", "ppo", 2, 0, m.resolve(dict(preset="thesis")), 1, 10_000)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        status, res = execute_cell(cell, m, None, limit=False)
    assert status == "ok", res
    assert not list(tmp_path.glob("SB3-*"))


def test_shipped_experiment_configs_and_thesis_epsilons():
    import yaml
    from tsdl_torch.experiments import THESIS_EPSILON
    root = Path(__file__).parents[1] / "configs"
    from tsdl_torch.jobs import DkNNConfig
    from tsdl_torch.jobs.config import epsilon_for
    for domain, eps in THESIS_EPSILON.items():  # one table: the YAMLs hold no copy to drift
        assert "epsilon" not in yaml.safe_load((root / f"{domain}.yaml").read_text())
        assert epsilon_for(load_config(DkNNConfig, root / f"{domain}.yaml")) == eps
    for path in sorted((root / "experiments").glob("*.yaml")):
        cfg = check(load_config(ExperimentConfig, path))
        assert plan(cfg, cfg.domain)


# -- profiles, variants, the cost estimate -----------------------------------------------------
def test_profile_overrides_restrict_costly_series_and_config_keys_win(tmp_path):
    from collections import Counter
    full = config(tmp_path, "profile=full")
    for domain in ("acrobot", "pendulum", "lunarlander"):
        neural = [e.cell for e in plan(full, domain) if e.label == "tsdl_neural"]
        assert {c.n_episodes for c in neural} == {100} and {c.seed for c in neural} == {0, 1, 2}
    assert {(c.params["epsilon"], c.params["k"], c.params["fit_steps"], c.params["fit_seconds"])
            for c in neural} == {(0.05, 5, 4000, None)}  # the library's training budget
    cartpole = Counter(e.label for e in plan(full, "cartpole"))
    # tsdl: 5 epsilons at every size with the middle k, then k = 3 and 10 at n = 100 only
    assert cartpole["tsdl_neural"] == 6 and cartpole["tsdl"] == 8 * 10 * 5 + 2 * 10
    # Acrobot's own, wider epsilon grid for tsdl; its other DkNN series keep the profile's.
    acro = plan(full, "acrobot")
    assert sorted({e.cell.params["epsilon"] for e in acro if e.label == "tsdl"}) == [
        0.104, 0.13, 0.1625, 0.208, 0.26, 0.3, 0.35, 0.4, 0.45]
    assert {(e.cell.params["epsilon"], e.cell.params["k"]) for e in acro
            if e.label == "tsdl_normalized"} == {(0.13, 5)}
    for domain, variants in [("cartpole", set()), ("catcher", set()),
                             ("acrobot", {"tsdl_normalized", "l2_normalized"}),
                             ("pendulum", {"tsdl_normalized", "l2_normalized", "tsdl_offset"}),
                             ("lunarlander", {"tsdl_normalized", "l2_normalized"})]:
        for profile in ("quick", "full"):
            labels = {e.label for e in plan(config(tmp_path, f"profile={profile}"), domain)}
            assert labels & {"tsdl_normalized", "l2_normalized", "tsdl_offset"} == variants
            assert ("tsdl_neural" in labels) == (domain == "cartpole" or profile == "full")
    quick = [e.cell for e in plan(config(tmp_path, "profile=quick"), "cartpole")
             if e.label == "tsdl_neural"]
    assert len(quick) == 6 and {c.params["fit_seconds"] for c in quick} == {60.0}
    # A config key beats the profile's override, for every series.
    cfg = config(tmp_path, "profile=full", "sizes=[7]", "n_seeds=1", "epsilon_factors=[1.0, 2.0]",
                 "method_params={tsdl_neural: {fit_seconds: 5.0}}")
    neural = [e.cell for e in plan(cfg, "acrobot") if e.label == "tsdl_neural"]
    assert {(c.n_episodes, c.seed, c.params["fit_seconds"]) for c in neural} == {(7, 0, 5.0)}
    assert {c.params["epsilon"] for c in neural} == {0.13, 0.26}
    assert {e.cell.params["epsilon"] for e in plan(cfg, "acrobot") if e.label == "tsdl"} == {
        0.13, 0.26}
    cfg.domain = "all"  # a series that some domains do not run may still get parameters
    offset = next(e.cell for e in plan(cfg, "pendulum") if e.label == "tsdl_offset")
    assert offset.params["reward_offset"] == pytest.approx(16.2736044)

    from tsdl_torch.experiments import Override, Profile
    with pytest.raises(ValueError, match=r"overrides for cartpole name series \['ppo'\]"):
        Profile("x", {}, 1, {}, (1.0,), (5,), dict(cartpole=("tsdl",)),
                overrides=dict(cartpole=dict(ppo=Override(n_seeds=1))))
    with pytest.raises(ValueError, match="Override sizes"):
        Override(sizes=(0,))
    with pytest.raises(ValueError, match=r"Override epsilon_factors .* got \(\)"):
        Override(epsilon_factors=())
    with pytest.raises(ValueError, match=r"Override epsilons must be numbers > 0; got \(0.0,\)"):
        Override(epsilons=(0.0,))


def test_quick_profile_estimate_stays_under_20_minutes(tmp_path):
    from tsdl_torch.experiments.cost import CELL_COST, OVERHEAD_S, estimate
    cfg = config(tmp_path, "profile=quick")
    entries = [e for d in ("cartpole", "catcher", "acrobot", "pendulum", "lunarlander")
               for e in plan(cfg, d)]
    est = estimate(entries, n_cores=2)
    assert not est["unknown"] and est["minutes"] < 20  # the budget on 2 cores
    l2 = est["series"]["cartpole/l2"]
    a, b = CELL_COST["cartpole"]["l2"]
    assert l2["cpu_seconds"] == pytest.approx(2 * (a * 375 + 5 * (b * 10 + OVERHEAD_S)))
    neural = est["series"]["cartpole/tsdl_neural"]
    assert neural["cells"] == 6 and neural["cpu_seconds"] > 6 * 60


def test_cli_estimate_runs_nothing(tmp_path, capsys):
    from train import experiments as cli
    assert cli.main(["--domain", "all", "--quick", "--estimate", f"results_root={tmp_path}",
                     "n_workers=2"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["cells"] > 300 and 0 < out["minutes"] < 20 and not list(tmp_path.iterdir())
    assert cli.main(["--report", "--estimate"]) == 2
    assert "do not combine" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["--report", "no_such_key=1"])
    assert "unknown config key 'no_such_key' for ReportConfig" in capsys.readouterr().err


def test_variant_series_run_and_record_their_parameters(tmp_path):
    import csv
    cfg = config(tmp_path, "domain=pendulum", "backend=serial", "tensorboard=false",
                 "methods=[tsdl, tsdl_normalized, l2_normalized, tsdl_offset]", "sizes=[2]",
                 "n_seeds=1", "test_episodes=1")
    summary = run_sweep(cfg)
    assert summary["ran"] == 4 and not summary["failed"]
    root = tmp_path / "results" / "pendulum"
    rows = {r["label"]: r for r in csv.DictReader(open(root / "runs.csv"))}
    assert rows["tsdl_normalized"]["param_aggregation"] == "normalized"
    assert rows["tsdl"]["param_aggregation"] == "mean" and rows["tsdl"]["profile"] == "tiny"
    assert float(rows["tsdl_offset"]["param_reward_offset"]) == pytest.approx(16.2736044)
    assert rows["tsdl_offset"]["terminated_transitions"] == "0"  # where an offset is harmless
    assert (root / "variants.png").read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(ValueError, match=r"parameter 'aggregation' of method 'tsdl' must be one"):
        get_method("tsdl").resolve(dict(aggregation="median"), "pendulum")


def test_reward_offset_shifts_only_the_rewards():
    from tsdl_torch import Transitions
    from tsdl_torch.experiments.methods import _offset_rewards
    tr = Transitions(np.zeros((3, 2)), [0, 1, 0], [-1.0, -2.0, 0.0], np.ones((3, 2)),
                     [False, False, True], [False, False, False], n_actions=3,
                     episodes=[0, 0, 0])
    assert _offset_rewards(tr, 0.0) is tr
    out = _offset_rewards(tr, 2.0)
    assert np.array_equal(out.rewards, [1.0, 0.0, 2.0]) and out.n_actions == 3
    assert np.array_equal(out.terminated, tr.terminated) and np.array_equal(out.episodes,
                                                                             tr.episodes)


# -- the report ---------------------------------------------------------------------------------
def _runs(domain, series, maxima=None, profile="quick"):
    """Rows of a synthetic runs.csv: series = {label: {n: (mean, std)}}, two seeds per size
    (mean - std and mean + std, so the std over seeds is std), plus an unchosen decoy row."""
    rows = []
    for label, by_n in series.items():
        for n, (mean, std) in by_n.items():
            top = (maxima or {}).get(label, {}).get(n, mean)
            for seed, sign in ((0, -1), (1, 1)):
                rows.append(dict(label=label, method=label.split("_")[0], n_episodes=n, seed=seed,
                                 mean_return=mean + sign * std, std_return=1.0,
                                 max_return=top + sign * std, min_return=mean - 50,
                                 chosen=True, setting="k=5", test_episodes=10,
                                 cell_id=f"{label}-{n}-{seed}", profile=profile))
        rows.append(dict(rows[-1], chosen=False, setting="k=3", mean_return=1e6, max_return=1e6))
    return rows


def _curve(values, std=1.0, sizes=None):
    return {n: (v, std) for n, v in zip(sizes, values)}


_CP = (5, 20, 50, 100, 150, 200)
_CA = (5, 20, 50, 75, 100, 150, 200)
_SH = (5, 20, 50, 100)
_LL = (5, 20, 30, 50, 100)


def synthetic_results():
    """Per domain, series that make every claim of chapter 6 hold (verdict yes)."""
    lunar_other = _curve([-290, -140, -120, -90, -80], 5, _LL)
    return dict(
        cartpole=_runs("cartpole", dict(
            tsdl=_curve([30, 100, 150, 185, 192, 198], 5, _CP),
            l2=_curve([27, 97, 147, 182, 189, 195], 5, _CP),
            ppo=_curve([20, 40, 100, 150, 180, 190], 5, _CP),
            trpo=_curve([20, 30, 40, 50, 60, 70], 5, _CP),
            ppo_zoo=_curve([20, 40, 120, 190, 199, 200], 5, _CP))),
        catcher=_runs("catcher", dict(
            tsdl=_curve([-0.5, 0.0, 0.5, 0.78, 0.8, 0.8, 0.8], 0.05, _CA),
            ppo=_curve([-0.6, -0.5, -0.3, 0.0, 0.2, 0.6, 0.79], 0.05, _CA),
            l2=_curve([-0.5, -0.45, -0.4, -0.4, -0.35, -0.3, -0.3], 0.05, _CA),
            trpo=_curve([-0.6, -0.6, -0.55, -0.55, -0.5, -0.5, -0.5], 0.05, _CA))),
        acrobot=_runs("acrobot", dict(
            tsdl=_curve([-500, -400, -250, -100], 10, _SH),
            l2=_curve([-450, -300, -200, -150], 10, _SH),
            tsdl_normalized=_curve([-480, -300, -150, -90], 10, _SH))),
        pendulum=_runs("pendulum", dict(
            tsdl=_curve([-1000, -400, -210, -200], 10, _SH),
            l2=_curve([-1200, -600, -400, -350], 10, _SH))),
        lunarlander=_runs("lunarlander", dict(
            tsdl=_curve([-300, -150, -100, -50, -20], 5, _LL),
            tsdl_undirected=lunar_other, tsdl_binary=lunar_other,
            tsdl_binary_undirected=lunar_other, l2=lunar_other,
            ppo=_curve([-200] * 5, 5, _LL), trpo=_curve([-210] * 5, 5, _LL)),
            maxima=dict(tsdl={100: 50}, l2={100: -10}, ppo={100: -20}, trpo={100: -30})),
    )


_TABLE61 = [dict(variant="unsparsified", training_sets=3, n_episodes=100, learn_seconds_mean=1.4,
                 learn_seconds_std=0.1, run_seconds_per_episode_mean=0.1,
                 run_seconds_per_episode_std=0.03, states=50000, graph_nodes_before=50000,
                 return_mean=-100.0, return_std=30.0, test_episodes=300),
            dict(variant="sparsified", training_sets=3, n_episodes=100, learn_seconds_mean=69.0,
                 learn_seconds_std=2.0, run_seconds_per_episode_mean=0.05,
                 run_seconds_per_episode_std=0.02, states=14000, graph_nodes_before=50000,
                 return_mean=-105.0, return_std=35.0, test_episodes=300)]


def write_results(root, results, table61=_TABLE61):
    import csv
    from tsdl_torch.experiments.sweep import write_csv
    for domain, rows in results.items():
        write_csv(root / domain / "runs.csv", rows)
    if table61:
        with open(root / "acrobot" / "table61.csv", "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(table61[0]))
            w.writeheader()
            w.writerows(table61)


def test_report_on_synthetic_results_writes_every_section(tmp_path, capsys):
    from train import experiments as cli
    from tsdl_torch.experiments.report import CLAIM_IDS
    results = tmp_path / "results"
    write_results(results, synthetic_results())
    (results / "cartpole" / "learning_curve.png").write_bytes(b"\x89PNG")
    notes = tmp_path / "notes.yaml"
    notes.write_text("acrobot_l2_ahead: tried k 3, 5, 10 | and the variants\n"
                     "pendulum_plateau_200: TODO\n")
    out = tmp_path / "docs" / "results.md"
    assert cli.main(["--report", f"results_root={results}", f"output={out}",
                     f"notes={notes}"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["verdicts"] == {cid: "yes" for cid in CLAIM_IDS}
    md = out.read_text()
    assert "**Profile: quick**" in md and "13 yes, 0 partly, 0 no, 0 n/a" in md
    assert "](../results/cartpole/learning_curve.png)" in md  # relative to docs/
    assert "variants.png" not in md  # only figures that exist are linked
    assert "tried k 3, 5, 10 \\| and the variants" in md  # the note, its pipe escaped
    assert "| 198.0 ± 5.0 |" in md and "| 0.80 ± 0.05 |" in md  # the compact tables
    assert "TSDL-DkNN, normalized" in md and "1000000" not in md  # chosen rows only
    assert "4074.53" in md and "Max test return" in md
    line = next(x for x in md.splitlines() if "`cartpole_near_200`" in x)
    assert "n = 150" in line and "192.0 ± 5.0" in line and "**yes**" in line
    assert not list(out.parent.glob(".*tmp*"))  # written atomically, no temporary left


def _judge(claim_id, results=None, table61=None, **series):
    """Verdict of one claim on the synthetic results of its domain with ``series`` replaced."""
    from tsdl_torch.experiments.report import CLAIMS, Curves, judge
    claim = next(c for c in CLAIMS if c.id == claim_id)
    rows = (results or synthetic_results())[claim.domain]
    rows = [r for r in rows if r["label"] not in series]
    for label, values in series.items():
        if values is not None:
            rows += _runs(claim.domain, {label: values})
    return judge(claim, Curves(rows), table61)


@pytest.mark.parametrize("claim_id,series,verdict", [
    ("cartpole_near_200", dict(tsdl=_curve([30, 100, 150, 185, 175, 198], 5, _CP)), "partly"),
    ("cartpole_near_200", dict(tsdl=_curve([30, 100, 150, 185, 150, 198], 5, _CP)), "no"),
    ("cartpole_close_to_l2", dict(l2=_curve([27, 97, 137, 172, 179, 195], 5, _CP)), "partly"),
    ("cartpole_close_to_l2", dict(l2=_curve([7, 77, 127, 162, 169, 195], 5, _CP)), "no"),
    ("cartpole_pg_need_more", dict(trpo=_curve([20, 190, 195, 198, 198, 198], 5, _CP)), "partly"),
    ("cartpole_pg_need_more", dict(trpo=_curve([199] * 6, 5, _CP),
                                   ppo=_curve([199] * 6, 5, _CP)), "no"),
    ("cartpole_pg_need_more", dict(trpo=None), "n/a"),
    ("catcher_plateau_75", dict(tsdl=_curve([-0.5, 0, 0.2, 0.3, 0.4, 0.8, 0.8], 0.05, _CA)),
     "partly"),
    ("catcher_plateau_75", dict(tsdl=_curve([0.5, 0.4, 0.3, 0.3, 0.3, 0.2, 0.1], 0.05, _CA)),
     "no"),
    ("catcher_ppo_200", dict(ppo=_curve([-0.6] * 7, 0.05, _CA)), "partly"),
    ("catcher_ppo_200", dict(ppo=_curve([0.9] * 7, 0.05, _CA)), "no"),
    ("catcher_l2_trpo_flat", dict(l2=_curve([-0.5, 0, 0.2, 0.3, 0.4, 0.6, 0.7], 0.05, _CA)),
     "partly"),
    ("acrobot_l2_ahead", dict(l2=_curve([-450, -450, -300, -150], 10, _SH)), "partly"),
    ("acrobot_l2_ahead", dict(l2=_curve([-550, -450, -300, -150], 10, _SH)), "no"),
    ("acrobot_tsdl_surpasses", dict(l2=_curve([-450, -300, -90, -95], 10, _SH)), "no"),
    ("acrobot_tsdl_surpasses", dict(tsdl=_curve([-500, -400, -120, -130], 10, _SH),
                                    l2=_curve([-450, -300, -200, -140], 10, _SH)), "yes"),
    ("acrobot_tsdl_surpasses", dict(tsdl=_curve([-500, -100, -120, -130], 10, _SH),
                                    l2=_curve([-450, -300, -200, -180], 10, _SH)), "yes"),
    ("pendulum_ahead_every_size", dict(l2=_curve([-1200, -405, -400, -350], 10, _SH)), "partly"),
    ("pendulum_ahead_every_size", dict(l2=_curve([-900, -300, -200, -350], 10, _SH)), "no"),
    ("pendulum_plateau_200", dict(tsdl=_curve([-1000, -900, -800, -700], 10, _SH)), "no"),
    ("pendulum_plateau_200", dict(tsdl=_curve([-1000, -400, -400, -400], 10, _SH)), "partly"),
    ("lunarlander_directed_proportional_best",
     dict(l2=_curve([-290, -140, -120, -90, -10], 5, _LL)), "partly"),
    ("lunarlander_directed_proportional_best", dict(tsdl_binary=None), "n/a"),
    ("acrobot_l2_ahead", dict(l2=_curve([-300, -200], 10, (7, 9))), "n/a"),  # no shared size
])
def test_claim_rules(claim_id, series, verdict):
    assert _judge(claim_id, **series)[0] == verdict


def test_claim_rules_on_max_return_and_table61():
    from tsdl_torch.experiments.report import CLAIMS, judge
    results = synthetic_results()
    lunar = results["lunarlander"]
    for r in lunar:  # L2 also lands sometimes: TSDL is not the only one
        if r["label"] == "l2" and r["n_episodes"] == 100:
            r["max_return"] = 20.0
    assert _judge("lunarlander_only_positive_max", results)[0] == "partly"
    for r in lunar:
        if r["label"] == "tsdl" and r["n_episodes"] == 100:
            r["max_return"] = -50.0
    verdict, sentence = _judge("lunarlander_only_positive_max", results)
    assert verdict == "no" and "n = 100" in sentence
    sparse = next(c for c in CLAIMS if c.id == "acrobot_sparsification")
    assert judge(sparse, None, _TABLE61)[0] == "yes"
    worse = [_TABLE61[0], dict(_TABLE61[1], states=40000, return_mean=-200.0)]
    assert judge(sparse, None, worse) == ("partly", judge(sparse, None, worse)[1])
    assert judge(sparse, None, None)[0] == "n/a"
    assert judge(next(c for c in CLAIMS if c.domain == "catcher"), None)[0] == "n/a"


def test_report_notes_file_and_missing_results(tmp_path):
    import yaml
    from tsdl_torch.experiments import ReportConfig, write_report
    from tsdl_torch.experiments.report import CLAIM_IDS, load_notes
    shipped = Path(__file__).parents[1] / "docs" / "results_notes.yaml"
    assert tuple(yaml.safe_load(shipped.read_text())) == CLAIM_IDS  # one entry per claim
    assert set(load_notes(shipped).values()) <= {""} or load_notes(shipped)
    bad = tmp_path / "bad.yaml"
    bad.write_text("cartpole_near_200: ok\npong_wins: yes\n")
    with pytest.raises(ValueError, match=r"unknown claim id\(s\) \['pong_wins'\]"):
        load_notes(bad)
    bad.write_text("cartpole_near_200: [1, 2]\n")
    with pytest.raises(ValueError, match="note 'cartpole_near_200'"):
        load_notes(bad)
    # Only two domains ran, from two profiles; no Table 6.1.
    results = synthetic_results()
    results = dict(cartpole=results["cartpole"],
                   pendulum=[dict(r, profile="full") for r in results["pendulum"]])
    write_results(tmp_path / "results", results, table61=None)
    cfg = load_config(ReportConfig, overrides=[f"results_root={tmp_path / 'results'}",
                                               f"output={tmp_path / 'r.md'}", "notes=null"])
    summary = write_report(cfg)
    assert summary["verdicts"]["catcher_plateau_75"] == "n/a"
    assert summary["verdicts"]["acrobot_sparsification"] == "n/a"
    assert summary["verdicts"]["pendulum_plateau_200"] == "yes"
    md = (tmp_path / "r.md").read_text()
    assert "mixed (cartpole: quick; pendulum: full)" in md and "| Catcher | not run |" in md


def test_report_grids_k_stage_neural_row_and_earlier_verdicts(tmp_path):
    from tsdl_torch.experiments import ReportConfig, write_report
    results = synthetic_results()
    rows = [r for r in results["cartpole"] if r["label"] in ("tsdl", "l2") and r["chosen"]]
    for r in rows:
        r.update(param_k=5, param_epsilon=0.3125 if r["label"] == "tsdl" else "",
                 setting="epsilon=0.3125,k=5" if r["label"] == "tsdl" else "k=5")
    extra = []
    for r in rows:
        if r["label"] == "tsdl":  # two lower epsilons, worse, at every size
            extra += [dict(r, param_epsilon=e, setting=f"epsilon={e},k=5", chosen=False,
                           mean_return=r["mean_return"] - 9) for e in (0.2, 0.25)]
        if r["n_episodes"] == 100:  # the k stage: k = 3 and 10 at n = 100, worse
            extra += [dict(r, param_k=k, setting=r["setting"].replace("k=5", f"k={k}"),
                           chosen=False, competes=False, mean_return=r["mean_return"] - d)
                      for k, d in ((3, 4), (10, 2))]
    neural = [dict(r, label="tsdl_neural", method="tsdl_neural", param_epsilon=0.25,
                   setting="", mean_return=r["mean_return"] - 30, cell_id="n" + r["cell_id"])
              for r in rows if r["label"] == "tsdl" and r["n_episodes"] in (100, 200)]
    results["cartpole"] = rows + extra + neural
    write_results(tmp_path / "results", results)
    prev = tmp_path / "prev.yaml"
    prev.write_text("label: before\nverdicts: {cartpole_near_200: 'no', catcher_ppo_200: 'no'}\n")
    cfg = load_config(ReportConfig, overrides=[f"results_root={tmp_path / 'results'}",
                                               f"output={tmp_path / 'r.md'}", "notes=null",
                                               f"previous={prev}"])
    write_report(cfg)
    md = (tmp_path / "r.md").read_text()
    assert "epsilon 0.3125 of 0.2, 0.25, 0.3125: **top edge**" in md
    assert "At an edge of its grid: TSDL-DkNN epsilon 0.3125." in md
    assert "| TSDL-DkNN | 100 | epsilon 0.3125 | 181.0 ± 5.0 (2) | 185.0 ± 5.0 (2) | " \
           "183.0 ± 5.0 (2) | 5 |" in md
    # neural: 30 below exact (its chosen 185.0) and 21 below the same-setting exact (eps 0.25)
    assert "| 100 | 155.0 ± 5.0 (2) | 185.0 ± 5.0 | 176.0 ± 5.0 |" in md and "| 0.84 | no |" in md
    assert "2 changed (`cartpole_near_200`, `catcher_ppo_200`)" in md
    line = next(x for x in md.splitlines() if x.startswith("| CartPole: `cartpole_near_200`"))
    assert "| **yes** | no (changed) |" in line
    prev.write_text("label: before\nverdicts: {cartpole_near_200: maybe}\n")
    with pytest.raises(ValueError, match="unknown claim ids or verdicts"):
        write_report(cfg)


def test_report_k_stage_after_the_won_k_ran_everywhere(tmp_path):
    """Once another k won at n = 100 and ran over the whole epsilon grid (stage 3), the base
    k's losing cells lie at every epsilon: the k table stays at the setting where every k ran."""
    from tsdl_torch.experiments import ReportConfig, write_report
    results = synthetic_results()
    base = [r for r in results["cartpole"] if r["label"] == "tsdl" and r["chosen"]]
    rows = []
    for r in base:
        for e, d in ((0.2, 9), (0.25, 9), (0.3125, 0)):  # stage 1 (k = 5, now losers) and 3
            for k, dk in ((5, 0), (10, 2)):
                rows.append(dict(r, param_k=k, param_epsilon=e, setting=f"epsilon={e},k={k}",
                                 competes=k == 10, chosen=k == 10 and e == 0.3125,
                                 mean_return=r["mean_return"] - d + dk,
                                 cell_id=f"{r['cell_id']}-{e}-{k}"))
        if r["n_episodes"] == 100:  # stage 2: k = 3 at the best epsilon of stage 1
            rows.append(dict(r, param_k=3, param_epsilon=0.3125, setting="epsilon=0.3125,k=3",
                             competes=False, chosen=False, mean_return=r["mean_return"] - 4,
                             cell_id=r["cell_id"] + "-k3"))
    results["cartpole"] = rows + [r for r in results["cartpole"] if r["label"] != "tsdl"]
    write_results(tmp_path / "results", results)
    cfg = load_config(ReportConfig, overrides=[f"results_root={tmp_path / 'results'}",
                                               f"output={tmp_path / 'r.md'}", "notes=null"])
    write_report(cfg)
    md = (tmp_path / "r.md").read_text()
    assert "| TSDL-DkNN | 100 | epsilon 0.3125 | 181.0 ± 5.0 (2) | 185.0 ± 5.0 (2) | " \
           "187.0 ± 5.0 (2) | 10 |" in md
