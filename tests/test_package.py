"""The package as installed: its import graph, what ``import tsdl_torch`` pulls in, the extras,
and the old names kept for one release."""
import ast
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "tsdl_torch"


def _module_name(path):
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path, modules):
    """The tsdl_torch modules ``path`` imports, anywhere in it (function bodies too), except in
    a module-level ``__getattr__``: the lazy aliases of renamed names."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    tree = ast.parse(path.read_text())
    skip = {id(n) for node in tree.body if isinstance(node, ast.FunctionDef)
            and node.name == "__getattr__" for n in ast.walk(node)}
    out = set()
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            # "from . import x" imports the submodule x when there is one
            targets = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in modules else mod
                       for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in modules:
                t = t.rsplit(".", 1)[0] if "." in t else ""
            if t and t != name:
                out.add(t)
    return out


def test_no_import_cycle_in_the_package():
    paths = sorted(PACKAGE.rglob("*.py"))
    modules = {_module_name(p) for p in paths}
    graph = {_module_name(p): _imports(p, modules) for p in paths}
    # a package's __init__ re-exports its submodules; an edge into a package __init__ from
    # its own submodule is what makes a cycle
    state, stack, cycles = {}, [], []

    def visit(u):
        state[u] = 1
        stack.append(u)
        for v in sorted(graph[u]):
            if state.get(v) == 1:
                cycles.append(stack[stack.index(v):] + [v])
            elif v not in state:
                visit(v)
        stack.pop()
        state[u] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)
    # the one allowed kind: a package __init__ importing its own submodules
    real = [c for c in cycles if not all(a.startswith(b + ".") or b.startswith(a + ".")
                                         for a, b in zip(c, c[1:]))]
    assert not real, "\n".join(" -> ".join(c) for c in real)


def test_import_pulls_in_no_optional_dependency():
    """Not the core, nor the modules that use an extra only when called (one fresh
    interpreter for all of them)."""
    code = ("import sys, tsdl_torch, tsdl_torch.jobs, tsdl_torch.experiments, "
            "tsdl_torch.formats, tsdl_torch.mazes, tsdl_torch.manipulation; "
            "print(sorted(m for m in ('stable_baselines3', 'sb3_contrib', 'matplotlib', 'ray', "
            "'ogbench', 'minari', 'mujoco', 'h5py', 'Box2D', 'pygame') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


@pytest.mark.parametrize("module,call,extra", [
    ("stable_baselines3", "ppo", "experiments"),
    ("ray", "ray", "ray"),
    ("matplotlib", "figure", "experiments"),
])
def test_a_missing_extra_is_named(monkeypatch, module, call, extra):
    monkeypatch.setitem(sys.modules, module, None)  # as if it were not installed
    for sub in [m for m in sys.modules if m.startswith(module + ".")]:
        monkeypatch.setitem(sys.modules, sub, None)
    if call == "ppo":
        from tsdl_torch.experiments import Cell, get_method
        method = get_method("ppo")
        cell = Cell("cartpole", "ppo", 1, 0, method.resolve({}, "cartpole"), 1, 0)
        monkeypatch.delitem(sys.modules, "tsdl_torch.experiments.sb3", raising=False)
        run = lambda: method.run(cell, None)  # noqa: E731
    elif call == "ray":
        from tsdl_torch.experiments.backends import ray_backend
        run = lambda: list(ray_backend([object()]))  # noqa: E731
    else:
        import numpy as np

        import tsdl_torch as T
        from tsdl_torch.quasimetric.plots import distance_field_figure
        tr = T.Transitions(np.zeros((2, 1)), [0, 0], [0, 0], np.ones((2, 1)), [0, 0], [0, 1])
        gd = T.GraphDistance(T.TSDLGraph.build(tr, 0.5))
        run = lambda: distance_field_figure(T.QuasimetricDistance(1), gd, 0)  # noqa: E731
    with pytest.raises(ImportError, match=rf"pip install 'tsdl_torch\[{extra}\]'"):
        run()


def test_lunar_lander_without_box2d_names_the_extra(monkeypatch):
    import gymnasium as gym
    monkeypatch.setitem(sys.modules, "Box2D", None)
    monkeypatch.delitem(sys.modules, "tsdl_torch.envs.lunar_lander", raising=False)
    with pytest.raises(ImportError, match=r"pip install 'tsdl_torch\[box2d\]'"):
        gym.make("tsdl/LunarLander-v0")


def test_renamed_names_still_work_with_a_deprecation_warning():
    import tsdl_torch as T
    from tsdl_torch.distances import EpisodeBound
    from tsdl_torch.jobs import DkNNConfig, QuasimetricJobConfig
    from tsdl_torch.quasimetric import TrainConfig
    with pytest.warns(DeprecationWarning, match="tsdl_torch.distances.EpisodeBound"):
        assert T.EpisodeBound is EpisodeBound
    import tsdl_torch.config as config
    for name, obj in (("DkNNConfig", DkNNConfig), ("QuasimetricJobConfig", QuasimetricJobConfig),
                      ("TrainConfig", TrainConfig)):
        with pytest.warns(DeprecationWarning, match=f"tsdl_torch.config.{name} is deprecated"):
            assert getattr(config, name) is obj
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(AttributeError):
            T.no_such_name  # noqa: B018


def test_bound_heap_applies_on_glibc_and_allocation_still_works():
    import platform

    import numpy as np

    from tsdl_torch._threads import bound_heap
    applied = bound_heap()
    if platform.system() == "Linux" and platform.libc_ver()[0] == "glibc":
        assert applied
    a = np.ones(4_000_000)  # above the threshold: its own mapping
    del a
    assert np.ones(10).sum() == 10
