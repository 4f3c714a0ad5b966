"""The job layer: what the ``train/`` scripts run.

A job reads one config dataclass (:mod:`.config`), writes a run folder
``runs/<env>__<method>__<seed>__<time>/`` with the resolved config, TensorBoard events and
``metrics.json`` (:mod:`.runlog`), and saves what it fitted there. The library below it writes
no files on its own: the quasimetric job checkpoints through the trainer's callback.

* :func:`run_dknn` (:mod:`.dknn`): data -> graph -> DkNN (exact and L2) -> test episodes.
* :func:`run_quasimetric` (:mod:`.quasimetric`): data -> graph -> neural quasimetric, resumable.
"""
from .config import DkNNConfig, QuasimetricJobConfig
from .dknn import run_dknn
from .quasimetric import RunCallback, fit_in_run, run_quasimetric
from .runlog import Run

__all__ = ["DkNNConfig", "QuasimetricJobConfig", "run_dknn", "run_quasimetric", "fit_in_run",
           "RunCallback", "Run"]
