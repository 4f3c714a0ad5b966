"""The config machinery: typed dataclasses, read from YAML and overridden from the command line.

A config is a dataclass whose fields carry their checks in ``metadata``: ``help`` (the documented
meaning, shown by ``--help``), ``low`` / ``high`` (inclusive bounds, or ``low_open`` for an open
lower bound) and ``choices``. :func:`load_config` rejects unknown keys, wrong types and values
out of range with a ``ValueError`` naming the key, the allowed values and the value given.

A default that the library already has (a constructor's parameter) is read from it with
:func:`default_of`, so that it is written in one place. The job configs live with the jobs
(``tsdl_torch.jobs.config``), the training options with the trainer
(``tsdl_torch.quasimetric.TrainConfig``).
"""
from __future__ import annotations

import argparse
import contextlib
import dataclasses
import inspect
import math
import types
import typing
import warnings
from dataclasses import field
from pathlib import Path
from typing import Optional

import yaml


def _f(default, help, **checks):
    return field(default=default, metadata=dict(help=help, **checks))


def default_of(func, name):
    """The default of parameter ``name`` of ``func`` (a function, method or class): a config
    field that mirrors a library parameter takes its default from here."""
    param = inspect.signature(func).parameters.get(name)
    if param is None or param.default is inspect.Parameter.empty:
        raise ValueError(f"{getattr(func, '__qualname__', func)} has no parameter {name!r} with "
                         f"a default")
    return param.default


# old name -> (module, name): kept for one release, with a DeprecationWarning
_MOVED = {"DkNNConfig": ("tsdl_torch.jobs.config", "DkNNConfig"),
          "QuasimetricJobConfig": ("tsdl_torch.jobs.config", "QuasimetricJobConfig"),
          "TrainConfig": ("tsdl_torch.quasimetric.trainer", "TrainConfig"),
          "LOSSES": ("tsdl_torch.quasimetric.losses", "LOSSES")}


def __getattr__(name):
    if name in _MOVED:
        import importlib
        module, attr = _MOVED[name]
        warnings.warn(f"tsdl_torch.config.{name} is deprecated: use {module}.{attr}",
                      DeprecationWarning, stacklevel=2)
        return getattr(importlib.import_module(module), attr)
    raise AttributeError(f"module 'tsdl_torch.config' has no attribute {name!r}")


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
        # keys of another job that reads the same file (a maze config's goal-policy keys): the
        # file may hold them, an override may not
        for key in cls.__dict__.get("shared_file_keys", ()):
            values.pop(key, None)
    base = dict(values)
    for item in overrides:
        key, sep, raw = item.partition("=")
        if not sep:
            raise ValueError(f"override {item!r} must have the form key=value")
        values[key.strip()] = yaml.safe_load(raw) if raw.strip() else None
    cfg = make_config(cls, values)
    if values != base:  # what the overrides changed from the file (or the defaults)
        ref = make_config(cls, base)
        cfg._changed = {k: getattr(cfg, k) for k in values
                        if getattr(cfg, k) != getattr(ref, k)}
    return cfg


def changed(cfg):
    """The keys of ``cfg`` that command-line overrides changed from its file (or the
    defaults), with their values: what makes a run a variant of the config's own."""
    return dict(getattr(cfg, "_changed", {}))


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
