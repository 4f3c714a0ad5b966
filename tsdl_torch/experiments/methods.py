"""The methods registry: a method turns one cell into a result row.

A *cell* is one training run and its test: (domain, method, n_episodes, seed, params). Its
result row holds the test returns (``mean``, ``std``, ``max``, ``min``, ``returns``), the
interaction it used for training (``train_env_steps``, ``train_episodes``) and method-specific
extras (graph size, timings, ...).

Adding a DkNN method is one function and one registration line; the shared part (collect the
random episodes, build the TSDL graph when the method asks for it, fit DkNN, test the policy) is
:func:`run_dknn`::

    @register_distance("tsdl_neural", defaults=dict(GRAPH_PARAMS, steps=100), needs_graph=True)
    def neural(transitions, graph, params, seed):    # -> a tsdl_torch Distance
        return QuasimetricDistance(...).fit(GraphDistance(graph, params["k_landmark"]))

``seed`` is the cell's seed: a method that draws random numbers of its own seeds them with it.

A method that is not DkNN (PPO, TRPO) registers a whole cell function with
``register_method(name, defaults)(fn)``, ``fn(cell, log) -> dict``.

Every method declares all of its parameters with their defaults; a cell's params are resolved
against them (unknown names and wrong types raise ``ValueError`` naming the parameter), so the
cell id, the CSV and the TensorBoard hyperparameter table always see every parameter.
"""
from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from ..config import default_of
from ..data import Transitions, collect
from ..distances import GraphDistance, L2Distance
from ..dknn import AGGREGATIONS, DkNN
from ..envs import DOMAINS, THESIS_EPSILON
from ..evaluation import evaluate
from ..graph import WEIGHTINGS, TSDLGraph, sparsify
from ..quasimetric import QuasimetricDistance, TrainConfig

#: Parameters of every DkNN method. ``aggregation``: "mean" is eq. 3.1 (the thesis's method),
#: "normalized" a variant (DkNN's docstring). ``reward_offset`` is added to every training reward
#: before DkNN is fitted (0: the thesis's method). A constant offset leaves the optimal policy
#: alone only where no episode terminates (Pendulum): where one can, it changes the value of
#: ending an episode against going on (a positive offset rewards surviving), so it is a variant
#: for such domains only; cells record ``terminated_transitions`` to show which case applied.
#: The defaults are the library's (DkNN's, TSDLGraph.build's and GraphDistance's parameters).
DKNN_PARAMS = dict({key: default_of(DkNN, key) for key in ("k", "gamma")},
                   standardize=default_of(TSDLGraph.build, "standardize"),
                   **{key: default_of(DkNN, key) for key in ("tol", "max_iter", "aggregation")},
                   reward_offset=0.0)
#: Parameters of DkNN on a TSDL graph (Algorithm 1, optionally Algorithm 2). ``epsilon=None``
#: means the thesis's epsilon of the domain.
GRAPH_PARAMS = dict(DKNN_PARAMS, epsilon=None,
                    **{key: default_of(TSDLGraph.build, key) for key in ("weighting", "directed")},
                    sparsify_eta=None, k_landmark=default_of(GraphDistance, "k_landmark"))


@dataclass
class Method:
    """A registered method: ``run(cell, log) -> dict`` and the defaults of all its parameters."""

    name: str
    run: Callable
    defaults: dict
    choices: dict = field(default_factory=dict)
    doc: str = ""

    def resolve(self, params=None, domain=None):
        """Every parameter of the method: the defaults updated with ``params``, checked."""
        params = dict(params or {})
        unknown = sorted(set(params) - set(self.defaults))
        if unknown:
            raise ValueError(f"unknown parameter(s) {unknown} for method {self.name!r}; allowed: "
                             f"{sorted(self.defaults)}")
        out = dict(self.defaults, **params)
        for key, value in out.items():
            default = self.defaults[key]
            if default is not None and value is not None and not _same_kind(default, value):
                raise ValueError(f"parameter {key!r} of method {self.name!r} must be of type "
                                 f"{type(default).__name__}; got {value!r}")
            if isinstance(value, float):
                out[key] = float(value)
            if key in self.choices and value not in self.choices[key]:
                raise ValueError(f"parameter {key!r} of method {self.name!r} must be one of "
                                 f"{list(self.choices[key])}; got {value!r}")
        if "epsilon" in out and out["epsilon"] is None:
            if domain not in THESIS_EPSILON:
                raise ValueError(f"parameter 'epsilon' of method {self.name!r} has no default for "
                                 f"domain {domain!r}; give it (domains with one: "
                                 f"{sorted(THESIS_EPSILON)})")
            out["epsilon"] = THESIS_EPSILON[domain]
        return out


def _same_kind(default, value):
    if isinstance(default, bool) or isinstance(value, bool):
        return isinstance(default, bool) and isinstance(value, bool)
    if isinstance(default, float):
        return isinstance(value, (int, float))
    return isinstance(value, type(default))


