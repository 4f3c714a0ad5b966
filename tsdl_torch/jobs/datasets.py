"""The dataset job, for any OGBench dataset (the PointMazes and the manipulation sets): the
dataset -> the exact graph and the neural quasimetric -> every distance measured against the
family's ground truth (:mod:`tsdl_torch.jobs.families`: the true steps of a maze, the fewest
presses of a puzzle, the cubes' travel).

Stages (``stages=``), each resumable: a finished stage's output is reused by the next run.

* ``data``: the dataset by OGBench's protocol (:func:`tsdl_torch.mazes.collect_dataset`,
  :func:`tsdl_torch.manipulation.collect_dataset`), made
  in seeded chunks of episodes under ``<data_dir>/<stem>/`` and written in OGBench's layout as
  ``<data_dir>/<stem>.npz`` with its ``-val.npz`` (a tenth more episodes, other seeds); the
  stem is OGBench's dataset name, with suffixes for another seed, size or noise
  (:func:`dataset_files`).
* ``graph``: the TSDL graph (Algorithm 1 with the family's recommended settings unless the
  config gives them) -> ``graph.pt``; a saved graph of other settings is refused.
* ``neural``: a QuasimetricDistance fitted to it (resumable, ``checkpoint.pt``) -> ``model.pt``.
* ``evaluate``: exact, neural, L2 and an Isomap-style undirected geodesic against the family's
  truth on its pair sets (a maze: dataset states, novel positions uniform over free space,
  OGBench's task starts and goals to many positions, split near / far and through a wall / not;
  a manipulation set: dataset states, and dataset states to validation goals); then the same
  for graph and network fitted on a ``subsample`` of the episodes; and, for a maze, the
  distance field from one task goal as an image.

Every stage's seconds and peak memory go to ``metrics.json``, TensorBoard and
``results/<family>/<dataset>.json``.
"""
from __future__ import annotations

import contextlib
import json
import math
import resource
import sys
import time
from pathlib import Path

import numpy as np

from .. import collection
from .._io import atomic_path, write_json
from .._threads import bound_heap, set_threads
from ..checkpoint import load
from ..config import config_dict, parse_args, subconfig
from ..data import Transitions
from ..distances import GraphDistance, L2Distance
from ..graph import TSDLGraph
from ..quasimetric import QuasimetricDistance, TrainConfig
from .config import DatasetJobConfig
from .families import family_of
from .quasimetric import fit_in_run
from .runlog import Run

STAGES = ("data", "graph", "neural", "evaluate")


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
def family(cfg):
    """The config's family, its dataset type checked against it."""
    f = family_of(cfg.env)
    if cfg.dataset_type not in f.dataset_types:
        raise ValueError(f"dataset_type must be one of {list(f.dataset_types)} for {cfg.env}; "
                         f"got {cfg.dataset_type!r}")
    return f


def noise_of(cfg):
    """The config's collection noise, else the family's recipe's."""
    return family(cfg).recipe_noise if cfg.noise is None else cfg.noise


def _stem(cfg, seed):
    f = family(cfg)
    return collection.dataset_stem(f.dataset_name(cfg.env, cfg.dataset_type), seed,
                                   episodes_of(cfg), f.recipe(cfg.env, cfg.dataset_type),
                                   noise_of(cfg), f.recipe_noise)


def dataset_files(cfg):
    """``(name, training file, validation file, chunk folder)`` of the config's dataset, keyed
    by what changes it (:func:`tsdl_torch.collection.dataset_stem`): OGBench's file names for
    its recipe at seed 0, ``<name>-seed<s>`` for another seed, ``<name>-<n>x<steps>`` for
    another size, ``-noise<x>`` for another noise."""
    name = family(cfg).dataset_name(cfg.env, cfg.dataset_type)
    stem = _stem(cfg, cfg.seed)
    root = collection.data_dir(cfg.data_dir)
    return name, root / f"{stem}.npz", root / f"{stem}-val.npz", root / stem


