"""The neural quasimetric: exact TSDL distances amortised into an asymmetric network."""
from .fit import TrainConfig, evaluate_model, fit
from .heads import HEADS, IQE, MRN, Head, L2Head, MLPHead
from .model import QuasimetricDistance, StateTable, load

__all__ = ["QuasimetricDistance", "StateTable", "load", "fit", "TrainConfig", "evaluate_model", "Head", "IQE",
           "MRN", "MLPHead", "L2Head", "HEADS"]
