"""The PointMaze job end to end on a tiny dataset: stages, resumption, outputs."""
import json

import numpy as np
import pytest

import tsdl_torch as T
from train import mazes as job

TINY = ["env=pointmaze-medium-v0", "dataset_type=navigate", "n_episodes=6",
        "episode_steps=120", "chunk_episodes=4", "epsilon=0.1", "steps=30", "eval_every=15",
        "time_limit=60", "subsample_time_limit=30", "subsample=0.5", "pair_sources=4",
        "pair_targets=40", "latent_dim=16", "hidden=16", "local_pairs=64",
        "candidate_pairs=64", "global_sources=4", "global_dests=32", "source_pool=8",
        "eval_sources=5", "eval_dests=16", "threads=1", "progress=false"]


@pytest.mark.slow  # collects, builds, fits two networks and evaluates
def test_maze_job_end_to_end_and_resumes(tmp_path, monkeypatch):
    monkeypatch.setenv("TSDL_DATA_DIR", str(tmp_path / "data"))
    args = TINY + [f"run_root={tmp_path / 'runs'}", f"results_root={tmp_path / 'results'}"]
    assert job.main(args + ["stages=[data]"]) == 0
    name = "pointmaze-medium-navigate-v0"
    data = tmp_path / "data"
    # keyed by its size: not OGBench's recipe (1000 x 1001)
    train, val = data / f"{name}-6x120.npz", data / f"{name}-6x120-val.npz"
    assert train.exists() and val.exists() and not (data / f"{name}.npz").exists()
    tr = T.Transitions.from_ogbench(train)
    assert tr.n_episodes == 6 and tr.action_dim == 2 and len(T.Transitions.from_ogbench(val))
    assert job.main(args) == 0
    run = tmp_path / "runs" / f"{name}__mazes__0"
    m = json.loads((tmp_path / "results" / f"{name}.json").read_text())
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
    assert (tmp_path / "results" / f"{name}_field.png").exists()
    # what the goal-reaching job reuses
    assert isinstance(T.load(run / "graph.pt"), T.GraphDistance)
    assert isinstance(T.load(run / "model.pt"), T.QuasimetricDistance)
    assert not (run / "checkpoint.pt").exists()
    # a second run reuses graph and network instead of refitting them
    before = (run / "model.pt").stat().st_mtime_ns, (run / "graph.pt").stat().st_mtime_ns
    assert job.main(args) == 0
    assert ((run / "model.pt").stat().st_mtime_ns, (run / "graph.pt").stat().st_mtime_ns) == before
    m2 = json.loads((tmp_path / "results" / f"{name}.json").read_text())
    np.testing.assert_equal(m2["full"], m["full"])  # the same pairs, the same distances
    # ... and keeps the records of the stages it reused
    assert m2["stages"]["graph"] == m["stages"]["graph"] and m2["graph"] == m["graph"]
    assert m2["stages"]["data"] == m["stages"]["data"]  # the collection's, not a reload's
    assert m2["stages"]["neural"] == m["stages"]["neural"]
    # a run without the subsample and without the run's records (a fresh machine) keeps the
    # results file's subsample
    (run / "metrics.json").unlink()
    assert job.main(args + ["subsample=0"]) == 0
    m3 = json.loads((tmp_path / "results" / f"{name}.json").read_text())
    np.testing.assert_equal(m3["subsample"], m["subsample"])
    assert "sub_graph" in m3["stages"] and "neural" in m3["full"]["novel"]["all"]
    assert m3["stages"]["graph"] == m["stages"]["graph"]  # reused: the earlier record stays
    assert m3["stages"]["neural"] == m["stages"]["neural"] and m3["neural"] == m["neural"]

    # the goal job reuses them: nothing refitted, one row per distance
    from train import goals
    assert goals.main(args + ["episodes_per_task=1", "record=1"]) == 0
    assert ((run / "model.pt").stat().st_mtime_ns, (run / "graph.pt").stat().st_mtime_ns) == before
    import csv
    rows = list(csv.DictReader(open(tmp_path / "results" / "goals.csv")))
    assert [r["distance"] for r in rows] == ["exact", "neural"]
    assert all(0 <= float(r["success"]) <= 1 for r in rows)
    assert all((tmp_path / "results" / f"{name}_{d}_goals.png").exists()
               for d in ("exact", "neural"))
    assert json.loads((run / "goals" / "goals.json").read_text()).keys() == {"exact", "neural"}
    assert goals.main(args + ["episodes_per_task=1", "record=0"]) == 0  # rows replaced
    assert len(list(csv.DictReader(open(tmp_path / "results" / "goals.csv")))) == 2
    assert goals.main(args + ["episodes_per_task=1", "record=0", "goal_k_max=16",
                              "distances=[exact]"]) == 0  # another policy: a row of its own
    rows = list(csv.DictReader(open(tmp_path / "results" / "goals.csv")))
    assert [(r["distance"], r["k_max"]) for r in rows] == [
        ("exact", "1024"), ("neural", "16"), ("exact", "16")]
    assert goals.main(args + ["episodes_per_task=1", "record=1", "waypoints=40",
                              "distances=[neural]"]) == 0  # the network through waypoints
    rows = list(csv.DictReader(open(tmp_path / "results" / "goals.csv")))
    assert (tmp_path / "results" / f"{name}_neural_waypoints_goals.png").exists()
    assert [(r["distance"], r["waypoints"]) for r in rows] == [
        ("exact", "0"), ("neural", "0"), ("exact", "0"), ("neural", "40")]
    assert (rows[-1]["rule"], rows[-1]["horizon"]) == ("closest", "20")  # the exact's policy
    assert goals.main(args + ["episodes_per_task=1", "record=0", "neural_min_move=0.5",
                              "distances=[neural]"]) == 0  # moving samples join: a new row
    rows = list(csv.DictReader(open(tmp_path / "results" / "goals.csv")))
    assert [(r["distance"], r["min_move"]) for r in rows] == [
        ("exact", "0.0"), ("neural", "1.0"), ("exact", "0.0"), ("neural", "0.0"),
        ("neural", "0.5")]  # the network's default 1.0; the chained one acts as the exact
    # the reports of both jobs, from their result files (another dataset seed's too)
    (tmp_path / "results" / f"{name}-seed2.json").write_text(
        (tmp_path / "results" / f"{name}.json").read_text())
    assert job.main(args + ["--report"]) == 0 and goals.main(args + ["--report"]) == 0
    distances = (tmp_path / "results" / "distances.md").read_text()
    assert f"| {name} | novel |" in distances and "## Cost" in distances
    assert f"| {name}-seed2 | novel |" in distances
    report = (tmp_path / "results" / "goals.md").read_text()
    assert f"| {name} | exact (closest, 16, 1024, 20, 19) |" in report and "| 82 |" in report
    assert (f"| {name} | neural, escapes within 1, moving samples (1) (successor, 16, 16, 50, "
            f"0) |") in report
    assert f"| {name} | neural + 40 waypoints (closest, 16, 1024, 20, 19) |" in report
    assert (f"| {name} | neural, escapes within 1, moving samples (0.5) (successor, 16, 16, "
            f"50, 0) |") in report