#: name -> Method. Filled by ``register_method`` / ``register_distance`` below and in rl.py.
METHODS: dict[str, Method] = {}


def register_method(name, defaults, choices=None):
    """Decorator: register ``fn(cell, log) -> dict`` as method ``name``."""
    def deco(fn):
        METHODS[name] = Method(name, fn, dict(defaults), dict(choices or {}),
                               getattr(fn, "func", fn).__doc__ or "")
        return fn
    return deco


def register_distance(name, defaults, needs_graph=False, choices=None):
    """Decorator: register a DkNN method from ``fn(transitions, graph, params, seed) ->
    Distance``.

    ``graph`` is the (sparsified, if ``sparsify_eta`` is set) TSDL graph built from the cell's
    episodes when ``needs_graph``, else ``None``; ``defaults`` must then include GRAPH_PARAMS.
    """
    missing = sorted(set(GRAPH_PARAMS if needs_graph else DKNN_PARAMS) - set(defaults))
    if missing:
        raise ValueError(f"defaults of method {name!r} lack the DkNN parameters {missing}")
    choices = dict(choices or {})
    choices.setdefault("aggregation", AGGREGATIONS)
    if needs_graph:
        choices.setdefault("weighting", WEIGHTINGS)

    def deco(fn):
        run = functools.partial(run_dknn, build=fn, needs_graph=needs_graph)
        METHODS[name] = Method(name, run, dict(defaults), choices, fn.__doc__ or "")
        return fn
    return deco


def get_method(name):
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}; registered: {sorted(METHODS)}")
    return METHODS[name]


# -- cells ------------------------------------------------------------------------------------
@dataclass
class Cell:
    """One training run and its test. ``params`` are resolved (every parameter of the method)."""

    domain: str
    method: str
    n_episodes: int
    seed: int
    params: dict
    test_episodes: int
    test_seed: int

    @property
    def env_id(self):
        return DOMAINS.get(self.domain, self.domain)

    @property
    def id(self):
        """Deterministic: the same (domain, method, n, seed, params, test) give the same id."""
        key = json.dumps(dataclasses.asdict(self), sort_keys=True, default=str)
        digest = hashlib.sha1(key.encode()).hexdigest()[:10]
        return f"{self.method}-n{self.n_episodes}-s{self.seed}-{digest}"


class CellLog:
    """TensorBoard events of one cell (``runs/<domain>/<cell_id>/``); a no-op without a folder."""

    def __init__(self, folder: Optional[Path]):
        self.dir = None if folder is None else Path(folder)
        self.writer = None
        if self.dir is not None:
            import shutil
            shutil.rmtree(self.dir, ignore_errors=True)  # events of a killed earlier try
            self.dir.mkdir(parents=True, exist_ok=True)
            from torch.utils.tensorboard import SummaryWriter
            self.writer = SummaryWriter(log_dir=str(self.dir))

    def scalar(self, tag, value, step=0):
        if self.writer is not None and value is not None and np.isfinite(value):
            self.writer.add_scalar(tag, float(value), step)

    def abort(self):
        if self.writer is not None:
            self.writer.close()

    def close(self, cell, row):
        if self.writer is None:
            return
        hp = dict(method=cell.method, n_episodes=cell.n_episodes, seed=cell.seed)
        hp.update({k: (v if isinstance(v, (int, float, str, bool)) else str(v))
                   for k, v in cell.params.items()})
        self.writer.add_hparams(hp, {"hparam/mean_return": row["mean"],
                                     "hparam/max_return": row["max"]}, run_name=".")
        self.writer.close()


def run_test_episodes(act, cell, log):
    """Run the cell's test episodes with ``act`` (obs -> action) and log them."""
    t0 = time.perf_counter()
    res = evaluate(act, cell.env_id, cell.test_episodes, cell.test_seed)
    res["test_seconds"] = time.perf_counter() - t0
    res["test_episode_seconds"] = res.pop("episode_seconds")
    for i, ret in enumerate(res["returns"]):
        log.scalar("test/return", ret, i)
    for key in ("mean", "std", "max", "min", "seconds_per_episode"):
        log.scalar(f"test/{key}", res[key])
    return res


