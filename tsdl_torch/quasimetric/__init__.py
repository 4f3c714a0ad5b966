"""The neural quasimetric: exact TSDL distances amortised into an asymmetric network.

* :class:`QuasimetricDistance` (``model``): an encoder and a quasimetric head behind the one
  distance interface; ``fit`` trains it on a ``GraphDistance``, ``save`` / ``tsdl_torch.load``.
* heads (``heads``): :class:`IQE` and :class:`MRN` (quasimetrics by construction), and the
  baselines :class:`MLPHead` and :class:`L2Head`.
* :class:`StateTable` (``table``): a free latent per training state, an option of the fit.
* the fit (``trainer``): :class:`TrainConfig`, :class:`Trainer`, :class:`FitCallback`; its
  targets (``targets``), losses (``losses``) and held-out metrics (``metrics``).
* k-nearest search in latent space (``search``).
"""
import warnings

from .heads import HEADS, IQE, MRN, Head, L2Head, MLPHead
from .losses import LOSSES, hinge_level, pair_loss
from .metrics import evaluate_model, knn_recall, median_rel_error, topk_hits
from .model import QuasimetricDistance, StateSet
from .search import LatentIndex
from .table import StateTable
from .trainer import FitCallback, Trainer, TrainConfig, train_config

__all__ = ["QuasimetricDistance", "StateSet", "StateTable", "LatentIndex", "load", "Trainer",
           "TrainConfig", "train_config", "FitCallback", "evaluate_model", "knn_recall", "median_rel_error",
           "topk_hits", "pair_loss", "hinge_level", "LOSSES", "Head", "IQE", "MRN", "MLPHead",
           "L2Head", "HEADS"]


def load(path, device=None):
    """Load a :class:`QuasimetricDistance` saved by ``save`` (CPU when no GPU is present)."""
    return QuasimetricDistance.load(path, device=device)


def fit(model, graph_distance, transitions=None, cfg=None, **options):
    """Deprecated: use ``model.fit(graph_distance, transitions, **options)`` (it returns the
    model) or :class:`Trainer`. Returns the evaluation history, as it did."""
    warnings.warn("tsdl_torch.quasimetric.fit is deprecated: call model.fit(...), which returns "
                  "the model, or use tsdl_torch.quasimetric.Trainer", DeprecationWarning,
                  stacklevel=2)
    progress = options.pop("progress", True)
    return Trainer(model, graph_distance, transitions, cfg, **options).fit(progress).history_
