"""The PointMaze job end to end on a tiny dataset: stages, resumption, outputs."""
import csv
import json
import re

import numpy as np
import pytest
import yaml

import tsdl_torch as T
from train import mazes as job

TINY = dict(env="pointmaze-medium-v0", dataset_type="navigate", n_episodes=6, episode_steps=120,
            chunk_episodes=4, epsilon=0.1, steps=30, eval_every=15, time_limit=60,
            subsample_time_limit=30, subsample=0.5, pair_sources=4, pair_targets=40,
            latent_dim=16, hidden=16, local_pairs=64, candidate_pairs=64, global_sources=4,
            global_dests=32, source_pool=8, eval_sources=5, eval_dests=16, threads=1,
            progress=False, validation_tasks=4, policy_steps=20)


def tiny(tmp_path, **more):
    """The command line of a tiny config of the jobs' own (its file, not overrides)."""
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump({**TINY, **more}))
    return ["--config", str(path), f"run_root={tmp_path / 'runs'}",
            f"results_root={tmp_path / 'results'}"]


def rows_of(path):
    return list(csv.DictReader(open(path)))


@pytest.mark.slow  # collects, builds, fits two networks and evaluates
def test_maze_job_end_to_end_and_resumes(tmp_path, monkeypatch):
    monkeypatch.setenv("TSDL_DATA_DIR", str(tmp_path / "data"))
    args = tiny(tmp_path)
    assert job.main(args + ["stages=[data]"]) == 0
    name = "pointmaze-medium-navigate-v0"
    data = tmp_path / "data"
    # keyed by its size: not OGBench's recipe (1000 x 1001)
    train, val = data / f"{name}-6x120.npz", data / f"{name}-6x120-val.npz"
    assert train.exists() and val.exists() and not (data / f"{name}.npz").exists()
    tr = T.Transitions.from_ogbench(train)
    assert tr.n_episodes == 6 and tr.action_dim == 2 and len(T.Transitions.from_ogbench(val))
    assert job.main(args) == 0
    stem = f"{name}-6x120"  # the config's size: the dataset's file, run folder and results
    run = tmp_path / "runs" / f"{stem}__mazes__0"
    m = json.loads((tmp_path / "results" / f"{stem}.json").read_text())
    for fit in ("full", "subsample"):
        for set_name in ("dataset", "novel", "tasks"):
            splits = m[fit][set_name]
            assert set(splits) == {"all", "near", "far", "wall", "open"}
            assert set(splits["all"]) == {"exact", "neural", "isomap", "l2"}
            for rec in splits["all"].values():
                assert -1 <= rec["spearman"] <= 1 and rec["scale"] > 0
    assert m["subsample_transitions"] < len(tr)
    for stage in ("data", "graph", "neural", "sub_graph", "sub_neural", "exact_dataset"):
        assert m["stages"][stage]["seconds"] >= 0 and m["stages"][stage]["peak_gb"] > 0
    assert (tmp_path / "results" / f"{stem}_field.png").exists()
    # what the goal-reaching job reuses
    assert isinstance(T.load(run / "graph.pt"), T.GraphDistance)
    assert isinstance(T.load(run / "model.pt"), T.QuasimetricDistance)
    assert not (run / "checkpoint.pt").exists()
    # a second run reuses graph and network instead of refitting them
    before = (run / "model.pt").stat().st_mtime_ns, (run / "graph.pt").stat().st_mtime_ns
    assert job.main(args) == 0
    assert ((run / "model.pt").stat().st_mtime_ns, (run / "graph.pt").stat().st_mtime_ns) == before
    m2 = json.loads((tmp_path / "results" / f"{stem}.json").read_text())
    np.testing.assert_equal(m2["full"], m["full"])  # the same pairs, the same distances
    # ... and keeps the records of the stages it reused
    assert m2["stages"]["graph"] == m["stages"]["graph"] and m2["graph"] == m["graph"]
    assert m2["stages"]["data"] == m["stages"]["data"]  # the collection's, not a reload's
    assert m2["stages"]["neural"] == m["stages"]["neural"]
    # a run without the subsample and without the run's records (a fresh machine) keeps the
    # results file's subsample
    (run / "metrics.json").unlink()
    assert job.main(tiny(tmp_path, subsample=0)) == 0  # a config of its own, not a variant
    m3 = json.loads((tmp_path / "results" / f"{stem}.json").read_text())
    np.testing.assert_equal(m3["subsample"], m["subsample"])
    assert "sub_graph" in m3["stages"] and "neural" in m3["full"]["novel"]["all"]
    assert m3["stages"]["graph"] == m["stages"]["graph"]  # reused: the earlier record stays
    assert m3["stages"]["neural"] == m["stages"]["neural"] and m3["neural"] == m["neural"]

    # the goal job reuses them: nothing refitted; per policy and distance a validation and
    # an evaluation row of the library's default policy (the network fitted once, saved)
    from train import goals
    args = tiny(tmp_path, episodes_per_task=1)
    assert goals.main(args + ["record=1"]) == 0
    assert ((run / "model.pt").stat().st_mtime_ns, (run / "graph.pt").stat().st_mtime_ns) == before
    rows = rows_of(tmp_path / "results" / "goals.csv")
    assert [(r["policy"], r["distance"], r["tasks"], r["n_tasks"]) for r in rows] == [
        (p, d, t, n) for p in ("reacher", "network") for d in ("exact", "neural")
        for t, n in (("validation", "4"), ("evaluation", "5"))]
    assert all(0 <= float(r["success"]) <= 1 for r in rows)
    # the library's defaults: one policy for both distances, the network chained through
    # its waypoints (all of this small dataset's states)
    assert rows[0]["settings"] == "k16 kmax1024 h20 esc5 follow"
    assert re.fullmatch(r"k16 kmax1024 h20 esc5 follow wp\d+", rows[2]["settings"])
    # the string says what was asked, not the 720 states this small dataset could give
    from tsdl_torch.jobs.goals import default_settings
    assert rows[2]["settings"] == default_settings()["reacher", "neural"]
    assert rows[4]["settings"] == rows[6]["settings"] == (
        "256x2 T0.1 h1 fut0.7 rnd0.3 steps20")
    assert float(rows[4]["goal_seconds"]) == 0  # a network needs no goal's search
    assert "cells:" in rows[0]["detail"] and len(rows[1]["detail"].split()) == 5
    assert all((tmp_path / "results" / f"{stem}_{d}_goals.png").exists()
               for d in ("exact", "neural", "exact_network", "neural_network"))
    out = json.loads((run / "goals" / "goals.json").read_text())
    assert out.keys() == {"exact", "neural", "exact_network", "neural_network"}
    assert out["exact"].keys() == {"validation", "evaluation"}
    fitted = [run / "goals" / f"policy_{d}.pt" for d in ("exact", "neural")]
    assert isinstance(T.load(fitted[0]), T.GoalPolicy)
    made = [p.stat().st_mtime_ns for p in fitted]
    assert goals.main(args + ["record=0"]) == 0  # rows replaced, the networks reused
    assert len(rows_of(tmp_path / "results" / "goals.csv")) == 8
    assert [p.stat().st_mtime_ns for p in fitted] == made
    # another seed is the config's own run: rows of their own in results/
    assert goals.main(args + ["record=0", "goal_seed=1", "distances=[exact]"]) == 0
    assert len(rows_of(tmp_path / "results" / "goals.csv")) == 12
    # a variant (another size) writes only into its own run folder, and says where
    assert goals.main(args + ["episodes_per_task=2", "record=0", "waypoints=40",
                              "distances=[neural]", "policies=[reacher]"]) == 0
    assert len(rows_of(tmp_path / "results" / "goals.csv")) == 12  # untouched
    trial = run / "goals__episodes_per_task=2,waypoints=40"
    rows = rows_of(trial / "results" / "goals.csv")
    assert [(r["distance"], r["tasks"]) for r in rows] == [
        ("neural + 40 waypoints", "validation"), ("neural + 40 waypoints", "evaluation")]
    assert rows[0]["settings"] == "k16 kmax1024 h20 esc5 follow"
    # the reports of both jobs, from their result files (another dataset seed's too)
    (tmp_path / "results" / f"{stem}-seed2.json").write_text(
        (tmp_path / "results" / f"{stem}.json").read_text())
    assert job.main(args + ["--report"]) == 0 and goals.main(args + ["--report"]) == 0
    distances = (tmp_path / "results" / "distances.md").read_text()
    assert f"| {stem} | novel |" in distances and "## Cost" in distances
    assert f"| {stem}-seed2 | novel |" in distances
    report = (tmp_path / "results" / "goals.md").read_text()
    line = next(x for x in report.splitlines() if x.startswith(f"| {name} | exact | reacher"))
    assert line.count("(2) |") == 2 and "| 82 |" in line  # two goal seeds of each split
    main = report.split("## Other settings")[0]  # every row here is a default
    assert f"| {name} | neural | network |" in main  # the default, its steps a column
    assert f"| {name} | exact | reacher |" in main


