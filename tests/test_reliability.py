"""Reliability: validated configs, atomic writes, safe checkpoints, kill-and-resume, determinism.

The subprocess tests run the real scripts (``python -m train.quasimetric``, ``python -m
train.dknn``) on tiny configs and kill them with SIGKILL where the issue asks for it.
"""
from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

import tsdl_torch as T
from tsdl_torch import _io
from tsdl_torch.checkpoint import FORMAT_VERSION, load_checkpoint, save_checkpoint
from tsdl_torch.config import (_base_type, config_dict, config_fields, load_config, make_config,
                               parse_args)
from tsdl_torch.jobs import DkNNConfig, QuasimetricJobConfig
from tsdl_torch.quasimetric import TrainConfig
from tsdl_torch.experiments.config import ExperimentConfig, Table61Config, check

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = [DkNNConfig, TrainConfig, QuasimetricJobConfig, ExperimentConfig, Table61Config]


# -- configs -----------------------------------------------------------------------------------------
_WRONG = {int: "abc", float: "abc", str: 5, bool: "maybe", list: 5, dict: 5}
_TYPE_WORD = {int: "int", float: "float", str: "str", bool: "bool", list: "list", dict: "dict"}


def bad_values(cls):
    """(key, value given, fragments the message must hold) for every field of ``cls``: a wrong
    type, and every bound and choice list the field declares, just outside."""
    for name, f in config_fields(cls).items():
        tp, optional = _base_type(f.type)
        m = f.metadata
        yield name, _WRONG[tp], [f"of type {_TYPE_WORD[tp]}"]
        if "choices" in m:
            bad = ["nonsense"] if tp is list else "nonsense"
            yield name, bad, [str(list(m["choices"]))]
        if m.get("low") is not None:
            lo = m["low"]
            if m.get("low_open"):
                yield name, (float(lo) if tp is float else lo), [f"> {lo}"]
            else:
                yield name, (lo - 0.5 if tp is float else lo - 1), [f">= {lo}"]
        if m.get("high") is not None:
            yield name, m["high"] + 1, [f"<= {m['high']}"]
        if m.get("high_open") is not None:
            yield name, float(m["high_open"]), [f"< {m['high_open']}"]
        if tp is float:
            yield name, float("nan"), ["finite"]
            yield name, float("inf"), ["finite"]


CASES = [(cls, key, value, frags) for cls in CONFIGS for key, value, frags in bad_values(cls)]


@pytest.mark.parametrize("cls,key,value,frags", CASES,
                         ids=[f"{c.__name__}.{k}={v!r}" for c, k, v, _ in CASES])
def test_bad_config_value_names_key_allowed_and_given(cls, key, value, frags, capsys):
    with pytest.raises(ValueError) as exc:
        make_config(cls, {key: value})
    msg = str(exc.value)
    assert f"config key {key!r}" in msg
    assert repr(value) in msg, msg  # the value given
    for frag in frags:  # the allowed values
        assert frag in msg, msg
    # the same value as a CLI override key=value (YAML-parsed) exits with the same message
    if isinstance(value, float) and not np.isfinite(value):
        text = ".nan" if np.isnan(value) else ".inf"
    else:
        text = json.dumps(value)  # JSON is YAML flow syntax
    with pytest.raises(SystemExit) as ex:
        parse_args(cls, [f"{key}={text}"])
    assert ex.value.code == 2
    err = capsys.readouterr().err
    assert f"config key {key!r}" in err and all(frag in err for frag in frags), err


@pytest.mark.parametrize("cls", CONFIGS)
def test_unknown_key_lists_the_allowed_keys(cls, tmp_path, capsys):
    fields = sorted(config_fields(cls))
    with pytest.raises(ValueError, match="unknown config key 'no_such_key'") as exc:
        make_config(cls, {"no_such_key": 1})
    assert str(fields) in str(exc.value)
    path = tmp_path / "c.yaml"
    path.write_text("no_such_key: 1\n")
    with pytest.raises(ValueError, match=f"unknown config key 'no_such_key' for {cls.__name__}"):
        load_config(cls, path)
    with pytest.raises(SystemExit):
        parse_args(cls, ["--config", str(path)])
    with pytest.raises(SystemExit):
        parse_args(cls, ["no_such_key=1"])
    assert capsys.readouterr().err.count("unknown config key 'no_such_key'") == 2


