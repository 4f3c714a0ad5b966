"""``docs/results.md`` from the sweeps' results: figures, tables and the claims of chapter 6.

    python -m train.experiments --report [results_root=results] [output=docs/results.md]

Reads ``results/<domain>/runs.csv`` of every domain that has one and
``results/acrobot/table61.csv``, and writes one markdown file (atomically) with:

* which profile produced the numbers (the ``profile`` column of runs.csv), and per domain the
  series, sizes, seeds and test episodes found;
* the claims table: each claim of chapter 6 beside what was measured, with a verdict (yes /
  partly / no; n/a where the sweep did not run what the claim needs) computed from the numbers by
  the rules of :data:`CLAIMS`, and the engineers' note on it from ``docs/results_notes.yaml``
  (what was tried, the likely reason);
* per domain the figures (relative links to ``results/<domain>/*.png``) and a table of the mean
  test return, mean ± std over seeds, per series and training episodes (chosen settings only);
* the Table 6.1 equivalent.

Every rule reads the *chosen* rows only (the best setting of each series, as the figures do) and
works on per-size statistics over seeds: ``mean(label, n)`` and ``std(label, n)`` of a per-cell
value (the cell's mean test return unless a rule says max).
"""
from __future__ import annotations

import csv
import os
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from .._io import atomic_path
from .plots import NAMES
from .profiles import ABLATION, DOMAIN_ORDER, MAIN, VARIANTS
from .table61 import THESIS as THESIS_TABLE61

YES, PARTLY, NO, NA = "yes", "partly", "no", "n/a"
#: A level "reached" by a series: within 5 % of the reference series's best mean.
REACH = 0.05
#: A series has plateaued from the first size after which every mean is within 10 % of its
#: total improvement (best mean - mean at the smallest size) of its best mean.
PLATEAU = 0.10
#: "Improves little": an improvement (mean at the largest size - at the smallest) of at most a
#: quarter of TSDL-DkNN's over the same sizes.
LITTLE = 0.25
_TITLES = dict(cartpole="CartPole", catcher="Catcher", acrobot="Acrobot", pendulum="Pendulum",
               lunarlander="Lunar Lander")
_FIGURES = ("learning_curve.png", "learning_curve_steps.png", "max_return.png", "ablation.png",
            "variants.png")


# -- reading the results ----------------------------------------------------------------------
def read_runs(path):
    """The rows of a runs.csv, with numbers and the ``chosen`` flag parsed."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    for row in rows:
        for key in ("n_episodes", "seed", "test_episodes"):
            row[key] = int(float(row[key]))
        for key in ("mean_return", "std_return", "max_return", "min_return"):
            row[key] = float(row[key])
        row["chosen"] = row["chosen"] == "True"
        row["competes"] = row.get("competes", "True") != "False"
    return rows


class Curves:
    """Per-size statistics over seeds of the chosen rows of one domain's runs.csv."""

    def __init__(self, rows):
        self.rows = [r for r in rows if r["chosen"]]
        self._values = defaultdict(lambda: defaultdict(list))
        for r in self.rows:
            self._values[(r["label"], "mean_return")][r["n_episodes"]].append(r["mean_return"])
            self._values[(r["label"], "max_return")][r["n_episodes"]].append(r["max_return"])
        self.labels = sorted({r["label"] for r in self.rows})

    def has(self, *labels):
        return all(lab in self.labels for lab in labels)

    def ns(self, label):
        return sorted(self._values[(label, "mean_return")])

    def common(self, *labels):
        """The sizes every one of ``labels`` has."""
        sets = [set(self.ns(lab)) for lab in labels]
        return sorted(set.intersection(*sets)) if sets else []

    def values(self, label, n, y="mean_return"):
        return np.asarray(self._values[(label, y)][n], dtype=float)

    def mean(self, label, n, y="mean_return"):
        return float(self.values(label, n, y).mean())

    def std(self, label, n, y="mean_return"):
        return float(self.values(label, n, y).std())

    def seeds(self, label, n):
        return len(self.values(label, n))

    def best(self, label):
        """(n, mean) of the size with the best mean (the smallest such n on ties)."""
        n = max(self.ns(label), key=lambda m: (self.mean(label, m), -m))
        return n, self.mean(label, n)

    def first_reaching(self, label, level):
        """The smallest size at which ``label``'s mean is >= ``level``; None if none."""
        return next((n for n in self.ns(label) if self.mean(label, n) >= level), None)

    def plateau(self, label):
        """The first size from which every mean is within PLATEAU of the improvement of the
        best mean; None if the series does not improve over its smallest size."""
        ns = self.ns(label)
        _, best = self.best(label)
        gain = best - self.mean(label, ns[0])
        if gain <= 0:
            return None
        floor = best - PLATEAU * gain
        for i, n in enumerate(ns):
            if all(self.mean(label, m) >= floor for m in ns[i:]):
                return n
        return ns[-1]  # unreachable: the best size itself is above the floor

    def improvement(self, label, ns):
        return self.mean(label, ns[-1]) - self.mean(label, ns[0])


