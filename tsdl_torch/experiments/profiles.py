"""Sweep profiles (sizes, seeds, test episodes, parameter grids) and the series they plot.

A *series* is one line of a figure: a method with some parameters fixed (the Lunar Lander
ablation's four TSDL weighting schemes are four series of the one ``tsdl`` method). Its swept
parameters (epsilon and k for DkNN methods) are chosen as the thesis did: the setting with the
best mean return over all of the series's cells.

Profile sizes were chosen from cell times measured on the 2-core development machine; see
``docs/experiments.md`` for the measurements and the estimates behind them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

DOMAIN_ORDER = ("cartpole", "catcher", "acrobot", "pendulum", "lunarlander")

#: The largest cost of a Pendulum step, pi^2 + 0.1 * 8^2 + 0.001 * 2^2 (angle, speed limit 8,
#: torque limit 2): adding it to every reward makes all rewards non-negative (16.2736044).
PENDULUM_REWARD_OFFSET = math.pi ** 2 + 0.1 * 8 ** 2 + 0.001 * 2 ** 2


@dataclass(frozen=True)
class Series:
    """A line of the figures: ``method`` with ``fixed`` parameters; the rest is swept or default."""

    label: str
    method: str
    fixed: dict = field(default_factory=dict)


SERIES = {s.label: s for s in (
    Series("tsdl", "tsdl"),
    Series("tsdl_undirected", "tsdl", dict(directed=False)),
    Series("tsdl_binary", "tsdl", dict(weighting="binary")),
    Series("tsdl_binary_undirected", "tsdl", dict(weighting="binary", directed=False)),
    Series("l2", "l2"),
    Series("ppo", "ppo", dict(preset="thesis")),
    Series("trpo", "trpo", dict(preset="thesis")),
    Series("ppo_zoo", "ppo", dict(preset="zoo")),
    Series("trpo_zoo", "trpo", dict(preset="zoo")),
    Series("tsdl_neural", "tsdl_neural"),
    # Variants for negative rewards (issue 4), beside the faithful tsdl and l2, never instead.
    Series("tsdl_normalized", "tsdl", dict(aggregation="normalized")),
    Series("l2_normalized", "l2", dict(aggregation="normalized")),
    Series("tsdl_offset", "tsdl", dict(reward_offset=PENDULUM_REWARD_OFFSET)),  # Pendulum only
)}

#: Figure 6.5a: the four adjacency/weighting schemes and L2.
ABLATION = ("tsdl", "tsdl_undirected", "tsdl_binary", "tsdl_binary_undirected", "l2")
#: The lines of the learning-curve figures (6.1-6.4, 6.5b/c), and the neural distance.
MAIN = ("tsdl", "l2", "ppo", "trpo", "ppo_zoo", "trpo_zoo", "tsdl_neural")
#: Remedies for the negative-reward effect, drawn beside tsdl and l2 in variants.png.
VARIANTS = ("tsdl_normalized", "l2_normalized", "tsdl_offset")


def series(label, key="methods"):
    """The series called ``label``; any registered method name is also a series of its own."""
    from .methods import METHODS
    if label in SERIES:
        return SERIES[label]
    if label in METHODS:
        return Series(label, label)
    raise ValueError(f"unknown method {label!r} in {key!r}; allowed: "
                     f"{sorted(set(SERIES) | set(METHODS))}")


@dataclass(frozen=True)
class Override:
    """A series's exceptions to its profile on one domain, for series too costly to run on the
    whole grid. A config key (``sizes``, ``n_seeds``, ``epsilon_factors``, ``ks``,
    ``method_params``) still wins over them, for every series."""

    sizes: Optional[tuple] = None    # training episodes per cell (None: the profile's)
    n_seeds: Optional[int] = None    # seeds (None: the profile's)
    params: dict = field(default_factory=dict)  # fixed parameters; a fixed one is not swept
    epsilon_factors: Optional[tuple] = None  # its own epsilon grid (None: the profile's)
    epsilons: tuple = ()  # absolute epsilons added to the grid (an edge extended by hand)

    def __post_init__(self):
        if self.sizes is not None and (not self.sizes or min(self.sizes) < 1):
            raise ValueError(f"Override sizes must be a non-empty list of integers >= 1; got "
                             f"{self.sizes!r}")
        if self.n_seeds is not None and self.n_seeds < 1:
            raise ValueError(f"Override n_seeds must be >= 1; got {self.n_seeds!r}")
        if self.epsilon_factors is not None and (not self.epsilon_factors
                                                 or min(self.epsilon_factors) <= 0):
            raise ValueError(f"Override epsilon_factors must be a non-empty list of numbers > 0; "
                             f"got {self.epsilon_factors!r}")
        if any(e <= 0 for e in self.epsilons):
            raise ValueError(f"Override epsilons must be numbers > 0; got {self.epsilons!r}")


@dataclass(frozen=True)
class Profile:
    name: str
    sizes: dict          # domain -> training episodes per cell
    n_seeds: int
    test_episodes: dict  # domain -> test episodes per cell
    epsilon_factors: tuple  # epsilon grid = thesis epsilon x these
    ks: tuple
    methods: dict        # domain -> series labels
    overrides: dict = field(default_factory=dict)  # domain -> {series label: Override}
    # Training episodes at which k is chosen (None: k is swept like epsilon, at every size).
    # A series sweeping several k runs them all at this size only, takes the k of its best
    # setting there, and runs that k at every other size (the sweep plans in two stages).
    k_size: Optional[int] = None

    def __post_init__(self):
        for domain, by_label in self.overrides.items():
            extra = sorted(set(by_label) - set(self.methods.get(domain, ())))
            if extra:
                raise ValueError(f"profile {self.name!r}: overrides for {domain} name series "
                                 f"{extra} that it does not run on {domain}")

    def override(self, domain, label):
        return self.overrides.get(domain, {}).get(label, Override())


_THESIS = {d: ("tsdl", "l2", "ppo", "trpo") for d in DOMAIN_ORDER}
_THESIS["lunarlander"] = ABLATION + ("ppo", "trpo")
_ZOO = ("ppo_zoo", "trpo_zoo")
# The variants where rewards are negative (Pendulum alone has no terminal states, so only there
# is a reward offset harmless).
_VARIANTS = dict(acrobot=("tsdl_normalized", "l2_normalized"),
                 pendulum=("tsdl_normalized", "l2_normalized", "tsdl_offset"),
                 lunarlander=("tsdl_normalized", "l2_normalized"))
_LONG = (5, 10, 20, 30, 50, 75, 100, 150, 200)  # Catcher: cheap episodes
_CARTPOLE = (5, 10, 20, 30, 50, 75, 100, 200)   # 150 left out for time (PPO/TRPO are costly)
_SHORT = (5, 10, 20, 30, 50, 75, 100)            # Acrobot, Pendulum, Lunar Lander
# epsilon=None is the thesis's epsilon of the domain, fixed rather than swept.
_THESIS_EPS = dict(epsilon=None)


def _with(base, extra):
    return {d: tuple(base[d]) + tuple(extra.get(d, ())) for d in DOMAIN_ORDER}


def _variant_overrides(domain, n_seeds=3):
    """The full profile runs the variants on fewer seeds (and the thesis's epsilon and k = 5), so
    that the whole profile stays within 2.5 hours on 2 cores."""
    return {label: Override(n_seeds=n_seeds, params=dict(
        _THESIS_EPS if label.startswith("tsdl") else {}, k=5)) for label in _VARIANTS[domain]}


def _neural_overrides(domain):
    """The neural row of the full profile: 3 seeds at n = 100 (and 200 on the cheap domains),
    the thesis's epsilon, k = 5 and the library's training budget (fit_steps, no time limit)."""
    sizes = (100, 200) if domain in ("cartpole", "catcher") else (100,)
    return dict(tsdl_neural=Override(sizes=sizes, n_seeds=3, params=dict(_THESIS_EPS, k=5)))


PROFILES = {
    # The tests' profile: seconds, TSDL and L2 only unless a test says otherwise.
    "tiny": Profile("tiny", sizes={d: (2, 3) for d in DOMAIN_ORDER}, n_seeds=2,
                    test_episodes={d: 2 for d in DOMAIN_ORDER}, epsilon_factors=(1.0,), ks=(3,),
                    methods={d: ("tsdl", "l2") for d in DOMAIN_ORDER}),
    # Every series (the zoo ones and the variants too) with a coarse size grid and the thesis's
    # epsilon; the neural distance on CartPole's three largest sizes with a 60 s fit, so that all
    # five domains take about 17 minutes on 2 cores (estimate: --estimate, docs/experiments.md).
    "quick": Profile(
        "quick",
        sizes=dict(cartpole=(5, 20, 50, 100, 200), catcher=(5, 20, 50, 100, 200),
                   acrobot=(5, 20, 50, 100), pendulum=(5, 20, 50, 100),
                   lunarlander=(5, 20, 50, 100)),
        n_seeds=2,
        test_episodes={d: 10 for d in DOMAIN_ORDER},
        epsilon_factors=(1.0,), ks=(5,),
        methods=_with({d: m + _ZOO for d, m in _THESIS.items()},
                      dict(_VARIANTS, cartpole=("tsdl_neural",))),
        overrides=dict(cartpole=dict(tsdl_neural=Override(
            sizes=(50, 100, 200), params=dict(fit_seconds=60.0))))),
    # The thesis's comparison: 10 seeds, epsilon swept around the thesis's value, k chosen at
    # n = 100 from 3, 5 and 10 (then used at every size), 100 test episodes where they are
    # cheap (20 where a test episode is up to 500-1000 steps of graph queries); the variants and
    # the Lunar Lander ablation with k = 5, the variants also with the thesis's epsilon (not
    # swept); the neural distance on 3 seeds of the largest sizes with the library's training
    # budget; CartPole without n = 150. Estimate: --estimate and docs/experiments.md.
    # The zoo series add about 35 minutes: add_methods=[ppo_zoo, trpo_zoo].
    "full": Profile(
        "full",
        sizes=dict(cartpole=_CARTPOLE, catcher=_LONG, acrobot=_SHORT, pendulum=_SHORT,
                   lunarlander=_SHORT),
        n_seeds=10,
        test_episodes=dict(cartpole=100, catcher=100, acrobot=20, pendulum=20, lunarlander=20),
        epsilon_factors=(0.8, 1.0, 1.25), ks=(3, 5, 10), k_size=100,
        methods=_with(_THESIS, dict(_VARIANTS, **{d: ("tsdl_neural",) + _VARIANTS.get(d, ())
                                                  for d in DOMAIN_ORDER})),
        overrides=dict(
            # CartPole's best epsilon lay at the top of 0.8-1.25 x (0.3125), and then at the top
            # of 0.8-1.5625 x (0.390625): the grid's second and last extension.
            cartpole=dict(tsdl=Override(epsilon_factors=(0.8, 1.0, 1.25, 1.5625, 1.953125)),
                          **_neural_overrides("cartpole")),
            catcher=_neural_overrides("catcher"),
            # Acrobot's best epsilon lay at the top of the 0.8-1.25 grid (at n = 100: -335,
            # -270, -217), and then at the top of 0.8-2 x (0.26); the grid goes on to 0.45.
            acrobot=dict(tsdl=Override(epsilon_factors=(0.8, 1.0, 1.25, 1.6, 2.0),
                                       epsilons=(0.3, 0.35, 0.4, 0.45)),
                         **_neural_overrides("acrobot"), **_variant_overrides("acrobot")),
            pendulum=dict(**_neural_overrides("pendulum"), **_variant_overrides("pendulum")),
            lunarlander=dict(**_neural_overrides("lunarlander"),
                             **{lab: Override(params=dict(k=5)) for lab in ABLATION[1:4]},
                             **_variant_overrides("lunarlander")))),
}
