"""tsdl_torch: Transition Space Distance Learning.

Directed transition-count distances from a batch of trajectories (exact, through a graph; or
amortised, through a neural quasimetric), and the discounted k-nearest-neighbour (DkNN) policy
that uses them.

* data: :class:`Transitions`, :func:`collect`
* the graph: :class:`TSDLGraph` (Algorithm 1), :func:`sparsify` (Algorithm 2), on
  :class:`NeighborSearch` (a KD-tree in low dimension, faiss beyond: ``tsdl_torch.neighbors``)
* distances, one interface: :class:`Distance`, :class:`GraphDistance`, :class:`L2Distance`,
  :class:`QuasimetricDistance` (``tsdl_torch.quasimetric``); :class:`WaypointDistance` chains
  any of them through short hops between waypoints
* the policy: :class:`DkNN`, :func:`evaluate`
* goals: :class:`GoalReacher` (acting toward a goal with any distance), :func:`evaluate_goals`
* files: every fitted object has ``save(path)``; :func:`load` returns what a file holds
"""
import warnings as _warnings

from . import envs  # registers the tsdl/ domains with gymnasium
from ._threads import set_threads
from ._version import __version__
from .checkpoint import load
from .data import Transitions, collect
from .distances import Distance, GraphDistance, L2Distance, NeighborIndex
from .dknn import DkNN
from .evaluation import evaluate
from .goals import GoalReacher, evaluate_goals
from .graph import TSDLGraph, sparsify
from .neighbors import NeighborSearch
from .policy import GoalPolicy
from .quasimetric import QuasimetricDistance
from .waypoints import WaypointDistance

__all__ = ["Transitions", "collect", "TSDLGraph", "sparsify", "NeighborSearch", "Distance",
           "NeighborIndex",
           "GraphDistance", "L2Distance", "QuasimetricDistance", "WaypointDistance", "load", "DkNN", "evaluate",
           "GoalReacher", "GoalPolicy", "evaluate_goals",
           "set_threads", "envs", "__version__"]

# old name -> (module, name): kept for one release, with a DeprecationWarning
_MOVED = {"EpisodeBound": ("tsdl_torch.distances", "EpisodeBound")}


def __getattr__(name):
    if name in _MOVED:
        import importlib
        module, attr = _MOVED[name]
        _warnings.warn(f"tsdl_torch.{name} is deprecated (experimental, off the top level): "
                       f"use {module}.{attr}", DeprecationWarning, stacklevel=2)
        return getattr(importlib.import_module(module), attr)
    raise AttributeError(f"module 'tsdl_torch' has no attribute {name!r}")
