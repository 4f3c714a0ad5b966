"""The experiments of chapter 6.

    python -m train.experiments --domain cartpole [--quick] [--backend ray] [key=value ...]
    python -m train.experiments --domain all --quick
    python -m train.experiments --domain all --quick --estimate     # the cost, nothing runs
    python -m train.experiments --table61 [key=value ...]
    python -m train.experiments --report [results_root=results] [output=docs/results.md]
    python -m train.experiments --domain all --tables    # runs.csv and figures, nothing runs

The sweep runs every (series, training episodes, seed, parameter setting) cell of the profile
(``--quick`` is ``profile=quick``), skipping cells finished by an earlier run, and writes
results/<domain>/runs.csv, the figures and TensorBoard events under runs/<domain>/.
``--table61`` writes results/acrobot/table61.csv and .md (Table 6.1: unsparsified vs sparsified).
``--estimate`` prints the estimated CPU seconds of the sweep per domain and series,
and the minutes on n_workers cores, from the measured cell costs. ``--report`` writes
docs/results.md (figures, tables and the claims of chapter 6 with their verdicts) from the
results already there. ``--tables`` rewrites runs.csv and the figures of a sweep from the cells
it has finished, running none.
"""
import json
import os
import sys

from tsdl_torch.config import parse_args
from tsdl_torch.experiments import ExperimentConfig, Table61Config, run_sweep, run_table61
from tsdl_torch.experiments.config import ReportConfig, check

_SWEEP_HELP = ("The experiments of chapter 6 (docs/experiments.md). --quick means profile=quick; "
               "--table61 runs Table 6.1 instead (see --table61 --help); --report writes "
               "docs/results.md (see --report --help); --estimate prints the cost of the sweep "
               "without running it; --tables rewrites runs.csv and the figures from the "
               "finished cells without running any.")
_TABLE61_HELP = "Table 6.1: unsparsified vs sparsified exact distance (docs/experiments.md)."
_REPORT_HELP = ("docs/results.md from results/<domain>/runs.csv and results/acrobot/table61.csv: "
                "figures, tables and the claims of chapter 6 (docs/experiments.md).")
_MODES = ("--table61", "--report", "--estimate", "--tables")


def estimate(cfg):
    """The estimated cost of ``cfg``'s cells (nothing runs)."""
    from tsdl_torch.experiments import plan
    from tsdl_torch.experiments.cost import estimate as cost
    from tsdl_torch.experiments.profiles import DOMAIN_ORDER

    domains = DOMAIN_ORDER if cfg.domain == "all" else [cfg.domain]
    entries = [e for d in domains for e in plan(cfg, d)]
    out = cost(entries, n_cores=cfg.n_workers or os.cpu_count() or 1)
    out["series"] = {k: dict(cells=v["cells"], cpu_seconds=round(v["cpu_seconds"]))
                     for k, v in out["series"].items()}
    out["domains"] = {k: round(v) for k, v in out["domains"].items()}
    out.update(cpu_seconds=round(out["cpu_seconds"]), minutes=round(out["minutes"], 1))
    return out


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    modes = [m for m in _MODES if m in argv]
    if len(modes) > 1:  # the table's sparsification is not in the measured cell costs
        print(f"error: {' and '.join(modes)} do not combine; --estimate and --tables are for "
              f"sweeps", file=sys.stderr)
        return 2
    argv = ["profile=quick" if a == "--quick" else a for a in argv if a not in _MODES]
    cls, help_ = ((ReportConfig, _REPORT_HELP) if "--report" in modes else
                  (Table61Config, _TABLE61_HELP) if "--table61" in modes else
                  (ExperimentConfig, _SWEEP_HELP))
    cfg = parse_args(cls, argv, description=help_)
    try:
        check(cfg)
        if "--estimate" in modes:
            print(json.dumps(estimate(cfg), indent=2))
            return 0
        if "--tables" in modes:
            from tsdl_torch.experiments.sweep import write_tables
            print(json.dumps(write_tables(cfg), indent=2))
            return 0
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if cls is ReportConfig:
        from tsdl_torch.experiments.report import write_report
        try:
            summary = write_report(cfg)
        except ValueError as exc:  # a bad notes file
            print(f"error: {exc}", file=sys.stderr)
            return 2
        print(json.dumps(summary, indent=2))
        return 0
    summary = run_table61(cfg) if cls is Table61Config else run_sweep(cfg)
    failed = summary.pop("failed")
    print(json.dumps(dict(summary, failed=[f["id"] for f in failed]), indent=2, default=str))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
