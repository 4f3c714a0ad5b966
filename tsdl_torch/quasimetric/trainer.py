"""Fitting a QuasimetricDistance to exact TSDL distances.

* :class:`TrainConfig`: every option of a fit, with its meaning and range.
* :class:`Trainer`: the fit, in two stages (:meth:`~Trainer.fit_encoder`, then
  :meth:`~Trainer.fit_table` when ``table=True``), each a loop of one optimisation step
  (:meth:`~Trainer.train_step`) and held-out evaluations (:meth:`~Trainer.evaluate`).
  ``state_dict`` / ``load_state_dict`` make a fit resumable.
* :class:`FitCallback`: the hooks through which a caller (the training jobs) logs and writes
  checkpoints. The trainer itself writes no files.
"""
from __future__ import annotations

import copy
import dataclasses
import math
import time
import warnings
from dataclasses import dataclass
from typing import Optional

import numpy as np
import torch

from ..config import _f, make_config
from ..distances import GraphDistance
from .losses import LOSSES, hinge_level, pair_loss
from .metrics import evaluate_model
from .table import StateTable
from .targets import PairData, TablePairs


@dataclass
class TrainConfig:
    """How a QuasimetricDistance is fitted to exact graph distances."""

    steps: int = _f(4000, "optimisation steps (the learning-rate schedule spans them, or "
                    "time_limit when that comes first)", low=1)
    time_limit: Optional[float] = _f(None, "stop after this many seconds of the fit, counted "
                                     "from the trainer's creation (the targets and splits it "
                                     "draws first included)", low=0, low_open=True)
    lr: float = _f(2e-3, "peak learning rate (AdamW)", low=0, low_open=True)
    weight_decay: float = _f(0.0, "AdamW weight decay", low=0)
    warmup: int = _f(200, "linear warm-up steps, then cosine decay to lr / 20", low=0)
    loss: str = _f("log", "log (default): MSE of log(1+d) on finite pairs; mse: MSE of d on "
                   "finite pairs (both with a hinge pushing unreachable pairs above the largest "
                   "finite distance); discounted: MSE of gamma^d, unreachable pairs have target 0",
                   choices=LOSSES)
    loss_gamma: float = _f(0.99, "base of the discounted loss", low=0, low_open=True,
                           high_open=1.0)
    local_pairs: int = _f(2048, "local pairs per step (bounded-search neighbourhoods)", low=0)
    k_local: int = _f(32, "neighbourhood size of the local pairs", low=1)
    candidate_pairs: int = _f(2048, "candidate pairs per step (sources x their L2-nearest states)",
                              low=0)
    n_candidates: int = _f(128, "L2-nearest states per source that candidate pairs draw from",
                           low=1)
    local_weight: float = _f(1.0, "weight of the local and candidate losses against the global "
                             "one", low=0)
    global_sources: int = _f(16, "sources per step for global pairs", low=1)
    global_dests: int = _f(256, "destinations per source per step", low=1)
    reverse_pairs: bool = _f(False, "also train on reverse rows (distances from every training "
                             "source to a pool of destinations, by Dijkstra on the reversed "
                             "graph): a grid of global_dests sources x global_sources "
                             "destinations a step, sharing the global pairs' loss weight")
    source_pool: int = _f(256, "Dijkstra rows kept for global pairs", low=1)
    refresh_every: int = _f(50, "steps between partial refreshes of the global source pool",
                            low=1)
    refresh_count: int = _f(32, "pool sources replaced at each refresh", low=1)
    search_share: Optional[float] = _f(0.25, "with a time_limit, the share of it that the "
                                       "searches for rows may take at the start: the "
                                       "evaluation splits' rows and the first pool's get half "
                                       "each, and sources past it are dropped (the pool grows "
                                       "back at its refreshes); and the share of the training "
                                       "loop's time its refreshes may take (one waits while "
                                       "they have taken more). A row costs 0.28 s on a 1M-state "
                                       "maze graph, where it does not bind, and 0.85-2.2 s on "
                                       "puzzle-3x3's, where the rows took the whole budget. "
                                       "None: no cap", low=0, low_open=True, high=1.0)
    table: bool = _f(False, "after the encoder, fit a StateTable: a free latent per training "
                     "state with an IQE head of its own. A pair of two training states is then "
                     "measured by the table, any other pair by the encoder. Costs table_dim x 2 "
                     "bytes per state in the checkpoint")
    table_dim: int = _f(64, "latent size of the table", low=2)
    table_steps: int = _f(20_000, "optimisation steps of the table stage", low=1)
    table_time_limit: Optional[float] = _f(None, "stop the table stage after this many seconds",
                                           low=0, low_open=True)
    table_lr: float = _f(1e-2, "peak learning rate of the table (Adam; cosine decay to 1/20 over "
                         "table_steps or table_time_limit)", low=0, low_open=True)
    table_dests: int = _f(1024, "table stage: random destinations per pool row (and sources per "
                          "pool column) a step, with global_sources rows and columns and "
                          "local_pairs local pairs", low=1)
    table_refresh: int = _f(4, "table stage: pool rows and columns replaced every 10 steps",
                            low=0)
    holdout: float = _f(0.1, "fraction of episodes held out for the trajectory split", low=0,
                        high_open=1.0)
    evaluate: bool = _f(True, "compute the held-out metrics (False: train only, e.g. inside "
                        "an experiment cell)")
    eval_every: int = _f(500, "steps between evaluations", low=1)
    eval_sources: int = _f(200, "sources of each evaluation split", low=1)
    eval_dests: int = _f(256, "random destinations per evaluation source", low=1)
    eval_k: int = _f(5, "k of the k-nearest recall", low=1)
    precision: str = _f("fp32", "the encoder's arithmetic in training steps: fp32 (default), "
                        "bf16 (autocast; the head, the loss and the weights stay float32), or "
                        "auto: bf16 where the device multiplies bf16 natively (CPUs with "
                        "AVX512-BF16 or AMX, CUDA GPUs that support it), else fp32. Distances "
                        "after training are float32 either way", choices=("auto", "bf16", "fp32"))
    seed: int = _f(0, "seed of the splits and the pair sampling", low=0)