def test_the_goal_report_keeps_only_the_defaults_in_its_main_table(tmp_path):
    from tsdl_torch.jobs.goals import _CSV, append_rows, default_settings, write_report
    d = default_settings()
    base = dict(dataset="pointmaze-medium-navigate-v0", distance="exact", n_tasks=5,
                episodes_per_task=50, goal_seed=0, detail="100 80 60 40 20",
                steps_to_success=10, ms_per_step=1.0, seconds=1, goal_seconds=0,
                policy_ms_per_step=0.5, tasks="evaluation")
    older = {k: v for k, v in base.items() if k != "policy_ms_per_step"}  # before the column
    rows = [dict(base, seed=0, policy="reacher", settings=d["reacher", "exact"], success=0.6),
            dict(older, seed=1, policy="reacher", settings=d["reacher", "exact"], success=0.8),
            dict(base, seed=0, policy="reacher", settings="k16 kmax1024 h50 esc-",
                 success=0.1),
            dict(base, seed=0, policy="network", settings=d["network", "exact"] + " steps123",
                 success=0.5),
            dict(base, seed=1, policy="network", settings=d["network", "exact"] + " steps456",
                 success=0.7),
            # the network's default chains it through waypoints; without them: version 5
            dict(base, seed=0, distance="neural", policy="reacher",
                 settings=d["reacher", "neural"], success=0.9),
            dict(base, seed=0, distance="neural", policy="reacher",
                 settings=d["reacher", "exact"], success=0.4)]
    assert set(rows[0]) | {"seed", "policy", "settings", "success"} >= set(_CSV)
    append_rows(tmp_path / "goals.csv", rows)
    main, other = write_report(tmp_path).read_text().split("## Other settings")
    lines = [x for x in main.splitlines() if x.startswith("| pointmaze")]
    assert len(lines) == 3  # one row per policy: its seeds averaged, the steps listed
    assert "| reacher | | 70.0 (2) |" in lines[1].replace("|  |", "| |")
    assert "| 0.50 (1.00) |" in lines[1]  # the policy's own ms, over the rows that have it
    assert "| network | | 60.0 (2) |" in lines[0].replace("|  |", "| |")
    assert "123, 456" in lines[0]
    assert "| neural | reacher | | 90.0 (1) |" in lines[2].replace("|  |", "| |")
    assert d["reacher", "neural"] == d["reacher", "exact"] + " wp4096"
    assert f"| neural | reacher ({d['reacher', 'exact']}) | | 40.0 (1) |" in other.replace(
        "|  |", "| |")
    assert "reacher (k16 kmax1024 h50 esc-)" in other and "h50" not in main


