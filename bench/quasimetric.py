"""Benchmark: the neural quasimetric on Acrobot (100 random episodes, about 50,000 states).

    python bench/quasimetric.py [--minutes 10] [--heads iqe mrn mlp l2] [--dknn] [--plot PNG]
        [--pools 128 256 512 1024] [key=value ...]

1. Fits each head to the exact TSDL distances under the same time budget and prints a table of
   the held-out metrics on both splits (unseen pairs of training states; pairs with states of
   held-out episodes), and the landmark extension's error on the trajectory split for scale.
2. With ``--dknn``: DkNN with the learned IQE distance against DkNN with the exact distance, on
   Acrobot (100 episodes) and CartPole (200 episodes): mean test return, DkNN.fit seconds,
   milliseconds per action, checkpoint size; and the recall of the pool search against the
   exhaustive search on sampled queries. With ``--episode-bound`` also DkNN with the learned
   distance capped by the steps along the batch's episodes ("neural_episode_bound",
   ``EpisodeBound``).
3. With ``--pools``: for the last head fitted, the k-nearest candidate pool size by size: the
   recall of the exhaustive top 5, the time of one query and DkNN.fit on all samples.

``key=value`` overrides are TrainConfig fields, or the model's (latent_dim, hidden, n_layers,
component_size, reduction, pool); they may come before or after the options.
"""
import argparse
import json
import os
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import torch

import tsdl_torch as T
from tsdl_torch.distances import EpisodeBound
from tsdl_torch.quasimetric import (QuasimetricDistance, Trainer, median_rel_error, topk_hits,
                                    train_config)

METRICS = ["median_rel_error", "spearman", "knn_recall", "knn_recall_exhaustive", "mae"]


def timed(train_kw):
    """A time-budgeted fit: no step cap unless ``steps=`` is given (the default 4,000 steps
    would end a 10-minute Acrobot fit after about 6.5 minutes: 98 ms a step with evaluations)."""
    return {"steps": 10**7, **train_kw}


def fit_head(head, tr, gd, minutes, train_kw, model_kw):
    """A time-budgeted fit of one head: (model, its trainer, the last evaluation, seconds)."""
    torch.manual_seed(0)
    model = QuasimetricDistance(tr.state_dim, head=head, **model_kw)
    t0 = time.perf_counter()
    trainer = Trainer(model, gd, tr, train_config(**timed(train_kw), time_limit=60.0 * minutes))
    trainer.fit()
    return model, trainer, trainer.history_[-1], time.perf_counter() - t0


def checkpoint_mb(model):
    """Size of the model's checkpoint file, in MB."""
    with tempfile.TemporaryDirectory() as tmp:
        model.save(Path(tmp) / "m.pt")
        return os.path.getsize(Path(tmp) / "m.pt") / 2**20


def landmark_baseline(gd, tr, data):
    """The landmark extension on the trajectory split: a graph without the held-out episodes."""
    keep = data.sample_keep
    g2 = T.TSDLGraph.build(tr.subset(keep), gd.graph.params["epsilon"])
    gd2 = T.GraphDistance(g2)
    sp = data.splits["trajectories"]
    states = gd.graph.states_
    dst, true = states[sp["dst"]], sp["d"]
    pred = np.empty(len(true))
    for u in np.unique(sp["src"]):  # one Dijkstra per source
        rows = sp["src"] == u
        pred[rows] = gd2.pairwise(states[[u]], dst[rows])[0]
    fin = np.isfinite(true) & np.isfinite(pred) & (true > 0)
    from scipy.stats import spearmanr
    return dict(median_rel_error=median_rel_error(pred[fin], true[fin]),
                spearman=float(spearmanr(pred[fin], true[fin]).statistic),
                finite_fraction=float(np.isfinite(pred[np.isfinite(true)]).mean()))