def reach_level(best):
    """The level that "reaches" a best mean: 5 % of its magnitude below it."""
    return best - REACH * abs(best)


def _f(x, like=None):
    """A return for the text: 2 decimals for small magnitudes (Catcher's +-1), 1 otherwise
    (decided by ``like`` where given, so a std is written as its mean is)."""
    return f"{x:.2f}" if abs(x if like is None else like) < 10 else f"{x:.1f}"


def _name(label):
    return NAMES.get(label, label)


def _pm(c, label, n, y="mean_return"):
    m = c.mean(label, n, y)
    return f"{_f(m)} ± {_f(c.std(label, n, y), like=m)}"


def _n(n):
    return "never" if n is None else f"n = {n}"


def _share(count, total):
    return YES if count == total else PARTLY if 2 * count >= total else NO


# -- the claims -------------------------------------------------------------------------------
@dataclass(frozen=True)
class Claim:
    """A claim of chapter 6: the thesis's words, the rule of its verdict and the rule itself.

    ``judge(curves)`` gets the :class:`Curves` of ``domain`` (the rows of table61.csv for the
    Table 6.1 claim) and returns (verdict, a sentence with the numbers behind it).
    """

    id: str
    domain: str
    thesis: str
    rule: str
    judge: Callable
    needs: tuple = ()  # series the rule reads; n/a where one is missing
    source: str = "runs"  # "runs" or "table61"


def _cartpole_near_200(c):
    ns = [n for n in c.ns("tsdl") if n < 200]
    if not ns:
        return NA, "TSDL-DkNN has no size below 200 episodes."
    n = ns[-1]
    m = c.mean("tsdl", n)
    verdict = YES if m >= 190 else PARTLY if m >= 170 else NO
    return verdict, f"TSDL-DkNN at n = {n} (the largest size below 200): {_pm(c, 'tsdl', n)}."


def _close(c, a, b):
    """Sizes where |mean a - mean b| <= the larger of their stds over seeds, and the widest gap."""
    ns = c.common(a, b)
    close = [n for n in ns
             if abs(c.mean(a, n) - c.mean(b, n)) <= max(c.std(a, n), c.std(b, n))]
    gap = max(ns, key=lambda n: abs(c.mean(a, n) - c.mean(b, n)))
    return ns, close, gap


def _cartpole_close_to_l2(c):
    ns, close, gap = _close(c, "tsdl", "l2")
    d = c.mean("tsdl", gap) - c.mean("l2", gap)
    return _share(len(close), len(ns)), (
        f"|TSDL - L2| within one std at {len(close)} of {len(ns)} sizes; widest gap at n = "
        f"{gap}: TSDL {_pm(c, 'tsdl', gap)}, L2 {_pm(c, 'l2', gap)} (difference "
        f"{_f(d, like=c.mean('tsdl', gap))}).")


def _zoo_note(c, level):
    zoo = [lab for lab in ("ppo_zoo", "trpo_zoo") if c.has(lab)]
    if not zoo:
        return ""
    return " Zoo presets: " + ", ".join(
        f"{_name(lab)} {_n(c.first_reaching(lab, level))}" for lab in zoo) + "."


def _cartpole_pg_need_more(c):
    n_best, best = c.best("tsdl")
    level = reach_level(best)
    n_t = c.first_reaching("tsdl", level)
    firsts = {lab: c.first_reaching(lab, level) for lab in ("ppo", "trpo")}
    later = [lab for lab, n in firsts.items() if n is None or n > n_t]
    verdict = YES if len(later) == 2 else PARTLY if later else NO
    top = max(c.ns("ppo") + c.ns("trpo"))
    return verdict, (
        f"Level {_f(level)} (within 5 % of TSDL's best, {_f(best)} at n = {n_best}) first "
        f"reached by TSDL at n = {n_t}, PPO {_n(firsts['ppo'])}, TRPO {_n(firsts['trpo'])} "
        f"(sizes up to {top}).{_zoo_note(c, level)}")


def _tsdl_plateau(c):
    """TSDL's plateau and best, or the "does not improve" verdict when there is no plateau."""
    p = c.plateau("tsdl")
    n_best, best = c.best("tsdl")
    flat = None if p is not None else (
        NO, f"TSDL-DkNN does not improve over its smallest size (best {_f(best)}).")
    return p, n_best, best, flat


def _catcher_plateau(c):
    p, n_best, best, flat = _tsdl_plateau(c)
    if flat:
        return flat
    verdict = YES if p <= 100 else PARTLY if p <= 150 else NO
    return verdict, (f"TSDL-DkNN plateaus at n = {p}: {_pm(c, 'tsdl', p)} (best {_f(best)} at "
                     f"n = {n_best}).")


