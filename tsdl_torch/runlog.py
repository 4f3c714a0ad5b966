"""Deprecated: run folders moved to :mod:`tsdl_torch.jobs.runlog` (kept for one release)."""
import warnings

from .jobs.runlog import Run  # noqa: F401

warnings.warn("tsdl_torch.runlog is deprecated: use tsdl_torch.jobs.runlog", DeprecationWarning,
              stacklevel=2)
