"""Checkpoint files: one ``torch.save`` file with a format version, loaded with ``weights_only``.

A checkpoint is a dict of plain data (numbers, strings, lists, dicts, tensors), so
``torch.load(weights_only=True)`` reads it and no pickled code runs. Every problem with a file
raises ``ValueError`` naming the file and what is wrong.
"""
from __future__ import annotations

import pickle
import re
import zipfile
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
        with open(tmp, "wb") as fh:  # a file object: the archive is named "archive", not after
            torch.save(data, fh)     # the random temporary name, so equal saves are equal bytes


def load_checkpoint(path, kind, map_location=None):
    """Read a checkpoint of ``kind``; tensors go to ``map_location`` (CPU when no GPU is there)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"checkpoint {str(path)!r} does not exist")
    if map_location is None and not torch.cuda.is_available():
        map_location = "cpu"
    _check_archive(path)
    try:
        data = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as exc:
        found = re.search(r"GLOBAL ([\w.]+)", str(exc))
        what = f" ({found.group(1)})" if found else ""
        raise ValueError(f"cannot read checkpoint {str(path)!r}: it holds pickled code or "
                         f"objects{what} that are not plain data, and tsdl_torch does not run them "
                         f"(torch.load weights_only=True); it is not a tsdl_torch checkpoint"
                         ) from exc
    except Exception as exc:  # torn or corrupted in a way the archive checks did not catch
        raise ValueError(f"cannot read checkpoint {str(path)!r}: it is truncated, corrupted or "
                         f"not a tsdl_torch checkpoint ({type(exc).__name__}: {exc})") from exc
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ValueError(f"{str(path)!r} is not a tsdl_torch checkpoint (no format marker)")
    version = data.get("format_version")
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise ValueError(f"checkpoint {str(path)!r} has an invalid format version {version!r} "
                         f"(expected an integer from 1 to {FORMAT_VERSION})")
    if version > FORMAT_VERSION:
        raise ValueError(f"checkpoint {str(path)!r} has format version {version!r}, newer than "
                         f"this tsdl_torch reads ({FORMAT_VERSION}); upgrade tsdl_torch")
    if data.get("kind") != kind:
        raise ValueError(f"checkpoint {str(path)!r} holds a {data.get('kind')!r}, not a {kind!r}")
    return data


def _check_archive(path):
    """A checkpoint is a zip archive whose members carry CRC-32s: check them all before loading.

    ``torch.load`` does not verify the CRCs of tensor data, so without this a flipped byte in the
    weights loads silently as a wrong model.
    """
    size = path.stat().st_size
    if size == 0:
        raise ValueError(f"cannot read checkpoint {str(path)!r}: the file is empty (0 bytes); "
                         f"it was truncated, or never written")
    if not zipfile.is_zipfile(path):
        raise ValueError(f"cannot read checkpoint {str(path)!r}: it is truncated or not a "
                         f"checkpoint at all (no zip archive directory at its end; {size} bytes)")
    try:
        with zipfile.ZipFile(path) as z:
            bad = z.testzip()
    except Exception as exc:  # a damaged directory or local header
        raise ValueError(f"cannot read checkpoint {str(path)!r}: it is corrupted "
                         f"({type(exc).__name__}: {exc})") from exc
    if bad is not None:
        raise ValueError(f"cannot read checkpoint {str(path)!r}: it is corrupted (member "
                         f"{bad!r} fails its CRC-32 check)")