#: Keys that change no figure of a run: a run that changes only these, or the seeds (whose rows
#: and files are their own), writes into ``results_root`` as the config's own run does.
NEUTRAL_KEYS = frozenset({"threads", "device", "progress", "stages", "distances", "policies",
                          "record", "run_root", "run_name", "data_dir", "results_root",
                          "chunk_episodes", "checkpoint_every", "seed", "goal_seed", "workers"})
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
    if cfg.run_name is not None:
        return Path(cfg.run_root) / cfg.run_name
    import dataclasses
    keys = {f.name for f in dataclasses.fields(DatasetJobConfig)} - DATASET_KEYS
    job = "mazes" if family(cfg).name == "pointmaze" else "dataset"
    return Path(cfg.run_root) / f"{_stem(cfg, 0)}__{job}__{cfg.seed}{tag(variant_of(cfg, keys))}"


def results_root(cfg):
    """``cfg.results_root``, else ``results/<family>``."""
    return Path(cfg.results_root or f"results/{family(cfg).name}")


def results_dir(cfg, run_dir):
    """Where a run writes its result files: ``results_root`` for the config's own run (or one
    that changes only neutral keys and seeds); ``<run_dir>/results`` for a variant, so that a
    trial never replaces a committed figure."""
    return Path(run_dir) / "results" if variant_of(cfg) else results_root(cfg)


def make_dataset(cfg, progress=False):
    """The dataset of ``cfg`` in OGBench's layout, made (or finished) in chunks of
    ``cfg.chunk_episodes`` episodes (:func:`tsdl_torch.collection.make_dataset`); returns the
    path of the training file."""
    n_episodes, steps = episodes_of(cfg)
    _, train, _, chunks = dataset_files(cfg)
    kwargs = dict(env_name=cfg.env, dataset_type=cfg.dataset_type, episode_steps=steps,
                  noise=noise_of(cfg), seed=cfg.seed)
    return collection.make_dataset(family(cfg).collector(), kwargs, n_episodes, train.parent,
                                   chunks.name, cfg.chunk_episodes, workers=cfg.workers,
                                   progress=progress)[0]


def episodes_of(cfg):
    n, steps = family(cfg).recipe(cfg.env, cfg.dataset_type)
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
    settings = graph_settings(cfg)
    if path.exists():
        gd = load(path)
        # the network and the results build on this graph: reusing one made with another
        # neighbourhood would silently answer for the wrong config
        saved = gd.graph.params
        was = dict(epsilon=saved["epsilon"], n_neighbors=saved.get("n_neighbors"),
                   standardize=saved.get("standardize", False))
        if was != settings:
            raise ValueError(
                f"{path} was built with {', '.join(f'{k}={v}' for k, v in was.items())}, but "
                f"the config asks for {', '.join(f'{k}={v}' for k, v in settings.items())}: "
                f"give the run another run_name, or delete the run folder {folder} to rebuild "
                f"its graph and network")
        # facts of the file, for a run whose records were lost with the process that built it
        stage.run.metrics.setdefault(f"{name}graph", _graph_record(gd.graph))
        return gd
    with stage(f"{name}graph"):
        g = TSDLGraph.build(tr, **settings)
        gd = GraphDistance(g, k_landmark=cfg.k_landmark)
        # before the stage ends, so that its record on disk holds it
        stage.run.metrics[f"{name}graph"] = _graph_record(g)
    gd.save(path)
    return gd


def _graph_record(g):
    return dict(nodes=g.n_nodes, edges=g.n_edges, epsilon=g.params["epsilon"],
                n_neighbors=g.params.get("n_neighbors"),
                standardize=g.params.get("standardize", False),
                edges_per_node=g.n_edges / g.n_nodes)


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


def job_main(config_cls, run, write_report, argv=None, description=None):
    """The command line of the dataset and goal jobs: run the job on the parsed config, or
    with ``--report`` write the family's report from its results folder. Returns 0."""
    argv = list(sys.argv[1:] if argv is None else argv)
    report = "--report" in argv
    cfg = parse_args(config_cls, [a for a in argv if a != "--report"], description=description)
    if report:
        print(write_report(results_root(cfg)))
    else:
        run(cfg)
    return 0


def graph_settings(cfg):
    """``TSDLGraph.build``'s epsilon, n_neighbors and standardize: the config's where it gives
    them, else the family's recommended ones (``n_neighbors=0``: no k-nearest rule)."""
    out = dict(family(cfg).graph_settings(cfg.env))
    for key in ("epsilon", "n_neighbors", "standardize"):
        if getattr(cfg, key) is not None:
            out[key] = getattr(cfg, key)
    out["n_neighbors"] = out["n_neighbors"] or None
    return out