def test_a_variant_of_the_config_never_replaces_its_figures(tmp_path, monkeypatch):
    monkeypatch.setenv("TSDL_DATA_DIR", str(tmp_path / "data"))
    args = tiny(tmp_path) + ["stages=[data,graph]"]
    assert job.main(args) == 0
    name = "pointmaze-medium-navigate-v0"
    base = tmp_path / "runs" / f"{name}-6x120__mazes__0"
    # another size: its own dataset file and run folder
    assert job.main(args + ["n_episodes=4"]) == 0
    small = tmp_path / "data" / f"{name}-4x120.npz"
    assert small.exists() and T.Transitions.from_ogbench(small).n_episodes == 4
    assert (tmp_path / "runs" / f"{name}-4x120__mazes__0" / "graph.pt").exists()
    # another graph: the same dataset, a run folder of its own
    assert job.main(args + ["epsilon=0.2"]) == 0
    other = tmp_path / "runs" / f"{name}-6x120__mazes__0__epsilon=0.2"
    assert T.load(other / "graph.pt").graph.params["epsilon"] == 0.2
    assert T.load(base / "graph.pt").graph.params["epsilon"] == 0.1
    # threads and seeds are no variant: the seed's own folder
    assert job.main(args + ["threads=2", "seed=1"]) == 0
    assert (tmp_path / "runs" / f"{name}-6x120__mazes__1" / "graph.pt").exists()


