"""Argument checks shared by every module.

Errors follow scikit-learn's style: they name the parameter, the allowed range and the value
received, and they are raised before any work starts.
"""
from __future__ import annotations

import numbers

import numpy as np


def check_scalar(value, name, kind=numbers.Real, *, low=None, high=None,
                 low_inclusive=True, high_inclusive=True):
    """Validate a scalar parameter; return it unchanged.

    ``kind`` is ``numbers.Real`` or ``numbers.Integral``. Booleans are rejected for both, since
    ``True`` passing as ``k=1`` hides a bug.
    """
    if isinstance(value, bool) or not isinstance(value, kind) or (
            kind is numbers.Real and not np.isfinite(value)):
        what = "an integer" if kind is numbers.Integral else "a finite real number"
        raise ValueError(f"{name} must be {what}; got {value!r}")
    if low is not None and (value < low or (value == low and not low_inclusive)):
        raise ValueError(f"{name} must be {'>=' if low_inclusive else '>'} {low}; got {value!r}")
    if high is not None and (value > high or (value == high and not high_inclusive)):
        raise ValueError(f"{name} must be {'<=' if high_inclusive else '<'} {high}; got {value!r}")
    return value


def check_choice(value, name, choices):
    if value not in choices:
        raise ValueError(f"{name} must be one of {sorted(choices)}; got {value!r}")
    return value


def check_states(X, name, dim=None):
    """Return ``X`` as a C-contiguous float64 ``(n, d)`` array with finite entries.

    A single state of shape ``(d,)`` is not accepted here; callers that allow it reshape first.
    """
    try:
        arr = np.asarray(X)
    except Exception as exc:  # ragged lists and the like
        raise ValueError(f"{name} must be an array of shape (n, d); got {type(X).__name__}") from exc
    if arr.dtype == object or not (np.issubdtype(arr.dtype, np.number) or arr.dtype == bool):
        raise ValueError(f"{name} must be numeric; got dtype {arr.dtype}")
    if arr.dtype.kind in "cmM":  # complex parts would be dropped, times are not states
        raise ValueError(f"{name} must be real numbers; got dtype {arr.dtype}")
    if arr.ndim != 2:
        raise ValueError(f"{name} must have shape (n, d); got shape {arr.shape}")
    if arr.shape[1] == 0:
        raise ValueError(f"{name} must have at least one feature; got shape {arr.shape}")
    if dim is not None and arr.shape[1] != dim:
        raise ValueError(f"{name} must have {dim} features (the state dimension); got shape {arr.shape}")
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    bad = ~np.isfinite(arr)
    if bad.any():
        row = int(np.argwhere(bad)[0][0])
        raise ValueError(f"{name} must be finite; row {row} is {arr[row].tolist()} "
                         f"({int(bad.any(axis=1).sum())} rows with NaN or inf)")
    return arr
