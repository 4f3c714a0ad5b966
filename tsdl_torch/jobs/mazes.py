"""The PointMaze job: an OGBench dataset -> the exact graph and the neural quasimetric ->
every distance measured against the true steps.

Stages (``stages=``), each resumable: a finished stage's output is reused by the next run.

* ``data``: the dataset by OGBench's protocol (:func:`tsdl_torch.mazes.collect_dataset`), made
  in seeded chunks of episodes under ``<data_dir>/<stem>/`` and written in OGBench's layout as
  ``<data_dir>/<stem>.npz`` with its ``-val.npz`` (a tenth more episodes, other seeds); the
  stem is OGBench's dataset name, with suffixes for another seed, size or noise
  (:func:`dataset_files`).
* ``graph``: the TSDL graph (Algorithm 1, ``epsilon`` in raw xy units) -> ``graph.pt``; a
  saved graph of another ``epsilon`` or ``n_neighbors`` than the config's is refused.
* ``neural``: a QuasimetricDistance fitted to it (resumable, ``checkpoint.pt``) -> ``model.pt``.
* ``evaluate``: exact, neural, L2 and an Isomap-style undirected geodesic against
  :func:`~tsdl_torch.mazes.shortest_steps` on three pair sets (dataset states, novel positions
  uniform over free space, OGBench's task starts and goals to many positions), split near / far
  and through a wall / not; then the same for graph and network fitted on a ``subsample`` of the
  episodes; and the distance field from one task goal as an image.

Every stage's seconds and peak memory go to ``metrics.json``, TensorBoard and
``results/pointmaze/<dataset>.json``.
"""
from __future__ import annotations

import contextlib
import json
import math
import resource
import time
from pathlib import Path

import numpy as np

from .. import collection
from .._io import atomic_path, write_json
from .._threads import set_threads
from ..checkpoint import load
from ..config import config_dict, subconfig
from ..data import Transitions
from ..distances import GraphDistance, L2Distance
from ..graph import TSDLGraph
from ..quasimetric import QuasimetricDistance, TrainConfig
from .config import MazeJobConfig
from .quasimetric import fit_in_run
from .runlog import Run

STAGES = ("data", "graph", "neural", "evaluate")
#: A pair is near when its true distance is at most two cells (in steps).
NEAR_CELLS = 2


# -- stage bookkeeping -----------------------------------------------------------------------
def _peak_rss_reset():
    """Reset the kernel's peak-RSS mark of this process (Linux); False where it cannot."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def _peak_rss_gb():
    with contextlib.suppress(OSError):
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20


class Stages:
    """Seconds and peak memory of each stage, into the run's metrics and TensorBoard."""

    def __init__(self, run):
        self.run = run
        self.times = run.metrics.setdefault("stages", {})

    @contextlib.contextmanager
    def __call__(self, name):
        exact = _peak_rss_reset()
        t0 = time.perf_counter()
        yield
        rec = dict(seconds=time.perf_counter() - t0, peak_gb=_peak_rss_gb(),
                   peak_is_stage=exact)
        self.times[name] = rec
        # at once, not at the end: a run killed in a later stage keeps this one's record
        write_json(self.run.dir / "metrics.json", self.run.metrics)
        self.run.scalar(f"stage/{name}_seconds", rec["seconds"])
        self.run.scalar(f"stage/{name}_peak_gb", rec["peak_gb"])
        print(f"[{name}] {rec['seconds']:.1f} s, peak {rec['peak_gb']:.2f} GB", flush=True)


# -- data --------------------------------------------------------------------------------------
#: OGBench's noise of the maze oracle (``generate_locomaze.py``); another one keys the file.
RECIPE_NOISE = 0.5


def _stem(cfg, seed):
    from .. import mazes
    name = mazes.dataset_name(cfg.env, cfg.dataset_type)
    return collection.dataset_stem(name, seed, episodes_of(cfg),
                                   mazes.recipe(cfg.env, cfg.dataset_type), cfg.noise,
                                   RECIPE_NOISE)


def dataset_files(cfg):
    """``(name, training file, validation file, chunk folder)`` of the config's dataset, keyed
    by what changes it (:func:`tsdl_torch.collection.dataset_stem`): OGBench's file names for
    its recipe at seed 0, ``<name>-seed<s>`` for another seed, ``<name>-<n>x<steps>`` for
    another size, ``-noise<x>`` for another noise."""
    from .. import mazes
    name = mazes.dataset_name(cfg.env, cfg.dataset_type)
    stem = _stem(cfg, cfg.seed)
    root = collection.data_dir(cfg.data_dir)
    return name, root / f"{stem}.npz", root / f"{stem}-val.npz", root / stem


