"""The main job: ``python -m train.dknn --config configs/cartpole.yaml [key=value ...]``.

Collects random episodes (or loads them), builds the TSDL graph, fits DkNN with the exact TSDL
distance and with L2, tests both, and writes ``runs/<env>__dknn__<seed>__<time>/`` with the
fitted policies (``policy_tsdl.pt``, ``policy_l2.pt``: ``tsdl_torch.load`` reads them).
"""
import json
import sys

from tsdl_torch.config import parse_args
from tsdl_torch.jobs import DkNNConfig, run_dknn


def main(argv=None):
    cfg = parse_args(DkNNConfig, argv, description=__doc__)
    m = run_dknn(cfg)
    summary = {k: {f: m[k][f] for f in ("mean", "std", "max", "fit_seconds", "policy")}
               for k in cfg.methods}
    print(json.dumps(dict(run_dir=m["run_dir"], graph=m.get("graph"), **summary), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
