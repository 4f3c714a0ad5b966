"""Acting toward a goal with a learned distance, and OGBench's goal-reaching protocol.

A transition-count distance is a goal-conditioned value: fewer transitions to the goal is
better. :class:`GoalReacher` turns any :class:`~tsdl_torch.Distance` (exact, neural or L2) and
the batch it was learned from into a policy ``act(obs, goal)`` that copies the action of a
dataset sample near the current state; :func:`evaluate_goals` runs OGBench's evaluation
protocol on a PointMaze (or any goal-conditioned OGBench maze).
"""
from __future__ import annotations

import numbers
import time
import warnings
from collections import OrderedDict

import numpy as np
from scipy.spatial import cKDTree

from ._checks import check_choice, check_scalar, check_states
from .checkpoint import (arrays, load_object, object_from_payload, object_payload, register,
                         save_object, tensors)
from .data import Transitions
from .distances import Distance

#: How a candidate sample is scored (lower is better): "successor" (the baseline): the distance
#: from the state ``horizon`` transitions after it (its successor for 1) to the goal;
#: "progress": that distance less the distance from the sample itself, i.e. how far its action
#: carried it toward the goal (the samples that move fastest); "closest": the least distance to
#: the goal of any of the next ``horizon`` states of the sample's episode, so that a sample
#: that passes the goal and goes on is not scored by where it went on to.
RULES = ("successor", "progress", "closest")


#: GoalReacher's settings by the kind of distance (``Distance.graph_search``): "graph" for a
#: shortest-path search (the exact graph, a chain of waypoints), "learned" for the rest (a
#: network, L2). A parameter left at "auto" takes its kind's value. Chosen on validation tasks
#: (tsdl_torch.mazes.validation_tasks), never on the evaluation tasks: docs/goals.md.
PRESETS = {
    "graph": dict(rule="closest", horizon=20, k_max=1024, near_goal=None, escape_radius=None,
                  min_move=None),
    "learned": dict(rule="successor", horizon=50, k_max=None, near_goal=0.0, escape_radius=5.0,
                    min_move=5.0),
}
_AUTO = "auto"
_PARAMS_VERSION = 2  # 1: scale None searched raw states; escape_radius, min_move in its units


