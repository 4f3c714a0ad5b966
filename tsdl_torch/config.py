"""Typed config dataclasses, read from YAML and overridden from the command line.

A config is a dataclass whose fields carry their checks in ``metadata``: ``help`` (the documented
meaning, shown by ``--help``), ``low`` / ``high`` (inclusive bounds, or ``low_open`` for an open
lower bound) and ``choices``. :func:`load_config` rejects unknown keys, wrong types and values
out of range with a ``ValueError`` naming the key, the allowed values and the value given.
"""
from __future__ import annotations

import argparse
import contextlib
import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import yaml


def _f(default, help, **checks):
    return field(default=default, metadata=dict(help=help, **checks))


@dataclass
class DkNNConfig:
    """The main job: random episodes -> TSDL graph -> DkNN (TSDL and L2) -> test episodes."""

    env: str = _f("cartpole", "domain name (cartpole, catcher, acrobot, pendulum, lunarlander) "
                  "or any gymnasium id with a Discrete action space")
    n_episodes: int = _f(200, "random training episodes to collect", low=1)
    seed: int = _f(0, "seed of the training episodes (and of sparsification)", low=0)
    data: Optional[str] = _f(None, "load the training transitions from this .npz instead of "
                             "collecting them")
    epsilon: float = _f(0.25, "radius of the epsilon-neighbourhoods (Algorithm 1)", low=0,
                        low_open=True)
    weighting: str = _f("proportional", "edge weights of epsilon-edges",
                        choices=("proportional", "binary"))
    directed: bool = _f(True, "keep edges one-way (False: add each edge in both directions)")
    standardize: bool = _f(False, "divide features by their std before L2 (graph and L2-DkNN)")
    sparsify_eta: Optional[float] = _f(None, "if set, sparsify the graph with this radius "
                                       "(Algorithm 2)", low=0, low_open=True)
    k: int = _f(5, "neighbours per (state, action) in DkNN", low=1)
    gamma: float = _f(0.99, "discount factor, in [0, 1)", low=0.0, high_open=1.0)
    k_landmark: int = _f(5, "L2-nearest nodes used by the landmark extension for novel states",
                         low=1)
    tol: float = _f(1e-6, "value-iteration stopping tolerance (max-norm change)", low=0,
                    low_open=True)
    max_iter: int = _f(10_000, "value-iteration sweep cap", low=1)
    methods: list = _f(("tsdl", "l2"), "distances to fit DkNN with", choices=("tsdl", "l2"))
    test_episodes: int = _f(20, "test episodes per policy", low=1)
    test_seed: int = _f(10_000, "seed of the test episodes", low=0)
    run_root: str = _f("runs", "folder that receives runs/<env>__dknn__<seed>__<time>/")
    run_name: Optional[str] = _f(None, "run folder name (default: <env>__dknn__<seed>__<time>)")
    device: str = _f("cpu", "torch device for neural parts (the exact path runs on the CPU)")
    progress: bool = _f(True, "show progress bars")


LOSSES = ("discounted", "mse", "log")


@dataclass
class TrainConfig:
    """How a QuasimetricDistance is fitted to exact graph distances."""

    steps: int = _f(4000, "optimisation steps (the learning-rate schedule spans them, or "
                    "time_limit when that comes first)", low=1)
    time_limit: Optional[float] = _f(None, "stop after this many seconds of training", low=0,
                                     low_open=True)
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
    checkpoint_every: int = _f(500, "steps between resumable checkpoints (with a run folder)",
                               low=1)
    precision: str = _f("fp32", "the encoder's arithmetic in training steps: fp32 (default), "
                        "bf16 (autocast; the head, the loss and the weights stay float32), or "
                        "auto: bf16 where the device multiplies bf16 natively (CPUs with "
                        "AVX512-BF16 or AMX, CUDA GPUs that support it), else fp32. Distances "
                        "after training are float32 either way", choices=("auto", "bf16", "fp32"))
    threads: int = _f(0, "torch and numba threads (0: their defaults)", low=0)
    seed: int = _f(0, "seed of the splits and the pair sampling", low=0)


@dataclass
class QuasimetricJobConfig(TrainConfig):
    """The neural quasimetric job: random episodes -> exact graph -> fit the network -> runs/."""

    env: str = _f("acrobot", "domain name or gymnasium id")
    n_episodes: int = _f(100, "random training episodes to collect", low=1)
    data: Optional[str] = _f(None, "load the training transitions from this .npz")
    epsilon: float = _f(0.13, "radius of the epsilon-neighbourhoods (Algorithm 1)", low=0,
                        low_open=True)
    standardize: bool = _f(False, "standardise features before the graph's L2 distances")
    head: str = _f("iqe", "quasimetric head (iqe, mrn) or baseline (mlp, l2)",
                   choices=("iqe", "mrn", "mlp", "l2"))
    latent_dim: int = _f(256, "latent size", low=2)
    hidden: int = _f(256, "encoder hidden width", low=1)
    n_layers: int = _f(3, "encoder hidden layers", low=1)
    component_size: int = _f(8, "IQE coordinates per component", low=1)
    reduction: str = _f("maxmean", "IQE component reduction", choices=("maxmean", "sum"))
    pool: int = _f(512, "candidate pool per query for k-nearest search", low=1)
    dknn_test_episodes: int = _f(0, "after training, test DkNN with the learned distance for this "
                                 "many episodes (0: skip)", low=0)
    k: int = _f(5, "DkNN neighbours (for the DkNN test)", low=1)
    gamma: float = _f(0.99, "DkNN discount (for the DkNN test)", low=0.0, high_open=1.0)
    test_seed: int = _f(10_000, "seed of the test episodes", low=0)
    run_root: str = _f("runs", "folder that receives runs/<env>__quasimetric-<head>__<seed>__<time>/")
    run_name: Optional[str] = _f(None, "run folder name (needed with resume)")
    resume: bool = _f(False, "continue the run in run_root/run_name from its last checkpoint")
    device: str = _f("cpu", "torch device (cpu, cuda)")
    progress: bool = _f(True, "show progress bars")