#: Keys that change no figure of a run: a run that changes only these, or the seeds (whose rows
#: and files are their own), writes into ``results_root`` as the config's own run does.
NEUTRAL_KEYS = frozenset({"threads", "device", "progress", "stages", "distances", "record",
                          "run_root", "run_name", "data_dir", "results_root", "chunk_episodes",
                          "checkpoint_every", "seed", "goal_seed"})
#: Keys that the dataset's file name carries (dataset_files): not repeated in a run's tag.
DATASET_KEYS = frozenset({"n_episodes", "episode_steps", "noise"})


def variant_of(cfg, keys=None):
    """The figure-changing keys that the command line changed from the config's file (all of
    them, or those among ``keys``): a non-empty answer makes the run a variant."""
    from ..config import changed
    return {k: v for k, v in sorted(changed(cfg).items())
            if k not in NEUTRAL_KEYS and (keys is None or k in keys)}


def tag(changes):
    """A run folder's suffix for ``changes``: ``__key=value,...``, or a hash when long."""
    if not changes:
        return ""
    text = ",".join(f"{k}={v}" for k, v in changes.items())
    text = "".join(c if c.isalnum() or c in "=,.-_" else "-" for c in text)
    if len(text) > 60:
        import hashlib
        text = "variant-" + hashlib.sha1(text.encode()).hexdigest()[:10]
    return "__" + text


def run_folder(cfg):
    """The maze job's run folder for ``cfg``: ``<run_root>/<dataset>__mazes__<seed>``, the
    dataset's name carrying a size or noise other than the recipe's
    (``pointmaze-medium-navigate-v0-50x1001__mazes__0``), with the tag of the graph, network
    and evaluation keys the command line changed, or ``run_name``."""
    from .config import MazeJobConfig
    if cfg.run_name is not None:
        return Path(cfg.run_root) / cfg.run_name
    import dataclasses
    keys = {f.name for f in dataclasses.fields(MazeJobConfig)} - DATASET_KEYS
    return Path(cfg.run_root) / f"{_stem(cfg, 0)}__mazes__{cfg.seed}{tag(variant_of(cfg, keys))}"


def results_dir(cfg, run_dir):
    """Where a run writes its result files: ``results_root`` for the config's own run (or one
    that changes only neutral keys and seeds); ``<run_dir>/results`` for a variant, so that a
    trial never replaces a committed figure."""
    return Path(run_dir) / "results" if variant_of(cfg) else Path(cfg.results_root)


def make_dataset(cfg, progress=False):
    """The dataset of ``cfg`` in OGBench's layout, made (or finished) in chunks of
    ``cfg.chunk_episodes`` episodes (:func:`tsdl_torch.collection.make_dataset`); returns the
    path of the training file."""
    from .. import mazes
    n_episodes, steps = episodes_of(cfg)
    _, train, _, chunks = dataset_files(cfg)
    kwargs = dict(env_name=cfg.env, dataset_type=cfg.dataset_type, episode_steps=steps,
                  noise=cfg.noise, seed=cfg.seed)
    return collection.make_dataset(mazes.collect_dataset, kwargs, n_episodes, train.parent,
                                   chunks.name, cfg.chunk_episodes, progress=progress)[0]


def episodes_of(cfg):
    from .. import mazes
    n, steps = mazes.recipe(cfg.env, cfg.dataset_type)
    return cfg.n_episodes or n, cfg.episode_steps or steps


def subsample(tr, fraction, seed):
    """The transitions of a random ``fraction`` of the episodes."""
    eps = np.unique(tr.episodes)
    keep = np.random.default_rng(seed).choice(eps, max(1, int(round(fraction * len(eps)))),
                                              replace=False)
    return tr.subset(np.isin(tr.episodes, keep))


