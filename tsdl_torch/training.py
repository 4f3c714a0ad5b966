"""The main job as a library call: data -> graph -> distances -> DkNN -> test episodes."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .config import DkNNConfig, QuasimetricJobConfig, TrainConfig, config_dict, subconfig
from .data import Transitions, collect
from .distances import GraphDistance, L2Distance
from .dknn import DkNN
from .envs import DOMAINS
from .evaluation import evaluate
from .graph import TSDLGraph, sparsify
from .runlog import Run


def resolve_env(name):
    """A domain short name (``cartpole``) or a gymnasium id -> (short name, env id)."""
    if name in DOMAINS:
        return name, DOMAINS[name]
    return name.replace("/", "-"), name


def load_data(cfg, env_id, run):
    """The training transitions: ``cfg.data``, the run folder's copy, or a fresh collection."""
    t0 = time.perf_counter()
    saved = run.dir / "transitions.npz"
    if cfg.data:
        tr = Transitions.load(cfg.data)
    elif saved.exists() and getattr(cfg, "resume", False):
        tr = Transitions.load(saved)
    else:
        tr = collect(env_id, cfg.n_episodes, cfg.seed, progress=cfg.progress)
        tr.save(saved)
    run.metrics["data"] = dict(transitions=len(tr), episodes=tr.n_episodes,
                               seconds=time.perf_counter() - t0)
    run.scalar("data/transitions", len(tr))
    return tr


def run_dknn(cfg: DkNNConfig):
    """Run the main job for ``cfg`` and return its metrics (also written to the run folder)."""
    env_name, env_id = resolve_env(cfg.env)
    run = Run(cfg, env_name, "dknn")
    m = run.metrics
    m["run_dir"] = str(run.dir)

    tr = load_data(cfg, env_id, run)

    methods = {}
    if "tsdl" in cfg.methods:
        t0 = time.perf_counter()
        graph = TSDLGraph.build(tr, cfg.epsilon, weighting=cfg.weighting, directed=cfg.directed,
                                standardize=cfg.standardize)
        m["graph"] = dict(nodes=graph.n_nodes, edges=graph.n_edges)
        if cfg.sparsify_eta is not None:
            graph, _ = sparsify(graph, cfg.sparsify_eta, seed=cfg.seed)
            m["graph"].update(sparsified_nodes=graph.n_nodes, sparsified_edges=graph.n_edges)
        m["graph"]["seconds"] = time.perf_counter() - t0
        for key, v in m["graph"].items():
            run.scalar(f"graph/{key}", v)
        methods["tsdl"] = GraphDistance(graph, k_landmark=cfg.k_landmark, progress=cfg.progress)
    if "l2" in cfg.methods:
        methods["l2"] = L2Distance.standardized(tr) if cfg.standardize else L2Distance()

    hparam_metrics = {}
    for name, dist in methods.items():
        t0 = time.perf_counter()
        model = DkNN(dist, tr, k=cfg.k, gamma=cfg.gamma, tol=cfg.tol, max_iter=cfg.max_iter)
        model.fit(progress=cfg.progress)
        fit_s = time.perf_counter() - t0
        for it, res in enumerate(model.residuals_):
            run.scalar(f"{name}/value_iteration_residual", res, it)
        res = evaluate(model, env_id, cfg.test_episodes, cfg.test_seed, progress=cfg.progress)
        m[name] = dict(fit_seconds=fit_s, value_iterations=model.n_iter_,
                       converged=model.converged_, final_residual=model.residuals_[-1],
                       **model.table_stats_, **res)
        for key in ("mean", "std", "max", "min", "seconds_per_episode"):
            run.scalar(f"test/{name}_{key}", res[key])
        for i, ret in enumerate(res["returns"]):
            run.scalar(f"test/{name}_return", ret, i)
        run.scalar(f"time/{name}_fit_seconds", fit_s)
        hparam_metrics[f"hparam/{name}_mean_return"] = res["mean"]
    run.finish(hparam_metrics)
    return m


def run_quasimetric(cfg: QuasimetricJobConfig):
    """Fit the neural quasimetric to the exact graph distances; write ``runs/<name>/``.

    The run folder gets ``model.pt`` (best on validation), ``checkpoint.pt`` (resumable),
    ``metrics.json``, ``config.yaml`` and TensorBoard events. With ``resume`` the run in
    ``run_root/run_name`` continues from its checkpoint.
    """
    import torch

    from .checkpoint import load_checkpoint
    from .quasimetric import QuasimetricDistance
    from .quasimetric.plots import distance_field_figure

    env_name, env_id = resolve_env(cfg.env)
    purge = None
    if cfg.resume:
        if not cfg.run_name:
            raise ValueError("resume=true needs run_name: the run folder to continue")
        ckpt = Path(cfg.run_root) / cfg.run_name / "checkpoint.pt"
        purge = load_checkpoint(ckpt, "QuasimetricTraining")["step"] + 1 if ckpt.exists() else None
    if cfg.device.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"device={cfg.device!r} was asked for but no CUDA GPU is available")
    torch.manual_seed(cfg.seed)
    run = Run(cfg, env_name, f"quasimetric-{cfg.head}", purge_step=purge)
    m = run.metrics
    m["run_dir"] = str(run.dir)
    tr = load_data(cfg, env_id, run)
    t0 = time.perf_counter()
    graph = TSDLGraph.build(tr, cfg.epsilon, standardize=cfg.standardize)
    gd = GraphDistance(graph)
    m["graph"] = dict(nodes=graph.n_nodes, edges=graph.n_edges, seconds=time.perf_counter() - t0)
    model = QuasimetricDistance(tr.state_dim, head=cfg.head, latent_dim=cfg.latent_dim,
                                hidden=cfg.hidden, n_layers=cfg.n_layers,
                                component_size=cfg.component_size, reduction=cfg.reduction,
                                pool=cfg.pool).to(cfg.device)
    t0 = time.perf_counter()
    history = model.fit(gd, tr, cfg=subconfig(TrainConfig, cfg), writer=run.writer,
                        run_dir=run.dir, resume=cfg.resume, progress=cfg.progress,
                        job_config=config_dict(cfg)).fit_history_
    m["fit_seconds"] = time.perf_counter() - t0
    m["history"] = history
    best = QuasimetricDistance.load(run.dir / "model.pt", device=cfg.device)
    m["best"] = best.checkpoint_extra_
    m["checkpoint_bytes"] = (run.dir / "model.pt").stat().st_size
    step = history[-1]["step"] if history else 0
    data = model.pair_data_
    sp = data.splits["pairs"]
    pred = best.state_set(graph.states_).pairs(sp["src"], sp["dst"])
    fin = np.isfinite(sp["d"])
    run.writer.add_histogram("pairs/predicted", pred[fin], step)
    run.writer.add_histogram("pairs/true", sp["d"][fin], step)
    run.writer.add_histogram("pairs/predicted_over_true", pred[fin & (sp["d"] > 0)] /
                             sp["d"][fin & (sp["d"] > 0)], step)
    run.writer.add_figure("distance_field", distance_field_figure(best, gd, int(data.val_src[0])),
                          step)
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
