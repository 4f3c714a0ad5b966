"""The experiments of chapter 6: sweeps over (method, training episodes, seed, parameters).

* :mod:`.methods`: the registry (a method turns a :class:`Cell` into a result row), the DkNN
  methods ``tsdl`` and ``l2``; :mod:`.rl`: ``ppo`` and ``trpo`` with an episode budget.
* :mod:`.profiles`: the series (lines of the figures) and the tiny / quick / full profiles.
* :mod:`.sweep`: planning, resumable per-cell results, runs.csv with the chosen settings.
* :mod:`.backends`: serial, a local process pool, Ray. :mod:`.plots`: the figures.
* :mod:`.table61`: Table 6.1 (unsparsified vs sparsified exact distance).
* :mod:`.report`: docs/results.md, with the claims of chapter 6 and their computed verdicts.
* :mod:`.cost`: the estimated cost of a sweep, from measured cell costs.

``python -m train.experiments --domain cartpole --quick`` runs a sweep from the command line.
"""
from .config import ExperimentConfig, ReportConfig, Table61Config
from .methods import (DKNN_PARAMS, GRAPH_PARAMS, METHODS, THESIS_EPSILON, Cell, CellLog, Method,
                      get_method, register_distance, register_method)
from .profiles import PROFILES, SERIES, Override, Profile, Series
from .report import CLAIMS, write_report
from .rl import PermuteActions, action_permutation, hyperparameters
from .sweep import ResultStore, plan, run_sweep
from .table61 import run_table61

__all__ = ["ExperimentConfig", "Table61Config", "ReportConfig", "Cell", "CellLog", "Method",
           "METHODS", "DKNN_PARAMS", "GRAPH_PARAMS", "THESIS_EPSILON", "register_method",
           "register_distance", "get_method", "Override", "Profile", "PROFILES", "Series",
           "SERIES", "PermuteActions", "EpisodeBudget", "action_permutation", "hyperparameters",
           "ResultStore", "plan", "run_sweep", "run_table61", "CLAIMS", "write_report"]


def __getattr__(name):  # EpisodeBudget needs Stable-Baselines3: imported on first use
    if name == "EpisodeBudget":
        from .sb3 import EpisodeBudget
        return EpisodeBudget
    raise AttributeError(f"module 'tsdl_torch.experiments' has no attribute {name!r}")