def _catcher_ppo_200(c):
    n_best, best = c.best("tsdl")
    level = reach_level(best)
    n_t, n_p = c.first_reaching("tsdl", level), c.first_reaching("ppo", level)
    if n_p is None:
        verdict = PARTLY  # PPO needs more than the largest size
    elif n_p >= 150:
        verdict = YES
    else:
        verdict = PARTLY if n_p > n_t else NO
    top = c.ns("ppo")[-1]
    return verdict, (
        f"Level {_f(level)} (within 5 % of TSDL's best, {_f(best)}) reached by TSDL at n = "
        f"{n_t}, by "
        f"PPO {_n(n_p)} (PPO at n = {top}: {_pm(c, 'ppo', top)}).{_zoo_note(c, level)}")


def _catcher_flat(c):
    parts, little = [], 0
    for lab in ("l2", "trpo"):
        ns = c.common("tsdl", lab)
        gain, ref = c.improvement(lab, ns), c.improvement("tsdl", ns)
        little += gain <= LITTLE * ref if ref > 0 else gain <= 0
        parts.append(f"{_name(lab)} {_f(gain)} (TSDL {_f(ref)}, n = {ns[0]} to {ns[-1]})")
    verdict = YES if little == 2 else PARTLY if little else NO
    return verdict, f"Improvement from the smallest to the largest size: {'; '.join(parts)}."


def _acrobot_l2_ahead(c):
    ns = c.common("tsdl", "l2")
    ahead = [n for n in ns if c.mean("l2", n) > c.mean("tsdl", n)]
    verdict = YES if 2 * len(ahead) >= len(ns) else PARTLY if 4 * len(ahead) >= len(ns) else NO
    where = ", ".join(map(str, ahead)) or "none"
    return verdict, f"L2 ahead of TSDL at {len(ahead)} of {len(ns)} sizes (n = {where})."


def _acrobot_surpasses(c):
    ns = c.common("tsdl", "l2")
    n = ns[-1]
    surpasses = c.mean("tsdl", n) > c.mean("l2", n)
    (nt, bt), (nl, bl) = c.best("tsdl"), c.best("l2")
    sooner = nt <= nl
    verdict = (YES if sooner else PARTLY) if surpasses else NO
    return verdict, (f"At n = {n}: TSDL {_pm(c, 'tsdl', n)}, L2 {_pm(c, 'l2', n)}; best means: "
                     f"TSDL {_f(bt)} at n = {nt}, L2 {_f(bl)} at n = {nl}.")


def _pendulum_ahead(c):
    ns = c.common("tsdl", "l2")
    diff = {n: c.mean("tsdl", n) - c.mean("l2", n) for n in ns}
    ahead = [n for n in ns if diff[n] > 0]
    clear = [n for n in ahead if diff[n] > max(c.std("tsdl", n), c.std("l2", n))]
    if len(clear) == len(ns):
        verdict = YES
    else:
        verdict = PARTLY if 2 * len(ahead) >= len(ns) else NO
    worst = min(ns, key=lambda n: diff[n])
    return verdict, (f"TSDL ahead at {len(ahead)} of {len(ns)} sizes, by more than one std at "
                     f"{len(clear)}; smallest lead {_f(diff[worst])} at n = {worst} (TSDL "
                     f"{_pm(c, 'tsdl', worst)}, L2 {_pm(c, 'l2', worst)}).")


def _pendulum_plateau(c):
    p, n_best, best, flat = _tsdl_plateau(c)
    if flat:
        return flat
    level = float(np.mean([c.mean("tsdl", n) for n in c.ns("tsdl") if n >= p]))
    early, near = p <= 75, -250 <= level <= -150
    verdict = YES if early and near else PARTLY if early or near else NO
    return verdict, (f"TSDL-DkNN plateaus at n = {p}, at {_f(level)} (mean over n >= {p}; best "
                     f"{_f(best)} at n = {n_best}).")


_LUNAR_OTHERS = ("tsdl_undirected", "tsdl_binary", "tsdl_binary_undirected", "l2")


def _lunar_directed_best(c):
    ns = [n for n in c.common("tsdl", *_LUNAR_OTHERS) if n >= 30]
    if not ns:
        return NA, "No size of 30 episodes or more with all five distances."
    best_at = [n for n in ns if c.mean("tsdl", n) > max(c.mean(o, n) for o in _LUNAR_OTHERS)]
    top = ns[-1]
    rival = max(_LUNAR_OTHERS, key=lambda o: c.mean(o, top))
    return _share(len(best_at), len(ns)), (
        f"TSDL best of the five at {len(best_at)} of {len(ns)} sizes >= 30; at n = {top}: TSDL "
        f"{_pm(c, 'tsdl', top)}, next {_name(rival)} {_pm(c, rival, top)}.")


