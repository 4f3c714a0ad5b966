"""Fit the neural quasimetric: ``python -m train.quasimetric --config configs/quasimetric_acrobot.yaml``.

Builds the exact TSDL graph from random episodes, trains the network on its distances and writes
``runs/<env>__quasimetric-<head>__<seed>__<time>/`` (model.pt, checkpoint.pt, metrics.json,
TensorBoard events). ``resume=true run_name=<folder>`` continues a killed run.
"""
import json
import sys

from tsdl_torch.config import parse_args
from tsdl_torch.jobs import QuasimetricJobConfig, run_quasimetric


def main(argv=None):
    cfg = parse_args(QuasimetricJobConfig, argv, description=__doc__)
    m = run_quasimetric(cfg)
    last = m["history"][-1] if m["history"] else {}
    print(json.dumps(dict(run_dir=m["run_dir"], fit_seconds=m["fit_seconds"], final=last,
                          dknn=m.get("dknn", {}).get("mean")), indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
