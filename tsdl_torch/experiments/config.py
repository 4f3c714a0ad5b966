"""Config dataclasses of the experiment jobs (the sweep and Table 6.1).

Fields carry their meaning and checks as in :mod:`tsdl_torch.config`; :func:`check` adds the
checks that the generic loader cannot express (list elements, per-method parameters) and is
called by :func:`~tsdl_torch.experiments.run_sweep` and :func:`~tsdl_torch.experiments.run_table61`
before any cell runs.
"""
from __future__ import annotations

import numbers
from dataclasses import dataclass
from typing import Optional

from ..config import _f
from ..envs import DOMAINS

BACKENDS = ("process", "ray", "serial")


@dataclass
class RunnerConfig:
    """How cells run and where their results go (shared by both jobs)."""

    backend: str = _f("process", "where cells run: a local process pool, Ray, or in this "
                      "process (serial, for debugging)", choices=BACKENDS)
    n_workers: Optional[int] = _f(None, "parallel cells (default: os.cpu_count()); each uses "
                                  "one thread", low=1)
    ray_address: Optional[str] = _f(None, "address of a running Ray cluster for backend=ray "
                                    "(default: start a local instance)")
    results_root: str = _f("results", "folder that receives <domain>/cells/, runs.csv, plots")
    run_root: str = _f("runs", "folder that receives TensorBoard events, <domain>/<cell_id>/")
    tensorboard: bool = _f(True, "write TensorBoard events for every cell")
    resume: bool = _f(True, "skip cells whose result file exists (false: run them again)")
    progress: bool = _f(True, "show the sweep's progress bar")


@dataclass
class ExperimentConfig(RunnerConfig):
    """The experiments of chapter 6: methods x training episodes x seeds (x parameter grids)."""

    domain: str = _f("cartpole", "domain to sweep, or 'all'", choices=tuple(DOMAINS) + ("all",))
    profile: str = _f("full", "sizes, seeds, test episodes and grids (tiny: the tests'; quick: "
                      "every domain in ~16 min on 2 cores; full: all in ~2.5 h; --estimate "
                      "prints the estimate)", choices=("tiny", "quick", "full"))
    methods: Optional[list] = _f(None, "series to run (tsdl, tsdl_undirected, tsdl_binary, "
                                 "tsdl_binary_undirected, l2, ppo, trpo, ppo_zoo, trpo_zoo, "
                                 "tsdl_neural, tsdl_normalized, l2_normalized, tsdl_offset or "
                                 "any registered method; default: the profile's)")
    add_methods: Optional[list] = _f(None, "series to run in addition to those of 'methods' or "
                                     "of the profile, e.g. [ppo_zoo, trpo_zoo]")
    sizes: Optional[list] = _f(None, "training episodes per cell (default: the profile's)")
    n_seeds: Optional[int] = _f(None, "seeds per (method, size) (default: the profile's)", low=1)
    first_seed: int = _f(0, "seeds are first_seed .. first_seed + n_seeds - 1", low=0)
    test_episodes: Optional[int] = _f(None, "test episodes per cell (default: the profile's)",
                                      low=1)
    test_seed: int = _f(10_000, "seed of the test episodes (the same for every cell)", low=0)
    epsilon_factors: Optional[list] = _f(None, "epsilon grid of graph methods, as multiples of "
                                         "the thesis's epsilon (default: the profile's)")
    ks: Optional[list] = _f(None, "k grid of DkNN methods (default: the profile's)")
    k_size: Optional[int] = _f(None, "training episodes at which k is chosen, at the best "
                               "setting of the middle k there, and then used at every size "
                               "(default: the profile's, 100 in the full one; 0: k is swept at "
                               "every size like epsilon)", low=0)
    method_params: Optional[dict] = _f(None, "per series, parameter -> value or list of values "
                                       "(a list is swept), e.g. {ppo: {hparams: {n_steps: 64}}, "
                                       "tsdl: {k: [3, 5, 10]}}")
    plots: bool = _f(True, "write the figures after the sweep")


@dataclass
class Table61Config(RunnerConfig):
    """Table 6.1: learning time, run time per test episode, states; unsparsified vs sparsified."""

    domain: str = _f("acrobot", "domain", choices=tuple(DOMAINS))
    n_episodes: int = _f(100, "random training episodes", low=1)
    n_seeds: int = _f(3, "training sets (seeds first_seed ..)", low=1)
    first_seed: int = _f(0, "first seed", low=0)
    epsilon: Optional[float] = _f(None, "epsilon of the graph (default: the thesis's for the "
                                  "domain)", low=0, low_open=True)
    k: int = _f(5, "DkNN neighbours", low=1)
    eta: float = _f(0.06, "sparsification radius (the thesis's 0.06)", low=0, low_open=True)
    test_episodes: int = _f(100, "test episodes per policy (the thesis's 100)", low=1)
    test_seed: int = _f(10_000, "seed of the test episodes", low=0)


@dataclass
class ReportConfig:
    """docs/results.md from results/<domain>/runs.csv and results/acrobot/table61.csv."""

    results_root: str = _f("results", "folder with <domain>/runs.csv and acrobot/table61.csv")
    output: str = _f("docs/results.md", "markdown file to write (figures are linked relative "
                     "to it)")
    notes: Optional[str] = _f("docs/results_notes.yaml", "YAML mapping claim id -> note for "
                              "the 'what was tried / likely reason' column (a missing file "
                              "leaves the column empty)")
    previous: Optional[str] = _f("docs/results_previous.yaml", "YAML with 'label' and "
                                 "'verdicts' (claim id -> verdict) of an earlier report: a "
                                 "column shows where the verdicts changed (a missing file: no "
                                 "column)")


def check_list(cfg, key, kind, low, low_open=False):
    """Elements of an optional list field: numbers of ``kind`` above ``low``."""
    values = getattr(cfg, key)
    if values is None:
        return None
    for v in values:
        if isinstance(v, bool) or not isinstance(v, kind) or v < low or (low_open and v == low):
            what = "integers" if kind is numbers.Integral else "numbers"
            raise ValueError(f"config key {key!r} must be a list of {what} "
                             f"{'>' if low_open else '>='} {low}; got {values!r}")
    return [int(v) if kind is numbers.Integral else float(v) for v in values]


def check(cfg):
    """Checks :func:`tsdl_torch.config.make_config` cannot do; raises ValueError naming the key."""
    if isinstance(cfg, ExperimentConfig):
        cfg.sizes = check_list(cfg, "sizes", numbers.Integral, 1)
        cfg.ks = check_list(cfg, "ks", numbers.Integral, 1)
        cfg.epsilon_factors = check_list(cfg, "epsilon_factors", numbers.Real, 0, low_open=True)
        from .profiles import series
        for key in ("methods", "add_methods"):
            for label in getattr(cfg, key) or ():
                if not isinstance(label, str):
                    raise ValueError(f"config key {key!r} must be a list of names; got "
                                     f"{getattr(cfg, key)!r}")
                series(label, key)
        for label, params in (cfg.method_params or {}).items():
            if not isinstance(params, dict):
                raise ValueError(f"config key 'method_params' must map each series to a mapping "
                                 f"of parameters; got {label!r}: {params!r}")
    if isinstance(cfg, ReportConfig):
        return cfg
    if cfg.backend != "ray" and cfg.ray_address is not None:
        raise ValueError(f"config key 'ray_address' needs backend='ray'; got backend="
                         f"{cfg.backend!r}")
    return cfg
