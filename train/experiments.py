"""The experiments of chapter 6.

    python -m train.experiments --domain cartpole [--quick] [--backend ray] [key=value ...]
    python -m train.experiments --domain all --quick
    python -m train.experiments --table61 [key=value ...]

The sweep runs every (series, training episodes, seed, parameter setting) cell of the profile
(``--quick`` is ``profile=quick``), skipping cells finished by an earlier run, and writes
results/<domain>/runs.csv, the figures and TensorBoard events under runs/<domain>/.
``--table61`` writes results/acrobot/table61.csv and .md (Table 6.1: unsparsified vs sparsified).
"""
import json
import sys

from tsdl_torch.config import parse_args
from tsdl_torch.experiments import ExperimentConfig, Table61Config, run_sweep, run_table61
from tsdl_torch.experiments.config import check

_SWEEP_HELP = ("The experiments of chapter 6 (docs/experiments.md). --quick means profile=quick; "
               "--table61 runs Table 6.1 instead (see --table61 --help).")
_TABLE61_HELP = "Table 6.1: unsparsified vs sparsified exact distance (docs/experiments.md)."


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    table61 = "--table61" in argv
    argv = ["profile=quick" if a == "--quick" else a for a in argv if a != "--table61"]
    cls = Table61Config if table61 else ExperimentConfig
    cfg = parse_args(cls, argv, description=_TABLE61_HELP if table61 else _SWEEP_HELP)
    try:
        check(cfg)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    summary = run_table61(cfg) if table61 else run_sweep(cfg)
    failed = summary.pop("failed")
    print(json.dumps(dict(summary, failed=[f["id"] for f in failed]), indent=2, default=str))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