def _lunar_only_positive(c):
    others = ("l2", "ppo", "trpo")
    n = c.common("tsdl", *others)[-1]
    m = {lab: c.mean(lab, n, "max_return") for lab in ("tsdl",) + others}
    positive = m["tsdl"] > 0
    only = positive and all(m[o] <= 0 for o in others)
    highest = m["tsdl"] > max(m[o] for o in others)
    verdict = YES if only else PARTLY if positive or highest else NO
    listed = ", ".join(f"{_name(lab)} {_f(v)}" for lab, v in m.items())
    zoo = [lab for lab in ("ppo_zoo", "trpo_zoo") if n in c.ns(lab)]
    extra = "".join(f", {_name(lab)} {_f(c.mean(lab, n, 'max_return'))}" for lab in zoo)
    return verdict, f"Mean over seeds of the max test return at n = {n}: {listed}{extra}."


def _sparsification(rows):
    by = {r["variant"]: r for r in rows}
    if not {"unsparsified", "sparsified"} <= set(by):
        return NA, "table61.csv lacks the unsparsified or the sparsified row."
    u, s = by["unsparsified"], by["sparsified"]
    num = {k: (float(u[k]), float(s[k])) for k in
           ("states", "run_seconds_per_episode_mean", "return_mean", "learn_seconds_mean")}
    storage = num["states"][1] <= 0.5 * num["states"][0]
    faster = num["run_seconds_per_episode_mean"][1] < num["run_seconds_per_episode_mean"][0]
    same = abs(num["return_mean"][1] - num["return_mean"][0]) <= 0.1 * abs(num["return_mean"][0])
    held = storage + faster + same
    verdict = YES if held == 3 else PARTLY if held else NO
    (su, ss), (ru, rs), (gu, gs), (lu, ls) = (num[k] for k in num)
    return verdict, (f"States {su:.0f} -> {ss:.0f} ({100 * ss / su:.0f} %); run time per test "
                     f"episode {ru:.3f} -> {rs:.3f} s; learning {lu:.2f} -> {ls:.2f} s; test "
                     f"return {_f(gu)} -> {_f(gs)}.")


#: The claims of chapter 6 (the thesis's words, shortened) and the rules of their verdicts.
CLAIMS = (
    Claim("cartpole_near_200", "cartpole",
          "TSDL-DkNN begins to approach the maximum possible performance (200) with fewer than "
          "200 episodes of training data.",
          "yes if TSDL's mean at the largest size below 200 is >= 190, partly if >= 170.",
          _cartpole_near_200, ("tsdl",)),
    Claim("cartpole_close_to_l2", "cartpole",
          "L2-DkNN is so close to TSDL-DkNN, for both mean and standard deviation, that it is not "
          "shown.",
          "yes if |mean TSDL - mean L2| <= the larger of their stds over seeds at every size, "
          "partly at half of the sizes or more.",
          _cartpole_close_to_l2, ("tsdl", "l2")),
    Claim("cartpole_pg_need_more", "cartpole",
          "TRPO and PPO reach a similar level given enough data, but DkNN uses the information "
          "in the smaller data sets that they do not (they need more episodes).",
          "level = TSDL's best mean - 5 % of its magnitude; yes if PPO and TRPO (thesis "
          "presets) both first reach it at a larger size than TSDL (or never), partly if one.",
          _cartpole_pg_need_more, ("tsdl", "ppo", "trpo")),
    Claim("catcher_plateau_75", "catcher",
          "TSDL-DkNN reaches its final level with far fewer episodes, about 75.",
          "plateau = first size from which every mean stays within 10 % of TSDL's improvement of "
          "its best; yes if it is <= 100, partly if <= 150; no if TSDL does not improve.",
          _catcher_plateau, ("tsdl",)),
    Claim("catcher_ppo_200", "catcher",
          "PPO shows significant improvement and reaches the same level as TSDL-DkNN, but needs "
          "around 200 episodes.",
          "level as for CartPole; yes if PPO first reaches it at n >= 150, partly if later than "
          "TSDL but below 150 or never (it needs more than the largest size), no if no later "
          "than TSDL.",
          _catcher_ppo_200, ("tsdl", "ppo")),
    Claim("catcher_l2_trpo_flat", "catcher",
          "TRPO and L2-DkNN have similar performance and see little improvement across the range "
          "of sample sizes.",
          "improvement = mean at the largest size - at the smallest (sizes shared with TSDL); "
          "little if <= a quarter of TSDL's; yes if both L2 and TRPO improve little, partly if "
          "one.",
          _catcher_flat, ("tsdl", "l2", "trpo")),
    Claim("acrobot_l2_ahead", "acrobot",
          "L2-DkNN shows better performance than TSDL-DkNN for a large number of training set "
          "sizes.",
          "yes if L2's mean is above TSDL's at half of the sizes or more, partly at a quarter or "
          "more.",
          _acrobot_l2_ahead, ("tsdl", "l2")),
    Claim("acrobot_tsdl_surpasses", "acrobot",
          "TSDL-DkNN does eventually surpass L2-DkNN and reaches its peak sooner.",
          "yes if TSDL's mean is above L2's at the largest size and TSDL's best size is no "
          "larger than L2's, partly if only the first holds.",
          _acrobot_surpasses, ("tsdl", "l2")),
    Claim("pendulum_ahead_every_size", "pendulum",
          "TSDL-DkNN shows a significant performance benefit over L2-DkNN for all sample set "
          "sizes.",
          "yes if TSDL's mean exceeds L2's by more than the larger of their stds at every size; "
          "partly if TSDL is ahead (by any margin) at half of the sizes or more.",
          _pendulum_ahead, ("tsdl", "l2")),
    Claim("pendulum_plateau_200", "pendulum",
          "TSDL-DkNN plateaus around 60 episodes with an average cumulative reward around -200.",
          "plateau as for Catcher, level = mean of TSDL's means from the plateau on; yes if the "
          "plateau is at n <= 75 and the level in [-250, -150], partly if one of the two.",
          _pendulum_plateau, ("tsdl",)),
    Claim("lunarlander_directed_proportional_best", "lunarlander",
          "Directed edges with proportional weights (TSDL) give the best policies: TSDL's "
          "performance after 30 episodes is never matched by the other distance functions.",
          "yes if TSDL's mean is above all of proportional-undirected, binary-directed, "
          "binary-undirected and L2 at every size >= 30, partly at half of them or more.",
          _lunar_directed_best, ABLATION),
    Claim("lunarlander_only_positive_max", "lunarlander",
          "TSDL is the only method whose maximum test return, averaged over training sequences, "
          "is positive (it lands in the target zone in some test episodes).",
          "at the largest size shared by TSDL, L2, PPO and TRPO (thesis presets): yes if TSDL's "
          "mean max-return is > 0 and every other's <= 0; partly if TSDL's is > 0 or the "
          "highest.",
          _lunar_only_positive, ("tsdl", "l2", "ppo", "trpo")),
    Claim("acrobot_sparsification", "acrobot",
          "Sparsification (eta = 0.06) gives a significant reduction in computation and storage "
          "with little to no change in performance (Table 6.1).",
          "from table61.csv: yes if the sparsified graph keeps <= 50 % of the states, its run "
          "time per test episode is lower and its mean test return within 10 % of the "
          "unsparsified one's; partly if one or two of these hold.",
          _sparsification, source="table61"),
)
CLAIM_IDS = tuple(c.id for c in CLAIMS)