@register("GoalReacher")
class GoalReacher:
    """A goal-conditioned policy from a distance and the transitions it was learned from.

    For the current state s and a goal g, the ``k`` dataset samples nearest to s (a KD-tree
    over the samples in transition units, ``scale``) are candidates; the policy copies the
    action ``a_j`` of the best-scored one (``rule``). A continuous action is copied as it is.
    What a goal needs (the distance from every sample and every later state to it: one search
    of the reversed graph, or one batched head call) is computed once per goal and cached.

    ``GoalReacher(distance, transitions)`` is the policy of the results tables: every
    parameter left at ``"auto"`` takes the value of :data:`PRESETS` for the distance's kind,
    as the distance tells it (``distance.graph_search``).

    Parameters
    ----------
    distance : Distance
    transitions : Transitions
        Discrete or continuous actions; with ``horizon > 1`` each episode's rows in order (each
        next observation the following row's observation), as ``collect`` and the dataset
        readers give them.
    k : int >= 1
        Candidate samples per step.
    rule : {"successor", "progress", "closest"} or "auto"
        See :data:`RULES`.
    horizon : int >= 1 or "auto"
        Score a candidate by the state this many transitions after it in its episode (its
        successor for 1; the episode's last state where it ends sooner); "closest" by the
        nearest of the states up to there.
    k_max : int >= k, None or "auto"
        Widen the candidates (doubling k, up to ``k_max``) at a state where none of the ``k``
        nearest promises progress: where the best score is not at least ``min_progress *
        horizon`` below the nearest candidates' own distance to the goal. Dense clusters of
        samples that stand still (a data-collecting agent hovering at its goal) otherwise trap
        the policy: every near candidate's future is where it is. None: ``k`` (off).
    near_goal : float >= 0 or "auto"
        Where the nearest candidates are within this distance of the goal, score them by
        their successor alone (the baseline rule, never widened): a later state says little
        there, since the data's episodes pass the goal or stand where their own goal was.
        None: ``horizon - 1``.
    escape_radius : float > 0, None or "auto"
        Leave a trap along a path the data took; in steps (the median length of a transition
        in the search's units, ``step_``), so that it means the same in any state space.
        Where no candidate promises progress (after any widening) and the goal is not near,
        score the samples within this radius of the state (at most ``escape_samples`` of
        them) by the state ``h`` transitions after each, for each ``h`` of
        ``escape_horizons``. If the best promises progress (``min_progress * horizon`` below
        the nearest candidates' distance to the goal), follow that sample's episode to that
        state: each step copies the action of the candidate whose move, made from the agent's
        state, lands nearest to the episode's state a few transitions ahead of the agent's
        place on it; then act toward the goal again. A trap is a spot that every near
        candidate's future scores no better than (the samples of an agent hovering about its
        own goal, or a network's underestimate across a wall), or where the distance to the
        goal fell by less than ``min_progress * horizon`` over the last ``horizon`` steps
        (copied actions that a corner stops). A row whose search finds no path searches again
        after ``horizon`` more steps. The policy is then stateful: each row of a batch keeps
        its path until it ends, ``2 * h`` steps pass, its goal changes or :meth:`reset` is
        called (``evaluate_goals`` calls it at each episode's start), or the agent has not
        moved along it for 20 steps. Needs each episode's rows in order. None: off.
    min_move : float >= 0, None or "auto"
        Where no candidate promises progress (after any widening), the ``k`` nearest samples
        whose episode moved at least this far over the next ``horizon`` transitions join the
        candidates; in steps, as ``escape_radius``. A data-collecting agent that stands where
        its own goal was leaves dense clusters of samples that go nowhere (OGBench's stitch
        sets: about 60 % of the rows move under 5 steps' length in 50 steps); inside one, the
        nearest candidates, however many, are all of them, while the samples that pass
        through lie a little farther off. None: off.
    min_progress : float >= 0
        The progress a step's best candidate must promise, in transitions per transition of
        the horizon (``rule="progress"``: its score must be below ``-min_progress * horizon``).
    scale : "transitions", "std", None or array (d,)
        Divide states by this before the candidate search. "transitions" (default): each
        feature's mean absolute change per transition (its std where it never changes), so
        that a feature that moves every step (a robot's arm) weighs less than one that moves
        rarely (a cube, a button) and a candidate shares the agent's slow features; "std":
        each feature's standard deviation; None: the states as given.
    escape_horizons : sequence of int >= 1, optional
        The look-aheads of an escape. Default ``(2 * horizon, 4 * horizon, 8 * horizon)``.
    escape_samples : int >= 1
        The most samples an escape scores (evenly spread over those within the radius).
    goal_check : callable, optional
        ``goal_check(goals)`` raises ``ValueError`` for goals that cannot be reached (for a
        maze, :func:`tsdl_torch.mazes.goal_check`); it is not saved with the policy.
    cache : int >= 1
        Goals whose precomputed distances are kept.

    Attributes
    ----------
    scale_ : array (d,)
        The search's feature scale.
    step_ : float
        The median length of a moving transition in the search's units: the unit of
        ``escape_radius`` and ``min_move``.
    goal_seconds_ : float
        Seconds spent preparing goals so far.
    """

    PRESETS = PRESETS

    def __init__(self, distance, transitions, k=16, rule=_AUTO, horizon=_AUTO, k_max=_AUTO,
                 near_goal=_AUTO, escape_radius=_AUTO, min_move=_AUTO, min_progress=0.25,
                 scale="transitions", escape_horizons=None, escape_samples=1024,
                 goal_check=None, cache=8):
        if not isinstance(distance, Distance):
            raise ValueError(f"distance must be a tsdl_torch Distance; got "
                             f"{type(distance).__name__}")
        if not isinstance(transitions, Transitions):
            raise ValueError(f"transitions must be a Transitions batch; got "
                             f"{type(transitions).__name__}")
        self.distance, self.transitions = distance, transitions
        self.kind = "graph" if getattr(distance, "graph_search", False) else "learned"
        preset = PRESETS[self.kind]

        def given(name, value):
            return preset[name] if isinstance(value, str) and value == _AUTO else value

        min_move_arg = min_move
        rule, horizon, k_max, near_goal, escape_radius, min_move = (
            given(n, v) for n, v in (("rule", rule), ("horizon", horizon), ("k_max", k_max),
                                     ("near_goal", near_goal),
                                     ("escape_radius", escape_radius), ("min_move", min_move)))
        self.k = check_scalar(k, "k", numbers.Integral, low=1)
        self.k_max = self.k if k_max is None else check_scalar(k_max, "k_max",
                                                               numbers.Integral, low=self.k)
        self.min_progress = check_scalar(min_progress, "min_progress", numbers.Real, low=0)
        self.rule = check_choice(rule, "rule", RULES)
        self.horizon = check_scalar(horizon, "horizon", numbers.Integral, low=1)
        self.near_goal = float(self.horizon - 1 if near_goal is None else
                               check_scalar(near_goal, "near_goal", numbers.Real, low=0))
        self.cache = check_scalar(cache, "cache", numbers.Integral, low=1)
        self.escape_radius = None if escape_radius is None else float(check_scalar(
            escape_radius, "escape_radius", numbers.Real, low=0, low_inclusive=False))
        self._escape_horizons_arg = escape_horizons
        if escape_horizons is None:
            escape_horizons = (2 * self.horizon, 4 * self.horizon, 8 * self.horizon)
        if (isinstance(escape_horizons, (str, bytes)) or not np.iterable(escape_horizons)
                or len(escape_horizons) == 0):
            raise ValueError(f"escape_horizons must be a non-empty sequence of integers >= 1; "
                             f"got {escape_horizons!r}")
        self.escape_horizons = tuple(int(check_scalar(h, "escape_horizons", numbers.Integral,
                                                      low=1)) for h in escape_horizons)
        self.escape_samples = check_scalar(escape_samples, "escape_samples", numbers.Integral,
                                           low=1)
        self.min_move = None if min_move is None else float(check_scalar(
            min_move, "min_move", numbers.Real, low=0))
        self.scale = scale
        self.scale_ = _search_scale(transitions, scale)
        if goal_check is not None and not callable(goal_check):
            raise ValueError(f"goal_check must be callable; got {type(goal_check).__name__}")
        self.goal_check = goal_check
        self.dim = transitions.state_dim
        tr = transitions
        # the distinct states whose distances to a goal the scores read: the samples and their
        # successors (the states `horizon` transitions on are successors too)
        run_end = (_run_ends(tr) if self.horizon > 1 or self.escape_radius is not None
                   or self.min_move is not None else None)
        self._ahead = _later(tr, self.horizon, run_end)
        self.states_, inv = np.unique(np.concatenate([tr.observations, tr.next_observations]),
                                      axis=0, return_inverse=True)
        inv = inv.reshape(-1)
        self._obs_row, self._next_row = inv[:len(tr)], inv[len(tr):]
        z = self._z = tr.observations / self.scale_
        zn = tr.next_observations / self.scale_
        self.step_ = _median_step(tr, self.scale_)
        self.tree_ = cKDTree(z)
        self._moving = None  # the samples that move min_move over the horizon: their tree, rows
        if self.min_move is not None:
            moved = np.sqrt(((zn[self._ahead] - z) ** 2).sum(1)) / self.step_
            rows = np.flatnonzero(moved >= self.min_move)
            if not len(rows) and isinstance(min_move_arg, str):
                self.min_move = None  # the preset's: data whose samples never move that far
            elif not len(rows):
                raise ValueError(f"min_move must leave some samples: none moves "
                                 f"{self.min_move:g} steps over the horizon {self.horizon} "
                                 f"(the most is {moved.max():g}); got min_move={min_move!r}")
            else:
                self._moving = (cKDTree(z[rows]), rows)
        self._sources = None
        self._goals = OrderedDict()
        self.goal_seconds_ = 0.0
        self._paths = {}  # escapes under way: batch row -> its path (see _follow)
        self._waits = {}  # batch row -> steps before it searches again after a failed search
        self._marks = {}  # batch row -> [goal, steps since its mark, its distance then]
        if self.escape_radius is not None:
            self._escape_ahead = [_later(tr, h, run_end) for h in self.escape_horizons]
            # the chained run (episode) of each row: an escape scores one row per run
            self._run = np.r_[0, np.cumsum(run_end[1:] != run_end[:-1])]
            self._z_next = zn

    def variant(self, **changes):
        """A GoalReacher on the same distance and transitions with some settings changed
        (GoalReacher's parameters), sharing this one's prepared goals: the distances to a goal
        do not depend on the settings, so comparing settings on the same goals costs one
        search per goal. Returns the new policy."""
        params = dict(k=self.k, rule=self.rule, horizon=self.horizon, k_max=self.k_max,
                      near_goal=self.near_goal, escape_radius=self.escape_radius,
                      min_move=self.min_move, min_progress=self.min_progress, scale=self.scale,
                      escape_horizons=self._escape_horizons_arg,
                      escape_samples=self.escape_samples, goal_check=self.goal_check,
                      cache=self.cache)
        if "horizon" in changes and "near_goal" not in changes and self.near_goal == \
                self.horizon - 1:  # the default follows the horizon
            params["near_goal"] = None
        unknown = sorted(set(changes) - set(params))
        if unknown:
            raise ValueError(f"variant takes GoalReacher's settings ({sorted(params)}); got "
                             f"{unknown}")
        params.update(changes)
        new = GoalReacher(self.distance, self.transitions, **params)
        if self._sources is None:
            self._sources = self.distance.sources(self.states_)
        new._sources, new._goals = self._sources, self._goals  # the same states, the same rows
        return new

    def __repr__(self):
        widen = f", k_max={self.k_max}" if self.k_max > self.k else ""
        escape = (f", escape_radius={self.escape_radius:g}"
                  if self.escape_radius is not None else "")
        move = f", min_move={self.min_move:g}" if self.min_move is not None else ""
        scale = "" if isinstance(self.scale, str) and self.scale == "transitions" else (
            f", scale={self.scale!r}" if self.scale is None or isinstance(self.scale, str)
            else ", scale=<array>")
        return (f"GoalReacher({self.distance!r}, k={self.k}{widen}, rule={self.rule!r}, "
                f"horizon={self.horizon}, near_goal={self.near_goal:g}{escape}{move}{scale})")

    # -- goals ------------------------------------------------------------------------------
    def _check_goals(self, goals, name="goal"):
        arr = np.asarray(goals, dtype=float) if not isinstance(goals, np.ndarray) else goals
        if arr.ndim == 1:
            arr = arr[None]
        G = check_states(arr, name, dim=self.dim)
        if self.goal_check is not None:
            self.goal_check(G)
        return G

    def set_goal(self, goal):
        """Prepare (and cache) what acting toward ``goal`` ``(d,)`` needs; returns ``self``."""
        G = self._check_goals(goal)
        if len(G) != 1:
            raise ValueError(f"goal must be one state of shape ({self.dim},); got shape "
                             f"{np.shape(goal)}")
        self._distances(G[0])
        return self

    def _distances(self, g):
        """The distance from every distinct state (``states_``) to goal ``g``, cached per goal.
        The scores are read from it for each step's candidates only: a goal then costs its
        search alone, not passes over every sample (40 ms of a 0.33 s goal at 1M samples)."""
        key = g.tobytes()
        if key in self._goals:
            self._goals.move_to_end(key)
            return self._goals[key]
        t0 = time.perf_counter()
        if self._sources is None:
            self._sources = self.distance.sources(self.states_)
        d = self._goals[key] = self._sources.to(g[None])[:, 0]
        if len(self._goals) > self.cache:
            self._goals.popitem(last=False)
        self.goal_seconds_ += time.perf_counter() - t0
        return d

    def _score(self, d, cand):
        """The rule's score of candidate samples ``cand`` (any shape) from the distances ``d``
        of :meth:`_distances`; lower is better."""
        if self.rule == "closest":  # the least over each candidate's next horizon states
            rows = np.minimum(cand[..., None] + np.arange(self.horizon),
                              self._ahead[cand][..., None])
            return d[self._next_row[rows]].min(axis=-1)
        score = d[self._next_row[self._ahead[cand]]]
        if self.rule == "progress":
            with np.errstate(invalid="ignore"):  # inf - inf: neither reaches the goal
                score = score - d[self._obs_row[cand]]
            score = np.where(np.isnan(score), np.inf, score)
        return score

    # -- acting -----------------------------------------------------------------------------
    def _nearest(self, z, k, moving=False):
        """The ``k`` samples nearest to scaled states ``z`` (``(n, k)``, or ``(k,)`` for one
        state); ``moving``: of those that move ``min_move``."""
        tree, rows = self._moving if moving else (self.tree_, None)
        k = min(k, tree.n)
        _, c = tree.query(z, k=k)
        c = np.asarray(c).reshape(np.shape(z)[:-1] + (k,))
        return c if rows is None else rows[c]

    def choose(self, obs, goal):
        """The sample whose action :meth:`act` copies, for each row: ``(n,)`` sample indices.
        With ``escape_radius`` set, each call is a step of the rows' episodes: it moves their
        escapes on.

        Shape:
            obs ``(n, d)``, goal ``(n, d)`` or ``(d,)`` -> ``(n,)``.
        """
        X = check_states(np.atleast_2d(obs), "obs", dim=self.dim)
        G = self._check_goals(goal)
        if len(G) == 1 and len(X) > 1:
            G = np.broadcast_to(G, X.shape)
        if len(G) != len(X):
            raise ValueError(f"goal must be one state or one per observation ({len(X)}); got "
                             f"{len(G)} goals")
        z = X / self.scale_
        out = np.empty(len(X), np.int64)
        free = np.ones(len(X), bool)  # rows not on an escape's path
        if max(self._paths.keys() | self._waits.keys() | self._marks.keys(),
               default=-1) >= len(X):
            self.reset()  # another batch: its rows are others
        for i in list(self._paths):
            j = self._follow(i, z[i], G[i])
            if j >= 0:
                out[i], free[i] = j, False
        goals, which = np.unique(G, axis=0, return_inverse=True)
        for gi, g in enumerate(goals):
            rows = np.flatnonzero((which.reshape(-1) == gi) & free)
            stuck, here = self._choose(z, rows, g, out)
            if self.escape_radius is not None:
                key = g.tobytes()
                far = dict(zip(rows.tolist(), here.tolist()))  # each row's distance now
                stuck = set(stuck.tolist()) | self._stalled(rows, here, key)
                for i in rows.tolist():  # a failed search's wait counts the row's steps
                    wait = self._waits.get(i)
                    if wait is not None:
                        wait[1] -= 1
                        if wait[0] != key or wait[1] < 0:
                            del self._waits[i]
                for i in sorted(stuck):
                    if i not in self._waits:
                        self._escape(i, z[i], G[i], g, far[i], out)
        return out

    def reset(self):
        """Forget the escapes under way (a new episode); returns ``self``."""
        self._paths.clear()
        self._waits.clear()
        self._marks.clear()
        return self

    def _stalled(self, rows, here, key):
        """The rows whose distance to the goal fell by less than ``min_progress * horizon``
        over their last ``horizon`` steps: the candidates promised progress that the copied
        actions did not make (an agent pressed into a corner)."""
        out = set()
        for i, h in zip(rows.tolist(), here.tolist()):
            m = self._marks.get(i)
            if m is None or m[0] != key:
                self._marks[i] = [key, 0, h]
                continue
            m[1] += 1
            if m[1] >= self.horizon:
                if not h <= m[2] - self.min_progress * self.horizon:
                    out.add(i)
                self._marks[i] = [key, 0, h]
        return out

    # an escape's path: its episode's rows from `row` to `end`; each step steers toward the
    # state _LEAD rows past the agent's place on it (the nearest of the next _WINDOW rows)
    _LEAD, _WINDOW = 5, 20

    def _escape(self, i, zi, goal, g, here, out):
        """Start an escape for row ``i`` (scaled state ``zi``, ``here`` from the goal by its
        nearest candidates) if one promises progress."""
        d = self._distances(g)
        ball = np.sort(self.tree_.query_ball_point(zi, self.escape_radius * self.step_))
        if len(ball):
            # an episode's first row within the radius: a hover cluster holds a few episodes
            # of many rows each, and the episodes that leave it would be drawn rarely (rows
            # and runs ascend together, so the sorted rows need no second sort)
            run = self._run[ball]
            ball = ball[np.r_[True, run[1:] != run[:-1]]]
        if len(ball) > self.escape_samples:
            ball = ball[np.linspace(0, len(ball) - 1, self.escape_samples).astype(np.int64)]
        if not len(ball):
            self._waits[i] = [goal.tobytes(), self.horizon]
            return
        best = None
        for h, ahead in zip(self.escape_horizons, self._escape_ahead):
            s = d[self._next_row[ahead[ball]]]
            s[ahead[ball] - ball < self.horizon] = np.inf  # a path shorter than the look-ahead
            j = int(np.argmin(s))
            # the base rule's bar: a bar growing with h would bar every path near the goal
            if s[j] <= here - self.min_progress * self.horizon and (best is None or
                                                                    s[j] < best[0]):
                best = (s[j], ball[j], ahead[ball[j]], h)
        if best is None:  # the search is the step's dearest part: not again at once
            self._waits[i] = [goal.tobytes(), self.horizon]
            return
        self._paths[i] = dict(goal=goal.tobytes(), row=int(best[1]), end=int(best[2]),
                              left=2 * best[3])
        self._marks.pop(i, None)  # progress is measured afresh after the path
        j = self._follow(i, zi, goal)
        if j >= 0:
            out[i] = j

    def _follow(self, i, zi, goal):
        """The sample whose action keeps row ``i`` on its escape's path, or -1 where the path
        ended (reached, out of time, no longer followed, or another goal)."""
        p = self._paths[i]
        p["left"] -= 1
        if p["goal"] != goal.tobytes() or p["left"] < 0:
            del self._paths[i]
            return -1
        lo = p["row"]
        rows = np.arange(lo, min(p["end"], lo + self._WINDOW) + 1)
        m = rows[np.argmin(((self._z[rows] - zi) ** 2).sum(1))]
        # the path ends, or the agent has not moved along it for _WINDOW steps (a wall
        # between it and the path that the candidates' moves do not get round)
        p["still"] = 0 if m > lo else p.get("still", 0) + 1
        if m + self._LEAD > p["end"] or p["still"] > self._WINDOW:
            if p["still"] > self._WINDOW:  # not followed: no new search at once
                self._waits[i] = [p["goal"], self.horizon]
            del self._paths[i]
            return -1
        p["row"] = int(m)
        target = self._z_next[m + self._LEAD]
        cand = self._nearest(zi, self.k)
        # where each candidate's move would take the agent (its move from here, not from
        # where the candidate was: a far candidate's own successor says little)
        lands = zi + self._z_next[cand] - self._z[cand]
        return int(cand[np.argmin(((lands - target) ** 2).sum(1))])

    def _choose(self, z, rows, g, out):
        """Fill ``out[rows]`` for the rows of ``z`` (scaled states) heading to goal ``g``;
        returns the rows where no candidate promises progress (none near the goal) and each
        row's distance to the goal (by its nearest candidates)."""
        d = self._distances(g)
        k = self.k
        here0 = None
        while len(rows):
            k = min(k, self.tree_.n)
            cand = self._nearest(z[rows], k)
            here = d[self._obs_row[cand]].min(axis=1)  # how far the goal is, by the nearest
            if here0 is None:
                here0 = here
            s = self._score(d, cand)
            # near the goal: by the successor alone (a widened row is never near)
            near = (here <= self.near_goal) if k == self.k else np.zeros(len(rows), bool)
            s[near] = d[self._next_row[cand[near]]]
            top = s.min(axis=1)
            out[rows] = cand[np.arange(len(rows)), np.argmin(s, axis=1)]  # ties: the nearest
            bar = np.broadcast_to((0 if self.rule == "progress" else here)
                                  - self.min_progress * self.horizon, here.shape)
            stuck = ~((top <= bar) | near) | np.isinf(top)
            if k >= min(self.k_max, self.tree_.n):
                if self._moving is not None and stuck.any():
                    # the nearest samples that move join the candidates of a stuck row
                    st = np.flatnonzero(stuck)
                    both = np.concatenate([cand[st], self._nearest(z[rows[st]], self.k,
                                                                   moving=True)], axis=1)
                    sb = self._score(d, both)
                    out[rows[st]] = both[np.arange(len(st)), np.argmin(sb, axis=1)]
                    top = sb.min(axis=1)
                    stuck[st] = ~(top <= bar[st]) | np.isinf(top)
                return rows[stuck], here0
            rows, k = rows[stuck], 2 * k  # widen where no candidate promises the progress
        return rows, (np.empty(0) if here0 is None else here0)

    def act(self, obs, goal):
        """The copied action toward ``goal``.

        Shape:
            obs ``(d,)``, goal ``(d,)`` -> one action (an int, or a float array
            ``(action_dim,)``); obs ``(n, d)`` with one goal or one per row -> ``(n,)`` or
            ``(n, action_dim)``.
        """
        j = self.choose(obs, goal)
        a = self.transitions.actions[j]
        if np.ndim(obs) == 1:
            return int(a[0]) if self.transitions.discrete else a[0].copy()
        return a

    __call__ = act

    # -- files ------------------------------------------------------------------------------
    def save(self, path):
        """Write the policy (its distance, the transitions and its parameters) to one file."""
        save_object(self, path)

    @classmethod
    def load(cls, path, device=None):
        return load_object(cls, path, device)

    def _payload(self):
        return dict(distance=object_payload(self.distance, "the GoalReacher's distance"),
                    transitions=self.transitions._payload(), scale=tensors(self.scale_),
                    params_version=_PARAMS_VERSION,
                    params=dict(k=self.k, rule=self.rule, horizon=self.horizon,
                                cache=self.cache, k_max=self.k_max,
                                min_progress=self.min_progress, near_goal=self.near_goal,
                                escape_radius=self.escape_radius,
                                escape_horizons=list(self.escape_horizons),
                                escape_samples=self.escape_samples, min_move=self.min_move))

    @classmethod
    def _from_payload(cls, data, device=None):
        tr = Transitions._from_payload(data["transitions"])
        params = dict(data["params"])
        scale = arrays(data["scale"])
        version = data.get("params_version", 1)
        if version > _PARAMS_VERSION:
            raise ValueError(f"GoalReacher parameters of version {version}, newer than this "
                             f"tsdl_torch reads ({_PARAMS_VERSION}); upgrade tsdl_torch")
        if version == 1:  # raw states unless a scale was given; radii in those units
            scale = np.ones(tr.state_dim) if scale is None else scale
            step = _median_step(tr, scale)
            converted = [n for n in ("escape_radius", "min_move") if params.get(n) is not None]
            for n in converted:
                params[n] = params[n] / step
            warnings.warn(f"GoalReacher file of parameter version 1: converted "
                          f"{', '.join(converted) or 'nothing'} to steps of the data "
                          f"({step:.4g} units a step); save it again to keep the new form",
                          UserWarning, stacklevel=2)
        removed = sorted(set(params) - _SAVED_PARAMS)
        if removed:  # parameters an earlier version had and this one dropped
            warnings.warn(f"GoalReacher file: dropping parameter(s) {removed}, which this "
                          f"version no longer has", UserWarning, stacklevel=2)
            params = {k: v for k, v in params.items() if k in _SAVED_PARAMS}
        return cls(object_from_payload(data["distance"], device), tr, scale=scale, **params)


