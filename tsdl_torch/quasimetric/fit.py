"""Fitting a QuasimetricDistance to exact TSDL distances, and its held-out metrics."""
from __future__ import annotations

import copy
import dataclasses
import math
import time
from pathlib import Path

import numpy as np
import torch
from scipy.stats import spearmanr

from ..checkpoint import load_checkpoint, save_checkpoint
from ..config import TrainConfig, make_config
from ..distances import GraphDistance
from .targets import PairData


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


# how the steps are computed, not what they compute: a resumed run may change them
_EXECUTION = ("threads", "precision")


def pair_loss(pred, true, cfg, d_hi):
    """Per-pair loss; ``d_hi`` is the largest finite distance (the hinge for unreachable pairs)."""
    finite = torch.isfinite(true)
    if cfg.loss == "discounted":
        g = cfg.loss_gamma
        return (g ** pred - torch.where(finite, g ** torch.where(finite, true, 0.0), 0.0)) ** 2
    t = torch.where(finite, true, 0.0)
    if cfg.loss == "mse":
        err = (pred - t) ** 2
        hinge = torch.relu(d_hi - pred) ** 2
    else:
        err = (torch.log1p(pred) - torch.log1p(t)) ** 2
        hinge = torch.relu(math.log1p(d_hi) - torch.log1p(pred)) ** 2
    return torch.where(finite, err, hinge)