def judge(claim, curves, table61=None):
    """(verdict, sentence) of ``claim`` on a domain's Curves (or the rows of table61.csv)."""
    if claim.source == "table61":
        if not table61:
            return NA, "No table61.csv (python -m train.experiments --table61)."
        return claim.judge(table61)
    if curves is None:
        return NA, f"No runs.csv for {claim.domain}."
    missing = [lab for lab in claim.needs if not curves.has(lab)]
    if missing:
        return NA, f"The sweep did not run {', '.join(missing)}."
    if not curves.common(*claim.needs):
        return NA, f"No training-set size has all of {', '.join(claim.needs)}."
    return claim.judge(curves)


# -- the notes file ---------------------------------------------------------------------------
def notes_template():
    """The text of a notes file with one placeholder entry per claim."""
    lines = ["# Notes on the claims of chapter 6, one entry per claim id, for the last column of",
             "# docs/results.md (python -m train.experiments --report): what was tried",
             "# (parameters, variants) and the likely reason where a claim does not reproduce.",
             "# An entry that is empty or starts with TODO shows as a dash."]
    for c in CLAIMS:
        lines.append(f"{c.id}: TODO")
    return "\n".join(lines) + "\n"


def load_notes(path):
    """{claim id: text} from a YAML mapping; unknown ids and non-text values raise ValueError."""
    if path is None or not Path(path).exists():
        return {}
    import yaml
    data = yaml.safe_load(Path(path).read_text()) or {}
    if not isinstance(data, dict):
        raise ValueError(f"notes file {str(path)!r} must be a mapping of claim id -> text")
    unknown = sorted(set(data) - set(CLAIM_IDS))
    if unknown:
        raise ValueError(f"notes file {str(path)!r} names unknown claim id(s) {unknown}; "
                         f"known: {list(CLAIM_IDS)}")
    out = {}
    for key, text in data.items():
        if text is not None and not isinstance(text, str):
            raise ValueError(f"note {key!r} in {str(path)!r} must be text; got {text!r}")
        text = " ".join((text or "").split())
        out[key] = "" if text.upper().startswith("TODO") else text
    return out


def load_previous(path):
    """(label, {claim id: verdict}) from a YAML file with ``label`` and ``verdicts``; None where
    no path is given or the file is missing. Bad content raises ValueError naming the file."""
    if path is None or not Path(path).exists():
        return None
    import yaml
    data = yaml.safe_load(Path(path).read_text()) or {}
    verdicts = data.get("verdicts") if isinstance(data, dict) else None
    if not isinstance(verdicts, dict) or not isinstance(data.get("label"), str):
        raise ValueError(f"previous-verdicts file {str(path)!r} must hold 'label' (text) and "
                         f"'verdicts' (claim id -> verdict)")
    allowed = (YES, PARTLY, NO, NA)
    bad = {k: v for k, v in verdicts.items() if k not in CLAIM_IDS or v not in allowed}
    if bad:
        raise ValueError(f"previous-verdicts file {str(path)!r}: unknown claim ids or verdicts "
                         f"{bad}; ids: {list(CLAIM_IDS)}, verdicts: {list(allowed)}")
    return data["label"], dict(verdicts)


