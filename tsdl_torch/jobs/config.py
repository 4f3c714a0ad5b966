"""The config dataclasses of the jobs.

Each field is a documented, checked config key (``--help`` lists them). Where a key is a
parameter of the library, its default is read from the library (:func:`default_of`), so that
it is written once.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Optional

from ..config import _f, default_of
from ..distances import GraphDistance
from ..dknn import AGGREGATIONS, DkNN
from ..envs import DOMAINS, THESIS_EPSILON
from ..graph import WEIGHTINGS, TSDLGraph
from ..policy import GoalPolicy
from ..quasimetric import HEADS, QuasimetricDistance, TrainConfig
from ..waypoints import WaypointDistance

_EPSILON_HELP = ("radius of the epsilon-neighbourhoods (Algorithm 1); default: the thesis's for "
                 f"the domain ({', '.join(f'{k} {v}' for k, v in THESIS_EPSILON.items())})")


def epsilon_for(cfg):
    """The config's epsilon, or the thesis's for its domain."""
    if cfg.epsilon is not None:
        return cfg.epsilon
    if cfg.env not in THESIS_EPSILON:
        raise ValueError(f"config key 'epsilon' has no default for env {cfg.env!r}; give it "
                         f"(domains with one: {sorted(THESIS_EPSILON)})")
    return THESIS_EPSILON[cfg.env]


@dataclass
class DkNNConfig:
    """The main job: random episodes -> TSDL graph -> DkNN (TSDL and L2) -> test episodes."""

    env: str = _f("cartpole", f"domain name ({', '.join(DOMAINS)}) or any gymnasium id with a "
                  "Discrete action space")
    n_episodes: int = _f(200, "random training episodes to collect", low=1)
    seed: int = _f(0, "seed of the training episodes (and of sparsification)", low=0)
    data: Optional[str] = _f(None, "load the training transitions from this .npz instead of "
                             "collecting them")
    epsilon: Optional[float] = _f(None, _EPSILON_HELP, low=0, low_open=True)
    weighting: str = _f(default_of(TSDLGraph.build, "weighting"),
                        "edge weights of epsilon-edges", choices=WEIGHTINGS)
    directed: bool = _f(default_of(TSDLGraph.build, "directed"),
                        "keep edges one-way (False: add each edge in both directions)")
    standardize: bool = _f(default_of(TSDLGraph.build, "standardize"),
                           "divide features by their std before L2 (graph and L2-DkNN)")
    sparsify_eta: Optional[float] = _f(None, "if set, sparsify the graph with this radius "
                                       "(Algorithm 2)", low=0, low_open=True)
    k: int = _f(default_of(DkNN, "k"), "neighbours per (state, action) in DkNN", low=1)
    gamma: float = _f(default_of(DkNN, "gamma"), "discount factor, in [0, 1)", low=0.0,
                      high_open=1.0)
    k_landmark: int = _f(default_of(GraphDistance, "k_landmark"),
                         "L2-nearest nodes used by the landmark extension for novel states", low=1)
    tol: float = _f(default_of(DkNN, "tol"),
                    "value-iteration stopping tolerance (max-norm change)", low=0, low_open=True)
    max_iter: int = _f(default_of(DkNN, "max_iter"), "value-iteration sweep cap", low=1)
    aggregation: str = _f(default_of(DkNN, "aggregation"),
                          "mean (eq. 3.1) or normalized (a variant; see DkNN)",
                          choices=AGGREGATIONS)
    methods: list = _f(("tsdl", "l2"), "distances to fit DkNN with", choices=("tsdl", "l2"))
    test_episodes: int = _f(20, "test episodes per policy", low=1)
    test_seed: int = _f(10_000, "seed of the test episodes", low=0)
    run_root: str = _f("runs", "folder that receives runs/<env>__dknn__<seed>__<time>/")
    run_name: Optional[str] = _f(None, "run folder name (default: <env>__dknn__<seed>__<time>)")
    device: str = _f("cpu", "torch device for neural parts (the exact path runs on the CPU)")
    progress: bool = _f(True, "show progress bars")


def _model_default(name):
    return default_of(QuasimetricDistance, name)


@dataclass
class QuasimetricJobConfig(TrainConfig):
    """The neural quasimetric job: random episodes -> exact graph -> fit the network -> runs/.

    The training options are :class:`~tsdl_torch.quasimetric.TrainConfig`'s; the model's are
    :class:`~tsdl_torch.quasimetric.QuasimetricDistance`'s."""

    env: str = _f("acrobot", "domain name or gymnasium id")
    n_episodes: int = _f(100, "random training episodes to collect", low=1)
    data: Optional[str] = _f(None, "load the training transitions from this .npz")
    epsilon: Optional[float] = _f(None, _EPSILON_HELP, low=0, low_open=True)
    standardize: bool = _f(default_of(TSDLGraph.build, "standardize"),
                           "standardise features before the graph's L2 distances")
    head: str = _f(_model_default("head"), "quasimetric head (iqe, mrn) or baseline (mlp, l2)",
                   choices=tuple(HEADS))
    latent_dim: int = _f(_model_default("latent_dim"), "latent size", low=2)
    hidden: int = _f(_model_default("hidden"), "encoder hidden width", low=1)
    n_layers: int = _f(_model_default("n_layers"), "encoder hidden layers", low=1)
    component_size: int = _f(_model_default("component_size"), "IQE coordinates per component",
                             low=1)
    reduction: str = _f(_model_default("reduction"), "IQE component reduction",
                        choices=("maxmean", "sum"))
    pool: int = _f(_model_default("pool"), "candidate pool per query for k-nearest search",
                   low=1)
    fourier: int = _f(_model_default("fourier"), "random Fourier features of the state fed to "
                      "the encoder beside it (0: none)", low=0)
    fourier_scale: float = _f(_model_default("fourier_scale"), "std of their frequencies, in "
                              "cycles per std of the states", low=0, low_open=True)
    dknn_test_episodes: int = _f(0, "after training, test DkNN with the learned distance for this "
                                 "many episodes (0: skip)", low=0)
    k: int = _f(default_of(DkNN, "k"), "DkNN neighbours (for the DkNN test)", low=1)
    gamma: float = _f(default_of(DkNN, "gamma"), "DkNN discount (for the DkNN test)", low=0.0,
                      high_open=1.0)
    test_seed: int = _f(10_000, "seed of the test episodes", low=0)
    checkpoint_every: int = _f(500, "steps between resumable checkpoints", low=1)
    threads: int = _f(0, "torch and numba threads (0: their defaults)", low=0)
    run_root: str = _f("runs", "folder that receives runs/<env>__quasimetric-<head>__<seed>__<time>/")
    run_name: Optional[str] = _f(None, "run folder name (needed with resume)")
    resume: bool = _f(False, "continue the run in run_root/run_name from its last checkpoint")
    device: str = _f("cpu", "torch device (cpu, cuda)")
    progress: bool = _f(True, "show progress bars")

    def model_options(self):
        """The keyword arguments of the job's QuasimetricDistance."""
        return dict(head=self.head, latent_dim=self.latent_dim, hidden=self.hidden,
                    n_layers=self.n_layers, component_size=self.component_size,
                    reduction=self.reduction, pool=self.pool, fourier=self.fourier,
                    fourier_scale=self.fourier_scale)


