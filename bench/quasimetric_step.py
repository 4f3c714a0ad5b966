"""Benchmark: the cost of one training step of the neural quasimetric on the CPU.

    python bench/quasimetric_step.py [--threads 2] [--repeat 10]

0. Inference: the IQE distance per pair through the numba kernel (1,000 queries, each sorted
   once, x 2,000 targets) and through torch's sort (50 of the queries).
1. The IQE components of 8,192 pairs of 256-wide latents (32 components of 8), forward and
   backward: the numba training kernel against torch's sort (the GPU path).
2. A whole training step (forward and backward of the default batch: 4,096 global, 2,048 local
   and 2,048 candidate pairs) on Acrobot with 100 random episodes, with the kernel and with
   torch's sort in its place, and with the encoder in float32 and in bf16 (``precision``).
"""
import argparse
import importlib
import time
import warnings

import numpy as np
import torch

import tsdl_torch as T
from tsdl_torch.config import TrainConfig
from tsdl_torch.quasimetric import QuasimetricDistance, _kernels, heads
from tsdl_torch.quasimetric.targets import PairData

fit_module = importlib.import_module("tsdl_torch.quasimetric.fit")


def ms(f, repeat):
    f()  # compile / warm up
    t0 = time.perf_counter()
    for _ in range(repeat):
        f()
    return 1000 * (time.perf_counter() - t0) / repeat


def torch_sort(x, y, m):
    shape = (*x.shape[:-1], x.shape[-1] // m, m)
    return heads.interval_union_length(x.reshape(shape), y.reshape(shape))


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeat", type=int, default=10)
    a = p.parse_args()
    warnings.simplefilter("ignore", RuntimeWarning)
    torch.set_num_threads(a.threads)
    import numba
    numba.set_num_threads(min(a.threads, numba.config.NUMBA_NUM_THREADS))

    g = torch.Generator().manual_seed(0)
    head = heads.IQE(256, 8)
    zq, zt = torch.randn(1000, 256, generator=g), torch.randn(2000, 256, generator=g)
    xs, xo = _kernels.sort_components(zq.double().numpy(), 8)
    Y = zt.double().numpy()
    kernel_ms = ms(lambda: _kernels.iqe_matrix(xs, xo, Y, 32, 8, 0.5, True), a.repeat)
    with torch.no_grad():  # torch on the first 50 queries, 10 at a time (memory)
        torch_ms = ms(lambda: [head.reduce(torch_sort(*torch.broadcast_tensors(
            zq[i:i + 10, None], zt[None]), 8)) for i in range(0, 50, 10)], 2)
    print(f"IQE inference, 1000 x 2000 pairs: kernel {1000 * kernel_ms / 2e6:.3f} us a pair; "
          f"torch sort {1000 * torch_ms / 1e5:.3f} us a pair", flush=True)
    x = torch.randn(8192, 256, generator=g, requires_grad=True)
    y = torch.randn(8192, 256, generator=g, requires_grad=True)
    for name, f in (("training kernel", heads.iqe_components), ("torch sort", torch_sort)):
        print(f"IQE components, 8192 pairs, forward + backward, {name}: "
              f"{ms(lambda: f(x, y, 8).sum().backward(), a.repeat):.1f} ms", flush=True)

    tr = T.collect("tsdl/Acrobot-v1", 100, 0)
    gd = T.GraphDistance(T.TSDLGraph.build(tr, 0.13))
    cfg = TrainConfig()
    rng = np.random.default_rng(0)
    data = PairData(gd, tr, rng, holdout=0.1, k_local=cfg.k_local, evaluate=False,
                    eval_sources=cfg.eval_sources, eval_dests=cfg.eval_dests,
                    eval_k=cfg.eval_k, n_candidates=cfg.n_candidates)
    data.refresh_pool(rng, cfg.source_pool)
    torch.manual_seed(0)
    model = QuasimetricDistance(tr.state_dim)
    model.set_normalization(gd.graph.states_)
    states = torch.as_tensor(gd.graph.states_, dtype=torch.float32)

    def step(precision):
        model.zero_grad()
        fit_module._step(model, data, rng, states, cfg, 100.0, "cpu", precision).backward()

    bf16 = fit_module.native_bf16("cpu")
    for precision in ("fp32", "bf16"):
        note = "" if precision == "fp32" or bf16 else " (emulated: no native bf16 here)"
        print(f"Acrobot training step (8,192 pairs), training kernel, {precision} encoder: "
              f"{ms(lambda: step(precision), a.repeat):.1f} ms{note}", flush=True)
    kernel = heads.iqe_components
    heads.iqe_components = torch_sort  # IQE.components looks it up in the module
    try:
        print(f"Acrobot training step (8,192 pairs), torch sort, fp32 encoder: "
              f"{ms(lambda: step('fp32'), a.repeat):.1f} ms")
    finally:
        heads.iqe_components = kernel


if __name__ == "__main__":
    main()