# -- the markdown -----------------------------------------------------------------------------
def _cell(text):
    return (text or "—").replace("|", "\\|")


def _profiles(runs):
    """The profile named by runs.csv: one name, or 'mixed (...)' / 'unknown'."""
    per = {d: sorted({r.get("profile") or "unknown" for r in rows}) for d, rows in runs.items()}
    names = sorted({p for ps in per.values() for p in ps})
    if len(names) == 1:
        return names[0]
    return "mixed (" + "; ".join(f"{d}: {', '.join(ps)}" for d, ps in per.items()) + ")"


def _order(labels):
    fixed = [lab for lab in MAIN + ABLATION + VARIANTS if lab in labels]
    return list(dict.fromkeys(fixed + sorted(set(labels) - set(fixed))))


def _domain_table(c, y="mean_return"):
    ns = sorted({n for lab in c.labels for n in c.ns(lab)})
    settings = {r["label"]: r["setting"] for r in c.rows}
    out = ["| series | chosen setting | " + " | ".join(f"n = {n}" for n in ns) + " |",
           "|---|---|" + "---|" * len(ns)]
    for lab in _order(c.labels):
        cells = [_pm(c, lab, n, y) if n in c.ns(lab) else "" for n in ns]
        out.append(f"| {_name(lab)} | {settings[lab] or '—'} | " + " | ".join(cells) + " |")
    return out


#: Swept parameters whose chosen value the report checks against the edges of its grid.
_SWEPT = ("epsilon", "k")


def _param(row, key):
    text = row.get(f"param_{key}", "")
    return float(text) if text not in ("", "None") else None


def _grids_md(rows):
    """Per series, the chosen value of each swept parameter and whether it is interior to the
    values the sweep tried (the thesis's "best-performing parameter set" is only found if it
    is not at an edge)."""
    chosen = {r["label"]: r for r in rows if r["chosen"]}
    out, edges = [], []
    for lab in _order(list(chosen)):
        mine = [r for r in rows if r["label"] == lab]
        cells = []
        for key in _SWEPT:
            values = sorted({v for v in (_param(r, key) for r in mine) if v is not None})
            if len(values) < 2:
                continue
            v = _param(chosen[lab], key)
            where = ("interior" if values[0] < v < values[-1] else
                     "**bottom edge**" if v == values[0] else "**top edge**")
            if where != "interior":
                edges.append(f"{_name(lab)} {key} {v:g}")
            cells.append(f"{key} {v:g} of {', '.join(f'{x:g}' for x in values)}: {where}")
        if cells:
            out.append(f"| {_name(lab)} | " + "; ".join(cells) + " |")
    if not out:
        return [], edges
    return ["| series | chosen value of each swept parameter, its grid, where it lies |",
            "|---|---|"] + out, edges


def _k_md(c, rows):
    """The k stage: per series that tried several k at one size, each k's mean there (at the
    setting the others share)."""
    out = []
    for lab in _order(sorted({r["label"] for r in rows})):
        mine = [r for r in rows if r["label"] == lab]
        ks = sorted({int(_param(r, "k")) for r in mine if _param(r, "k") is not None})
        if len(ks) < 2:
            continue
        # the size where k was chosen: the one with the losers' cells (or else the most k)
        by_size = defaultdict(set)
        for r in mine:
            by_size[r["n_episodes"]].add((int(_param(r, "k")), r["competes"]))
        size = max(by_size, key=lambda n: (any(not c for _, c in by_size[n]),
                                           len({k for k, _ in by_size[n]})))
        if not any(not c for _, c in by_size[size]):
            continue
        # the setting of stage 2: the one where every k ran (once the won k has run over the
        # whole grid, the base k's losing cells lie at every setting, not only at that one)
        ks_at = defaultdict(set)
        for r in mine:
            if r["n_episodes"] == size:
                ks_at[tuple((key, _param(r, key)) for key in _SWEPT if key != "k")].add(
                    int(_param(r, "k")))
        shared = dict(max(ks_at, key=lambda s: len(ks_at[s])))
        cells = []
        for k in ks:
            vals = [r["mean_return"] for r in mine if r["n_episodes"] == size
                    and int(_param(r, "k")) == k
                    and all(_param(r, key) == v for key, v in shared.items())]
            cells.append(f"{_f(np.mean(vals))} ± {_f(np.std(vals), like=np.mean(vals))} "
                         f"({len(vals)})" if vals else "")
        chosen = {int(_param(r, "k")) for r in mine if r["chosen"]}
        at = ", ".join(f"{key} {v:g}" for key, v in shared.items() if v is not None) or "—"
        out.append(f"| {_name(lab)} | {size} | {at} | " + " | ".join(cells) + " | "
                   f"{', '.join(map(str, sorted(chosen)))} |")
        head = ks
    if not out:
        return []
    return (["| series | n | at | " + " | ".join(f"k = {k}" for k in head) + " | chosen k |",
             "|---|---|---|" + "---|" * len(head) + "---|"] + out)


