"""The main job: data -> graph -> distances -> DkNN -> test episodes -> run folder."""
from __future__ import annotations

import time

from ..data import Transitions, collect
from ..distances import GraphDistance, L2Distance
from ..dknn import DkNN
from ..envs import DOMAINS
from ..evaluation import evaluate
from ..graph import TSDLGraph, sparsify
from .config import DkNNConfig, epsilon_for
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
    """Run the main job for ``cfg`` and return its metrics (also written to the run folder).

    The run folder gets ``config.yaml``, ``metrics.json``, ``transitions.npz``, TensorBoard
    events and one fitted policy per method, ``policy_<method>.pt`` (``tsdl_torch.load``
    returns the DkNN, ready to ``act``).
    """
    env_name, env_id = resolve_env(cfg.env)
    epsilon = epsilon_for(cfg) if "tsdl" in cfg.methods else None
    run = Run(cfg, env_name, "dknn")
    m = run.metrics
    m["run_dir"] = str(run.dir)

    tr = load_data(cfg, env_id, run)

    methods = {}
    if "tsdl" in cfg.methods:
        t0 = time.perf_counter()
        graph = TSDLGraph.build(tr, epsilon, weighting=cfg.weighting, directed=cfg.directed,
                                standardize=cfg.standardize)
        m["graph"] = dict(nodes=graph.n_nodes, edges=graph.n_edges, epsilon=epsilon)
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
        model = DkNN(dist, tr, k=cfg.k, gamma=cfg.gamma, tol=cfg.tol, max_iter=cfg.max_iter,
                     aggregation=cfg.aggregation)
        model.fit(progress=cfg.progress)
        fit_s = time.perf_counter() - t0
        policy = run.dir / f"policy_{name}.pt"
        model.save(policy)
        for it, res in enumerate(model.residuals_):
            run.scalar(f"{name}/value_iteration_residual", res, it)
        res = evaluate(model, env_id, cfg.test_episodes, cfg.test_seed, progress=cfg.progress)
        m[name] = dict(fit_seconds=fit_s, value_iterations=model.n_iter_,
                       converged=model.converged_, final_residual=model.residuals_[-1],
                       policy=str(policy), **model.table_stats_, **res)
        for key in ("mean", "std", "max", "min", "seconds_per_episode"):
            run.scalar(f"test/{name}_{key}", res[key])
        for i, ret in enumerate(res["returns"]):
            run.scalar(f"test/{name}_return", ret, i)
        run.scalar(f"time/{name}_fit_seconds", fit_s)
        hparam_metrics[f"hparam/{name}_mean_return"] = res["mean"]
    run.finish(hparam_metrics)
    return m