# how the steps are computed, not what they compute: a resumed fit may change them
_EXECUTION = ("precision",)


class FitCallback:
    """Hooks a :class:`Trainer` calls; override the ones you need (the defaults do nothing).

    The trainer passes itself: ``trainer.step_`` counts the optimisation steps of both stages,
    ``trainer.stage_`` is ``"encoder"`` or ``"table"``, ``trainer.stage_step_`` counts the
    steps of the current stage, ``trainer.lr`` is the current learning rate and
    ``trainer.history_`` the evaluations so far.
    """

    def on_step(self, trainer, loss):
        """After each optimisation step (and after its evaluation, if one was due); ``loss`` is
        the step's training loss (a float)."""

    def on_evaluation(self, trainer, metrics):
        """After each held-out evaluation; ``metrics`` is also ``trainer.history_[-1]``."""

    def on_stage_end(self, trainer, stage):
        """After a stage (``"encoder"`` or ``"table"``) has run its steps or its time."""


def _spent(t0, limit, reserve=0.0):
    """Whether a time budget of ``limit`` seconds from ``t0`` (None: none) has less than
    ``reserve`` seconds left."""
    return limit is not None and time.perf_counter() - t0 + reserve > limit


def lr_factor(step, cfg, elapsed=0.0):
    """Linear warm-up, then cosine decay to 1/20 over ``steps`` or, when ``time_limit`` comes
    first, over the time budget (``elapsed`` seconds so far): a time-limited fit must still end
    at a small learning rate, where a step-based schedule would stop it at its peak."""
    if step < cfg.warmup:
        return (step + 1) / cfg.warmup
    t = (step - cfg.warmup) / max(1, cfg.steps - cfg.warmup)
    if cfg.time_limit is not None:
        t = max(t, elapsed / cfg.time_limit)
    return 0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * min(1.0, t)))


def native_bf16(device):
    """Whether ``device`` multiplies bf16 matrices in hardware (elsewhere bf16 is emulated and
    slower than float32)."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    if device.type == "cpu":  # private probes: treat their absence as "no"
        return any(getattr(torch.cpu, probe, lambda: False)()
                   for probe in ("_is_avx512_bf16_supported", "_is_amx_tile_supported"))
    return False


def resolve_precision(precision, device):
    """The arithmetic a training step's encoder runs in: ``"bf16"`` or ``"fp32"``."""
    if precision == "auto":
        return "bf16" if native_bf16(device) else "fp32"
    return precision


