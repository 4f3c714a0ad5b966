"""Sweep profiles (sizes, seeds, test episodes, parameter grids) and the series they plot.

A *series* is one line of a figure: a method with some parameters fixed (the Lunar Lander
ablation's four TSDL weighting schemes are four series of the one ``tsdl`` method). Its swept
parameters (epsilon and k for DkNN methods) are chosen as the thesis did: the setting with the
best mean return over all of the series's cells.

Profile sizes were chosen from cell times measured on the 2-core development machine; see
``docs/experiments.md`` for the measurements and the estimates behind them.
"""
from __future__ import annotations

from dataclasses import dataclass, field

DOMAIN_ORDER = ("cartpole", "catcher", "acrobot", "pendulum", "lunarlander")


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
)}

#: Figure 6.5a: the four adjacency/weighting schemes and L2.
ABLATION = ("tsdl", "tsdl_undirected", "tsdl_binary", "tsdl_binary_undirected", "l2")
#: The lines of the learning-curve figures (6.1-6.4, 6.5b/c).
MAIN = ("tsdl", "l2", "ppo", "trpo", "ppo_zoo", "trpo_zoo")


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
class Profile:
    name: str
    sizes: dict          # domain -> training episodes per cell
    n_seeds: int
    test_episodes: dict  # domain -> test episodes per cell
    epsilon_factors: tuple  # epsilon grid = thesis epsilon x these
    ks: tuple
    methods: dict        # domain -> series labels


_THESIS = {d: ("tsdl", "l2", "ppo", "trpo") for d in DOMAIN_ORDER}
_THESIS["lunarlander"] = ABLATION + ("ppo", "trpo")
_ZOO = ("ppo_zoo", "trpo_zoo")
_LONG = (5, 10, 20, 30, 50, 75, 100, 150, 200)  # CartPole, Catcher: cheap episodes
_SHORT = (5, 10, 20, 30, 50, 75, 100)            # Acrobot, Pendulum, Lunar Lander

PROFILES = {
    # The tests' profile: seconds, TSDL and L2 only unless a test says otherwise.
    "tiny": Profile("tiny", sizes={d: (2, 3) for d in DOMAIN_ORDER}, n_seeds=2,
                    test_episodes={d: 2 for d in DOMAIN_ORDER}, epsilon_factors=(1.0,), ks=(3,),
                    methods={d: ("tsdl", "l2") for d in DOMAIN_ORDER}),
    # Every series (the zoo ones too) with a coarse size grid and the thesis's epsilon: all five
    # domains in about 10 minutes on 2 cores (estimate; docs/experiments.md).
    "quick": Profile(
        "quick",
        sizes=dict(cartpole=(5, 20, 50, 100, 200), catcher=(5, 20, 50, 100, 200),
                   acrobot=(5, 20, 50, 100), pendulum=(5, 20, 50, 100),
                   lunarlander=(5, 20, 50, 100)),
        n_seeds=2,
        test_episodes={d: 10 for d in DOMAIN_ORDER},
        epsilon_factors=(1.0,), ks=(5,),
        methods={d: m + _ZOO for d, m in _THESIS.items()}),
    # The thesis's comparison: 10 seeds, epsilon swept around the thesis's value, 100 test
    # episodes where they are cheap (20 where a test episode is up to 500-1000 steps of graph
    # queries): about 125 minutes for all domains on 2 cores (estimate; docs/experiments.md).
    # The zoo series add about 35 minutes: add_methods=[ppo_zoo, trpo_zoo].
    "full": Profile(
        "full",
        sizes=dict(cartpole=_LONG, catcher=_LONG, acrobot=_SHORT, pendulum=_SHORT,
                   lunarlander=_SHORT),
        n_seeds=10,
        test_episodes=dict(cartpole=100, catcher=100, acrobot=20, pendulum=20, lunarlander=20),
        epsilon_factors=(0.8, 1.0, 1.25), ks=(5,),
        methods=_THESIS),
}
