"""The main job as a library call: data -> graph -> distances -> DkNN -> test episodes."""
from __future__ import annotations

import time
from pathlib import Path

from .config import DkNNConfig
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


def run_dknn(cfg: DkNNConfig):
    """Run the main job for ``cfg`` and return its metrics (also written to the run folder)."""
    env_name, env_id = resolve_env(cfg.env)
    run = Run(cfg, env_name, "dknn")
    m = run.metrics
    m["run_dir"] = str(run.dir)

    t0 = time.perf_counter()
    if cfg.data:
        tr = Transitions.load(cfg.data)
    else:
        tr = collect(env_id, cfg.n_episodes, cfg.seed, progress=cfg.progress)
        tr.save(run.dir / "transitions.npz")
    m["data"] = dict(transitions=len(tr), episodes=tr.n_episodes, seconds=time.perf_counter() - t0)
    run.scalar("data/transitions", len(tr))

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
        scale = None
        if cfg.standardize:
            import numpy as np
            from .graph import _feature_scale
            scale = _feature_scale(np.concatenate([tr.observations, tr.next_observations]))
        methods["l2"] = L2Distance(scale=scale)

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