def _neural_md(c, rows):
    """The neural row against exact TSDL (its chosen setting, and the neural cells' own setting
    on the same seeds) and L2, at each size the neural series ran."""
    if not c.has("tsdl_neural", "tsdl"):
        return []
    neural = [r for r in rows if r["label"] == "tsdl_neural" and r["chosen"]]
    same = {key: _param(neural[0], key) for key in _SWEPT}
    out = ["| n | neural (seeds) | exact, chosen | exact, same setting and seeds | L2, chosen "
           "| neural / exact | within one std of exact |",
           "|---|---|---|---|---|---|---|"]
    for n in c.ns("tsdl_neural"):
        seeds = {r["seed"] for r in neural if r["n_episodes"] == n}
        twin = [r["mean_return"] for r in rows if r["label"] == "tsdl" and r["n_episodes"] == n
                and r["seed"] in seeds and all(_param(r, k) == v for k, v in same.items())]
        m, e = c.mean("tsdl_neural", n), c.mean("tsdl", n)
        ratio = m / e if e > 0 else e / m if m < 0 else float("nan")
        within = "yes" if abs(m - e) <= c.std("tsdl", n) else "no"
        l2 = _pm(c, "l2", n) if n in c.ns("l2") else ""
        twin_s = f"{_f(np.mean(twin))} ± {_f(np.std(twin), like=np.mean(twin))}" if twin else ""
        out.append(f"| {n} | {_pm(c, 'tsdl_neural', n)} ({len(seeds)}) | {_pm(c, 'tsdl', n)} | "
                   f"{twin_s} | {l2} | {ratio:.2f} | {within} |")
    setting = ", ".join(f"{k} {v:g}" for k, v in same.items() if v is not None)
    return out + ["", f"Neural cells: {setting}; neural / exact is the ratio of the means "
                  f"(for negative returns, exact / neural, so that 1 is level and less is "
                  f"worse)."]


def _table61_md(rows):
    if not rows:
        return ["No `results/acrobot/table61.csv` yet: `python -m train.experiments --table61`."]
    names = [r["variant"] for r in rows]
    f = {r["variant"]: r for r in rows}

    def pm(r, key, digits):
        return f"{float(r[key + '_mean']):.{digits}f} ± {float(r[key + '_std']):.{digits}f}"

    head = names + [f"thesis, {n}" for n in names if n in THESIS_TABLE61]
    thesis = [n for n in names if n in THESIS_TABLE61]
    lines = ["| | " + " | ".join(head) + " |", "|---|" + "---|" * len(head)]
    for title, fmt, key in (
            ("Learning time (s)", lambda r: pm(r, "learn_seconds", 2), "learn"),
            ("Run time per test episode (s)", lambda r: pm(r, "run_seconds_per_episode", 3),
             "run"),
            ("Number of states", lambda r: f"{float(r['states']):.0f}", "states"),
            ("Test return", lambda r: f"{float(r['return_mean']):.1f} ± "
                                      f"{float(r['return_std']):.1f}", None)):
        cells = [fmt(f[n]) for n in names] + [THESIS_TABLE61[n][key] if key else ""
                                              for n in thesis]
        lines.append(f"| {title} | " + " | ".join(cells) + " |")
    r0 = rows[0]
    lines += ["", f"{r0['n_episodes']} random episodes, {r0['training_sets']} training set(s), "
              f"{r0['test_episodes']} test episode(s) per variant in all. Learning time: graph "
              f"build (+ sparsification) + DkNN neighbour tables (the thesis's: all-pairs "
              f"distances)."]
    return lines


