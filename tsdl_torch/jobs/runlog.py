"""Run folders and TensorBoard: ``runs/<env>__<method>__<seed>__<time>/``."""
from __future__ import annotations

import time
from pathlib import Path

import yaml

from .._io import atomic_path, write_json
from ..config import config_dict


class Run:
    """A run folder with the resolved config, a TensorBoard writer and ``metrics.json``."""

    def __init__(self, cfg, env_name, method, purge_step=None):
        name = cfg.run_name or f"{env_name}__{method}__{cfg.seed}__{int(time.time())}"
        self.dir = Path(cfg.run_root) / name
        self.dir.mkdir(parents=True, exist_ok=True)
        self.config = config_dict(cfg)
        with atomic_path(self.dir / "config.yaml") as tmp:
            tmp.write_text(yaml.safe_dump(self.config, sort_keys=True))
        from torch.utils.tensorboard import SummaryWriter
        # purge_step drops events a killed run logged after its last checkpoint
        self.writer = SummaryWriter(log_dir=str(self.dir), purge_step=purge_step)
        rows = "\n".join(f"|{k}|{v}|" for k, v in sorted(self.config.items()))
        self.writer.add_text("hyperparameters", f"|param|value|\n|-|-|\n{rows}")
        self.metrics = {}

    def scalar(self, tag, value, step=0):
        self.writer.add_scalar(tag, value, step)

    def finish(self, hparam_metrics):
        """Write metrics.json and the hyperparameter table (HParams plugin), then close."""
        write_json(self.dir / "metrics.json", self.metrics)
        hp = {k: (v if isinstance(v, (int, float, str, bool)) else str(v))
              for k, v in self.config.items()}
        self.writer.add_hparams(hp, hparam_metrics, run_name=".")
        self.writer.close()
