"""Whether manipulation.collect_dataset makes OGBench's data: OGBench's own script, run for one
episode with our episode-0 seeds, against our collector (issue 33).

    python research/manipulation/against_ogbench_script.py GENERATE_MANIPSPACE_PY
        [--envs cube-single-v0 ...] [--steps 300] [--seed 5]

GENERATE_MANIPSPACE_PY is ``data_gen_scripts/generate_manipspace.py`` of seohongpark/ogbench
(not in the pip package), e.g. ``git -C <ogbench checkout> show HEAD:data_gen_scripts/
generate_manipspace.py > /tmp/generate_manipspace.py``. The script is imported and its
``main`` run with ``--num_episodes=1`` (no validation episode) after numpy's global generator
is seeded with our episode-0 seed; its environment's ``reset`` gets our env seed, and its
random actions (``env.action_space.sample()``, an unseeded space in OGBench) come from our
agent generator. Prints, per dataset, whether its file's observations, actions, qpos, qvel,
terminals and button states equal ours cast to its float32. Written against the current code.
Result (OGBench 1.2.2, 300 steps, seed 5): all equal on cube-single, cube-double, scene,
puzzle-3x3 and puzzle-4x4, play and noisy.
"""
import argparse
import importlib.util
import os
import sys
import tempfile

import gymnasium
import numpy as np

from tsdl_torch import collection, manipulation as M


def load(script):
    spec = importlib.util.spec_from_file_location("generate_manipspace", script)
    G = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(G)  # defines its absl flags: once
    return G


def run_ogbench(G, env_name, dataset_type, steps, seed, out):
    rng, global_seed, env_seed, _ = collection.episode_seeds(seed, 0)
    make, sample = gymnasium.make, gymnasium.spaces.Box.sample

    def seeded_make(*args, **kwargs):
        env = make(*args, **kwargs)
        reset = env.reset
        env.reset = lambda **kw: reset(seed=env_seed, **kw)
        return env

    family = env_name.split("-")[0]
    p_random = M.P_RANDOM_ACTION[family] if dataset_type == "noisy" else 0.0
    G.gymnasium.make = seeded_make
    gymnasium.spaces.Box.sample = lambda self, *a, **k: rng.uniform(-1, 1, 5).astype(np.float32)
    np.random.seed(global_seed)
    try:
        G.FLAGS(["x", f"--env_name={env_name}", f"--dataset_type={dataset_type}",
                 f"--save_path={out}", "--num_episodes=1", f"--max_episode_steps={steps}",
                 f"--p_random_action={p_random}"])
        G.main(None)
    finally:
        G.gymnasium.make, gymnasium.spaces.Box.sample = make, sample
        G.FLAGS.unparse_flags()
    return np.load(out)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("script")
    p.add_argument("--envs", nargs="+", default=["cube-single-v0", "cube-double-v0", "scene-v0",
                                                  "puzzle-3x3-v0", "puzzle-4x4-v0"])
    p.add_argument("--types", nargs="+", default=list(M.DATASET_TYPES))
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--seed", type=int, default=5)
    a = p.parse_args()
    sys.argv = sys.argv[:1]  # absl parses the flags we give it
    G = load(a.script)
    with tempfile.TemporaryDirectory() as tmp:
        for env_name in a.envs:
            for dataset_type in a.types:
                theirs = run_ogbench(G, env_name, dataset_type, a.steps, a.seed,
                                     os.path.join(tmp, "out.npz"))
                ours = M.collect_dataset(env_name, dataset_type, 1, a.steps, seed=a.seed)
                same = dict(observations=ours.observations, actions=ours.actions,
                            terminals=ours.truncated,
                            **{k: v for k, v in ours.infos.items()})
                equal = {k: np.array_equal(theirs[k], v.astype(theirs[k].dtype))
                         for k, v in same.items()}
                print(M.dataset_name(env_name, dataset_type), theirs["observations"].shape,
                      equal, flush=True)


if __name__ == "__main__":
    main()