def test_the_goal_job_fits_its_network_policy_once(tmp_path, monkeypatch):
    from train import goals
    monkeypatch.setenv("TSDL_DATA_DIR", str(tmp_path / "data"))
    args = tiny(tmp_path, episodes_per_task=1, validation_tasks=2, record=0,
                distances=["exact"], policies=["network"])
    assert job.main(args + ["stages=[data,graph]"]) == 0
    assert goals.main(args) == 0
    rows = rows_of(tmp_path / "results" / "goals.csv")
    assert [(r["policy"], r["distance"], r["tasks"]) for r in rows] == [
        ("network", "exact", "validation"), ("network", "exact", "evaluation")]
    path = tmp_path / "runs" / "pointmaze-medium-navigate-v0-6x120__mazes__0" / "goals" / \
        "policy_exact.pt"
    pol = T.load(path)
    assert pol.steps_ == 20 and pol.targets_ == "pool"
    made = path.stat().st_mtime_ns
    assert goals.main(args) == 0 and path.stat().st_mtime_ns == made  # reused
    pol.settings["temperature"] = 1.0  # a file of other settings is refused, not reused
    pol.save(path)
    with pytest.raises(ValueError, match=r"fitted with temperature=1\.0, but the config asks "
                                         r"for temperature=0\.1: delete it"):
        goals.main(args)


def test_goal_job_needs_the_maze_job_first(tmp_path, monkeypatch):
    from train import goals
    monkeypatch.setenv("TSDL_DATA_DIR", str(tmp_path / "data"))
    with pytest.raises(ValueError, match="run python -m train.datasets with the same config"):
        goals.main(tiny(tmp_path))


def test_maze_job_rejects_unknown_mazes(capsys):
    with pytest.raises(SystemExit):
        job.main(["env=pointmaze-huge-v0"])
    assert "pointmaze-medium-v0" in capsys.readouterr().err


def test_maze_job_refuses_a_graph_built_with_another_epsilon(tmp_path, monkeypatch):
    monkeypatch.setenv("TSDL_DATA_DIR", str(tmp_path / "data"))
    args = tiny(tmp_path) + ["stages=[data,graph]", "run_name=fixed"]
    assert job.main(args) == 0
    assert job.main(args) == 0  # the same neighbourhood: reused
    with pytest.raises(ValueError, match=r"built with epsilon=0\.1, n_neighbors=8, standardize=False, "
                                         r"but the config asks for epsilon=0\.2"):
        job.main(args + ["epsilon=0.2"])
    with pytest.raises(ValueError, match="n_neighbors=4"):
        job.main(args + ["n_neighbors=4"])


def test_maze_job_refuses_a_network_fitted_with_other_model_options(tmp_path, monkeypatch):
    monkeypatch.setenv("TSDL_DATA_DIR", str(tmp_path / "data"))
    args = tiny(tmp_path) + ["run_name=fixed"]
    assert job.main(args + ["stages=[data,graph]"]) == 0
    run = tmp_path / "runs" / "fixed"
    T.QuasimetricDistance(2, latent_dim=16, hidden=16).save(run / "model.pt")
    saved = (run / "model.pt").read_bytes()
    assert job.main(args + ["stages=[data,graph,neural]"]) == 0  # the same options: reused
    assert (run / "model.pt").read_bytes() == saved
    with pytest.raises(ValueError, match=r"fitted with fourier=0, but the config asks for "
                                         r"fourier=4"):
        job.main(args + ["stages=[data,graph,neural]", "fourier=4"])