def train_config(cfg=None, **options):
    """A checked :class:`TrainConfig`: ``cfg`` (or the defaults) updated with ``options``."""
    if "threads" in options:  # moved to the jobs; kept for one release
        warnings.warn("the training option threads= is deprecated: set torch's and numba's "
                      "threads yourself (tsdl_torch.set_threads), or use the job's threads key",
                      DeprecationWarning, stacklevel=3)
        from .._threads import set_threads
        set_threads(options.pop("threads"))
    if cfg is None:
        return make_config(TrainConfig, options)
    if not isinstance(cfg, TrainConfig):
        raise ValueError(f"cfg must be a TrainConfig; got {type(cfg).__name__}")
    return make_config(TrainConfig, {**dataclasses.asdict(cfg), **options}) if options else cfg


class Trainer:
    """Fits a :class:`QuasimetricDistance` to the exact distances of a ``GraphDistance``.

    ``Trainer(model, gd, transitions, steps=...).fit()`` is what ``model.fit(gd, transitions,
    steps=...)`` runs. The stages and the single step are public for callers that drive the
    fit themselves (a benchmark timing one step, a job that resumes).

    Parameters
    ----------
    model : QuasimetricDistance
        Trained in place.
    graph_distance : GraphDistance
    transitions : Transitions, optional
        The batch the graph was built from (episodes for the trajectory split, actions for the
        k-nearest recall).
    cfg : TrainConfig, optional
        Or its fields as keyword options.
    callback : FitCallback, optional

    Attributes
    ----------
    data : PairData
        The training targets and the fixed evaluation splits.
    history_ : list of dict
        The evaluations so far (each with ``step`` and ``seconds``).
    step_, stage_, stage_step_ : int, str, int
        See :class:`FitCallback`.
    precision : str
        The encoder's arithmetic in training steps (``cfg.precision`` resolved).
    """

    def __init__(self, model, graph_distance, transitions=None, cfg=None, *, callback=None,
                 **options):
        if not isinstance(graph_distance, GraphDistance):
            raise ValueError(f"graph_distance must be a GraphDistance; got "
                             f"{type(graph_distance).__name__}")
        if graph_distance.dim != model.dim:
            raise ValueError(f"the graph's states have {graph_distance.dim} features but the "
                             f"model expects state_dim={model.dim}")
        if callback is not None and not isinstance(callback, FitCallback):
            raise ValueError(f"callback must be a FitCallback; got {type(callback).__name__}")
        t0 = time.perf_counter()
        self.cfg = cfg = train_config(cfg, **options)
        self.model, self.gd, self.callback = model, graph_distance, callback or FitCallback()
        self.precision = resolve_precision(cfg.precision, model.device)
        model.set_table(None)  # a refit starts from the encoder alone
        self.rng = np.random.default_rng(cfg.seed)
        self.data = PairData(graph_distance, transitions, self.rng,
                             holdout=cfg.holdout if cfg.evaluate else 0.0, k_local=cfg.k_local,
                             evaluate=cfg.evaluate, eval_sources=cfg.eval_sources,
                             eval_dests=cfg.eval_dests, eval_k=cfg.eval_k,
                             n_candidates=cfg.n_candidates, reverse=cfg.reverse_pairs,
                             search_seconds=self._search_budget())
        self.states = torch.as_tensor(graph_distance.graph.states_, dtype=torch.float32,
                                      device=model.device)
        self.optimizer = torch.optim.AdamW(model.parameters(), lr=cfg.lr,
                                           weight_decay=cfg.weight_decay)
        # the time budget counts from here: at 1M states the splits drawn above and the first
        # pool take minutes, which a budget of the training loop alone left out
        self._clock, self._t0 = 0.0, t0  # seconds of the fit so far, read by the schedule
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer, lambda s: lr_factor(s, cfg, self._clock))
        self.history_, self.step_, self.stage_step_, self.stage_ = [], 0, 0, "encoder"
        self.d_hi = None
        self._table_optimizer = None
        self._refresh_seconds, self._loop_t0 = 0.0, None  # the refreshes' share of the loop

    def _search_budget(self):
        cfg = self.cfg
        if cfg.time_limit is None or cfg.search_share is None:
            return None
        return cfg.time_limit * cfg.search_share

    def _may_refresh(self):
        """Whether the refreshes so far leave room for another under ``search_share``."""
        if self._search_budget() is None:
            return True
        elapsed = time.perf_counter() - self._loop_t0
        return self._refresh_seconds <= self.cfg.search_share * elapsed

    # -- state ---------------------------------------------------------------------------------
    def _start(self):
        """What a fresh fit does before its first step (a restored one skips it)."""
        data = self.data
        self.model.set_normalization(self.gd.graph.states_[data.train_nodes])
        data.refresh_pool(self.rng, self.cfg.source_pool)
        self._init_scale()
        self.d_hi = hinge_level(data)

    def state_dict(self):
        """Everything a resumed fit needs to continue as if it had not stopped (plain data)."""
        if self.d_hi is None:
            self._start()
        data = self.data
        return dict(model=self.model.state_dict(), optimizer=self.optimizer.state_dict(),
                    scheduler=self.scheduler.state_dict(), rng=self.rng.bit_generator.state,
                    pool_src=data.pool_src.tolist(),
                    pool_dst=data.pool_dst.tolist() if self.cfg.reverse_pairs else [],
                    history=self.history_, step=self.step_, d_hi=self.d_hi,
                    seconds=self._clock, config=dataclasses.asdict(self.cfg))

    def load_state_dict(self, state, source="the saved state"):
        """Continue from ``state_dict()``'s output. The training config must be the one the
        state was made with, except how steps are computed (``precision``); ``source`` names
        it in the error."""
        # a key added since the state was written counts as its default
        saved = {k: v for k, v in {**dataclasses.asdict(TrainConfig()), **state["config"]}.items()
                 if k not in _EXECUTION and k in TrainConfig.__dataclass_fields__}
        now = {k: v for k, v in dataclasses.asdict(self.cfg).items() if k not in _EXECUTION}
        changed = sorted(k for k in set(saved) | set(now) if saved.get(k) != now.get(k))
        if changed:  # a resumed fit must be the fit that was stopped
            raise ValueError(f"cannot resume from {source}: the training config differs in "
                             f"{changed} (saved: {[saved.get(k) for k in changed]}, now: "
                             f"{[now.get(k) for k in changed]})")
        data = self.data
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.rng.bit_generator.state = state["rng"]
        data.pool_src = np.asarray(state["pool_src"])
        data.pool_rows = data.rows_for(data.pool_src)
        data.pool_cand = data.candidates_for(data.pool_src)
        if self.cfg.reverse_pairs:
            data.pool_dst = np.asarray(state["pool_dst"])
            data.pool_cols = data.cols_for(data.pool_dst)
        self.history_, self.step_, self.d_hi = list(state["history"]), state["step"], state["d_hi"]
        self.stage_step_ = self.step_
        # the time budget goes on from where the stopped fit was, not afresh (a state written
        # before "seconds" was saved counts from here)
        self._t0 -= state.get("seconds", 0.0)
        self._clock = time.perf_counter() - self._t0
        return self

    @property
    def lr(self):
        """The learning rate of the stage's optimiser now."""
        opt = self._table_optimizer if self.stage_ == "table" else self.optimizer
        return opt.param_groups[0]["lr"]

    # -- the encoder stage -----------------------------------------------------------------------
    def _init_scale(self):
        """Start the output scale at the typical target distance, so early steps are not wasted."""
        s, t, d = self.data.global_batch(self.rng, 8, 256)
        with torch.no_grad():
            pred = self.model(self.states[s][:, None], self.states[t][None]).cpu().numpy().ravel()
        self.model.log_scale.data += _log_ratio(d.ravel(), pred)

    def loss(self):
        """The training loss of one freshly drawn batch (global, reverse, local and candidate
        pairs), with its graph for backward."""
        if self.d_hi is None:
            self._start()
        cfg, data, rng, model = self.cfg, self.data, self.rng, self.model
        device = model.device
        grids = [data.global_batch(rng, cfg.global_sources, cfg.global_dests)]
        if cfg.reverse_pairs:
            grids.append(data.reverse_batch(rng, cfg.global_dests, cfg.global_sources))
        parts = []  # local and candidate pairs, grouped up to 16 per source
        if cfg.local_pairs:
            per = min(16, cfg.local_pairs)
            parts.append(data.local_batch(rng, cfg.local_pairs // per, per))
        if cfg.candidate_pairs:
            per = min(16, cfg.candidate_pairs)
            parts.append(data.candidate_batch(rng, cfg.candidate_pairs // per, per))
        # encode each state of the step once (the encoder is half of a step's time)
        index_sets = [a for s, t, _ in grids + parts for a in (s, t)]
        nodes, inv = np.unique(np.concatenate(index_sets), return_inverse=True)
        # bf16 matrix products speed the encoder up where the hardware has them; the latents go
        # back to float32 before the head, whose interval sums need the mantissa
        with torch.autocast(torch.device(device).type, dtype=torch.bfloat16,
                            enabled=self.precision == "bf16"):
            z = model.encode(self.states[torch.as_tensor(nodes, device=device)])
        z = z.float()
        z = z[torch.as_tensor(inv, device=device)].split([len(a) for a in index_sets])
        zgrid, zparts = z[:2 * len(grids)], z[2 * len(grids):]
        total = 0.0
        # the global (and reverse) pairs are sources x destinations grids
        for (_, _, d), zs, zt in zip(grids, zgrid[::2], zgrid[1::2]):
            pred = model.latent_distance(zs[:, None], zt[None])
            total = total + self._pair_loss(pred, d).mean() / len(grids)
        for (_, _, ld), za, zb in zip(parts, zparts[::2], zparts[1::2]):
            if len(ld):
                total = total + cfg.local_weight * self._pair_loss(
                    model.latent_distance(za, zb), ld).mean()
        return total

    def _pair_loss(self, pred, true):
        true = torch.as_tensor(true, dtype=torch.float32, device=pred.device)
        return pair_loss(pred, true, self.cfg.loss, self.d_hi, self.cfg.loss_gamma)

    def train_step(self):
        """One optimisation step of the encoder (and the pool refresh that is due); returns
        the step's loss."""
        if self.d_hi is None:
            self._start()
        cfg = self.cfg
        if self._loop_t0 is None:  # the loop's first step: its refreshes' share counts from here
            self._loop_t0 = time.perf_counter()
        if self.step_ > 0 and self.step_ % cfg.refresh_every == 0 and self._may_refresh():
            t = time.perf_counter()
            self.data.refresh_pool(self.rng, cfg.source_pool, cfg.refresh_count)
            self._refresh_seconds += time.perf_counter() - t
        loss = self.loss()
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        self._clock = time.perf_counter() - self._t0
        self.scheduler.step()
        self.step_ += 1
        self.stage_step_ = self.step_
        return loss.item()

    def evaluate(self, frozen=None):
        """The held-out metrics of the model now (see :func:`evaluate_model`)."""
        if self.d_hi is None:
            self._start()
        return evaluate_model(self.model, self.data, self.d_hi, self.cfg.loss,
                              self.cfg.loss_gamma, frozen)

    def _record(self, metrics):
        self.history_.append(metrics)
        self.callback.on_evaluation(self, metrics)
        self.model.train()

    def fit_encoder(self, progress=False):
        """Stage 1: train the encoder for ``steps`` or ``time_limit`` (from where a restored
        state stopped); returns ``self``."""
        from tqdm.auto import tqdm

        cfg = self.cfg
        self.stage_ = "encoder"
        if self.d_hi is None:
            self._start()
        bar = tqdm(total=cfg.steps, initial=self.step_, desc="fit quasimetric",
                   disable=not progress)
        self.model.train()
        reserve = 0.0  # the last evaluation's seconds: the fit stops in time for its final one
        while self.step_ < cfg.steps:
            loss = self.train_step()
            bar.update(1)
            if self.step_ % 50 == 0:
                bar.set_postfix(loss=f"{loss:.3g}")
            out_of_time = _spent(self._t0, cfg.time_limit, reserve)
            if cfg.evaluate and (self.step_ % cfg.eval_every == 0 or self.step_ == cfg.steps
                                 or out_of_time):
                t_eval = time.perf_counter()
                metrics = self.evaluate()
                metrics.update(step=self.step_, seconds=time.perf_counter() - self._t0)
                self._record(metrics)
                reserve = time.perf_counter() - t_eval
                # an evaluation that leaves too little time for another ends the fit: the next
                # step's would measure the same model again (at 1M states, 100-200 s)
                out_of_time = _spent(self._t0, cfg.time_limit, reserve)
            self.callback.on_step(self, loss)
            if out_of_time:
                break
        bar.close()
        self.callback.on_stage_end(self, "encoder")
        return self

    # -- the table stage --------------------------------------------------------------------------
    def fit_table(self, progress=False):
        """Stage 2 of ``table=True``: a :class:`StateTable` of every training state (its own
        latents and IQE head, from random values), fitted to exact distances among training
        states; the encoder is not touched. Its steps count after the encoder's. Returns
        ``self``."""
        from tqdm.auto import tqdm

        cfg, data, rng, model, states = self.cfg, self.data, self.rng, self.model, self.states
        if self.d_hi is None:
            self._start()
        self.stage_, self.stage_step_ = "table", 0
        step0 = self.step_
        seconds0 = self._clock  # the encoder's training seconds
        pairs = TablePairs(data, rng, cfg.source_pool, cfg.k_local)
        table = StateTable(states[torch.as_tensor(pairs.nodes, device=states.device)].cpu(),
                           cfg.table_dim, model.config["component_size"],
                           model.config["reduction"]).to(states.device)
        with torch.no_grad():  # start the scale at the typical distance of the random latents
            i, j, d = pairs.batch(rng, 8, 256, 0)
            pred = table.latent_distance(table.latents[i], table.latents[j]).cpu().numpy()
            table.log_scale.data += _log_ratio(d, pred)
        self._table_optimizer = opt = torch.optim.Adam(table.parameters(), lr=cfg.table_lr)
        # the encoder stage's schedule (cosine to lr / 20), over the table's steps or time budget
        tcfg = dataclasses.replace(cfg, steps=cfg.table_steps, time_limit=cfg.table_time_limit,
                                   warmup=0)
        frozen = {}  # the encoder does not change in this stage: its latents and kNN metrics once
        bar = tqdm(total=cfg.table_steps, desc="fit table", disable=not progress)
        t0 = time.perf_counter()
        reserve = 0.0  # as in the encoder stage
        for step in range(1, cfg.table_steps + 1):
            for group in opt.param_groups:
                group["lr"] = cfg.table_lr * lr_factor(step - 1, tcfg, time.perf_counter() - t0)
            if step % 10 == 0 and cfg.table_refresh:
                pairs.refresh(rng, cfg.table_refresh)
            i, j, d = pairs.batch(rng, cfg.global_sources, cfg.table_dests, cfg.local_pairs)
            i = torch.as_tensor(i, device=states.device)
            j = torch.as_tensor(j, device=states.device)
            loss = self._pair_loss(table.latent_distance(table.latents[i], table.latents[j]),
                                   d).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            bar.update(1)
            self.stage_step_, self.step_ = step, step0 + step
            out_of_time = _spent(t0, cfg.table_time_limit, reserve)
            if cfg.evaluate and (step % cfg.eval_every == 0 or step == cfg.table_steps
                                 or out_of_time):
                t_eval = time.perf_counter()
                # a copy, rounded to float16 as the checkpoint keeps it; training goes on unrounded
                model.set_table(copy.deepcopy(table))
                metrics = self.evaluate(frozen)
                metrics.update(step=step0 + step, table_step=step,
                               seconds=seconds0 + time.perf_counter() - t0)
                self._record(metrics)
                reserve = time.perf_counter() - t_eval
                out_of_time = _spent(t0, cfg.table_time_limit, reserve)
            self.callback.on_step(self, loss.item())
            if out_of_time:
                break
        bar.close()
        model.set_table(table)
        self.callback.on_stage_end(self, "table")
        return self

    def fit(self, progress=False):
        """Both stages (the table only with ``table=True``); returns ``self``. The model is
        left in eval mode with ``fit_history_`` and ``fit_precision_``."""
        self.fit_encoder(progress)
        if self.cfg.table:
            self.fit_table(progress)
        self.model.eval()
        self.model.fit_history_ = self.history_
        self.model.fit_precision_ = self.precision
        return self


def _log_ratio(true, pred):
    """log(median true / median predicted) over the finite pairs: the log-scale correction
    that starts a fit at the typical target distance (0 when there is none)."""
    ok = np.isfinite(true) & (pred > 0)
    return float(np.log(np.median(true[ok]) / np.median(pred[ok]))) if ok.any() else 0.0
