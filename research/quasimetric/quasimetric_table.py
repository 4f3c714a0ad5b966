"""Diagnosis: can the IQE head hold the exact TSDL distances, given a free latent per state?

    python bench/quasimetric_table.py [--states 3000] [--seconds 150] [--latent 256]

No encoder: each of ``--states`` random states of the Acrobot graph (100 random episodes,
epsilon 0.13) gets its own learned latent, and an IQE head (32 components of 8, maxmean) with a
learned scale is fitted to the exact distances among them (the ``log`` loss of training, with
its hinge for unreachable pairs; random pairs, a tenth of them held out). Printed over training:
the median relative error on pairs it trains on, on the held-out pairs of the same states, and
on pairs of 300 x 1,000 other states answered through their nearest table state
(standardised L2), with the error of the exact distance between those nearest states for
scale. A low held-out-pair error says the head is not what limits the neural quasimetric; the
other-state error says what a table of states gives for states it does not hold.
"""
import argparse
import math
import time
import warnings

import numpy as np
import torch
from scipy.spatial import cKDTree

import tsdl_torch as T
from tsdl_torch.config import TrainConfig, make_config
from tsdl_torch.quasimetric import QuasimetricDistance
from tsdl_torch.quasimetric.fit import lr_factor, median_rel_error, pair_loss


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--states", type=int, default=3000)
    p.add_argument("--seconds", type=float, default=150.0)
    p.add_argument("--latent", type=int, default=256)
    p.add_argument("--batch", type=int, default=16384, help="pairs a step")
    p.add_argument("--lr", type=float, default=0.01)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    warnings.simplefilter("ignore", RuntimeWarning)
    torch.set_num_threads(a.threads)
    torch.manual_seed(a.seed)
    rng = np.random.default_rng(a.seed)
    tr = T.collect("tsdl/Acrobot-v1", 100, a.seed)
    gd = T.GraphDistance(T.TSDLGraph.build(tr, 0.13))
    S = gd.graph.states_
    n = min(a.states, len(S) - 1300)
    table = np.sort(rng.choice(len(S), n, replace=False))
    others = rng.permutation(np.setdiff1d(np.arange(len(S)), table))
    src, dst = others[:300], others[300:1300]
    t0 = time.perf_counter()
    D = torch.as_tensor(gd.pairwise(S[table], S[table]), dtype=torch.float32)
    D_other = gd.pairwise(S[src], S[dst])
    print(f"{len(S)} states, a table of {n}; exact distances in {time.perf_counter() - t0:.0f} s")
    Zs = S / np.where(S.std(0) > 0, S.std(0), 1.0)
    tree = cKDTree(Zs[table])
    near_src, near_dst = tree.query(Zs[src])[1], tree.query(Zs[dst])[1]
    print(f"exact distance between the nearest table states, other-state pairs: "
          f"{median_rel_error(D[near_src][:, near_dst].double().numpy(), D_other):.3f}")

    d_hi = float(D[torch.isfinite(D)].max())
    held = torch.as_tensor(rng.random((n, n)) < 0.1)  # a tenth of the pairs, never trained on
    # the fit's loss (log, with its hinge) and its schedule (cosine over the time budget)
    cfg = make_config(TrainConfig, dict(steps=10**9, warmup=0, time_limit=a.seconds))
    # the library's IQE head and output scale, on a free latent per state instead of an encoder
    model = QuasimetricDistance(S.shape[1], latent_dim=a.latent)
    with torch.no_grad():
        model.log_scale.fill_(math.log(20.0))
    z = torch.nn.Parameter(0.5 * torch.randn(n, a.latent))
    opt = torch.optim.Adam([z, model.log_scale, *model.head.parameters()], lr=a.lr)

    def dist(i, j):
        return model.latent_distance(z[i], z[j])

    def pairs(size, from_held):
        """``size`` random off-diagonal pairs ``(size, 2)``, from the held-out tenth or the rest."""
        draw = int(size / (0.1 if from_held else 0.9) * 1.2) + 256  # enough after the filter
        q = torch.as_tensor(rng.integers(n, size=(draw, 2)))
        return q[(q[:, 0] != q[:, 1]) & (held[q[:, 0], q[:, 1]] == from_held)][:size]

    probe = [pairs(100_000, False), pairs(100_000, True)]

    @torch.no_grad()
    def report(step, seconds):
        errs = [median_rel_error(dist(q[:, 0], q[:, 1]).double().numpy(),
                                 D[q[:, 0], q[:, 1]].double().numpy()) for q in probe]
        other = dist(torch.as_tensor(near_src)[:, None], torch.as_tensor(near_dst)[None])
        errs.append(median_rel_error(other.double().numpy(), D_other))
        print(f"| {step} | {seconds:.0f} | " + " | ".join(f"{e:.3f}" for e in errs) + " |",
              flush=True)

    print("| step | seconds | trained pairs | held-out pairs | other states, nearest table state |")
    print("|---|---|---|---|---|")
    step, t0 = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - t0) < a.seconds:
        for group in opt.param_groups:
            group["lr"] = a.lr * lr_factor(step, cfg, elapsed)
        q = pairs(a.batch, False)
        loss = pair_loss(dist(q[:, 0], q[:, 1]), D[q[:, 0], q[:, 1]], cfg, d_hi).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        step += 1
        if step % 500 == 0:
            report(step, elapsed)
    report(step, time.perf_counter() - t0)


if __name__ == "__main__":
    main()