def subconfig(cls, cfg):
    """The fields of ``cfg`` that belong to the dataclass ``cls``, as a ``cls``."""
    return cls(**{f.name: getattr(cfg, f.name) for f in dataclasses.fields(cls)})


def config_fields(cls):
    return {f.name: f for f in dataclasses.fields(cls)}


def _base_type(tp):
    """(type, optional) of an annotation such as ``Optional[float]`` or ``list``."""
    if isinstance(tp, str):
        tp = eval(tp, {"Optional": Optional, "list": list})  # annotations are strings here
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return args[0], True
    return (origin or tp), False


def check_value(cls, key, value):
    """Check and coerce one config value; raises ValueError naming the key."""
    fields = config_fields(cls)
    if key not in fields:
        raise ValueError(f"unknown config key {key!r} for {cls.__name__}; allowed keys: "
                         f"{sorted(fields)}")
    f = fields[key]
    tp, optional = _base_type(f.type)
    meta = f.metadata
    if value is None:
        if optional:
            return None
        raise ValueError(f"config key {key!r} must be a {tp.__name__}; got None")
    if tp is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if tp is float and isinstance(value, str):
        # YAML 1.1 (PyYAML) reads 1e-6 and 2E3, without a dot, as strings: take them as numbers
        with contextlib.suppress(ValueError):
            value = float(value.strip())
    if tp is list and isinstance(value, (str, tuple)):
        value = [value] if isinstance(value, str) else list(value)
    if not isinstance(value, tp) or (tp is int and isinstance(value, bool)):
        raise ValueError(f"config key {key!r} must be of type {tp.__name__}"
                         f"{' or null' if optional else ''}; got {value!r} "
                         f"({type(value).__name__})")
    choices = meta.get("choices")
    items = value if tp is list else [value]
    if choices is not None:
        for v in items:
            if v not in choices:
                raise ValueError(f"config key {key!r} must be {'a list of ' if tp is list else ''}"
                                 f"one of {list(choices)}; got {value!r}")
    if tp is list and not value:
        raise ValueError(f"config key {key!r} must not be empty")
    if tp is float and not math.isfinite(value):  # nan passes every comparison below
        raise ValueError(f"config key {key!r} must be a finite number; got {value!r}")
    if tp in (int, float):
        lo, hi = meta.get("low"), meta.get("high")
        if lo is not None and (value < lo or (meta.get("low_open") and value == lo)):
            raise ValueError(f"config key {key!r} must be {'>' if meta.get('low_open') else '>='} "
                             f"{lo}; got {value!r}")
        if hi is not None and value > hi:
            raise ValueError(f"config key {key!r} must be <= {hi}; got {value!r}")
        if "high_open" in meta and value >= meta["high_open"]:
            raise ValueError(f"config key {key!r} must be < {meta['high_open']}; got {value!r}")
    return value


def make_config(cls, values):
    """Build ``cls`` from a dict, checking every key and value."""
    if not isinstance(values, dict):
        raise ValueError(f"a {cls.__name__} must be a mapping of keys to values; got "
                         f"{type(values).__name__}")
    checked = {k: check_value(cls, k, v) for k, v in values.items()}
    cfg = cls(**checked)
    for name, f in config_fields(cls).items():  # defaults go through the same coercion
        if name not in checked:
            setattr(cfg, name, check_value(cls, name, getattr(cfg, name)))
    return cfg


def load_config(cls, path=None, overrides=()):
    """Read a YAML file (optional) and apply ``key=value`` overrides (YAML-parsed values)."""
    values = {}
    if path is not None:
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"config file {str(path)!r} does not exist")
        try:
            values = yaml.safe_load(path.read_text()) or {}
        except yaml.YAMLError as exc:
            raise ValueError(f"config file {str(path)!r} is not valid YAML: {exc}") from exc
        if not isinstance(values, dict):
            raise ValueError(f"config file {str(path)!r} must hold a mapping of keys to values")
    for item in overrides:
        key, sep, raw = item.partition("=")
        if not sep:
            raise ValueError(f"override {item!r} must have the form key=value")
        values[key.strip()] = yaml.safe_load(raw) if raw.strip() else None
    return make_config(cls, values)


def config_dict(cfg):
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(cfg).items()}


def parse_args(cls, argv=None, description=None):
    """CLI for a config dataclass: ``--config FILE``, ``--key value`` and ``key=value`` overrides."""
    p = argparse.ArgumentParser(description=description or cls.__doc__)
    p.add_argument("--config", help="YAML file with config keys")
    for name, f in config_fields(cls).items():
        default = f.default if f.default is not dataclasses.MISSING else None
        text = f.metadata.get("help", "")
        if "default" not in text:  # a help that explains its default keeps its own words
            text = f"{text} (default: {default!r})"
        # argparse's default stays None: only the keys given on the command line override.
        p.add_argument(f"--{name.replace('_', '-')}", dest=name, default=None, help=text)
    p.add_argument("overrides", nargs="*", metavar="key=value", help="more overrides")
    ns = p.parse_args(argv)
    overrides = [f"{k}={v}" for k, v in vars(ns).items()
                 if k not in ("config", "overrides") and v is not None]
    try:
        return load_config(cls, ns.config, overrides + list(ns.overrides))
    except ValueError as exc:
        p.error(str(exc))