def test_cli_forms_and_yaml_numbers(tmp_path, capsys):
    # --key value and key=value are the same override, and go through the same checks
    assert parse_args(DkNNConfig, ["--k", "7"]).k == 7 == parse_args(DkNNConfig, ["k=7"]).k
    with pytest.raises(SystemExit):
        parse_args(DkNNConfig, ["--k", "0"])
    assert "config key 'k' must be >= 1; got 0" in capsys.readouterr().err
    # PyYAML reads 1e-8 (no dot) as a string: float keys take it as the number it is
    cfg = load_config(DkNNConfig, overrides=["tol=1e-8", "epsilon=2E-1"])
    assert cfg.tol == 1e-8 and cfg.epsilon == 0.2
    (tmp_path / "c.yaml").write_text("tol: 1e-8\nk: 3\n")
    assert load_config(DkNNConfig, tmp_path / "c.yaml").tol == 1e-8
    with pytest.raises(ValueError, match="config key 'tol' must be > 0; got -1e-08"):
        load_config(DkNNConfig, overrides=["tol=-1e-8"])
    with pytest.raises(ValueError, match="config key 'k' must be of type int; got '1e3'"):
        load_config(DkNNConfig, overrides=["k=1e3"])
    # defaults are checked and filled in
    cfg = make_config(QuasimetricJobConfig, {})
    assert config_dict(cfg) == config_dict(QuasimetricJobConfig())


def test_experiment_checks_beyond_the_loader():
    for key, value, frag in [("sizes", [0], "list of integers >= 1"),
                             ("ks", [2.5], "list of integers >= 1"),
                             ("epsilon_factors", [0], "list of numbers > 0"),
                             ("methods", ["no_such_series"], "no_such_series")]:
        cfg = make_config(ExperimentConfig, {key: value})
        with pytest.raises(ValueError, match=frag):
            check(cfg)
    with pytest.raises(ValueError, match="'ray_address' needs backend='ray'"):
        check(make_config(ExperimentConfig, {"ray_address": "x:1", "backend": "serial"}))


# -- atomic writes ------------------------------------------------------------------------------------
def _batch(seed, n=50):
    rng = np.random.default_rng(seed)
    return T.Transitions(rng.normal(size=(n, 3)), rng.integers(0, 2, n), rng.normal(size=n),
                         rng.normal(size=(n, 3)), np.zeros(n, bool), np.zeros(n, bool))


def _torn(size=100):
    """A writer that writes part of its output, then fails (a full disk, a crash)."""
    def write(*args, **kwargs):
        for target in args:  # the file: an open file object or a path
            if hasattr(target, "write"):
                target.write(b"\x00" * size)
                break
            if isinstance(target, (str, os.PathLike)):
                Path(target).write_bytes(b"\x00" * size)
                break
        raise OSError(28, "No space left on device (simulated)")
    return write


WRITERS = {
    "transitions": dict(
        write=lambda p, v: _batch(v).save(p), name="b.npz",
        read=lambda p: T.Transitions.load(p).observations.tolist(),
        expect=lambda v: _batch(v).observations.tolist(),
        patch=(np, "savez_compressed")),
    "metrics.json": dict(
        write=lambda p, v: _io.write_json(p, {"version": v, "x": list(range(100))}),
        name="metrics.json", read=lambda p: json.loads(Path(p).read_text())["version"],
        expect=lambda v: v, patch=(Path, "write_text")),
    "checkpoint": dict(
        write=lambda p, v: save_checkpoint(p, "Test", {"w": torch.full((100,), float(v))}),
        name="c.pt", read=lambda p: float(load_checkpoint(p, "Test")["w"][0]),
        expect=lambda v: float(v), patch=(torch, "save")),
}


@pytest.mark.parametrize("what", WRITERS)
def test_interrupted_write_keeps_the_old_file_and_no_temporary(what, tmp_path, monkeypatch):
    w = WRITERS[what]
    path = tmp_path / w["name"]
    w["write"](path, 1)
    old = path.read_bytes()
    with monkeypatch.context() as mp:
        mp.setattr(*w["patch"], _torn())
        with pytest.raises(OSError, match="simulated"):
            w["write"](path, 2)
        with pytest.raises(OSError, match="simulated"):  # a new file: nothing appears at all
            w["write"](tmp_path / ("new_" + w["name"]), 2)
    assert path.read_bytes() == old and w["read"](path) == w["expect"](1)
    assert sorted(p.name for p in tmp_path.iterdir()) == [w["name"]]  # no temporary left
    w["write"](path, 2)
    assert w["read"](path) == w["expect"](2)
    assert sorted(p.name for p in tmp_path.iterdir()) == [w["name"]]


