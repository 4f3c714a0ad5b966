"""The neural quasimetric job: data -> graph -> QuasimetricDistance, in a resumable run folder.

The trainer writes no files; :class:`RunCallback` does, as the trainer reports its steps:
TensorBoard scalars, ``model.pt`` (the best model on the validation loss, then the model with
its table) and ``checkpoint.pt`` (everything a resumed run needs).
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from .._threads import bound_heap, set_threads
from ..checkpoint import load_checkpoint, save_checkpoint
from ..config import config_dict, subconfig
from ..distances import GraphDistance
from ..dknn import DkNN
from ..evaluation import evaluate
from ..graph import TSDLGraph
from ..quasimetric import FitCallback, QuasimetricDistance, Trainer, TrainConfig
from .config import QuasimetricJobConfig, epsilon_for
from .dknn import load_data, resolve_env
from .runlog import Run

#: The kind of the resumable training state in ``checkpoint.pt``.
TRAINING_KIND = "QuasimetricTraining"


class RunCallback(FitCallback):
    """Logs a fit to TensorBoard and keeps ``model.pt`` and ``checkpoint.pt`` in ``run_dir``.

    Parameters
    ----------
    run_dir : path
    writer : torch.utils.tensorboard.SummaryWriter, optional
        Receives ``loss/train`` and ``lr`` every 10 steps and every held-out metric.
    checkpoint_every : int
        Steps between checkpoints of the encoder stage (and one when it ends).
    job_config : dict, optional
        The resolved config of the job, stored in both files.
    """

    def __init__(self, run_dir, writer=None, checkpoint_every=500, job_config=None):
        self.dir, self.writer = Path(run_dir), writer
        self.checkpoint_every, self.job_config = checkpoint_every, job_config or {}
        self.best = math.inf
        self._saved_step = None

    def on_step(self, trainer, loss):
        if self.writer is not None and trainer.stage_step_ % 10 == 0:
            self.writer.add_scalar("loss/train", loss, trainer.step_)
            self.writer.add_scalar("lr", trainer.lr, trainer.step_)
        if trainer.stage_ == "encoder" and trainer.step_ % self.checkpoint_every == 0:
            self.checkpoint(trainer)

    def on_evaluation(self, trainer, metrics):
        if self.writer is not None:
            for key, v in metrics.items():
                if key != "step":
                    self.writer.add_scalar(key if "/" in key else f"eval/{key}", v,
                                           metrics["step"])
        if trainer.stage_ == "encoder" and metrics["loss/val"] < self.best:
            self.best = metrics["loss/val"]
            self._save_model(trainer, metrics)

    def on_stage_end(self, trainer, stage):
        if stage == "encoder":
            self.checkpoint(trainer)
        else:  # the model with its table replaces the encoder stage's best
            last = trainer.history_[-1] if trainer.history_ else {}
            self._save_model(trainer, last)

    def _save_model(self, trainer, metrics):
        trainer.model.save(self.dir / "model.pt",
                           extra=dict(step=metrics.get("step", trainer.step_), metrics=metrics,
                                      job_config=self.job_config))

    def checkpoint(self, trainer):
        """Write ``checkpoint.pt`` (once per step)."""
        if self._saved_step == trainer.step_:
            return
        if self.writer is not None:  # events up to the checkpoint must survive a kill
            self.writer.flush()
        save_checkpoint(self.dir / "checkpoint.pt", TRAINING_KIND,
                        dict(trainer.state_dict(), best=self.best, job_config=self.job_config))
        self._saved_step = trainer.step_


def fit_in_run(model, graph_distance, transitions, cfg, run_dir, *, writer=None, resume=False,
               checkpoint_every=500, job_config=None, progress=True):
    """Fit ``model`` with a :class:`RunCallback` on ``run_dir``; with ``resume``, continue from
    the folder's ``checkpoint.pt`` (the same optimiser state and data order). Returns the
    :class:`Trainer`. Resuming with a training config that differs from the checkpoint's
    raises ``ValueError``."""
    callback = RunCallback(run_dir, writer, checkpoint_every, job_config)
    trainer = Trainer(model, graph_distance, transitions, cfg, callback=callback)
    ckpt = Path(run_dir) / "checkpoint.pt"
    if resume and ckpt.exists():
        state = load_checkpoint(ckpt, TRAINING_KIND, map_location=model.device)
        trainer.load_state_dict(state, source=repr(str(ckpt)))
        callback.best = state["best"]
    return trainer.fit(progress)


def run_quasimetric(cfg: QuasimetricJobConfig):
    """Fit the neural quasimetric to the exact graph distances; write ``runs/<name>/``.

    The run folder gets ``model.pt`` (best on validation), ``checkpoint.pt`` (resumable),
    ``metrics.json``, ``config.yaml`` and TensorBoard events. With ``resume`` the run in
    ``run_root/run_name`` continues from its checkpoint.
    """
    import torch

    env_name, env_id = resolve_env(cfg.env)
    epsilon = epsilon_for(cfg)
    purge = None
    if cfg.resume:
        if not cfg.run_name:
            raise ValueError("resume=true needs run_name: the run folder to continue")
        ckpt = Path(cfg.run_root) / cfg.run_name / "checkpoint.pt"
        purge = load_checkpoint(ckpt, TRAINING_KIND)["step"] + 1 if ckpt.exists() else None
    if cfg.device.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"device={cfg.device!r} was asked for but no CUDA GPU is available")
    set_threads(cfg.threads)
    bound_heap()  # a 1M-state fit otherwise fragments the heap to 11-12 GB
    torch.manual_seed(cfg.seed)
    run = Run(cfg, env_name, f"quasimetric-{cfg.head}", purge_step=purge)
    m = run.metrics
    m["run_dir"] = str(run.dir)
    tr = load_data(cfg, env_id, run)
    t0 = time.perf_counter()
    graph = TSDLGraph.build(tr, epsilon, standardize=cfg.standardize)
    gd = GraphDistance(graph)
    m["graph"] = dict(nodes=graph.n_nodes, edges=graph.n_edges, epsilon=epsilon,
                      seconds=time.perf_counter() - t0)
    model = QuasimetricDistance(tr.state_dim, **cfg.model_options()).to(cfg.device)
    t0 = time.perf_counter()
    trainer = fit_in_run(model, gd, tr, subconfig(TrainConfig, cfg), run.dir, writer=run.writer,
                         resume=cfg.resume, checkpoint_every=cfg.checkpoint_every,
                         job_config=config_dict(cfg), progress=cfg.progress)
    history = trainer.history_
    m["fit_seconds"] = time.perf_counter() - t0
    m["history"] = history
    best = QuasimetricDistance.load(run.dir / "model.pt", device=cfg.device)
    m["best"] = best.checkpoint_extra_
    m["checkpoint_bytes"] = (run.dir / "model.pt").stat().st_size
    step = history[-1]["step"] if history else 0
    _log_distances(run.writer, best, gd, trainer.data, step)
    if cfg.dknn_test_episodes:
        t0 = time.perf_counter()
        dknn = DkNN(best, tr, k=cfg.k, gamma=cfg.gamma).fit(progress=cfg.progress)
        res = evaluate(dknn, env_id, cfg.dknn_test_episodes, cfg.test_seed, progress=cfg.progress)
        m["dknn"] = dict(fit_seconds=time.perf_counter() - t0, **res)
        run.scalar("test/neural_mean", res["mean"])
    final = history[-1] if history else {}
    run.finish({f"hparam/{k.replace('/', '_')}": v for k, v in final.items()
                if k in ("pairs/median_rel_error", "pairs/spearman", "trajectories/spearman",
                         "pairs/knn_recall")})
    return m


def _log_distances(writer, model, gd, data, step):
    """Histograms of predicted against true distances on the pairs split, and the distance
    field from one validation source (matplotlib, from the ``[experiments]`` extra)."""
    sp = data.splits["pairs"]
    pred = model.state_set(gd.graph.states_).pairs(sp["src"], sp["dst"])
    fin = np.isfinite(sp["d"])
    pos = fin & (sp["d"] > 0)
    writer.add_histogram("pairs/predicted", pred[fin], step)
    writer.add_histogram("pairs/true", sp["d"][fin], step)
    writer.add_histogram("pairs/predicted_over_true", pred[pos] / sp["d"][pos], step)
    from .._extras import missing
    if missing("matplotlib"):
        import warnings
        warnings.warn("the distance-field image is skipped: it needs matplotlib (pip install "
                      "'tsdl_torch[experiments]')", RuntimeWarning, stacklevel=2)
        return
    from ..quasimetric.plots import distance_field_figure
    writer.add_figure("distance_field", distance_field_figure(model, gd, int(data.val_src[0])),
                      step)
