"""Benchmark: the k-nearest candidate pool of a fitted QuasimetricDistance, pool by pool.

    python bench/quasimetric.py --minutes 10 --heads iqe --data-seed 1 seed=1 --save m.pt --plot ''
    python bench/quasimetric_pool.py m.pt --data-seed 1 [--pools 128 256 512 1024] [--episodes 20]

For each pool size, on the model's Acrobot batch (100 random episodes of ``--data-seed``):
the recall of the exhaustive top 5 (200 sampled states as queries, the action-0 samples as
targets, as ``bench/quasimetric.py --dknn`` measures it), the time of one query, DkNN.fit on
all samples, and with ``--episodes`` the DkNN test return and the acting time per step.
"""
import argparse
import json
import time
import warnings

import numpy as np
import torch

import tsdl_torch as T
from quasimetric import pool_recalls  # bench/ is the script's folder


def model_parser(doc):
    """The arguments of a bench on a saved Acrobot model (shared with quasimetric_dknn_diag)."""
    p = argparse.ArgumentParser(description=doc.splitlines()[0])
    p.add_argument("model", help="a model fitted on Acrobot (bench/quasimetric.py --save)")
    p.add_argument("--data-seed", type=int, default=0, help="seed of the model's batch")
    p.add_argument("--threads", type=int, default=2)
    return p


def load_model_batch(a):
    """The model and its batch (100 random Acrobot episodes of ``a.data_seed``)."""
    warnings.simplefilter("ignore", RuntimeWarning)
    torch.set_num_threads(a.threads)
    return T.collect("tsdl/Acrobot-v1", 100, a.data_seed), T.load(a.model)


def main(argv=None):
    p = model_parser(__doc__)
    p.add_argument("--pools", type=int, nargs="+", default=[128, 256, 512, 1024])
    p.add_argument("--episodes", type=int, default=0, help="DkNN test episodes (0: skip)")
    a = p.parse_args(argv)
    tr, model = load_model_batch(a)
    targets = tr.observations[tr.actions == 0]
    # timed on the first 100 of pool_recalls' 200 queries
    queries = tr.observations[np.random.default_rng(a.data_seed).choice(len(tr), 200,
                                                                      replace=False)[:100]]
    for pool, recall in zip(a.pools, pool_recalls(model, tr, a.data_seed, a.pools)):
        index = model.index(targets, search="pool", pool=pool)
        index.query(queries[:1], 5)  # compile and warm up
        t0 = time.perf_counter()
        for x in queries:
            index.query(x[None], 5)
        row = dict(pool=pool, recall=float(recall),
                   ms_per_query=1000 * (time.perf_counter() - t0) / len(queries))
        model.config["pool"] = pool  # DkNN searches with the model's own pool
        t0 = time.perf_counter()
        dknn = T.DkNN(model, tr, k=5).fit()
        row["dknn_fit_seconds"] = time.perf_counter() - t0
        if a.episodes:
            res = T.evaluate(dknn, "tsdl/Acrobot-v1", a.episodes, seed=10_000 + a.data_seed)
            row.update(mean=res["mean"], std=res["std"], ms_per_step=1000 * res["seconds_per_step"])
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