def fit(model, graph_distance, transitions=None, cfg=None, *, writer=None, run_dir=None,
        resume=False, progress=True, job_config=None, **options):
    """Train ``model`` to regress the exact distances of ``graph_distance``.

    ``cfg`` is a :class:`TrainConfig` (or give its fields as keyword options). ``transitions``
    (the batch the graph was built from) gives the episodes of the held-out trajectory split
    and the actions of the k-nearest recall. With ``run_dir``, ``model.pt`` keeps the best model
    on the validation loss and ``checkpoint.pt`` a resumable state every ``checkpoint_every``
    steps; ``resume=True`` continues from it with the same optimiser state and data order.
    ``writer`` (a TensorBoard SummaryWriter) receives the losses, the metrics and the learning
    rate. ``job_config`` (the resolved config of the job that called) is stored in the checkpoints.
    Resuming with a training config that differs from the checkpoint's raises ``ValueError``.
    Returns the history: a list of evaluation dicts.
    """
    if not isinstance(graph_distance, GraphDistance):
        raise ValueError(f"graph_distance must be a GraphDistance; got {type(graph_distance).__name__}")
    if graph_distance.dim != model.dim:
        raise ValueError(f"the graph's states have {graph_distance.dim} features but the model "
                         f"expects state_dim={model.dim}")
    if cfg is None:
        cfg = make_config(TrainConfig, options)
    elif options:
        cfg = make_config(TrainConfig, {**dataclasses.asdict(cfg), **options})
    precision = resolve_precision(cfg.precision, model.device)
    model.set_table(None)  # a refit starts from the encoder alone
    if cfg.threads:  # torch's threads and the IQE kernels' (numba) alike
        import numba
        torch.set_num_threads(cfg.threads)
        numba.set_num_threads(min(cfg.threads, numba.config.NUMBA_NUM_THREADS))
    device = model.device
    rng = np.random.default_rng(cfg.seed)
    data = PairData(graph_distance, transitions, rng, holdout=cfg.holdout if cfg.evaluate else 0.0,
                    k_local=cfg.k_local, evaluate=cfg.evaluate,
                    eval_sources=cfg.eval_sources, eval_dests=cfg.eval_dests, eval_k=cfg.eval_k,
                    n_candidates=cfg.n_candidates, reverse=cfg.reverse_pairs)
    states = torch.as_tensor(graph_distance.graph.states_, dtype=torch.float32, device=device)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    clock = [0.0]  # training seconds so far, read by the schedule
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: lr_factor(s, cfg, clock[0]))
    ckpt = Path(run_dir) / "checkpoint.pt" if run_dir is not None else None
    history, best, start = [], math.inf, 0

    if resume and ckpt is not None and ckpt.exists():
        state = load_checkpoint(ckpt, "QuasimetricTraining", map_location=device)
        # a key added since the checkpoint was written counts as its default
        saved = {k: v for k, v in {**dataclasses.asdict(TrainConfig()), **state["config"]}.items()
                 if k not in _EXECUTION}
        now = {k: v for k, v in dataclasses.asdict(cfg).items() if k not in _EXECUTION}
        changed = sorted(k for k in set(saved) | set(now) if saved.get(k) != now.get(k))
        if changed:  # a resumed run must be the run that was killed
            raise ValueError(f"cannot resume from {str(ckpt)!r}: the training config differs in "
                             f"{changed} (checkpoint: {[saved.get(k) for k in changed]}, now: "
                             f"{[now.get(k) for k in changed]})")
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        rng.bit_generator.state = state["rng"]
        data.pool_src = np.asarray(state["pool_src"])
        data.pool_rows = data.rows_for(data.pool_src)
        data.pool_cand = data.candidates_for(data.pool_src)
        if cfg.reverse_pairs:
            data.pool_dst = np.asarray(state["pool_dst"])
            data.pool_cols = data.cols_for(data.pool_dst)
        history, best, start = state["history"], state["best"], state["step"]
        d_hi = state["d_hi"]
    else:
        model.set_normalization(graph_distance.graph.states_[data.train_nodes])
        data.refresh_pool(rng, cfg.source_pool)
        _init_scale(model, data, rng, states, cfg)
        d_hi = hinge_level(data)

    from tqdm.auto import tqdm
    bar = tqdm(total=cfg.steps, initial=start, desc="fit quasimetric", disable=not progress)
    t0 = time.perf_counter()
    step = start
    model.train()
    while step < cfg.steps:
        if step > 0 and step % cfg.refresh_every == 0:
            data.refresh_pool(rng, cfg.source_pool, cfg.refresh_count)
        loss = _step(model, data, rng, states, cfg, d_hi, device, precision)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        clock[0] = time.perf_counter() - t0
        sched.step()
        step += 1
        bar.update(1)
        if writer is not None and step % 10 == 0:
            writer.add_scalar("loss/train", loss.item(), step)
            writer.add_scalar("lr", opt.param_groups[0]["lr"], step)
        if step % 50 == 0:
            bar.set_postfix(loss=f"{loss.item():.3g}")
        out_of_time = cfg.time_limit is not None and time.perf_counter() - t0 > cfg.time_limit
        if cfg.evaluate and (step % cfg.eval_every == 0 or step == cfg.steps or out_of_time):
            metrics = evaluate_model(model, data, cfg, d_hi)
            metrics.update(step=step, seconds=time.perf_counter() - t0)
            history.append(metrics)
            _log_metrics(writer, metrics)
            if run_dir is not None and metrics["loss/val"] < best:
                best = metrics["loss/val"]
                model.save(Path(run_dir) / "model.pt",
                           extra=dict(step=step, metrics=metrics, job_config=job_config or {}))
            model.train()
        if ckpt is not None and (step % cfg.checkpoint_every == 0 or step == cfg.steps
                                 or out_of_time):
            if writer is not None:  # events up to the checkpoint must survive a kill
                writer.flush()
            save_checkpoint(ckpt, "QuasimetricTraining", dict(
                model=model.state_dict(), optimizer=opt.state_dict(),
                scheduler=sched.state_dict(), rng=rng.bit_generator.state,
                pool_src=data.pool_src.tolist(),
                pool_dst=data.pool_dst.tolist() if cfg.reverse_pairs else [],
                history=history, best=best, step=step,
                d_hi=d_hi, config=dataclasses.asdict(cfg), job_config=job_config or {}))
        if out_of_time:
            break
    bar.close()
    if cfg.table:
        history += _fit_table(model, data, rng, states, cfg, d_hi, step, clock[0], writer,
                              progress)
        if run_dir is not None:  # the model with its table; the encoder fit's best is replaced
            last = history[-1] if history else {}
            model.save(Path(run_dir) / "model.pt",
                       extra=dict(step=last.get("step", step), metrics=last,
                                  job_config=job_config or {}))
    model.eval()
    model.fit_history_ = history
    model.fit_precision_ = precision
    model.pair_data_ = data
    return history