def test_atomic_files_keep_the_usual_permissions(tmp_path):
    """mkstemp makes owner-only files (0o600); a run folder on a shared machine must stay
    readable as a plain open() would leave it."""
    umask = os.umask(0o022)
    os.umask(umask)
    _io.write_json(tmp_path / "m.json", {})
    assert os.stat(tmp_path / "m.json").st_mode & 0o777 == 0o666 & ~umask
    os.chmod(tmp_path / "m.json", 0o640)
    _io.write_json(tmp_path / "m.json", {"a": 1})  # replacing keeps the file's own mode
    assert os.stat(tmp_path / "m.json").st_mode & 0o777 == 0o640
    save_checkpoint(tmp_path / "c.pt", "Test", {})
    assert os.stat(tmp_path / "c.pt").st_mode & 0o777 == 0o666 & ~umask


_VERSIONED_BATCH = r"""
import numpy as np
from tsdl_torch import Transitions
def batch(v, n=20000):  # random (incompressible) arrays, version v in rewards[0]
    rng = np.random.default_rng(v)
    r = rng.normal(size=n)
    r[0] = v
    return Transitions(rng.normal(size=(n, 4)), rng.integers(0, 3, n), r,
                       rng.normal(size=(n, 4)), np.zeros(n, bool), np.zeros(n, bool))
"""
_WRITE_LOOP = _VERSIONED_BATCH + r"""
import json, sys, torch
from tsdl_torch._io import write_json
from tsdl_torch.checkpoint import save_checkpoint
d = sys.argv[1]
B = {v: batch(v) for v in (1, 2)}
big = list(range(50000))
i = 0
while True:
    v = 1 + i % 2
    B[v].save(f"{d}/b.npz")
    write_json(f"{d}/metrics.json", {"version": v, "x": big})
    save_checkpoint(f"{d}/c.pt", "Test", {"w": torch.full((500000,), float(v))})
    if i == 1:
        print("ready", flush=True)
    i += 1
"""