def _family_choices(attr):
    """Every family's ``env_names`` or ``dataset_types`` (tsdl_torch.jobs.families)."""
    from .families import FAMILIES
    return tuple(x for f in FAMILIES for x in getattr(f, attr))


@dataclass
class DatasetJobConfig(QuasimetricJobConfig):
    """The dataset job, for any OGBench dataset: the dataset -> exact graph and neural
    quasimetric -> every distance against the family's truth (tsdl_torch.jobs.datasets).

    The training keys are TrainConfig's and the model keys QuasimetricDistance's, as in the
    quasimetric job; the keys marked "override" change their default for 1M-state graphs."""

    env: str = _f("pointmaze-medium-v0", "OGBench environment id: a PointMaze "
                  "(tsdl_torch.mazes) or a manipulation environment (tsdl_torch.manipulation)",
                  choices=_family_choices("env_names"))
    dataset_type: str = _f("navigate", "OGBench's recipe: navigate or stitch (mazes), play or "
                           "noisy (manipulation)", choices=_family_choices("dataset_types"))
    n_episodes: Optional[int] = _f(None, "episodes (default: OGBench's recipe: navigate 1000, "
                                   "giant 500, stitch 5000; manipulation 1000)", low=1)
    episode_steps: Optional[int] = _f(None, "steps per episode (default: the recipe's: 1001, "
                                      "giant navigate 2001, stitch 201)", low=2)
    noise: Optional[float] = _f(None, "the oracle's action noise (default: the recipe's: 0.5 "
                                "a maze's Gaussian std, 0.1 a manipulation oracle's)", low=0)
    workers: int = _f(1, "processes that collect the dataset's chunks (the data does not "
                      "depend on it)", low=1)
    seed: int = _f(0, "seed of the dataset, the network and the pair sampling", low=0)
    data_dir: Optional[str] = _f(None, "folder of the datasets (default: $TSDL_DATA_DIR, else "
                                 "./data)")
    chunk_episodes: int = _f(50, "episodes per resumable chunk of the dataset", low=1)
    epsilon: Optional[float] = _f(None, "radius of the epsilon-neighbourhoods (default: the "
                                  "family's EPSILON of the environment: tsdl_torch.mazes, raw "
                                  "xy units; tsdl_torch.manipulation, standardised)", low=0,
                                  low_open=True)
    n_neighbors: Optional[int] = _f(None, "k-nearest neighbourhood added to the epsilon-ball "
                                    "(default: the family's N_NEIGHBORS; 0: none)", low=0)
    standardize: Optional[object] = _f(None, "the graph's feature units: true (each feature's "
                                       "std), false (as given) or transitions (each feature's "
                                       "mean change per transition); default: the family's",
                                       choices=(True, False, "transitions"))
    k_landmark: int = _f(default_of(GraphDistance, "k_landmark"),
                         "L2-nearest nodes of a novel position (landmark extension)", low=1)
    stages: list = _f(("data", "graph", "neural", "evaluate"), "stages to run: data alone "
                      "makes the dataset; graph, neural and evaluate build on it",
                      choices=("data", "graph", "neural", "evaluate"))
    pair_sources: int = _f(100, "sources of the dataset and novel pair sets", low=1)
    pair_targets: int = _f(1000, "targets of every pair set", low=1)
    pair_seed: int = _f(1, "seed of the pair sets", low=0)
    subsample: float = _f(0.1, "fraction of episodes the generalisation repeat fits on (0: "
                          "skip)", low=0, high=1)
    subsample_time_limit: float = _f(600.0, "seconds of the subsample's neural fit", low=0,
                                     low_open=True)
    field_task: int = _f(1, "task whose goal a maze's distance-field image shows", low=1,
                         high=5)
    results_root: Optional[str] = _f(None, "folder of the result files and images (default: "
                                     "results/<family>: pointmaze, manipulation)")
    # overrides of the trainer's defaults for a million states: a Dijkstra row costs 0.28 s
    # there (giant stitch, one thread), so fewer rows in the evaluation splits, and fewer pool
    # rows replaced at a refresh: 8 of the 256 every 50 steps, about 2.2 s of search per 15 s
    # of steps (the refitted giant fits ran 0.30 s a step). That draws about 1,200 source rows
    # in a 30-minute fit, against about 210 with the earlier pool of 64 and 8 rows every 200
    # steps; the refits came nearer the truth (giant stitch, novel positions: Spearman 0.988
    # against 0.982; tasks 0.992 against 0.981; docs/datasets.md)
    time_limit: Optional[float] = _f(1800.0, "override: seconds of the neural fit (30 min)",
                                     low=0, low_open=True)
    steps: int = _f(1_000_000, "override: step cap (the time limit ends the fit first)", low=1)
    refresh_count: int = _f(8, "override: pool rows replaced at each refresh", low=1)
    eval_every: int = _f(2000, "override: steps between held-out evaluations", low=1)
    eval_sources: int = _f(50, "override: sources of each held-out split of the fit", low=1)
    threads: int = _f(2, "override: torch and numba threads", low=0)
    dknn_test_episodes: int = _f(0, "unused here (DkNN needs discrete actions)", low=0)
    run_name: Optional[str] = _f(None, "run folder name (default: <dataset>__mazes__<seed> "
                                 "for a maze, <dataset>__dataset__<seed> else, so that running "
                                 "the job again resumes it)")