def render(runs, table61, notes, figures_of, previous=None):
    """The markdown text. ``runs``: domain -> rows of runs.csv; ``table61``: rows of
    table61.csv (or None); ``notes``: claim id -> text; ``figures_of(domain)``: [(name, link)];
    ``previous``: (label, {claim id: verdict}) of an earlier report, for a column that shows
    where the verdicts changed (None: no such column)."""
    curves = {d: Curves(rows) for d, rows in runs.items()}
    verdicts = [(c, *judge(c, curves.get(c.domain), table61)) for c in CLAIMS]
    counts = {v: sum(1 for _, verdict, _ in verdicts if verdict == v)
              for v in (YES, PARTLY, NO, NA)}
    md = ["# Results: the experiments of chapter 6", "",
          "Written by `python -m train.experiments --report` from `results/<domain>/runs.csv` and "
          "`results/acrobot/table61.csv`; edit `docs/results_notes.yaml` for the notes column, "
          "not this file.", "",
          f"**Profile: {_profiles(runs) if runs else 'none (no runs.csv found)'}** (the "
          f"`profile` column of runs.csv). Verdicts: {counts[YES]} yes, {counts[PARTLY]} partly, "
          f"{counts[NO]} no, {counts[NA]} n/a.", "",
          "| domain | series | sizes (training episodes) | seeds | test episodes | "
          "runs.csv rows (all settings) |",
          "|---|---|---|---|---|---|"]
    for d in DOMAIN_ORDER:
        if d not in runs:
            md.append(f"| {_TITLES[d]} | not run | | | | |")
            continue
        rows = curves[d].rows
        seeds = sorted({len({r["seed"] for r in rows if r["label"] == lab and
                             r["n_episodes"] == n}) for lab in curves[d].labels
                        for n in curves[d].ns(lab)})
        md.append(f"| {_TITLES[d]} | {', '.join(_order(curves[d].labels))} | "
                  f"{', '.join(map(str, sorted({r['n_episodes'] for r in rows})))} | "
                  f"{', '.join(map(str, seeds))} | "
                  f"{', '.join(map(str, sorted({r['test_episodes'] for r in rows})))} | "
                  f"{len(runs[d])} |")
    prev_label, prev = previous or (None, {})
    md += ["", "## Claims of chapter 6", ""]
    if previous:
        changed = [c.id for c, v, _ in verdicts if prev.get(c.id) not in (None, v)]
        md += [f"The column *{prev_label}* holds the verdicts of the earlier report; "
               f"{len(changed)} changed ({', '.join(f'`{i}`' for i in changed) or 'none'}).",
               ""]
    extra = f" {prev_label} |" if previous else ""
    md += ["| claim | the thesis | measured | verdict |" + extra +
           " what was tried / likely reason |",
           "|---|---|---|---|" + ("---|" if previous else "") + "---|"]
    for c, verdict, sentence in verdicts:
        was = ""
        if previous:
            p = prev.get(c.id, "—")
            was = f" {p}{' (changed)' if p not in ('—', verdict) else ''} |"
        md.append(f"| {_TITLES[c.domain]}: `{c.id}` | {_cell(c.thesis)} | {_cell(sentence)} | "
                  f"**{verdict}** |{was} {_cell(notes.get(c.id))} |")
    md += ["", "How each verdict is computed (tsdl_torch/experiments/report.py, `CLAIMS`; means "
           "and stds are over seeds of the cells' mean test returns, chosen settings only; n/a "
           "where the sweep did not run a series the rule reads):", ""]
    md += [f"- `{c.id}`: {c.rule}" for c in CLAIMS]
    for d in DOMAIN_ORDER:
        if d not in curves:
            continue
        md += ["", f"## {_TITLES[d]}", ""]
        md += [f"![{name}]({link})" for name, link in figures_of(d)]
        md += ["", "Mean test return (mean ± std over seeds):", ""] + _domain_table(curves[d])
        grids, edges = _grids_md(runs[d])
        if grids:
            md += ["", "Chosen settings against their grids (the grid of a series is every "
                   "value its cells tried; k's at the size where it was chosen):", ""] + grids
            if edges:
                md += ["", f"At an edge of its grid: {'; '.join(edges)}."]
        ks = _k_md(curves[d], runs[d])
        if ks:
            md += ["", "k, chosen at one size (mean ± std over seeds, and the seeds), every k "
                   "at the best setting of the middle k there:", ""] + ks
        neural = _neural_md(curves[d], runs[d])
        if neural:
            md += ["", "The neural distance (TSDL-DkNN on the network alone) against the exact "
                   "one:", ""] + neural
        if d == "lunarlander":
            md += ["", "Max test return (mean ± std over seeds; fig 6.5c):", ""]
            md += _domain_table(curves[d], "max_return")
    md += ["", "## Table 6.1 (Acrobot)", ""] + _table61_md(table61)
    return "\n".join(md) + "\n", verdicts


def write_report(cfg):
    """Read the results of ``cfg`` (a ReportConfig), write the markdown; returns a summary."""
    root, output = Path(cfg.results_root), Path(cfg.output)
    runs = {d: read_runs(root / d / "runs.csv") for d in DOMAIN_ORDER
            if (root / d / "runs.csv").exists()}
    table61 = None
    if (root / "acrobot" / "table61.csv").exists():
        with open(root / "acrobot" / "table61.csv", newline="") as fh:
            table61 = list(csv.DictReader(fh))
    notes = load_notes(cfg.notes)

    def figures_of(domain):
        return [(name[:-4].replace("_", " "),
                 Path(os.path.relpath(root / domain / name, output.parent)).as_posix())
                for name in _FIGURES if (root / domain / name).exists()]

    previous = load_previous(cfg.previous)
    text, verdicts = render(runs, table61, notes, figures_of, previous)
    with atomic_path(output) as tmp:
        tmp.write_text(text)
    return dict(output=str(output), domains=sorted(runs), table61=table61 is not None,
                verdicts={c.id: v for c, v, _ in verdicts})
