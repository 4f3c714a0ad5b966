"""Deprecated: the jobs moved to :mod:`tsdl_torch.jobs` (kept for one release)."""
import warnings

from .jobs.dknn import load_data, resolve_env, run_dknn  # noqa: F401
from .jobs.quasimetric import run_quasimetric  # noqa: F401

warnings.warn("tsdl_torch.training is deprecated: use tsdl_torch.jobs", DeprecationWarning,
              stacklevel=2)