_SAVED_PARAMS = {"k", "rule", "horizon", "cache", "k_max", "min_progress", "near_goal",
                 "escape_radius", "escape_horizons", "escape_samples", "min_move"}


def _search_scale(tr, scale):
    """The candidate search's feature scale (see GoalReacher's ``scale``)."""
    d = tr.state_dim
    std = tr.observations.std(axis=0)
    std = np.where(std > 0, std, 1.0)
    if scale is None:
        return np.ones(d)
    if isinstance(scale, str):
        check_choice(scale, "scale", ("transitions", "std"))
        if scale == "std":
            return std
        change = np.abs(tr.next_observations - tr.observations).mean(axis=0)
        return np.where(change > 0, change, std)
    arr = np.asarray(scale, np.float64)
    if arr.shape != (d,) or not np.all(np.isfinite(arr) & (arr > 0)):
        raise ValueError(f"scale must be 'transitions', 'std', None or {d} positive numbers; "
                         f"got {scale!r}")
    return arr


def _median_step(tr, scale):
    moves = np.sqrt((((tr.next_observations - tr.observations) / scale) ** 2).sum(1))
    return float(np.median(moves[moves > 0])) if (moves > 0).any() else 1.0


def _run_ends(tr):
    """The last row of each row's chained run (its episode's rows in order): rows i and i + 1
    chain when i + 1's observation is i's next one, in one episode that goes on."""
    n = len(tr)
    chain = np.all(tr.next_observations[:-1] == tr.observations[1:], axis=1)
    if tr.episodes is not None:
        chain &= tr.episodes[:-1] == tr.episodes[1:]
    chain &= ~(tr.terminated | tr.truncated)[:-1]
    breaks = np.r_[np.flatnonzero(~chain), n - 1]
    return breaks[np.searchsorted(breaks, np.arange(n))]