def _fit_table(model, data, rng, states, cfg, d_hi, step0, seconds0, writer, progress):
    """Second stage of ``table=True``: a :class:`StateTable` of every training state (its own
    latents and IQE head, from random values), fitted to exact distances among training states.
    The encoder is not touched: pairs involving any other state stay the encoder's.

    Returns the evaluation history of the stage, its steps counted after the encoder's and its
    seconds after the encoder's."""
    from tqdm.auto import tqdm

    from .model import StateTable
    from .targets import TablePairs

    pairs = TablePairs(data, rng, cfg.source_pool, cfg.k_local)
    table = StateTable(states[torch.as_tensor(pairs.nodes, device=states.device)].cpu(),
                       cfg.table_dim, model.config["component_size"],
                       model.config["reduction"]).to(states.device)
    with torch.no_grad():  # start the scale at the typical distance of the random latents
        i, j, d = pairs.batch(rng, 8, 256, 0)
        pred = table.latent_distance(table.latents[i], table.latents[j]).cpu().numpy()
        table.log_scale.data += _log_ratio(d, pred)
    opt = torch.optim.Adam(table.parameters(), lr=cfg.table_lr)
    # the encoder stage's schedule (cosine to lr / 20), over the table's steps or time budget
    tcfg = dataclasses.replace(cfg, steps=cfg.table_steps, time_limit=cfg.table_time_limit,
                               warmup=0)
    history = []
    frozen = {}  # the encoder does not change in this stage: its latents and kNN metrics once
    bar = tqdm(total=cfg.table_steps, desc="fit table", disable=not progress)
    t0 = time.perf_counter()
    for step in range(1, cfg.table_steps + 1):
        for group in opt.param_groups:
            group["lr"] = cfg.table_lr * lr_factor(step - 1, tcfg, time.perf_counter() - t0)
        if step % 10 == 0 and cfg.table_refresh:
            pairs.refresh(rng, cfg.table_refresh)
        i, j, d = pairs.batch(rng, cfg.global_sources, cfg.table_dests, cfg.local_pairs)
        i, j = torch.as_tensor(i, device=states.device), torch.as_tensor(j, device=states.device)
        loss = pair_loss(table.latent_distance(table.latents[i], table.latents[j]),
                         torch.as_tensor(d, dtype=torch.float32, device=states.device),
                         cfg, d_hi).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        bar.update(1)
        if writer is not None and step % 10 == 0:
            writer.add_scalar("loss/train", loss.item(), step0 + step)
            writer.add_scalar("lr", opt.param_groups[0]["lr"], step0 + step)
        out_of_time = (cfg.table_time_limit is not None
                       and time.perf_counter() - t0 > cfg.table_time_limit)
        if cfg.evaluate and (step % cfg.eval_every == 0 or step == cfg.table_steps or out_of_time):
            # a copy, rounded to float16 as the checkpoint keeps it; training goes on unrounded
            model.set_table(copy.deepcopy(table))
            metrics = evaluate_model(model, data, cfg, d_hi, frozen)
            metrics.update(step=step0 + step, table_step=step,
                           seconds=seconds0 + time.perf_counter() - t0)
            history.append(metrics)
            _log_metrics(writer, metrics)
            model.train()
        if out_of_time:
            break
    bar.close()
    model.set_table(table)
    return history