# -- graph and network -------------------------------------------------------------------------
def graph_of(cfg, tr, folder, stage, name):
    """The GraphDistance of ``tr`` (``folder/graph.pt``, built once)."""
    path = folder / "graph.pt"
    eps, k = neighbourhood(cfg)
    if path.exists():
        gd = load(path)
        # the network and the results build on this graph: reusing one made with another
        # neighbourhood would silently answer for the wrong config
        saved = gd.graph.params
        if (saved["epsilon"], saved.get("n_neighbors")) != (eps, k):
            raise ValueError(
                f"{path} was built with epsilon={saved['epsilon']}, n_neighbors="
                f"{saved.get('n_neighbors')}, but the config asks for epsilon={eps}, "
                f"n_neighbors={k}: give the run another run_name, or delete the run folder "
                f"{folder} to rebuild its graph and network")
        # facts of the file, for a run whose records were lost with the process that built it
        stage.run.metrics.setdefault(f"{name}graph", _graph_record(gd.graph))
        return gd
    with stage(f"{name}graph"):
        g = TSDLGraph.build(tr, eps, n_neighbors=k)
        gd = GraphDistance(g, k_landmark=cfg.k_landmark)
        # before the stage ends, so that its record on disk holds it
        stage.run.metrics[f"{name}graph"] = _graph_record(g)
    gd.save(path)
    return gd


def _graph_record(g):
    return dict(nodes=g.n_nodes, edges=g.n_edges, epsilon=g.params["epsilon"],
                n_neighbors=g.params.get("n_neighbors"), edges_per_node=g.n_edges / g.n_nodes)


def network_of(cfg, gd, tr, folder, stage, name, time_limit, writer):
    """The QuasimetricDistance fitted to ``gd``: ``folder/model.pt`` once the fit has ended
    (its ``checkpoint.pt`` is then removed), else the fit, resumed from ``checkpoint.pt``."""
    import dataclasses

    import torch
    path = folder / "model.pt"
    if path.exists() and not (folder / "checkpoint.pt").exists():
        return saved_network(path, cfg)
    with stage(f"{name}neural"):
        torch.manual_seed(cfg.seed)
        model = QuasimetricDistance(tr.state_dim, **cfg.model_options()).to(cfg.device)
        train = dataclasses.replace(subconfig(TrainConfig, cfg), time_limit=time_limit)
        trainer = fit_in_run(model, gd, tr, train, folder, writer=writer, resume=True,
                             checkpoint_every=cfg.checkpoint_every,
                             job_config=config_dict(cfg), progress=cfg.progress)
    (folder / "checkpoint.pt").unlink(missing_ok=True)  # finished: model.pt is the result
    stage.run.metrics[f"{name}neural"] = dict(
        steps=trainer.step_, final=trainer.history_[-1] if trainer.history_ else {})
    return load(path, device=cfg.device)


def saved_network(path, cfg):
    """The network at ``path``, refused when it was made with other model options than the
    config's (a config that turns on Fourier features must not answer with a plain network)."""
    model = load(path, device=cfg.device)
    want = cfg.model_options()
    changed = sorted(k for k, v in want.items() if model.config.get(k) != v)
    if changed:
        raise ValueError(
            f"{path} was fitted with {', '.join(f'{k}={model.config.get(k)!r}' for k in changed)}"
            f", but the config asks for {', '.join(f'{k}={want[k]!r}' for k in changed)}: give "
            f"the run another run_name, or delete {path} to fit the network again")
    return model


def neighbourhood(cfg):
    """``(epsilon, n_neighbors)`` of the maze's graphs: the config's, else the maze's."""
    from .. import mazes
    eps = cfg.epsilon if cfg.epsilon is not None else mazes.EPSILON[cfg.env]
    k = mazes.N_NEIGHBORS if cfg.n_neighbors is None else cfg.n_neighbors
    return eps, k or None


def isomap_of(cfg, tr):
    """An Isomap-style distance: the undirected graph over the states, with the TSDL graph's
    neighbourhoods and every edge (transitions too) weighing its L2 length."""
    eps, k = neighbourhood(cfg)
    return GraphDistance(TSDLGraph.build(tr, eps, weighting="l2", directed=False,
                                         n_neighbors=k))


# -- evaluation --------------------------------------------------------------------------------
def pair_sets(cfg, tr):
    """The three pair sets: name -> (sources, targets). Dataset states are drawn from the
    batch's observations, novel positions uniformly over the free space, the task set from
    OGBench's five task starts and goals to novel positions."""
    from .. import mazes
    rng = np.random.default_rng(cfg.pair_seed)
    obs = tr.observations
    starts, goals = mazes.task_goals(cfg.env)
    return {
        "dataset": (obs[rng.choice(len(obs), cfg.pair_sources, replace=False)],
                    obs[rng.choice(len(obs), cfg.pair_targets, replace=False)]),
        "novel": (mazes.sample_free(cfg.env, cfg.pair_sources, rng),
                  mazes.sample_free(cfg.env, cfg.pair_targets, rng)),
        "tasks": (np.concatenate([starts, goals]),
                  mazes.sample_free(cfg.env, cfg.pair_targets, rng)),
    }