def _later(tr, horizon, run_end=None):
    """For each row, the row whose next observation is ``horizon`` transitions after the row's
    observation in its episode (``horizon - 1`` rows on, or the last row of its chained run;
    ``run_end``: :func:`_run_ends`, when the caller has it)."""
    n = len(tr)
    if horizon == 1:
        return np.arange(n)
    if run_end is None:
        run_end = _run_ends(tr)
    return np.minimum(np.arange(n) + horizon - 1, run_end)


# -- OGBench's evaluation protocol ------------------------------------------------------------
def _check_goal_env(env, env_name):
    """What ``evaluate_goals`` needs of an env: OGBench's evaluation tasks."""
    base = env.unwrapped
    missing = [a for a in ("task_infos", "num_tasks") if not hasattr(base, a)]
    if missing:
        raise ValueError(f"env_name must be a goal-conditioned OGBench environment (it needs "
                         f"evaluation tasks: reset(options=dict(task_id=i)) and info['goal']); "
                         f"{env_name!r} has no {', '.join(missing)}")


def _task_list(tasks, num_tasks):
    """``tasks`` as a list of ``(label, reset options, band)``: evaluation task ids or
    ``task_info`` dicts (validation tasks), not both."""
    if isinstance(tasks, (dict, str, bytes)) or not np.iterable(tasks) or len(tasks) == 0:
        raise ValueError(f"tasks must be a non-empty sequence of evaluation task ids or of "
                         f"task_info dicts; got {tasks!r}")
    tasks = list(tasks)
    if all(isinstance(t, dict) for t in tasks):
        out = []
        for i, t in enumerate(tasks):
            info = {k: v for k, v in t.items() if k not in ("band", "cells")}
            out.append((i + 1, dict(task_info=info), t.get("band")))
        return out, False
    for t in tasks:
        if isinstance(t, bool) or not isinstance(t, numbers.Integral) or not 1 <= t <= num_tasks:
            raise ValueError(f"tasks must be evaluation task ids in 1..{num_tasks} or task_info "
                             f"dicts (not a mix); got {t!r}")
    return [(int(t), dict(task_id=int(t)), None) for t in tasks], True


