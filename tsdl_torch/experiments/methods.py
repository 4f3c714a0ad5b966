"""The methods registry: a method turns one cell into a result row.

A *cell* is one training run and its test: (domain, method, n_episodes, seed, params). Its
result row holds the test returns (``mean``, ``std``, ``max``, ``min``, ``returns``), the
interaction it used for training (``train_env_steps``, ``train_episodes``) and method-specific
extras (graph size, timings, ...).

Adding a DkNN method is one function and one registration line; the shared part (collect the
random episodes, build the TSDL graph when the method asks for it, fit DkNN, test the policy) is
:func:`run_dknn`::

    @register_distance("tsdl_neural", defaults=dict(GRAPH_PARAMS, epochs=100), needs_graph=True)
    def neural(transitions, graph, params):          # -> a tsdl_torch Distance
        return QuasimetricDistance(...).fit(GraphDistance(graph, params["k_landmark"]))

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

from ..data import collect
from ..distances import GraphDistance, L2Distance
from ..dknn import DkNN
from ..envs import DOMAINS
from ..evaluation import evaluate
from ..graph import WEIGHTINGS, TSDLGraph, _feature_scale, sparsify

#: The thesis's epsilon per domain (chapter 6; the same values as configs/<domain>.yaml).
THESIS_EPSILON = dict(cartpole=0.25, catcher=0.19, acrobot=0.13, pendulum=0.06, lunarlander=0.05)

#: Parameters of every DkNN method.
DKNN_PARAMS = dict(k=5, gamma=0.99, standardize=False, tol=1e-6, max_iter=10_000)
#: Parameters of DkNN on a TSDL graph (Algorithm 1, optionally Algorithm 2). ``epsilon=None``
#: means the thesis's epsilon of the domain.
GRAPH_PARAMS = dict(DKNN_PARAMS, epsilon=None, weighting="proportional", directed=True,
                    sparsify_eta=None, k_landmark=5)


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
    """Decorator: register a DkNN method from ``fn(transitions, graph, params) -> Distance``.

    ``graph`` is the (sparsified, if ``sparsify_eta`` is set) TSDL graph built from the cell's
    episodes when ``needs_graph``, else ``None``; ``defaults`` must then include GRAPH_PARAMS.
    """
    missing = sorted(set(GRAPH_PARAMS if needs_graph else DKNN_PARAMS) - set(defaults))
    if missing:
        raise ValueError(f"defaults of method {name!r} lack the DkNN parameters {missing}")
    choices = dict(choices or {})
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


class TimedPolicy:
    """Wraps a policy to time each test episode's decisions (``evaluate`` reports only the mean).

    An episode's time runs from its first decision to the end of its last one, so it includes the
    environment steps between them.
    """

    def __init__(self, act):
        self._act = act
        self.calls = []  # (start, end) per decision

    def __call__(self, obs):
        t0 = time.perf_counter()
        a = self._act(obs)
        self.calls.append((t0, time.perf_counter()))
        return a

    def episode_seconds(self, steps):
        out, i = [], 0
        for n in steps:
            out.append(self.calls[i + n - 1][1] - self.calls[i][0])
            i += n
        return out


def run_test_episodes(act, cell, log):
    """Run the cell's test episodes with ``act`` (obs -> action) and log them."""
    timed = TimedPolicy(act)
    t0 = time.perf_counter()
    res = evaluate(timed, cell.env_id, cell.test_episodes, cell.test_seed)
    res["test_seconds"] = time.perf_counter() - t0
    res["test_episode_seconds"] = timed.episode_seconds(res["steps"])
    for i, ret in enumerate(res["returns"]):
        log.scalar("test/return", ret, i)
    for key in ("mean", "std", "max", "min", "seconds_per_episode"):
        log.scalar(f"test/{key}", res[key])
    return res


# -- DkNN methods -----------------------------------------------------------------------------
class _TimedDkNN(DkNN):
    """DkNN that also times its neighbour tables (the "learn the distance" part of Table 6.1)."""

    def _build_tables(self):
        t0 = time.perf_counter()
        super()._build_tables()
        self.tables_seconds_ = time.perf_counter() - t0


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
    dist = build(tr, graph, p)
    out["distance_seconds"] = time.perf_counter() - t
    t = time.perf_counter()
    model = _TimedDkNN(dist, tr, k=p["k"], gamma=p["gamma"], tol=p["tol"], max_iter=p["max_iter"])
    with warnings.catch_warnings():  # the counts are recorded in the row instead
        warnings.simplefilter("ignore", RuntimeWarning)
        model.fit()
    out.update(fit_seconds=time.perf_counter() - t, tables_seconds=model.tables_seconds_,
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
    return dict(res, **out, train_env_steps=len(tr), train_episodes=tr.n_episodes)


@register_distance("tsdl", GRAPH_PARAMS, needs_graph=True)
def tsdl_distance(transitions, graph, params):
    """Exact TSDL distance: shortest paths in the TSDL graph (landmark extension off it)."""
    return GraphDistance(graph, k_landmark=params["k_landmark"])


@register_distance("l2", DKNN_PARAMS)
def l2_distance(transitions, graph, params):
    """Ambient L2 distance (features divided by their std when ``standardize``)."""
    if not params["standardize"]:
        return L2Distance()
    return L2Distance(scale=_feature_scale(np.concatenate([transitions.observations,
                                                           transitions.next_observations])))