def agreement(pred, true):
    """Spearman correlation, the fitted scale (median of true / predicted over the pairs
    finite in both), the median relative error of the scaled distance (an unreachable
    prediction counts as an infinite error) and the share of truly reachable pairs the
    distance calls unreachable."""
    from scipy.stats import spearmanr
    fin = np.isfinite(true) & (true > 0)
    both = fin & np.isfinite(pred) & (pred > 0)
    if not both.any():
        return dict(spearman=math.nan, scale=math.nan, median_rel_error=math.nan,
                    unreachable=float(np.mean(~np.isfinite(pred[fin]))) if fin.any() else 0.0,
                    pairs=int(fin.sum()))
    scale = float(np.median(true[both] / pred[both]))
    err = np.where(np.isfinite(pred[fin]), np.abs(scale * pred[fin] - true[fin]) / true[fin],
                   np.inf)
    return dict(spearman=float(spearmanr(pred[fin], true[fin]).statistic), scale=scale,
                median_rel_error=float(np.median(err)),
                unreachable=float(np.mean(~np.isfinite(pred[fin]))), pairs=int(fin.sum()))


def compare(cfg, sets, distances, stage, label):
    """Every distance against the truth on every pair set and split: nested dict
    set -> split -> distance -> metrics; and the seconds of each distance on each set."""
    from .. import mazes
    out, seconds = {}, {}
    for set_name, (X, Y) in sets.items():
        with stage(f"{label}truth_{set_name}"):
            truth = mazes.shortest_steps(cfg.env, X, Y)
            wall = mazes.crosses_wall(cfg.env, X, Y)
        near = truth <= NEAR_CELLS * mazes.maze_layout(cfg.env).maze_unit / mazes.STEP_SIZE
        splits = dict(all=np.ones_like(near), near=near, far=~near, wall=wall, open=~wall)
        out[set_name] = {s: {} for s in splits}
        for dist_name, dist in distances.items():
            t0 = time.perf_counter()
            with stage(f"{label}{dist_name}_{set_name}"):
                pred = dist.pairwise(X, Y)
            seconds[f"{dist_name}/{set_name}"] = time.perf_counter() - t0
            for split, mask in splits.items():
                out[set_name][split][dist_name] = agreement(pred[mask], truth[mask])
    return out, seconds


def field_figure(cfg, distances, scales):
    """The distance field to one task goal over the maze: truth and each distance (scaled)."""
    from .._extras import require
    from .. import mazes
    Figure = require("matplotlib.figure", "the distance-field image").Figure
    lay = mazes.maze_layout(cfg.env)
    _, goals = mazes.task_goals(cfg.env)
    goal = goals[cfg.field_task - 1][None]
    h, w = lay.maze_map.shape
    step = lay.maze_unit / 8
    xs = np.arange(-lay.offset[0] - lay.maze_unit / 2, -lay.offset[0] + (w - 0.5) * lay.maze_unit,
                   step) + step / 2
    ys = np.arange(-lay.offset[1] - lay.maze_unit / 2, -lay.offset[1] + (h - 0.5) * lay.maze_unit,
                   step) + step / 2
    gx, gy = np.meshgrid(xs, ys)
    P = np.stack([gx.ravel(), gy.ravel()], 1)
    free = mazes.free_mask(cfg.env, P)
    panels = {"truth": np.full(len(P), np.nan)}
    panels["truth"][free] = mazes.shortest_steps(cfg.env, P[free], goal)[:, 0]
    for name, dist in distances.items():
        v = np.full(len(P), np.nan)
        v[free] = scales.get(name, 1.0) * dist.pairwise(P[free], goal)[:, 0]
        panels[name] = v
    hi = np.nanpercentile(panels["truth"], 99)
    fig = Figure(figsize=(4 * len(panels), 4), layout="constrained")
    axes = fig.subplots(1, len(panels))
    for ax, (name, v) in zip(np.atleast_1d(axes), panels.items()):
        im = ax.imshow(np.minimum(v, hi).reshape(gx.shape), origin="lower", cmap="viridis",
                       vmin=0, vmax=hi, extent=(xs[0], xs[-1], ys[0], ys[-1]))
        ax.plot(*goal[0], marker="*", color="red", ms=12)
        ax.set_title(name if name == "truth" else f"{name} (x{scales.get(name, 1.0):.2f})")
        ax.set_xticks([])
        ax.set_yticks([])
    fig.colorbar(im, ax=axes, shrink=0.8, label=f"steps to task {cfg.field_task}'s goal")
    return fig