def hinge_level(data):
    """The hinge level for unreachable pairs: the largest finite distance among the pool rows
    and the local pairs of ``data`` (a :class:`PairData` with its pool filled)."""
    rows = data.pool_rows[np.isfinite(data.pool_rows)]
    local = data.local_d[np.isfinite(data.local_d)]
    return float(max(rows.max() if len(rows) else -np.inf, local.max() if len(local) else 1.0))


def _log_metrics(writer, metrics):
    if writer is not None:
        for key, v in metrics.items():
            if key != "step":
                writer.add_scalar(key if "/" in key else f"eval/{key}", v, metrics["step"])


def _init_scale(model, data, rng, states, cfg):
    """Start the output scale at the typical target distance, so early steps are not wasted."""
    s, t, d = data.global_batch(rng, 8, 256)
    with torch.no_grad():
        pred = model(states[s][:, None], states[t][None]).cpu().numpy().ravel()
    model.log_scale.data += _log_ratio(d.ravel(), pred)


def _log_ratio(true, pred):
    """log(median true / median predicted) over the finite pairs: the log-scale correction
    that starts a fit at the typical target distance (0 when there is none)."""
    ok = np.isfinite(true) & (pred > 0)
    return float(np.log(np.median(true[ok]) / np.median(pred[ok]))) if ok.any() else 0.0


def _step(model, data, rng, states, cfg, d_hi, device, precision):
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
    # bf16 matrix products make the encoder 2.4x faster on a CPU with AVX512-BF16; the latents
    # go back to float32 before the head, whose interval sums need the mantissa
    with torch.autocast(torch.device(device).type, dtype=torch.bfloat16,
                        enabled=precision == "bf16"):
        z = model.encode(states[torch.as_tensor(nodes, device=device)])
    z = z.float()
    z = z[torch.as_tensor(inv, device=device)].split([len(a) for a in index_sets])
    zgrid, zparts = z[:2 * len(grids)], z[2 * len(grids):]
    loss = 0.0
    # the global (and reverse) pairs are sources x destinations grids
    for (_, _, d), zs, zt in zip(grids, zgrid[::2], zgrid[1::2]):
        pred = model.latent_distance(zs[:, None], zt[None])
        loss = loss + pair_loss(pred, torch.as_tensor(d, dtype=torch.float32, device=device),
                                cfg, d_hi).mean() / len(grids)
    for (_, _, ld), za, zb in zip(parts, zparts[::2], zparts[1::2]):
        if len(ld):
            loss = loss + cfg.local_weight * pair_loss(
                model.latent_distance(za, zb), torch.as_tensor(ld, dtype=torch.float32,
                                                               device=device), cfg, d_hi).mean()
    return loss


def median_rel_error(pred, true):
    """Median of |pred - true| / true over the pairs with a finite, positive true distance."""
    pos = np.isfinite(true) & (true > 0)
    return float(np.median(np.abs(pred[pos] - true[pos]) / true[pos])) if pos.any() else np.nan


