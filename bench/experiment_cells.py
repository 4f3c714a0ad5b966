"""Cost of single experiment cells, to size the sweep profiles.

    OMP_NUM_THREADS=1 python bench/experiment_cells.py [--domains cartpole acrobot]
        [--methods tsdl l2 ppo trpo] [--sizes 10 50] [--test-episodes 3]

Runs one cell per (domain, method, size) in this process on one thread, as a sweep worker does,
and prints the CPU seconds of training and of one test episode, so that a cell's cost with T test
episodes is about ``train + T * per_test_episode`` (CPU seconds are what matter on a shared
machine: wall time also counts the time other processes held the cores).
"""
import argparse
import time

from tsdl_torch.experiments import Cell, get_method
from tsdl_torch.experiments.backends import execute_cell, limit_threads


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--domains", nargs="+", default=["cartpole", "catcher", "acrobot", "pendulum",
                                                    "lunarlander"])
    p.add_argument("--methods", nargs="+", default=["tsdl", "l2", "ppo", "trpo"])
    p.add_argument("--sizes", type=int, nargs="+", default=[10, 50])
    p.add_argument("--test-episodes", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--params", default="", help="extra method params, key=value,key=value (YAML)")
    a = p.parse_args()
    import yaml
    pairs = (kv.split("=", 1) for kv in a.params.split(",") if kv)
    extra = {k: yaml.safe_load(v) for k, v in pairs}
    limit_threads()
    print(f"{'domain':<12} {'method':<6} {'n':>4} {'steps':>7} {'train cpu s':>11} "
          f"{'cpu s/test ep':>13} {'test steps':>10} {'wall s':>7} {'return':>8}")
    for domain in a.domains:
        for name in a.methods:
            method = get_method(name)
            for n in a.sizes:
                params = method.resolve({k: v for k, v in extra.items() if k in method.defaults},
                                        domain)
                cell = Cell(domain, name, n, a.seed, params, a.test_episodes, 10_000)
                t0, c0 = time.perf_counter(), time.process_time()
                status, res = execute_cell(cell, method, None, limit=False)
                if status != "ok":
                    print(res)
                    continue
                cpu = time.process_time() - c0
                # test_seconds is wall time; scale it by this cell's CPU/wall ratio
                ratio = cpu / max(time.perf_counter() - t0, 1e-9)
                test_cpu = res["test_seconds"] * ratio
                print(f"{domain:<12} {name:<6} {n:>4} {res['train_env_steps']:>7} "
                      f"{cpu - test_cpu:>11.2f} {test_cpu / a.test_episodes:>13.3f} "
                      f"{sum(res['steps']) / a.test_episodes:>10.0f} "
                      f"{time.perf_counter() - t0:>7.1f} {res['mean']:>8.1f}", flush=True)


if __name__ == "__main__":
    main()