@pytest.mark.slow  # worker processes or training runs in subprocesses
def test_sigkill_while_writing_leaves_old_or_new_never_torn(tmp_path):
    scope = {}
    exec(_VERSIONED_BATCH, scope)
    expected = {v: scope["batch"](v) for v in (1, 2)}
    rng = np.random.default_rng(0)
    leftovers = 0
    for trial, delay in enumerate(rng.uniform(0.0, 0.4, 3)):
        d = tmp_path / f"t{trial}"
        d.mkdir()
        p = subprocess.Popen([sys.executable, "-c", _WRITE_LOOP, str(d)], cwd=ROOT,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert p.stdout.readline().strip() == "ready", p.stderr.read()
        time.sleep(delay)
        p.send_signal(signal.SIGKILL)
        assert p.wait() == -signal.SIGKILL
        b = T.Transitions.load(d / "b.npz")
        assert b.rewards[0] in (1.0, 2.0)
        e = expected[int(b.rewards[0])]
        for f in ("observations", "actions", "rewards", "next_observations"):
            np.testing.assert_array_equal(getattr(b, f), getattr(e, f))
        assert json.loads((d / "metrics.json").read_text())["version"] in (1, 2)
        w = load_checkpoint(d / "c.pt", "Test")["w"]
        assert w[0].item() in (1.0, 2.0) and torch.all(w == w[0])
        names = {q.name for q in d.iterdir()}
        assert {"b.npz", "metrics.json", "c.pt"} <= names
        rest = names - {"b.npz", "metrics.json", "c.pt"}
        assert all(n.startswith(".") and ".tmp" in n for n in rest), rest  # a killed write's
        leftovers += len(rest)                                             # temporary, at most
    print(f"\nSIGKILL trials: 3, temporaries left by killed writes: {leftovers}")


# -- checkpoints --------------------------------------------------------------------------------------
class _Plain:
    """An instance of a custom class: a plain torch.save pickles it by reference to the class."""

    def __init__(self):
        self.w = torch.zeros(3)


class _Payload:
    """An object a plain torch.save pickles as code: unpickling it would create a file."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _bad_checkpoints(d):
    """name -> (path, message fragment) for every kind of bad file."""
    good = d / "good.pt"
    m = T.QuasimetricDistance(3, latent_dim=16, hidden=16)
    m.save(good)
    raw = good.read_bytes()
    out = {}

    def put(name, data, frag):
        (d / name).write_bytes(data)
        out[name] = frag

    put("truncated_half.pt", raw[: len(raw) // 2], "truncated or not a checkpoint")
    put("truncated_tail.pt", raw[:-10], "truncated or not a checkpoint")
    put("empty.pt", b"", "empty")
    flipped = bytearray(raw)
    mid = len(raw) // 2  # inside the tensor data: torch.load alone would not notice
    flipped[mid:mid + 16] = bytes(b ^ 0xFF for b in flipped[mid:mid + 16])
    put("flipped_data.pt", bytes(flipped), "corrupted")
    flipped = bytearray(raw)
    flipped[40:56] = bytes(b ^ 0xFF for b in flipped[40:56])  # the first local header
    put("flipped_header.pt", bytes(flipped), "corrupted")
    put("text.pt", b"not a checkpoint at all\n" * 10, "truncated or not a checkpoint")
    torch.save({"weights": torch.zeros(3)}, d / "plain_dict.pt")
    out["plain_dict.pt"] = "not a tsdl_torch checkpoint (no format marker)"
    data = torch.load(good, weights_only=True)
    torch.save(dict(data, format_version=FORMAT_VERSION + 1), d / "newer.pt")
    out["newer.pt"] = f"format version {FORMAT_VERSION + 1}, newer than this tsdl_torch reads"
    torch.save(dict(data, format_version="1"), d / "bad_version.pt")
    out["bad_version.pt"] = "invalid format version '1'"
    save_checkpoint(d / "other_kind.pt", "QuasimetricTraining", {"step": 3})
    out["other_kind.pt"] = "holds a 'QuasimetricTraining', not a 'QuasimetricDistance'"
    torch.save({"format": "tsdl_torch.checkpoint", "x": _Payload(str(d / "PWNED"))},
               d / "pickled_code.pt")
    out["pickled_code.pt"] = "pickled code or objects"
    torch.save({"format": "tsdl_torch.checkpoint", "model": _Plain()}, d / "custom_class.pt")
    out["custom_class.pt"] = "pickled code or objects (test_reliability._Plain)"
    torch.save(_Payload(str(d / "PWNED")), d / "pickled_object.pt")
    out["pickled_object.pt"] = "pickled code or objects"
    torch.save({"format": "tsdl_torch.checkpoint", "a": np.zeros(3)}, d / "numpy_array.pt")
    out["numpy_array.pt"] = "pickled code or objects"
    out["missing.pt"] = "does not exist"
    return out


@pytest.mark.parametrize("loader", ["tsdl_torch.load", "QuasimetricDistance.load"])
def test_bad_checkpoint_files_raise_naming_the_file_and_the_problem(tmp_path, loader):
    load = T.load if loader == "tsdl_torch.load" else T.QuasimetricDistance.load
    cases = _bad_checkpoints(tmp_path)
    if loader == "tsdl_torch.load":  # any kind of object; a training state is none
        cases["other_kind.pt"] = ("holds a 'QuasimetricTraining', which tsdl_torch.load does "
                                  "not return: it is the resumable state of a training run")
    messages = {}
    for name, frag in cases.items():
        with pytest.raises(ValueError) as exc:
            load(tmp_path / name)
        msg = str(exc.value)
        messages[name] = msg
        assert str(tmp_path / name) in msg, msg
        assert frag in msg, msg
    assert not (tmp_path / "PWNED").exists()  # no pickled code ran
    assert isinstance(load(tmp_path / "good.pt"), T.QuasimetricDistance)
    print("\n" + "\n".join(f"{k}: {v}" for k, v in messages.items()))


def test_load_maps_to_the_cpu(tmp_path, monkeypatch):
    """A model saved on a GPU (storages tagged cuda:0) loads on a machine without one."""
    m = T.QuasimetricDistance(3, latent_dim=16, hidden=16)
    import torch.serialization as ser
    with monkeypatch.context() as mp:
        mp.setattr(ser, "location_tag", lambda storage: "cuda:0")
        m.save(tmp_path / "gpu.pt")
    if not torch.cuda.is_available():
        with pytest.raises(RuntimeError, match="CUDA"):
            torch.load(tmp_path / "gpu.pt", weights_only=True)
    n = T.load(tmp_path / "gpu.pt")
    assert next(n.parameters()).device.type == "cpu"
    X = np.random.default_rng(0).normal(size=(8, 3))
    np.testing.assert_array_equal(n.pairwise(X, X), m.pairwise(X, X))
    data = load_checkpoint(tmp_path / "gpu.pt", "QuasimetricDistance")
    assert all(v.device.type == "cpu" for v in data["state_dict"].values())


# -- kill and resume ----------------------------------------------------------------------------------
QM_ARGS = ["env=cartpole", "n_episodes=6", "epsilon=0.25", "steps=60", "checkpoint_every=10",
           "eval_every=20", "latent_dim=16", "hidden=16", "local_pairs=64", "candidate_pairs=64",
           "global_sources=4", "global_dests=32", "source_pool=16", "eval_sources=8",
           "eval_dests=16", "progress=false", "threads=1"]


def _quasimetric(root, name, *extra):
    """Start the training script; its output goes to files (a full pipe would block it)."""
    cmd = [sys.executable, "-m", "train.quasimetric", *QM_ARGS, f"run_root={root}",
           f"run_name={name}", *extra]
    log = root.parent / f"{name}{'-resume' if 'resume=true' in extra else ''}.log"
    with open(log, "w") as fh:
        p = subprocess.Popen(cmd, cwd=ROOT, stdout=fh, stderr=subprocess.STDOUT)
    p.log = log
    return p


def _finish(p):
    p.wait(timeout=300)
    return p.returncode, p.log.read_text()


def _scalars(run, tag):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    acc = EventAccumulator(str(run), size_guidance={"scalars": 0, "images": 1,
                                                     "histograms": 1}).Reload()
    return [(e.step, e.value) for e in acc.Scalars(tag)] if tag in acc.Tags()["scalars"] else []


@pytest.mark.slow  # worker processes or training runs in subprocesses
@pytest.mark.parametrize("options", [[], ["reverse_pairs=true"]], ids=["default", "reverse"])
def test_sigkill_and_resume_ends_like_an_uninterrupted_run(tmp_path, options):
    root = tmp_path / "runs"
    run = root / "x"
    p = _quasimetric(root, "x", *options)
    ckpt = run / "checkpoint.pt"
    killed_at = None
    deadline = time.time() + 120
    while p.poll() is None and time.time() < deadline:
        if ckpt.exists():
            step = load_checkpoint(ckpt, "QuasimetricTraining")["step"]
            if step >= 20:
                p.send_signal(signal.SIGKILL)
                killed_at = step
                break
        time.sleep(0.005)
    rc, err = _finish(p)
    assert killed_at is not None and rc == -signal.SIGKILL, \
        f"the run was not killed midway (rc {rc}):\n{err[-3000:]}"
    assert not (run / "metrics.json").exists()
    logged = [s for s, _ in _scalars(run, "loss/train")]
    print(f"\nkilled with checkpoint.pt at step {killed_at}; loss/train events flushed to disk "
          f"before the kill: steps {logged}")
    # the resolved config is in the run folder and in the checkpoint
    resolved = yaml.safe_load((run / "config.yaml").read_text())
    assert set(resolved) == set(config_fields(QuasimetricJobConfig))  # every key, defaults too
    assert resolved["steps"] == 60 and resolved["warmup"] == TrainConfig().warmup
    train_cfg = dataclasses.asdict(
        make_config(TrainConfig, {k: resolved[k] for k in config_fields(TrainConfig)}))
    saved = load_checkpoint(ckpt, "QuasimetricTraining")
    assert saved["config"] == train_cfg
    assert saved["job_config"] == resolved  # the whole job's resolved config, too

    rc, err = _finish(_quasimetric(root, "x", "resume=true", *options))
    assert rc == 0, err[-3000:]
    rc, err = _finish(_quasimetric(root, "ref", *options))
    assert rc == 0, err[-3000:]

    a = json.loads((run / "metrics.json").read_text())["history"]
    b = json.loads((root / "ref" / "metrics.json").read_text())["history"]
    assert [h["step"] for h in a] == [h["step"] for h in b] == [20, 40, 60]
    for x, y in zip(a, b):
        assert set(x) == set(y)
        for key in x:
            if key != "seconds":
                np.testing.assert_allclose(x[key], y[key], rtol=1e-6, atol=1e-9, err_msg=key)
    print("final metrics, resumed:       ", {k: round(v, 6) for k, v in a[-1].items()})
    print("final metrics, uninterrupted: ", {k: round(v, 6) for k, v in b[-1].items()})
    # the same best model, and TensorBoard holds every step once
    ma, mb = (T.load(r / "model.pt") for r in (run, root / "ref"))
    for (ka, va), (kb, vb) in zip(ma.state_dict().items(), mb.state_dict().items()):
        assert ka == kb
        torch.testing.assert_close(va, vb, rtol=1e-6, atol=1e-7)
    la, lb = _scalars(run, "loss/train"), _scalars(root / "ref", "loss/train")
    assert [s for s, _ in la] == [s for s, _ in lb] == list(range(10, 61, 10))
    np.testing.assert_allclose([v for _, v in la], [v for _, v in lb], rtol=1e-6)
    state = load_checkpoint(run / "checkpoint.pt", "QuasimetricTraining")
    assert state["step"] == 60 and state["config"] == train_cfg


# -- determinism ----------------------------------------------------------------------------------
@pytest.mark.slow  # worker processes or training runs in subprocesses
def test_same_config_and_seed_give_the_same_run(tmp_path):
    """CPU. (On a GPU only the neural parts differ: cuBLAS and atomics reorder float sums.)"""
    runs = []
    for name in ("a", "b"):
        cmd = [sys.executable, "-m", "train.dknn", "env=cartpole", "n_episodes=8",
               "test_episodes=2", "k=3", f"run_root={tmp_path}", f"run_name={name}",
               "progress=false"]
        env = dict(os.environ, PYTHONHASHSEED=str(len(runs) + 1))  # hash order must not matter
        r = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
        assert r.returncode == 0, r.stderr[-3000:]
        runs.append(tmp_path / name)
    a, b = runs
    za, zb = np.load(a / "transitions.npz"), np.load(b / "transitions.npz")
    assert za.files == zb.files
    for f in za.files:
        np.testing.assert_array_equal(za[f], zb[f], err_msg=f)
    ma, mb = (json.loads((r / "metrics.json").read_text()) for r in runs)
    assert ma["graph"]["nodes"] == mb["graph"]["nodes"] and ma["graph"]["edges"] == mb["graph"]["edges"]
    for method in ("tsdl", "l2"):
        for key in ("returns", "mean", "value_iterations", "final_residual", "undefined",
                    "partial", "landmark_fallback"):
            assert ma[method][key] == mb[method][key], (method, key)
    ca, cb = (yaml.safe_load((r / "config.yaml").read_text()) for r in runs)
    assert set(ca) == set(config_fields(DkNNConfig))  # resolved: every key, defaults filled in
    assert {k: v for k, v in ca.items() if k != "run_name"} == \
        {k: v for k, v in cb.items() if k != "run_name"}
    assert ca["k"] == 3 and ca["k_landmark"] == DkNNConfig().k_landmark

    # from Python: graph, distances and Q tables, fitted twice from scratch
    tr = T.Transitions.load(a / "transitions.npz")
    out = []
    for _ in range(2):
        g = T.TSDLGraph.build(tr, 0.25)
        gd = T.GraphDistance(g)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            q = [T.DkNN(d, tr, k=3).fit() for d in (gd, T.L2Distance())]
        out.append((g, gd.pairwise(g.states_[:100], g.states_), q))
    (g1, d1, q1), (g2, d2, q2) = out
    assert g1.n_nodes == ma["graph"]["nodes"] and g1.n_edges == ma["graph"]["edges"]
    assert (g1.adjacency_ != g2.adjacency_).nnz == 0
    np.testing.assert_array_equal(d1, d2)
    for m1, m2 in zip(q1, q2):
        np.testing.assert_array_equal(m1.q_, m2.q_)
        np.testing.assert_array_equal(m1.neighbors_, m2.neighbors_)
        assert m1.n_iter_ == m2.n_iter_
    assert [m.n_iter_ for m in q1] == [ma["tsdl"]["value_iterations"], ma["l2"]["value_iterations"]]
