"""One-off: rerun the neural TSDL-DkNN cells of results/ after the restructure fixed their
two drifts (pool 128 -> the model's 512; every seed started from torch seed 0 -> the cell's
seed), and splice them into the committed runs.csv in place of the old ones.

    python research/rerun_neural_cells.py [--workers 2]

results/<domain>/cells/ is not in git, so a plain sweep would rerun every cell of the full
profile (2.5 hours); this plans the full profile's tsdl_neural cells only (their ids change
with the pool), runs them into a scratch store, keeps every other row of runs.csv as it is,
and redraws the domain's figures. Then `python -m train.experiments --report` rewrites
docs/results.md.
"""
import argparse
import tempfile
from pathlib import Path

from tsdl_torch.config import load_config
from tsdl_torch.experiments import ExperimentConfig, plan
from tsdl_torch.experiments.config import check
from tsdl_torch.experiments.plots import plot_domain
from tsdl_torch.experiments.report import read_runs
from tsdl_torch.experiments.sweep import ResultStore, execute, table, write_csv

ROOT = Path(__file__).resolve().parents[1]


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--domains", nargs="+", default=["cartpole", "acrobot"])
    a = p.parse_args()
    scratch = Path(tempfile.mkdtemp(prefix="neural-cells-"))
    for domain in a.domains:
        cfg = check(load_config(ExperimentConfig, overrides=[
            f"domain={domain}", "profile=full", "methods=[tsdl_neural]",
            f"results_root={scratch}", f"run_root={scratch / 'runs'}", "tensorboard=false",
            f"n_workers={a.workers}"]))
        entries = plan(cfg, domain)
        store = ResultStore(scratch / domain)
        ran, _, failures = execute(entries, cfg, lambda _: store)
        if failures:
            raise SystemExit(f"{len(failures)} cells failed: {failures}")
        new = table(entries, store, "full")
        path = ROOT / "results" / domain / "runs.csv"
        old = [r for r in read_runs(path) if r["label"] != "tsdl_neural"]
        rows = old + new
        write_csv(path, rows)
        for row in rows:  # the figures average these over seeds
            row["train_env_steps"] = float(row["train_env_steps"])
        plot_domain(rows, path.parent, domain)
        for r in new:
            print(domain, r["n_episodes"], r["seed"], r["mean_return"], r["std_return"])
        print(f"{domain}: {ran} neural cells rerun, {len(old)} other rows kept; {path}")


if __name__ == "__main__":
    main()
