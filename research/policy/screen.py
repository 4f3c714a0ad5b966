"""One GoalPolicy fit on a PointMaze run folder's distance, scored on validation tasks.

    python research/policy/screen.py medium-navigate exact out_name key=value ...
    python research/policy/screen.py puzzle-3x3-play exact out_name key=value ...

Fits GoalPolicy(**settings) on runs/<dataset>__mazes__0/{graph,model}.pt (a manipulation
set's: runs/<dataset>__dataset__0) and the dataset's 1M transitions, saves it to runs/policy_<out_name>/policy.pt (reused when there), and prints
the success on 100 validation tasks (the family's validation_tasks(env, 100, seed=0)),
one episode each, with the time of the fit. Appends a JSON line to research/policy/screens.jsonl.
With evaluate=1 (for the chosen default only, once), also OGBench's five evaluation tasks,
50 episodes each.
"""
import ast
import json
import sys
import time
from pathlib import Path

import torch

import tsdl_torch as T
from tsdl_torch import manipulation, mazes

ROOT = Path(__file__).resolve().parents[2]


def main(dataset, distance, out, *pairs):
    settings = {k: ast.literal_eval(v) for k, v in (p.split("=", 1) for p in pairs)}
    torch.set_num_threads(int(settings.pop("threads", 1)))
    evaluate = bool(settings.pop("evaluate", 0))
    if dataset.split("-")[0] in ("cube", "scene", "puzzle"):  # e.g. puzzle-3x3-play
        family, (*env_parts, kind) = manipulation, dataset.split("-")
        env, name = "-".join(env_parts) + "-v0", f"{dataset}-v0"
        run = ROOT / "runs" / f"{name}__dataset__0"
    else:  # e.g. large-navigate
        maze, kind = dataset.split("-")
        family, env, name = mazes, f"pointmaze-{maze}-v0", f"pointmaze-{maze}-{kind}-v0"
        run = ROOT / "runs" / f"{name}__mazes__0"
    folder = ROOT / "runs" / f"policy_{out}"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "policy.pt"
    if path.exists():
        pol = T.load(path)
    else:
        tr = T.Transitions.from_ogbench(ROOT / "data" / f"{name}.npz")
        dist = T.load(run / ("graph.pt" if distance == "exact" else "model.pt"))
        pol = T.GoalPolicy(**settings).fit(dist, tr, log_dir=folder, progress=False)
        pol.save(path)
        del dist, tr
    tasks = family.validation_tasks(env, 100, seed=0)
    t0 = time.perf_counter()
    res = T.evaluate_goals(pol, env, episodes_per_task=1, tasks=tasks)
    rec = dict(dataset=name, distance=distance, out=out, settings=settings,
               steps=pol.steps_, fit_seconds=round(pol.fit_seconds_, 1),
               search_seconds=round(pol.search_seconds_, 1),
               validation=res["success"], bands=res.get("bands"),
               eval_seconds=round(time.perf_counter() - t0, 1))
    if evaluate:
        ev = T.evaluate_goals(pol, env, episodes_per_task=50)
        rec.update(evaluation=ev["success"], tasks=[ev[f"task{t}"] for t in range(1, 6)],
                   ms_per_step=round(1000 * ev["seconds_per_step"], 3))
    print(json.dumps(rec), flush=True)
    with open(ROOT / "research" / "policy" / "screens.jsonl", "a") as fh:
        fh.write(json.dumps(rec) + "\n")


if __name__ == "__main__":
    main(*sys.argv[1:])