def test_a_killed_maze_job_keeps_the_records_of_its_finished_stages(tmp_path, monkeypatch):
    from tsdl_torch.jobs import datasets as impl
    monkeypatch.setenv("TSDL_DATA_DIR", str(tmp_path / "data"))

    def killed(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(impl, "network_of", killed)
    with pytest.raises(KeyboardInterrupt):
        job.main(tiny(tmp_path) + ["stages=[data,graph,neural]"])
    run = tmp_path / "runs" / "pointmaze-medium-navigate-v0-6x120__mazes__0"
    m = json.loads((run / "metrics.json").read_text())
    assert set(m["stages"]) == {"data", "graph"} and m["stages"]["graph"]["seconds"] > 0
    assert m["graph"]["nodes"] > 0 and m["graph"]["epsilon"] == 0.1
    # a run that reuses the graph without those records describes it from the file
    (run / "metrics.json").unlink()
    assert job.main(tiny(tmp_path) + ["stages=[data,graph]"]) == 0
    again = json.loads((run / "metrics.json").read_text())["graph"]
    assert again == m["graph"]


def test_a_maze_config_may_hold_the_goal_jobs_keys(tmp_path):
    from tsdl_torch.config import load_config
    from tsdl_torch.jobs.config import GoalJobConfig, MazeJobConfig
    path = tmp_path / "maze.yaml"
    path.write_text("env: pointmaze-giant-v0\nfourier: 8\nvalidation_tasks: 20\n")
    assert load_config(MazeJobConfig, path).fourier == 8  # the maze job leaves the key alone
    assert load_config(GoalJobConfig, path).validation_tasks == 20
    with pytest.raises(ValueError, match="unknown config key 'validation_tasks'"):
        load_config(MazeJobConfig, path, ["validation_tasks=2"])  # not on its command line
    with pytest.raises(ValueError, match="unknown config key 'validation_taskz'"):
        path.write_text("validation_taskz: 20\n")
        load_config(MazeJobConfig, path)


@pytest.mark.slow  # collects a few manipulation episodes, builds, evaluates, acts
def test_one_job_serves_a_manipulation_dataset(tmp_path, monkeypatch):
    from train import goals
    monkeypatch.setenv("TSDL_DATA_DIR", str(tmp_path / "data"))
    args = tiny(tmp_path, env="cube-single-v0", dataset_type="play", n_episodes=3,
                episode_steps=60, chunk_episodes=2, epsilon=0.5, pair_sources=3,
                pair_targets=20, subsample=0, validation_tasks=2, episodes_per_task=1,
                distances=["exact"])
    assert job.main(args + ["stages=[data,graph,evaluate]"]) == 0
    name = "cube-single-play-v0-3x60"
    run = tmp_path / "runs" / f"{name}__dataset__0"
    assert T.load(run / "graph.pt").graph.params["standardize"] is True  # the family's
    m = json.loads((tmp_path / "results" / f"{name}.json").read_text())
    assert set(m["full"]) == {"dataset", "goals"}  # the cubes' travel as the truth
    assert set(m["full"]["goals"]) == {"all", "near", "far"}
    # the goals' landmarks against the success test: 5 evaluation and 20 validation goals
    marks = m["landmarks"]
    assert marks["k"] == 5 and set(marks) == {"k", "validation_goals", "exact", "dataset"}
    assert all(0 <= marks["exact"][f"task{t}"] <= 5 for t in range(1, 6))
    assert 0 <= marks["exact"]["validation_none"] <= 1
    assert goals.main(args + ["record=1"]) == 0
    rows = rows_of(tmp_path / "results" / "goals.csv")
    # both policies of the job on the exact distance: GoalReacher and the GoalPolicy network
    assert sorted((r["distance"], r["policy"], r["tasks"]) for r in rows) == [
        ("exact", "network", "evaluation"), ("exact", "network", "validation"),
        ("exact", "reacher", "evaluation"), ("exact", "reacher", "validation")]
    assert (tmp_path / "results" / f"{name}_exact_goals.png").exists()
    before = sorted(p.name for p in (tmp_path / "runs").iterdir())
    with pytest.raises(ValueError, match=r"dataset_type must be one of \['play', 'noisy'\] "
                                         r"for cube-single-v0; got 'navigate'"):
        job.main(tiny(tmp_path, env="cube-single-v0", dataset_type="navigate"))
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == before  # nothing written


def test_shipped_manipulation_configs_are_the_configs_own_runs():
    # a run from configs/<set>_play.yaml writes into results/manipulation (no variant), with
    # the environment's recommended graph
    from pathlib import Path

    from tsdl_torch import manipulation
    from tsdl_torch.config import parse_args
    from tsdl_torch.jobs.config import DatasetJobConfig, GoalJobConfig
    from tsdl_torch.jobs.datasets import graph_settings, results_dir, results_root
    paths = sorted((Path(__file__).parents[1] / "configs").glob("*_play.yaml"))
    assert len(paths) == 5
    for path in paths:
        for cls in (DatasetJobConfig, GoalJobConfig):
            cfg = parse_args(cls, ["--config", str(path), "threads=1", "seed=2"])
            assert cfg.env in manipulation.ENV_NAMES and cfg.dataset_type == "play"
            assert results_dir(cfg, "runs/x") == results_root(cfg) == Path("results/manipulation")
        want = manipulation.graph_settings(cfg.env)
        assert graph_settings(cfg) == {**want, "n_neighbors": want["n_neighbors"] or None}