@torch.no_grad()
def evaluate_model(model, data, cfg, d_hi, frozen=None):
    """Held-out metrics on both splits (prefixes ``pairs/`` and ``trajectories/``).

    ``frozen``: a dict kept across the evaluations of a stage that trains only the table. The
    encoder's latents and its k-nearest recalls (search never uses the table) are computed at
    the first call and read back from it at the others."""
    model.eval()
    frozen = {} if frozen is None else frozen
    # pairs of table states through the table
    ss = model.state_set(data.gd.graph.states_, frozen.get("Z"))
    frozen["Z"] = ss.Z
    out = {}
    for name, sp in data.splits.items():
        pred = ss.pairs(sp["src"], sp["dst"])
        true = sp["d"]
        loss = pair_loss(torch.as_tensor(pred), torch.as_tensor(true), cfg, d_hi).mean().item()
        fin = np.isfinite(true)
        out[f"{name}/loss"] = loss
        out[f"{name}/mae"] = float(np.abs(pred[fin] - true[fin]).mean()) if fin.any() else np.nan
        out[f"{name}/median_rel_error"] = median_rel_error(pred, true)
        out[f"{name}/spearman"] = float(spearmanr(pred[fin], true[fin]).statistic)
        out[f"{name}/unreachable"] = int((~fin).sum())
        if (~fin).any():
            out[f"{name}/unreachable_above_max"] = float((pred[~fin] > d_hi).mean())
    out["loss/val"] = out["pairs/loss"]
    # the same error on rows the fit trains on (random destinations): near the held-out error
    # the fit is underfitting, far below it overfitting its sources
    rng = np.random.default_rng(0)
    r = rng.integers(len(data.pool_src), size=min(64, len(data.pool_src)))
    c = rng.integers(len(data.train_nodes), size=min(256, len(data.train_nodes)))
    out["seen/median_rel_error"] = median_rel_error(
        ss.pairwise(data.pool_src[r], data.train_nodes[c]),
        data.pool_rows[np.ix_(r, c)].astype(np.float64))
    if "knn" not in frozen:
        frozen["knn"] = _knn_metrics(model, ss, data, r)
    out.update(frozen["knn"])
    # triangle inequality on random triples, asymmetry error among the validation sources
    x, y, z = (rng.integers(len(ss.Z), size=2000) for _ in range(3))
    dxy, dyz, dxz = (ss.pairs(a, b) for a, b in ((x, y), (y, z), (x, z)))
    out["triangle_violations"] = float((dxz > dxy + dyz + 1e-4 * (1 + dxz)).mean())
    src, vv = data.asym
    P = ss.pairwise(src, src)
    both = np.isfinite(vv) & np.isfinite(vv.T)
    np.fill_diagonal(both, False)
    if both.any():
        err = (P - P.T)[both] - (vv[both] - vv.T[both])
        out["asymmetry_error"] = float(np.abs(err).mean())
    return {k: float(v) for k, v in out.items()}  # plain floats: checkpoints load weights_only


def _knn_metrics(model, ss, data, r):
    """The k-nearest recalls of both splits, and of the pool sources ``r`` (whose near pairs
    the fit trains on)."""
    out = {}
    for name in data.splits:
        out[f"{name}/knn_recall"], out[f"{name}/knn_recall_exhaustive"] = _knn_recall(
            model, ss, data, data.knn_queries[name][0], data.knn_truth[name])
    rows = np.full((len(r), data.n), np.inf)
    rows[:, data.train_nodes] = data.pool_rows[r]
    out["seen/knn_recall_exhaustive"] = _knn_recall(
        model, ss, data, data.pool_src[r], data.true_knn(data.pool_src[r], rows, data.knn_k),
        pooled=False)[1]
    return out


def topk_hits(true_order, finite, found):
    """How many of each row's finite true neighbours (``true_order[finite]``) are among the
    ids ``found`` of that row, summed over rows: ``(hits, true neighbours)``."""
    hit = (true_order[:, :, None] == found[:, None, :]).any(-1) & finite
    return int(hit.sum()), int(finite.sum())


def _knn_recall(model, ss, data, src, truth, pooled=True):
    """Recall of the true k nearest training samples (per action) of the states ``src``:
    (through the pool search, exhaustive over all samples); ``truth`` from ``true_knn``. Both
    are the k-nearest index's, which searches with the encoder even where a table is set."""
    states = data.gd.graph.states_
    k = data.knn_k
    hits = np.zeros(2)
    total = 0
    for nodes, true_order, finite in truth:
        kk = min(k, len(nodes))
        exhaustive = np.argsort(model.latent_pairwise(ss.Z[src], ss.Z[nodes]), axis=1,
                                kind="stable")[:, :kk]
        pool = (model.index(states[nodes], search="pool").query(states[src], kk)[1] if pooled
                else exhaustive)
        (hp, n), (he, _) = (topk_hits(true_order, finite, f) for f in (pool, exhaustive))
        hits += [hp, he]
        total += n
    return tuple(hits / total) if total else (float("nan"), float("nan"))