# -- DkNN methods -----------------------------------------------------------------------------
def run_dknn(cell, log, *, build, needs_graph):
    """Random episodes -> [TSDL graph] -> ``build(transitions, graph, params)`` -> DkNN -> test."""
    p = cell.params
    out = {}
    t0 = time.perf_counter()
    tr = collect(cell.env_id, cell.n_episodes, cell.seed)
    out["collect_seconds"] = time.perf_counter() - t0
    graph = None
    if needs_graph:
        t = time.perf_counter()
        graph = TSDLGraph.build(tr, p["epsilon"], weighting=p["weighting"],
                                directed=p["directed"], standardize=p["standardize"])
        out.update(graph_nodes=graph.n_nodes, graph_edges=graph.n_edges)
        if p["sparsify_eta"] is not None:
            graph, _ = sparsify(graph, p["sparsify_eta"], seed=cell.seed)
        out.update(states=graph.n_nodes, edges=graph.n_edges,
                   graph_seconds=time.perf_counter() - t)
    t = time.perf_counter()
    dist = build(tr, graph, p, cell.seed)
    out["distance_seconds"] = time.perf_counter() - t
    t = time.perf_counter()
    model = DkNN(dist, _offset_rewards(tr, p["reward_offset"]), k=p["k"], gamma=p["gamma"],
                 tol=p["tol"], max_iter=p["max_iter"], aggregation=p["aggregation"])
    with warnings.catch_warnings():  # the counts are recorded in the row instead
        warnings.simplefilter("ignore", RuntimeWarning)
        model.fit()
    out.update(fit_seconds=time.perf_counter() - t, tables_seconds=model.timings_["tables"],
               value_iterations=model.n_iter_, converged=model.converged_,
               dknn_states=len(model.states_), **model.table_stats_)
    out.setdefault("states", len(model.states_))
    # Table 6.1's "time to learn the distance": graph (and sparsification), distance, tables.
    out["learn_seconds"] = (out.get("graph_seconds", 0.0) + out["distance_seconds"]
                            + out["tables_seconds"])
    out["train_seconds"] = time.perf_counter() - t0
    for it, res in enumerate(model.residuals_):
        log.scalar("dknn/value_iteration_residual", res, it)
    for key in ("graph_nodes", "graph_edges", "states", "learn_seconds", "fit_seconds"):
        if key in out:
            log.scalar(f"train/{key}", out[key])
    res = run_test_episodes(model.act, cell, log)
    log.scalar("train/env_steps", len(tr))
    return dict(res, **out, train_env_steps=len(tr), train_episodes=tr.n_episodes,
                terminated_transitions=int(tr.terminated.sum()))


def _offset_rewards(tr, offset):
    """``tr`` with ``offset`` added to every reward (the same batch when it is 0); the graph and
    the distance are built from the batch as collected, only DkNN sees the shifted rewards."""
    if offset == 0.0:
        return tr
    return Transitions(tr.observations, tr.actions, tr.rewards + offset, tr.next_observations,
                       tr.terminated, tr.truncated, n_actions=tr.n_actions, episodes=tr.episodes)


@register_distance("tsdl", GRAPH_PARAMS, needs_graph=True)
def tsdl_distance(transitions, graph, params, seed):
    """Exact TSDL distance: shortest paths in the TSDL graph (landmark extension off it)."""
    return GraphDistance(graph, k_landmark=params["k_landmark"])


@register_distance("l2", DKNN_PARAMS)
def l2_distance(transitions, graph, params, seed):
    """Ambient L2 distance (features divided by their std when ``standardize``)."""
    return L2Distance.standardized(transitions) if params["standardize"] else L2Distance()


#: Parameters of the neural quasimetric fitted to the cell's exact TSDL graph: the model's and
#: the trainer's defaults, the fit's budget included (``fit_steps`` and ``fit_seconds`` are
#: TrainConfig's ``steps`` and ``time_limit``; a profile may shorten it with ``fit_seconds``).
NEURAL_PARAMS = dict(GRAPH_PARAMS,
                     **{key: default_of(QuasimetricDistance, key)
                        for key in ("head", "latent_dim", "hidden", "n_layers")},
                     loss=TrainConfig().loss, fit_steps=TrainConfig().steps,
                     fit_seconds=TrainConfig().time_limit,
                     pool=default_of(QuasimetricDistance, "pool"))


@register_distance("tsdl_neural", NEURAL_PARAMS, needs_graph=True,
                   choices=dict(head=("iqe", "mrn", "mlp", "l2"),
                                loss=("discounted", "mse", "log")))
def neural_distance(transitions, graph, params, seed):
    """Neural TSDL distance: a QuasimetricDistance fitted to the exact graph distances (no
    held-out evaluation inside a cell); DkNN then uses only the network, not the graph. The
    cell's seed draws the initial weights and the training pairs."""
    import torch

    with torch.random.fork_rng(devices=[]):  # the caller's torch generator is left as it was
        torch.manual_seed(seed)
        model = QuasimetricDistance(transitions.state_dim, head=params["head"],
                                    latent_dim=params["latent_dim"], hidden=params["hidden"],
                                    n_layers=params["n_layers"], pool=params["pool"])
    model.fit(GraphDistance(graph, k_landmark=params["k_landmark"]), transitions,
              steps=params["fit_steps"], time_limit=params["fit_seconds"], loss=params["loss"],
              evaluate=False, progress=False, warmup=min(200, params["fit_steps"] // 5),
              seed=seed)
    return model
