"""Optional dependencies: the install extras, and errors that name the one to install."""
from __future__ import annotations

import importlib
import importlib.util

#: module -> the extra of ``pip install 'tsdl_torch[<extra>]'`` that brings it.
EXTRAS = {"stable_baselines3": "experiments", "sb3_contrib": "experiments",
          "matplotlib": "experiments", "Box2D": "box2d", "pygame": "box2d", "ray": "ray",
          "ogbench": "datasets", "mujoco": "datasets", "minari": "datasets", "h5py": "datasets",
          "faiss": "ann"}


def missing(module):
    """Whether ``module`` cannot be imported (without importing it)."""
    try:
        return importlib.util.find_spec(module) is None
    except (ImportError, ValueError):  # a parent package missing, or a module set to None
        return True


def require(module, what):
    """Import ``module``; if it is not installed, raise ``ImportError`` saying that ``what``
    cannot run without it and which extra brings it."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        extra = EXTRAS.get(module.split(".")[0])
        hint = (f"pip install 'tsdl_torch[{extra}]'" if extra else f"pip install {module}")
        raise ImportError(f"{what} cannot run without {module.split('.')[0]}, which is not "
                          f"installed: {hint}") from exc