def dknn_compare(env, n_episodes, epsilon, model_kw, train_kw, minutes, seeds, test_episodes,
                 save_dir=None, episode_bound=False):
    rows = []
    for seed in seeds:
        tr = T.collect(env, n_episodes, seed)
        gd = T.GraphDistance(T.TSDLGraph.build(tr, epsilon))
        torch.manual_seed(seed)
        q = QuasimetricDistance(tr.state_dim, **model_kw)
        q.fit(gd, tr, cfg=train_config(**timed(train_kw), time_limit=60.0 * minutes, seed=seed),
              progress=False)
        if save_dir:
            Path(save_dir).mkdir(parents=True, exist_ok=True)
            q.save(Path(save_dir) / f"{env.split('/')[-1]}__{seed}.pt")
        out = {"seed": seed}
        dists = [("exact", gd), ("neural", q)]
        if episode_bound:
            dists.append(("neural_episode_bound", EpisodeBound(q, tr)))
        for name, dist in dists:
            t0 = time.perf_counter()
            model = T.DkNN(dist, tr, k=5).fit()
            fit_s = time.perf_counter() - t0
            res = T.evaluate(model, env, test_episodes, seed=10_000 + seed)
            out[name] = dict(mean=res["mean"], std=res["std"], fit_seconds=fit_s,
                             ms_per_step=1000 * res["seconds_per_step"])
        out["checkpoint_mb"] = checkpoint_mb(q)
        out["pool_recall"] = pool_recalls(q, tr, seed, [q.config["pool"]])[0]
        rows.append(out)
        print(json.dumps(out), flush=True)
    return rows


def pool_recalls(model, tr, seed, pools, k=5):
    """Recall of the exhaustive k nearest by the pool search, for each pool size in ``pools``:
    200 states of ``tr`` (drawn with ``seed``) as queries, the action-0 samples as targets."""
    targets = tr.observations[tr.actions == 0]
    queries = tr.observations[np.random.default_rng(seed).choice(len(tr), 200, replace=False)]
    _, exhaustive = model.index(targets, search="exhaustive").query(queries, k)
    out = []
    for pool in pools:
        _, found = model.index(targets, search="pool", pool=pool).query(queries, k)
        hits, total = topk_hits(exhaustive, exhaustive >= 0, found)
        out.append(hits / total)
    return out


def pool_sweep(model, tr, seed, pools):
    """For each pool size: the pool's recall of the exhaustive top 5, the time of one query
    (100 queries, one action's samples as targets) and DkNN.fit on all samples."""
    targets = tr.observations[tr.actions == 0]
    queries = tr.observations[np.random.default_rng(seed).choice(len(tr), 100, replace=False)]
    rows = []
    for pool, recall in zip(pools, pool_recalls(model, tr, seed, pools)):
        index = model.index(targets, search="pool", pool=pool)
        index.query(queries[:1], 5)  # compile and warm up
        t0 = time.perf_counter()
        for x in queries:
            index.query(x[None], 5)
        row = dict(pool=pool, recall=float(recall),
                   ms_per_query=1000 * (time.perf_counter() - t0) / len(queries))
        sized = QuasimetricDistance(**dict(model.config, pool=pool))
        sized.load_state_dict(model.state_dict())  # the same weights, this pool for DkNN
        t0 = time.perf_counter()
        T.DkNN(sized, tr, k=5).fit()
        row["dknn_fit_seconds"] = time.perf_counter() - t0
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


