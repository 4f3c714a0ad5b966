"""Benchmark: the cost of one training step of the neural quasimetric on the CPU.

    python bench/quasimetric_step.py [--threads 2] [--repeat 10] [--episodes 100]

0. Inference: the IQE distance per pair through the numba kernel (1,000 queries x 2,000
   targets) and through torch's sort (``IQE(backend="torch")``, 50 of the queries).
1. The IQE components of 8,192 pairs of 256-wide latents (32 components of 8), forward and
   backward: the numba training kernel against torch's sort (the GPU path).
2. A whole training step (forward and backward of the default batch: 4,096 global, 2,048 local
   and 2,048 candidate pairs) on Acrobot with 100 random episodes, with the kernel and with
   torch's sort in its place, and with the encoder in float32 and in bf16 (``precision``).
"""
import argparse
import time
import warnings

import torch

import tsdl_torch as T
from tsdl_torch.quasimetric import QuasimetricDistance, Trainer
from tsdl_torch.quasimetric.heads import iqe_components
from tsdl_torch.quasimetric.trainer import native_bf16


def ms(f, repeat):
    f()  # compile / warm up
    t0 = time.perf_counter()
    for _ in range(repeat):
        f()
    return 1000 * (time.perf_counter() - t0) / repeat


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeat", type=int, default=10)
    p.add_argument("--episodes", type=int, default=100, help="random Acrobot episodes (step 2)")
    a = p.parse_args()
    warnings.simplefilter("ignore", RuntimeWarning)
    T.set_threads(a.threads)

    g = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    model = QuasimetricDistance(6)  # untrained: the cost does not depend on the weights
    zq = torch.randn(1000, 256, generator=g).double().numpy()
    zt = torch.randn(2000, 256, generator=g).double().numpy()
    kernel_ms = ms(lambda: model.latent_pairwise(zq, zt), a.repeat)
    model.head.backend = "torch"
    torch_ms = ms(lambda: model.latent_pairwise(zq[:50], zt), 2)
    model.head.backend = "auto"
    print(f"IQE inference, 1000 x 2000 pairs: kernel {1000 * kernel_ms / 2e6:.3f} us a pair; "
          f"torch sort {1000 * torch_ms / 1e5:.3f} us a pair", flush=True)
    x = torch.randn(8192, 256, generator=g, requires_grad=True)
    y = torch.randn(8192, 256, generator=g, requires_grad=True)
    for name, backend in (("training kernel", "auto"), ("torch sort", "torch")):
        print(f"IQE components, 8192 pairs, forward + backward, {name}: "
              f"{ms(lambda: iqe_components(x, y, 8, backend).sum().backward(), a.repeat):.1f} ms",
              flush=True)

    tr = T.collect("tsdl/Acrobot-v1", a.episodes, 0)
    gd = T.GraphDistance(T.TSDLGraph.build(tr, 0.13))
    trainer = Trainer(model, gd, tr, evaluate=False)

    def step():
        model.zero_grad()
        trainer.loss().backward()

    bf16 = native_bf16("cpu")
    for precision in ("fp32", "bf16"):
        trainer.precision = precision
        note = "" if precision == "fp32" or bf16 else " (emulated: no native bf16 here)"
        print(f"Acrobot training step (8,192 pairs), training kernel, {precision} encoder: "
              f"{ms(step, a.repeat):.1f} ms{note}", flush=True)
    trainer.precision = "fp32"
    model.head.backend = "torch"
    print(f"Acrobot training step (8,192 pairs), torch sort, fp32 encoder: "
          f"{ms(step, a.repeat):.1f} ms")


if __name__ == "__main__":
    main()