# -- the job -----------------------------------------------------------------------------------
def run_mazes(cfg: MazeJobConfig):
    """Run the stages of ``cfg``; returns the metrics (also in ``metrics.json``)."""
    from .. import mazes
    set_threads(cfg.threads)
    name = mazes.dataset_name(cfg.env, cfg.dataset_type)
    folder = run_folder(cfg)  # a fixed name: running the job again resumes it
    cfg.run_name, cfg.run_root = folder.name, str(folder.parent)
    run = Run(cfg, name, "mazes")
    earlier = run.dir / "metrics.json"
    if earlier.exists():  # a resumed run keeps the records of the stages it reuses
        run.metrics.update(json.loads(earlier.read_text()))
    stage = Stages(run)
    m = run.metrics
    m.update(run_dir=str(run.dir), dataset=name)
    reused = all(p.exists() for p in dataset_files(cfg)[1:3])
    # like the graph's: a reused dataset keeps the record of the run that made it
    with contextlib.nullcontext() if reused else stage("data"):
        path = make_dataset(cfg, cfg.progress)
        tr = Transitions.from_ogbench(path)
    m["data"] = dict(path=str(path), transitions=len(tr), episodes=tr.n_episodes)
    if cfg.stages == ["data"]:
        run.finish({})
        return m
    gd = graph_of(cfg, tr, run.dir, stage, "")
    distances = {"exact": gd}
    if "neural" in cfg.stages:
        distances["neural"] = network_of(cfg, gd, tr, run.dir, stage, "", cfg.time_limit,
                                         run.writer)
    if "evaluate" in cfg.stages:
        with stage("isomap_graph"):
            distances["isomap"] = isomap_of(cfg, tr)
        distances["l2"] = L2Distance()
        sets = pair_sets(cfg, tr)
        m["full"], m["full_seconds"] = compare(cfg, sets, distances, stage, "")
        if cfg.subsample:
            sub = subsample(tr, cfg.subsample, cfg.seed)
            folder = run.dir / "subsample"
            folder.mkdir(exist_ok=True)
            sgd = graph_of(cfg, sub, folder, stage, "sub_")
            sub_d = {"exact": sgd}
            if "neural" in cfg.stages:
                sub_d["neural"] = network_of(cfg, sgd, sub, folder, stage, "sub_",
                                             cfg.subsample_time_limit, None)
            sub_d["isomap"] = isomap_of(cfg, sub)
            sub_d["l2"] = L2Distance()
            m["subsample"], m["subsample_seconds"] = compare(cfg, sets, sub_d, stage, "sub_")
            m["subsample_transitions"] = len(sub)
        scales = {k: v["scale"] for k, v in m["full"]["dataset"]["all"].items()}
        fig = field_figure(cfg, {k: distances[k] for k in ("exact", "neural")
                                 if k in distances}, scales)
        results = results_dir(cfg, run.dir)
        results.mkdir(parents=True, exist_ok=True)
        if results != Path(cfg.results_root):
            print(f"a variant of the config ({variant_of(cfg)}): its results go to {results}, "
                  f"not {cfg.results_root}", flush=True)
        stem = dataset_files(cfg)[3].name  # the dataset file's stem: size and seed
        fig.savefig(results / f"{stem}_field.png", dpi=90)
        run.writer.add_figure("distance_field", fig, 0)
        for set_name, splits in m["full"].items():
            for dist_name, rec in splits["all"].items():
                run.scalar(f"{set_name}/{dist_name}_spearman", rec["spearman"])
                run.scalar(f"{set_name}/{dist_name}_median_rel_error", rec["median_rel_error"])
        record = {k: v for k, v in m.items() if k != "run_dir"}
        result_file = results / f"{stem}.json"
        if result_file.exists():
            # what this run did not record stays as the earlier file has it: a run without
            # the subsample keeps the earlier one's (it does not depend on the full graph or
            # network: its own are fitted on the subsample), and a stage reused without its
            # record (a run folder with no metrics.json: another machine, or a new run folder
            # beside a copied graph) keeps its record and the network's fit figures
            keep = json.loads(result_file.read_text())
            for key, value in keep.items():
                record.setdefault(key, value)
            record["stages"] = {**keep.get("stages", {}), **record["stages"]}
        write_json(result_file, record)
    run.finish({f"hparam/{s}_{d}_spearman": m["full"][s]["all"][d]["spearman"]
                for s in ("dataset", "novel") for d in ("exact", "neural")
                if "full" in m and d in m["full"][s]["all"]})
    if "full" in m:
        print(summary_table(m))
    return m


