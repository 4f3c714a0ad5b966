"""tsdl_torch: Transition Space Distance Learning.

Directed transition-count distances from a batch of trajectories (exact, through a graph; or
amortised, through a neural quasimetric), and the discounted k-nearest-neighbour (DkNN) policy
that uses them.
"""
from . import envs  # registers the tsdl/ domains with gymnasium
from .data import Transitions, collect
from .distances import Distance, EpisodeBound, GraphDistance, L2Distance, NeighborIndex
from .dknn import DkNN
from .evaluation import evaluate
from .graph import TSDLGraph, sparsify
from .quasimetric import QuasimetricDistance, load

__version__ = "0.1.0"

__all__ = ["Transitions", "collect", "TSDLGraph", "sparsify", "Distance", "NeighborIndex",
           "GraphDistance", "L2Distance", "EpisodeBound", "QuasimetricDistance", "load", "DkNN",
           "evaluate", "envs", "__version__"]