def plot_curves(results, path):
    """Held-out median relative error and Spearman (pairs split) against training time."""
    from matplotlib.figure import Figure
    fig = Figure(figsize=(9, 3.6), layout="constrained")
    ax1, ax2 = fig.subplots(1, 2)
    for head, r in results["heads"].items():
        t = [c["seconds"] / 60 for c in r["curve"]]
        ax1.plot(t, [c["pairs/median_rel_error"] for c in r["curve"]], marker="o", label=head)
        ax2.plot(t, [c["pairs/spearman"] for c in r["curve"]], marker="o", label=head)
    ax1.axhline(0.10, color="k", ls="--", lw=0.8, label="goal")
    ax2.axhline(0.95, color="k", ls="--", lw=0.8, label="goal")
    ax1.set(xlabel="training minutes", ylabel="median relative error (held-out pairs)")
    ax2.set(xlabel="training minutes", ylabel="Spearman (held-out pairs)")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.savefig(path, dpi=110)
    print(f"written {path}")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--minutes", type=float, default=10.0, help="training budget per head")
    p.add_argument("--heads", nargs="*", default=["iqe", "mrn", "mlp", "l2"],
                   help="heads to fit and compare (none: only the --dknn part)")
    p.add_argument("--dknn", action="store_true")
    p.add_argument("--dknn-minutes", type=float, default=5.0)
    p.add_argument("--dknn-episodes", type=int, nargs=2, default=[100, 200],
                   metavar=("ACROBOT", "CARTPOLE"), help="random episodes of the --dknn batches")
    p.add_argument("--save-dknn", metavar="DIR", help="save each --dknn model here")
    p.add_argument("--episode-bound", action="store_true",
                   help="--dknn also with the learned distance capped by the batch's own steps")
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--data-seed", type=int, default=0,
                   help="seed of the Acrobot batch the heads are fitted on (step 1)")
    p.add_argument("--test-episodes", type=int, default=20)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--out", default="bench/quasimetric_results.json")
    p.add_argument("--plot", default="docs/quasimetric_curve.png",
                   help="figure of the held-out error against training time")
    p.add_argument("--replot", metavar="JSON", help="only redraw --plot from a results file")
    p.add_argument("--save", metavar="PT", help="save the last head's fitted model here")
    p.add_argument("--pools", nargs="*", default=[],
                   help="pool sizes to sweep on the last head's model (step 3)")
    p.add_argument("--episodes", type=int, default=100,
                   help="random Acrobot episodes of the batch the heads are fitted on")
    p.add_argument("train", nargs="*", metavar="key=value", help="TrainConfig overrides")
    a = p.parse_args()
    # argparse hands overrides written after --heads to --heads: give them back
    a.train += [h for h in a.heads + a.pools if "=" in h]
    a.heads = [h for h in a.heads if "=" not in h]
    a.pools = [int(p) for p in a.pools if "=" not in p]
    if a.replot:
        plot_curves(json.loads(Path(a.replot).read_text()), a.plot)
        return
    warnings.simplefilter("ignore", RuntimeWarning)
    T.set_threads(a.threads)
    import yaml
    train_kw = {k: yaml.safe_load(v) for k, v in (s.split("=", 1) for s in a.train)}
    model_keys = ("latent_dim", "hidden", "n_layers", "component_size", "reduction", "pool")
    model_kw = {k: train_kw.pop(k) for k in list(train_kw) if k in model_keys}
    results = {"train": train_kw, "model": model_kw, "data_seed": a.data_seed, "heads": {}}

    tr = T.collect("tsdl/Acrobot-v1", a.episodes, a.data_seed)
    gd = T.GraphDistance(T.TSDLGraph.build(tr, 0.13))
    print(f"Acrobot, {a.episodes} random episodes (seed {a.data_seed}): {gd.graph.n_nodes} states, "
          f"{gd.graph.n_edges} edges; "
          f"{a.minutes} min per head, {a.threads} threads")
    data = model = None
    for head in a.heads:
        model, trainer, last, secs = fit_head(head, tr, gd, a.minutes, train_kw, model_kw)
        data = trainer.data
        mb = checkpoint_mb(model)
        results["heads"][head] = dict(seconds=secs, steps=last["step"], final=last, checkpoint_mb=mb,
                                      precision=model.fit_precision_,
                                      curve=[{k: h[k] for k in ("seconds", "pairs/median_rel_error",
                                                                "pairs/spearman")}
                                             for h in model.fit_history_])
        if a.save:
            model.save(a.save)
        table = (f", of them {last['table_step']} of the state table"
                 if "table_step" in last else "")
        print(f"{head}: {last['step']} steps{table} in {secs:.0f} s ({model.fit_precision_} "
              f"encoder); checkpoint {mb:.2f} MB", flush=True)
    header = f"{'split':<13}{'head':<6}" + "".join(f"{m:>23}" for m in METRICS)
    print(header)
    for split in ("pairs", "trajectories"):
        for head, r in results["heads"].items():
            f = r["final"]
            print(f"{split:<13}{head:<6}" + "".join(f"{f.get(f'{split}/{m}', float('nan')):>23.3f}"
                                                  for m in METRICS))
    for head, r in results["heads"].items():
        f = r["final"]
        print(f"{head}: triangle violations {f['triangle_violations']:.4f}, asymmetry error "
              f"{f.get('asymmetry_error', float('nan')):.2f}")
    if data is not None and "trajectories" in data.splits:
        lm = landmark_baseline(gd, tr, data)
        results["landmark_extension"] = lm
        print(f"landmark extension (graph without the held-out episodes), trajectory split: {lm}")

    if a.dknn:
        kw = dict(model_kw)
        results["dknn"] = {
            "acrobot": dknn_compare("tsdl/Acrobot-v1", a.dknn_episodes[0], 0.13, kw, train_kw,
                                    a.dknn_minutes, a.seeds, a.test_episodes, a.save_dknn,
                                    a.episode_bound),
            "cartpole": dknn_compare("tsdl/CartPole-v0", a.dknn_episodes[1], 0.25, kw, train_kw,
                                     a.dknn_minutes, a.seeds, a.test_episodes, a.save_dknn,
                                     a.episode_bound)}
    if a.pools and model is not None:
        results["pools"] = pool_sweep(model, tr, a.data_seed, a.pools)
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(json.dumps(results, indent=2, default=float) + "\n")
        print(f"written {a.out}")
    if a.plot:
        plot_curves(results, a.plot)


if __name__ == "__main__":
    main()