def evaluate_goals(policy, env_name, episodes_per_task=50, seed=0, *, tasks=(1, 2, 3, 4, 5),
                   progress=False, record=0):
    """OGBench's goal-reaching evaluation of ``policy`` (anything with ``act(obs, goal)``; a
    policy with a ``reset()`` method has it called at each episode's start).

    Each task runs ``episodes_per_task`` episodes to the environment's own step limit (1000
    steps in the PointMazes), the goal taken from ``info["goal"]``; an episode succeeds if
    ``info["success"]`` is set at any step (it then ends). A task is an evaluation task id
    ``i`` (``env.reset(options=dict(task_id=i))``: OGBench's protocol, the published numbers)
    or a ``task_info`` dict (``env.reset(options=dict(task_info=...))``): the validation tasks
    of :func:`tsdl_torch.mazes.validation_tasks`, on which settings are chosen. ``seed`` seeds
    the first reset and numpy's global generator too, since OGBench draws the reset noise from
    it; the caller's global state is restored afterwards.

    Returns
    -------
    dict
        ``success`` (mean over all episodes, in [0, 1]), ``steps_to_success`` (mean over the
        successful episodes), ``episodes``, ``seconds``, ``seconds_per_step``. With task ids,
        each task's success and steps (``task<i>``, ``task<i>_steps``); with task dicts, each
        task's success in order (``per_task``) and, for tasks that carry a ``band``, the
        success per band (``bands``, with ``band_tasks``: how many tasks each holds). With
        ``record``, the first ``record`` trajectories of each task (``trajectories``: task id,
        or position from 1 in the list -> list of (observations, goal, success)).
    """
    import gymnasium as gym

    from ._extras import require
    require("ogbench", "evaluate_goals")  # registers the OGBench environments
    check_scalar(episodes_per_task, "episodes_per_task", numbers.Integral, low=1)
    check_scalar(seed, "seed", numbers.Integral, low=0)
    act = getattr(policy, "act", None)
    if not callable(act):
        raise ValueError(f"policy must have act(obs, goal); got {type(policy).__name__}")
    try:
        env = gym.make(env_name)
    except gym.error.Error as exc:
        raise ValueError(f"env_name {env_name!r} is not a registered environment: {exc}") from exc
    try:
        _check_goal_env(env, env_name)
        runs, by_id = _task_list(tasks, env.unwrapped.num_tasks)
    except ValueError:
        env.close()
        raise
    from tqdm.auto import tqdm
    state = np.random.get_state()
    np.random.seed(seed)
    out, trajectories, total_steps = {}, {}, 0
    wins_of, steps_of = {}, {}
    t_start = time.perf_counter()
    try:
        first = True
        bar = tqdm(total=len(runs) * episodes_per_task, desc=f"goals {env_name}",
                   disable=not progress, leave=False)
        for label, options, _ in runs:
            wins, steps_to = [], []
            for ep in range(episodes_per_task):
                kw = dict(seed=seed) if first else {}
                first = False
                obs, info = env.reset(options=options, **kw)
                if callable(getattr(policy, "reset", None)):  # a stateful policy's new episode
                    policy.reset()
                goal = np.asarray(info["goal"], np.float64)
                path, success, steps = [obs], False, 0
                done = False
                while not done:
                    obs, _, term, trunc, info = env.step(act(obs, goal))
                    steps += 1
                    if len(trajectories.get(label, ())) < record:
                        path.append(obs)
                    if info.get("success"):
                        success = True
                    done = term or trunc or success
                total_steps += steps
                wins.append(success)
                if success:
                    steps_to.append(steps)
                if len(trajectories.setdefault(label, [])) < record:
                    trajectories[label].append((np.asarray(path), goal, success))
                bar.update(1)
            wins_of[label], steps_of[label] = wins, steps_to
        bar.close()
    finally:
        np.random.set_state(state)
        env.close()
    seconds = time.perf_counter() - t_start
    all_wins = [w for ws in wins_of.values() for w in ws]
    all_steps = [s for ss in steps_of.values() for s in ss]
    if by_id:
        for label in wins_of:
            out[f"task{label}"] = float(np.mean(wins_of[label]))
            out[f"task{label}_steps"] = (float(np.mean(steps_of[label])) if steps_of[label]
                                         else float("nan"))
    else:
        out["per_task"] = [float(np.mean(wins_of[label])) for label, _, _ in runs]
        bands = {}
        for (label, _, band) in runs:
            if band is not None:
                bands.setdefault(band, []).append(np.mean(wins_of[label]))
        if bands:
            out["bands"] = {b: float(np.mean(v)) for b, v in bands.items()}
            out["band_tasks"] = {b: len(v) for b, v in bands.items()}
    out.update(success=float(np.mean(all_wins)), episodes=len(all_wins),
               steps_to_success=float(np.mean(all_steps)) if all_steps else float("nan"),
               seconds=seconds, seconds_per_step=seconds / max(1, total_steps))
    if record:
        out["trajectories"] = trajectories
    return out