def test_goal_job_needs_the_maze_job_first(tmp_path, monkeypatch):
    from train import goals
    monkeypatch.setenv("TSDL_DATA_DIR", str(tmp_path / "data"))
    with pytest.raises(ValueError, match="run python -m train.mazes with the same config"):
        goals.main(TINY + [f"run_root={tmp_path / 'runs'}"])


def test_maze_job_rejects_unknown_mazes(capsys):
    with pytest.raises(SystemExit):
        job.main(["env=pointmaze-huge-v0"])
    assert "pointmaze-medium-v0" in capsys.readouterr().err


def test_maze_job_refuses_a_graph_built_with_another_epsilon(tmp_path, monkeypatch):
    monkeypatch.setenv("TSDL_DATA_DIR", str(tmp_path / "data"))
    args = TINY + [f"run_root={tmp_path / 'runs'}", "stages=[data,graph]"]
    assert job.main(args) == 0
    assert job.main(args) == 0  # the same neighbourhood: reused
    with pytest.raises(ValueError, match=r"built with epsilon=0\.1, n_neighbors=8, but the "
                                         r"config asks for epsilon=0\.2"):
        job.main(args + ["epsilon=0.2"])
    with pytest.raises(ValueError, match="n_neighbors=4"):
        job.main(args + ["n_neighbors=4"])


def test_maze_job_refuses_a_network_fitted_with_other_model_options(tmp_path, monkeypatch):
    monkeypatch.setenv("TSDL_DATA_DIR", str(tmp_path / "data"))
    args = TINY + [f"run_root={tmp_path / 'runs'}"]
    assert job.main(args + ["stages=[data,graph]"]) == 0
    run = tmp_path / "runs" / "pointmaze-medium-navigate-v0__mazes__0"
    T.QuasimetricDistance(2, latent_dim=16, hidden=16).save(run / "model.pt")
    saved = (run / "model.pt").read_bytes()
    assert job.main(args + ["stages=[data,graph,neural]"]) == 0  # the same options: reused
    assert (run / "model.pt").read_bytes() == saved
    with pytest.raises(ValueError, match=r"fitted with fourier=0, but the config asks for "
                                         r"fourier=4"):
        job.main(args + ["stages=[data,graph,neural]", "fourier=4"])


def test_a_killed_maze_job_keeps_the_records_of_its_finished_stages(tmp_path, monkeypatch):
    from tsdl_torch.jobs import mazes as impl
    monkeypatch.setenv("TSDL_DATA_DIR", str(tmp_path / "data"))

    def killed(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(impl, "network_of", killed)
    with pytest.raises(KeyboardInterrupt):
        job.main(TINY + [f"run_root={tmp_path / 'runs'}", "stages=[data,graph,neural]"])
    run = tmp_path / "runs" / "pointmaze-medium-navigate-v0__mazes__0"
    m = json.loads((run / "metrics.json").read_text())
    assert set(m["stages"]) == {"data", "graph"} and m["stages"]["graph"]["seconds"] > 0
    assert m["graph"]["nodes"] > 0 and m["graph"]["epsilon"] == 0.1
    # a run that reuses the graph without those records describes it from the file
    (run / "metrics.json").unlink()
    assert job.main(TINY + [f"run_root={tmp_path / 'runs'}", "stages=[data,graph]"]) == 0
    again = json.loads((run / "metrics.json").read_text())["graph"]
    assert again == m["graph"]


def test_a_maze_config_may_hold_the_goal_jobs_keys(tmp_path):
    from tsdl_torch.config import load_config
    from tsdl_torch.jobs.config import GoalJobConfig, MazeJobConfig
    path = tmp_path / "maze.yaml"
    path.write_text("env: pointmaze-giant-v0\nfourier: 8\nneural_escape_radius: 1.5\n")
    assert load_config(MazeJobConfig, path).fourier == 8  # the maze job leaves the key alone
    assert load_config(GoalJobConfig, path).neural_escape_radius == 1.5
    with pytest.raises(ValueError, match="unknown config key 'neural_escape_radius'"):
        load_config(MazeJobConfig, path, ["neural_escape_radius=2"])  # not on its command line
    with pytest.raises(ValueError, match="unknown config key 'neural_escape_radios'"):
        path.write_text("neural_escape_radios: 1.5\n")
        load_config(MazeJobConfig, path)
