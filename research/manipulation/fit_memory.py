"""Where the neural fit's memory goes: runs the dataset job (``train.datasets``) with a sampler
thread that records the process's resident memory and the main thread's innermost project frame
every ``--every`` seconds, then prints the peak per frame.

    python research/manipulation/fit_memory.py --every 2 -- --config configs/puzzle_3x3_play.yaml \
        n_episodes=100 episode_steps=1001 stages=[neural] time_limit=120 run_name=<scratch>
"""
import argparse
import collections
import os
import sys
import threading
import time
import traceback

sys.path.insert(0, os.getcwd())


def rss_gb():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e9


def where(frame):
    """The innermost frames inside tsdl_torch, as file:function:line."""
    out = []
    for fs in traceback.extract_stack(frame):
        if "tsdl_torch" in fs.filename:
            out.append(f"{os.path.basename(fs.filename)}:{fs.name}:{fs.lineno}")
    return " < ".join(reversed(out[-3:])) or "(outside tsdl_torch)"


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--every", type=float, default=2.0)
    args, job_argv = p.parse_known_args()
    job_argv = [a for a in job_argv if a != "--"]
    main_id = threading.main_thread().ident
    peak = collections.OrderedDict()
    stop = threading.Event()
    t0 = time.time()

    def sample():
        while not stop.is_set():
            frame = sys._current_frames().get(main_id)
            key, r = where(frame), rss_gb()
            if r > peak.get(key, (0, 0))[0]:
                peak[key] = (r, time.time() - t0)
            print(f"[mem] {time.time() - t0:7.1f} s {r:6.2f} GB  {key}", flush=True)
            stop.wait(args.every)

    th = threading.Thread(target=sample, daemon=True)
    th.start()
    from train.datasets import main as job
    try:
        job(job_argv)
    finally:
        stop.set()
        print("\npeak resident memory by place (GB, first seen at s):")
        for key, (r, t) in sorted(peak.items(), key=lambda kv: -kv[1][0])[:15]:
            print(f"{r:6.2f}  {t:7.1f}  {key}")


if __name__ == "__main__":
    main()