@dataclass
class GoalJobConfig(DatasetJobConfig):
    """The goal-reaching job: GoalReacher on the graph and network that the dataset job saved
    for this config, under OGBench's evaluation protocol (tsdl_torch.jobs.goals). It reads the
    same YAML as ``train.datasets`` and needs its run folder."""

    distances: list = _f(("exact", "neural"), "distances to act with", choices=(
        "exact", "neural", "l2"))
    episodes_per_task: int = _f(50, "evaluation episodes per task (OGBench: 50)", low=1)
    goal_seed: int = _f(0, "seed of the evaluation and validation episodes", low=0)
    validation_tasks: int = _f(100, "validation tasks (the family's validation_tasks, "
                               "none an evaluation task), run before the evaluation tasks "
                               "(0: none)", low=0)
    validation_episodes: int = _f(1, "episodes per validation task", low=1)
    task_seed: int = _f(0, "seed of the validation tasks", low=0)
    # The policies are the library's defaults (GoalReacher(distance, transitions), chosen on
    # validation tasks); variants run with bench/goal_variants.py
    waypoints: int = _f(0, "chain the neural (and L2) distance through this many waypoints "
                        "drawn from the dataset, for every policy (tsdl_torch.WaypointDistance; "
                        "0: as the policy's defaults do: GoalReacher chains the network through "
                        "4096 by itself)", low=0)
    waypoint_k: int = _f(default_of(WaypointDistance, "k"), "L2-nearest waypoints a state "
                         "hops to", low=1)
    record: int = _f(2, "trajectories per task drawn over the maze", low=0)
    policies: list = _f(("reacher", "network"), "goal policies: reacher (GoalReacher, "
                        "nonparametric), network (GoalPolicy, fitted once per distance and "
                        "saved as goals/policy_<distance>.pt in the run folder)",
                        choices=("reacher", "network"))
    policy_steps: int = _f(default_of(GoalPolicy, "steps"), "GoalPolicy's step cap", low=1)
    policy_time_limit: float = _f(default_of(GoalPolicy, "time_limit"), "seconds of a "
                                  "GoalPolicy fit", low=0, low_open=True)



# train.datasets and train.goals read one YAML: the dataset job leaves the goal job's keys to it
DatasetJobConfig.shared_file_keys = tuple(sorted(
    {f.name for f in dataclasses.fields(GoalJobConfig)}
    - {f.name for f in dataclasses.fields(DatasetJobConfig)}))
#: the dataset job's config under its earlier name
MazeJobConfig = DatasetJobConfig