def isomap_of(cfg, tr):
    """An Isomap-style distance: the undirected graph over the states, with the TSDL graph's
    neighbourhoods and every edge (transitions too) weighing its L2 length."""
    return GraphDistance(TSDLGraph.build(tr, weighting="l2", directed=False,
                                         **graph_settings(cfg)))


# -- evaluation --------------------------------------------------------------------------------
def pair_sets(cfg, tr):
    """The family's pair sets: name -> (sources, targets), drawn with ``cfg.pair_seed``."""
    return family(cfg).pair_sets(cfg, tr, np.random.default_rng(cfg.pair_seed))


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
    set -> split -> distance -> metrics; and the seconds of each distance on each set. Empty
    where the family has no truth for the environment (scene)."""
    out, seconds = {}, {}
    for set_name, (X, Y) in sets.items():
        with stage(f"{label}truth_{set_name}"):
            known = family(cfg).truth(cfg.env, X, Y)
        if known is None:
            continue
        truth, splits = known
        out[set_name] = {s: {} for s in splits}
        for dist_name, dist in distances.items():
            t0 = time.perf_counter()
            with stage(f"{label}{dist_name}_{set_name}"):
                pred = dist.pairwise(X, Y)
            seconds[f"{dist_name}/{set_name}"] = time.perf_counter() - t0
            for split, mask in splits.items():
                out[set_name][split][dist_name] = agreement(pred[mask], truth[mask])
    return out, seconds


# -- the job -----------------------------------------------------------------------------------
def run_dataset(cfg: DatasetJobConfig):
    """Run the stages of ``cfg``; returns the metrics (also in ``metrics.json``)."""
    set_threads(cfg.threads)
    bound_heap()  # a 1M-state fit otherwise fragments the heap to 11-12 GB
    name = family(cfg).dataset_name(cfg.env, cfg.dataset_type)
    folder = run_folder(cfg)  # a fixed name: running the job again resumes it
    cfg.run_name, cfg.run_root = folder.name, str(folder.parent)
    run = Run(cfg, name, "dataset")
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
        with stage("landmarks"):
            marks = family(cfg).landmarks(cfg, tr, distances)
        if marks is not None:
            m["landmarks"] = marks
            print(f"landmarks passing the goal's success test, of {marks['k']}: " + "; ".join(
                f"{k}: " + " ".join(str(v[f'task{t}']) for t in range(1, 6))
                + f", validation median {v['validation_median']:g}"
                for k, v in marks.items() if isinstance(v, dict)), flush=True)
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
        results = results_dir(cfg, run.dir)
        results.mkdir(parents=True, exist_ok=True)
        if results != results_root(cfg):
            print(f"a variant of the config ({variant_of(cfg)}): its results go to {results}, "
                  f"not {results_root(cfg)}", flush=True)
        stem = dataset_files(cfg)[3].name  # the dataset file's stem: size and seed
        if "dataset" in m["full"]:
            scales = {k: v["scale"] for k, v in m["full"]["dataset"]["all"].items()}
            fig = family(cfg).field_figure(cfg, {k: distances[k] for k in ("exact", "neural")
                                                 if k in distances}, scales)
            if fig is not None:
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
                for s in m.get("full", {}) for d in ("exact", "neural")
                if d in m["full"][s]["all"]})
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
    files = sorted(root.glob("*-v0*.json"))  # and <dataset>-seed<s>.json
    if not files:
        raise ValueError(f"no dataset results in {root} (python -m train.datasets writes them)")
    runs = {f.stem: json.loads(f.read_text()) for f in files}
    out = [f"# {root.name}: the distances against the truth", "",
           f"Written by `python -m train.datasets --report` from `{root}/*.json`.", "",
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
    out += ["## Splits (fitted on every episode): near and far (a maze: two cells; a puzzle: "
            "two presses; cubes: 10 cm), through a wall and not (a maze)", "",
            "| dataset | pairs | split | exact | neural | isomap | l2 |",
            "|---|---|---|---|---|---|---|"]
    for name, m in runs.items():
        for set_name, splits in m.get("full", {}).items():
            for split in (s for s in splits if s != "all"):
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
