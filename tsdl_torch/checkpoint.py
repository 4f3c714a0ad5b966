"""Checkpoint files: one ``torch.save`` file with a format version, loaded with ``weights_only``.

A checkpoint is a dict of plain data (numbers, strings, lists, dicts, tensors), so
``torch.load(weights_only=True)`` reads it and no pickled code runs. Every problem with a file
raises ``ValueError`` naming the file and what is wrong.

Every fitted object of the library (``GraphDistance``, ``L2Distance``, ``QuasimetricDistance``,
``DkNN``, ``GoalReacher``) saves to one such file under its class name as ``kind``, and
:func:`load` returns the object a file holds. A class takes part by registering itself with
:func:`register` and implementing ``_payload()`` (its plain data) and
``_from_payload(payload, device)``; objects that embed others (a DkNN and its distance) nest
their payloads with :func:`object_payload` / :func:`object_from_payload`.
"""
from __future__ import annotations

import pickle
import re
import zipfile
from pathlib import Path

import torch

import numpy as np

from ._io import atomic_path
from ._version import __version__

FORMAT = "tsdl_torch.checkpoint"
FORMAT_VERSION = 1

#: kind -> class, filled by :func:`register`.
KINDS = {}

#: Kinds that are not objects to load: what to do with such a file instead.
_NOT_OBJECTS = {"QuasimetricTraining": "it is the resumable state of a training run; load the "
                                       "run's model.pt instead"}


def register(kind):
    """Class decorator: files of ``kind`` are read by ``cls._from_payload``."""
    def deco(cls):
        KINDS[kind] = cls
        cls._checkpoint_kind = kind
        return cls
    return deco


def save_checkpoint(path, kind, payload):
    """Write ``payload`` (a dict of plain data and tensors) as a checkpoint of ``kind``, atomically."""
    data = dict(format=FORMAT, format_version=FORMAT_VERSION, package_version=__version__,
                kind=kind, **payload)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:  # a file object: the archive is named "archive", not after
            torch.save(data, fh)     # the random temporary name, so equal saves are equal bytes


def load_checkpoint(path, kind=None, map_location=None):
    """Read a checkpoint of ``kind`` (any kind when ``None``); tensors go to ``map_location``
    (CPU when no GPU is there)."""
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
    if kind is not None and data.get("kind") != kind:
        raise ValueError(f"checkpoint {str(path)!r} holds a {data.get('kind')!r}, not a {kind!r}")
    return data


def load(path, device=None):
    """The fitted object a checkpoint file holds (a ``GraphDistance``, ``QuasimetricDistance``,
    ``DkNN``, ...), on ``device`` (the CPU when no GPU is there).

    Raises ``ValueError`` naming the file for anything that is not such a file.
    """
    data = load_checkpoint(path, map_location=None if device is None else device)
    kind = data.get("kind")
    if kind not in KINDS:
        why = _NOT_OBJECTS.get(kind, f"tsdl_torch loads {sorted(KINDS)}")
        raise ValueError(f"checkpoint {str(path)!r} holds a {kind!r}, which tsdl_torch.load does "
                         f"not return: {why}")
    return read_object(KINDS[kind], data, path, device)


def read_object(cls, data, path, device=None):
    """``cls._from_payload(data)``, with a mismatch reported against the file."""
    try:
        return cls._from_payload(data, device)
    except (KeyError, TypeError, RuntimeError, ValueError, IndexError) as exc:
        raise ValueError(f"checkpoint {str(path)!r} does not match {cls.__name__}: "
                         f"{type(exc).__name__}: {exc}") from exc


def load_object(cls, path, device=None):
    """Read a file of ``cls``'s kind (another kind is a ``ValueError`` naming both)."""
    return read_object(cls, load_checkpoint(path, cls._checkpoint_kind), path, device)


def save_object(obj, path):
    """Write ``obj._payload()`` under the object's kind."""
    save_checkpoint(path, type(obj)._checkpoint_kind, obj._payload())


def object_payload(obj, role):
    """The payload of an embedded object with its kind (``role`` names it in errors)."""
    kind = getattr(type(obj), "_checkpoint_kind", None)
    if kind is None:
        raise ValueError(f"{role} is a {type(obj).__name__}, which cannot be saved: only "
                         f"{sorted(KINDS)} can")
    return dict(kind=kind, payload=obj._payload())


def object_from_payload(entry, device=None):
    """The object :func:`object_payload` stored."""
    kind = entry["kind"]
    if kind not in KINDS:
        raise ValueError(f"unknown embedded kind {kind!r}")
    return KINDS[kind]._from_payload(entry["payload"], device)


def tensors(arrays):
    """numpy arrays (in dicts and lists) as tensors, numpy scalars as Python numbers: plain data
    that ``weights_only`` reads."""
    if isinstance(arrays, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(arrays))
    if isinstance(arrays, np.generic):
        return arrays.item()
    if isinstance(arrays, dict):
        return {k: tensors(v) for k, v in arrays.items()}
    if isinstance(arrays, (list, tuple)):
        return type(arrays)(tensors(v) for v in arrays)
    return arrays


def arrays(data):
    """The inverse of :func:`tensors`: tensors back to numpy arrays (on the CPU)."""
    if torch.is_tensor(data):
        return data.cpu().numpy()
    if isinstance(data, dict):
        return {k: arrays(v) for k, v in data.items()}
    if isinstance(data, (list, tuple)):
        return type(data)(arrays(v) for v in data)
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
