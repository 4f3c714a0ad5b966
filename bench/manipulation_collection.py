"""Benchmark: the speed of OGBench's manipulation protocol (``manipulation.collect_dataset``).

    python bench/manipulation_collection.py [--envs cube-single-v0 puzzle-3x3-v0]
        [--type play] [--episodes 10] [--steps 1001]

For each environment: the wall and CPU seconds of ``--episodes`` episodes in one process on
one thread (the simulator and the oracles are single-threaded), CPU milliseconds a step, and
minutes per core per 100,000 transitions, from the CPU seconds (a figure that other jobs on
the machine change less than the wall time; the wall time is printed beside it). The figures in
docs/manipulation.md come from it.
"""
import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

from tsdl_torch import manipulation  # noqa: E402


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--envs", nargs="+", default=["cube-single-v0", "puzzle-3x3-v0"],
                   choices=manipulation.ENV_NAMES)
    p.add_argument("--type", default="play", choices=manipulation.DATASET_TYPES)
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--steps", type=int, default=1001)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    print(f"{'dataset':24} {'transitions':>11} {'wall s':>8} {'cpu s':>8} {'cpu ms/step':>11} "
          f"{'min/core/100k':>14}")
    for env in a.envs:
        t0, c0 = time.perf_counter(), time.process_time()
        tr = manipulation.collect_dataset(env, a.type, a.episodes, a.steps, seed=a.seed)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        n = len(tr)
        print(f"{manipulation.dataset_name(env, a.type):24} {n:>11} {wall:>8.1f} {cpu:>8.1f} "
              f"{1000 * cpu / n:>11.2f} {cpu / n * 1e5 / 60:>14.1f}")


if __name__ == "__main__":
    main()