def summary_table(m):
    """The ``all`` split of every pair set and distance, as a Markdown table."""
    lines = ["| fitted on | pairs | distance | Spearman | scale | median rel. error | "
             "unreachable |", "|---|---|---|---|---|---|---|"]
    for fit in ("full", "subsample"):
        for set_name, splits in m.get(fit, {}).items():
            for dist, r in splits["all"].items():
                lines.append(f"| {fit} | {set_name} | {dist} | {r['spearman']:.3f} | "
                             f"{r['scale']:.3f} | {r['median_rel_error']:.3f} | "
                             f"{r['unreachable']:.3f} |")
    return "\n".join(lines)


# -- the report ------------------------------------------------------------------------------
def write_report(results_root):
    """``results_root/distances.md``: every dataset's results file (other dataset seeds' too,
    ``<dataset>-seed<s>.json``) as tables (the distances against the truth, full and
    subsampled, by pair set and split; the stages' cost)."""
    root = Path(results_root)
    files = sorted(root.glob("pointmaze-*-v0*.json"))  # and <dataset>-seed<s>.json
    if not files:
        raise ValueError(f"no PointMaze results in {root} (python -m train.mazes writes them)")
    runs = {f.stem: json.loads(f.read_text()) for f in files}
    out = ["# PointMaze: the distances against the true steps", "",
           "Written by `python -m train.mazes --report` from `results/pointmaze/*.json`.", "",
           "Spearman / fitted scale / median relative error after the scale (an unreachable "
           "prediction counts as an infinite error); `unreachable`: the share of truly "
           "reachable pairs the distance calls unreachable.", ""]
    for fit in ("full", "subsample"):
        out += [f"## Fitted on {'every episode' if fit == 'full' else 'a subsample'}", "",
                "| dataset | pairs | exact | neural | isomap | l2 |", "|---|---|---|---|---|---|"]
        for name, m in runs.items():
            for set_name, splits in m.get(fit, {}).items():
                cells = [_cell(splits["all"].get(d)) for d in ("exact", "neural", "isomap", "l2")]
                out.append(f"| {name} | {set_name} | " + " | ".join(cells) + " |")
        out.append("")
    out += ["## Splits (fitted on every episode): near (at most two cells) and far, through a "
            "wall and not", "", "| dataset | pairs | split | exact | neural | isomap | l2 |",
            "|---|---|---|---|---|---|---|"]
    for name, m in runs.items():
        for set_name, splits in m.get("full", {}).items():
            for split in ("near", "far", "wall", "open"):
                cells = [_cell(splits[split].get(d)) for d in ("exact", "neural", "isomap", "l2")]
                out.append(f"| {name} | {set_name} | {split} | " + " | ".join(cells) + " |")
    out += ["", "## Cost (2 cores): seconds and peak memory of each stage", "",
            "| dataset | transitions | graph: nodes, edges/node | graph s / GB | exact searches "
            "s | neural fit s (steps) | isomap graph s |", "|---|---|---|---|---|---|---|"]
    for name, m in runs.items():
        st, g = m.get("stages", {}), m.get("graph", {})
        search = sum(v["seconds"] for k, v in st.items() if k.startswith("exact_"))
        neural = (f"{st['neural']['seconds']:.0f} ({m['neural']['steps']})" if "neural" in st
                  else "not fitted")
        graph = st.get("graph")
        out.append(f"| {name} | {m['data']['transitions']} | "
                   + (f"{g['nodes']}, {g['edges_per_node']:.1f}" if g else "") + " | "
                   + (f"{graph['seconds']:.0f} / {graph['peak_gb']:.2f}" if graph else "")
                   + f" | {search:.0f} | {neural} | "
                   f"{st.get('isomap_graph', {}).get('seconds', float('nan')):.0f} |")
    path = root / "distances.md"
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(out) + "\n")
    return path


def _cell(r):
    if r is None:
        return ""
    return (f"{r['spearman']:.3f} / {r['scale']:.2f} / {r['median_rel_error']:.3f}"
            + (f" ({r['unreachable']:.3f} unr.)" if r["unreachable"] else ""))
