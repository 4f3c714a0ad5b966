"""Checkpoint files: one ``torch.save`` file with a format version, loaded with ``weights_only``.

A checkpoint is a dict of plain data (numbers, strings, lists, dicts, tensors), so
``torch.load(weights_only=True)`` reads it and no pickled code runs. Every problem with a file
raises ``ValueError`` naming the file and what is wrong.
"""
from __future__ import annotations

from pathlib import Path

import torch

from ._io import atomic_path

FORMAT = "tsdl_torch.checkpoint"
FORMAT_VERSION = 1


def save_checkpoint(path, kind, payload):
    """Write ``payload`` (a dict of plain data and tensors) as a checkpoint of ``kind``, atomically."""
    from . import __version__
    data = dict(format=FORMAT, format_version=FORMAT_VERSION, package_version=__version__,
                kind=kind, **payload)
    with atomic_path(path) as tmp:
        torch.save(data, tmp)


def load_checkpoint(path, kind, map_location=None):
    """Read a checkpoint of ``kind``; tensors go to ``map_location`` (CPU when no GPU is there)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"checkpoint {str(path)!r} does not exist")
    if map_location is None and not torch.cuda.is_available():
        map_location = "cpu"
    try:
        data = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # torn, corrupted, or holding pickled code
        raise ValueError(f"cannot read checkpoint {str(path)!r}: it is truncated, corrupted or "
                         f"not a tsdl_torch checkpoint ({type(exc).__name__}: {exc})") from exc
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ValueError(f"{str(path)!r} is not a tsdl_torch checkpoint (no format marker)")
    version = data.get("format_version")
    if not isinstance(version, int) or version > FORMAT_VERSION:
        raise ValueError(f"checkpoint {str(path)!r} has format version {version!r}, newer than "
                         f"this tsdl_torch reads ({FORMAT_VERSION}); upgrade tsdl_torch")
    if data.get("kind") != kind:
        raise ValueError(f"checkpoint {str(path)!r} holds a {data.get('kind')!r}, not a {kind!r}")
    return data
