"""Acting toward a goal with a learned distance, and OGBench's goal-reaching protocol.

A transition-count distance is a goal-conditioned value: fewer transitions to the goal is
better. :class:`GoalReacher` turns any :class:`~tsdl_torch.Distance` (exact, neural or L2) and
the batch it was learned from into a policy ``act(obs, goal)`` that copies the action of a
dataset sample near the current state; :func:`evaluate_goals` runs OGBench's evaluation
protocol on a PointMaze (or any goal-conditioned OGBench maze).
"""
from __future__ import annotations

import numbers
import re
import time
import warnings
from collections import OrderedDict

import numpy as np

from ._checks import check_choice, check_scalar, check_states
from .checkpoint import (arrays, load_object, object_from_payload, object_payload, register,
                         save_object, tensors)
from .data import Transitions
from .distances import check_distance_and_batch
from .graph import feature_scale
from .neighbors import NeighborSearch
from .waypoints import WaypointDistance

# 1: scale None searched raw states, escape_radius in its units; 2: rule, near_goal, escapes,
# min_move and min_progress; 3: all of them dropped; 4: the escapes back, on by default (the
# validation tasks of the networks show them to pay: docs/goals.md,
# results/pointmaze/ablation.md); 5: follow (files before it act as follow=False); 6: waypoints,
# "auto" by default (files before it act as waypoints=None)
_PARAMS_VERSION = 6
#: parameters of earlier versions that this one drops when it loads their files
_REMOVED = ("rule", "near_goal", "min_move", "min_progress")


@register("GoalReacher")
class GoalReacher:
    """A goal-conditioned policy from a distance and the transitions it was learned from.

    For the current state s and a goal g, the ``k`` dataset samples nearest to s (a
    :class:`~tsdl_torch.neighbors.NeighborSearch` over the samples in transition units,
    ``scale``: a KD-tree in low dimension, faiss beyond) are candidates. Each scores the least
    distance to g of its next ``horizon`` states in its episode; the policy copies the
    action of the best one (a continuous action as it is), and with ``follow`` then follows
    that sample's episode up to its state nearest g over the next steps. Where none of them
    promises progress (no score below the nearest candidates' own distance to g), the
    candidates widen, doubling ``k`` up to ``k_max``. Where even the widest promise none,
    or the distance to g grew over the last ``horizon`` steps, the policy *escapes*: it
    follows, for a while, the dataset episode near s that gets nearest to g over a longer
    look-ahead (``escape_radius``).
    What a goal needs (the distance from every state of the data to it: one search of the
    reversed graph, or one batched network call, then each sample's score) is computed once
    per goal and cached.

    ``GoalReacher(distance, transitions)`` is the policy of the results tables, for the exact
    and the neural distance alike: its defaults were chosen on validation tasks
    (:func:`tsdl_torch.mazes.validation_tasks`), never on the tasks it is scored on.

    Parameters
    ----------
    distance : Distance
    transitions : Transitions
        Discrete or continuous actions; with ``horizon > 1`` each episode's rows in order (each
        next observation the following row's observation), as ``collect`` and the dataset
        readers give them.
    k : int >= 1
        Candidate samples per step.
    horizon : int >= 1
        Score a candidate by the nearest to the goal of its episode's next ``horizon`` states
        (its successor alone for 1; up to the episode's last state where it ends sooner): a
        look-ahead along the data, past the plateaus and small detours of single steps. The
        least, not the last, of them: an episode that passes the goal and goes on (the data's
        agents chase goals of their own) is scored by its pass.
    k_max : int >= k or None
        The widest candidate set; None: ``k`` (no widening). Where the data's agent stood
        still (at its own goal, in the stitch sets), every near candidate's future is where
        it is; the samples that pass through lie a little farther off.
    scale : "transitions", "std", None or array (d,)
        Divide states by this before the candidate search. "transitions" (default): each
        feature's mean absolute change per transition (its std where it never changes), so
        that a feature that moves every step (a robot's arm) weighs less than one that moves
        rarely (a cube, a button) and a candidate shares the agent's slow features; "std":
        each feature's standard deviation; None: the states as given.
    waypoints : "auto", int >= 2 or None
        Chain ``distance`` through about this many waypoints of the transitions
        (:meth:`WaypointDistance.from_transitions`, in the search's units ``scale``) before
        acting: the shortest chain of its short hops, where a network errs over long ones.
        "auto" (default): the distance's own ``goal_waypoints``: 4096 for a
        :class:`~tsdl_torch.QuasimetricDistance` (giant stitch's validation tasks: 92 %
        against 75 %), none for the exact graph, whose long distances are exact. None: the
        distance as it is.
    follow : bool
        After each choice, follow the chosen sample's episode, up to its state nearest the
        goal within the horizon, as the escapes follow theirs (below): each step copies the
        candidate whose move, made from the agent's state, lands nearest the episode's state
        a few rows past the agent's place on it; then choose again. A copied action moves
        the agent parallel to the sample's episode, never onto it: where a dataset's nearest
        samples lie far off in many dimensions (an arm's pose beside a puzzle's buttons),
        copying hovers and following presses through (puzzle-3x3: 49 % of the validation
        tasks against 5 %, its evaluation tasks 22.8 % against 3.2 %; the mazes 0.7 points
        lower on validation and 1.5 on evaluation, most on the giant ones; docs/goals.md).
        False: version 4's policy, a copied action a step.
    escape_radius : float > 0 or None
        The escapes' reach, in steps (``step_``: the median length of a transition in the
        search's units, so that it means the same in any state space). At a trap (above),
        the samples within this radius of s, one per episode, are scored by the state ``h``
        transitions after each, for each ``h`` of ``escape_horizons``; if the best is no
        farther from g than s, the policy follows that sample's episode to that state (each
        step copies the candidate whose move, made from the agent's state, lands nearest to
        the episode's state a few transitions ahead of the agent's place on it), then acts
        toward g again. A search that finds no path is not repeated for ``horizon`` steps; a
        path is left after ``2 * h`` steps, when the goal changes, on :meth:`reset`
        (``evaluate_goals`` calls it at each episode's start) or when the agent has not
        moved along it for 20 steps. A trap is a cluster of samples that stand still (a
        data-collecting agent at its own goal) or a network's underestimate across a wall.
        The policy is then stateful: each row of a batch keeps its own path. None: off.
    escape_horizons : sequence of int >= 1, optional
        The escapes' look-aheads. Default ``(2 * horizon, 4 * horizon, 8 * horizon)``.
    escape_samples : int >= 1
        The most samples an escape scores (evenly spread over those within the radius).
    goal_check : callable, optional
        ``goal_check(goals)`` raises ``ValueError`` for goals that cannot be reached (for a
        maze, :func:`tsdl_torch.mazes.goal_check`); it is not saved with the policy.
    cache : int >= 1
        Goals whose precomputed distances are kept.

    Attributes
    ----------
    states_ : ndarray (m, d)
        The distinct states the scores read (samples and their successors).
    distance_ : Distance
        The distance the policy acts by: ``distance``, or its chain through the waypoints.
    waypoints_ : int
        The waypoints of that chain (0: none).
    tree_ : NeighborSearch
        The candidate search over the scaled samples (its ``backend_``: a KD-tree up to 8
        dimensions; faiss's exact or HNSW index beyond, by size).
    scale_ : ndarray (d,)
        The search's feature scale.
    step_ : float
        The median length of a moving transition in the search's units (the unit of
        ``escape_radius``).
    goal_seconds_ : float
        Seconds spent preparing goals so far.
    """

    def __init__(self, distance, transitions, k=16, horizon=20, k_max=1024, scale="transitions",
                 follow=True, waypoints="auto", escape_radius=5.0, escape_horizons=None,
                 escape_samples=1024, goal_check=None, cache=8):
        check_distance_and_batch(distance, transitions)
        self.distance, self.transitions = distance, transitions
        self.k = check_scalar(k, "k", numbers.Integral, low=1)
        self.k_max = self.k if k_max is None else check_scalar(k_max, "k_max",
                                                               numbers.Integral, low=self.k)
        self.horizon = check_scalar(horizon, "horizon", numbers.Integral, low=1)
        self.cache = check_scalar(cache, "cache", numbers.Integral, low=1)
        self.scale = scale
        self.scale_ = _search_scale(transitions, scale)
        if not isinstance(follow, (bool, np.bool_)):
            raise ValueError(f"follow must be True or False; got {follow!r}")
        self.follow = bool(follow)
        self.escape_radius = None if escape_radius is None else float(check_scalar(
            escape_radius, "escape_radius", numbers.Real, low=0, low_inclusive=False))
        self.escape_horizons = escape_horizons
        if escape_horizons is None:
            escape_horizons = (2 * self.horizon, 4 * self.horizon, 8 * self.horizon)
        if (isinstance(escape_horizons, (str, bytes)) or not np.iterable(escape_horizons)
                or len(escape_horizons) == 0):
            raise ValueError(f"escape_horizons must be a non-empty sequence of integers >= 1 "
                             f"or None; got {escape_horizons!r}")
        self._escape_h = tuple(int(check_scalar(h, "escape_horizons", numbers.Integral, low=1))
                               for h in escape_horizons)
        self.escape_samples = check_scalar(escape_samples, "escape_samples", numbers.Integral,
                                           low=1)
        if goal_check is not None and not callable(goal_check):
            raise ValueError(f"goal_check must be callable; got {type(goal_check).__name__}")
        self.goal_check = goal_check
        self.dim = transitions.state_dim
        self.waypoints = waypoints
        self.distance_ = self._chain(distance, transitions, waypoints)
        self.waypoints_ = (len(self.distance_.waypoints_) if self.distance_ is not distance
                           else 0)
        tr = transitions
        # the distinct states whose distances to a goal the scores read: the samples and their
        # successors (the later states of an episode are successors too)
        self._run_end = _run_ends(tr)
        self.states_, inv = np.unique(np.concatenate([tr.observations, tr.next_observations]),
                                      axis=0, return_inverse=True)
        inv = inv.reshape(-1)
        self._obs_row, self._next_row = inv[:len(tr)], inv[len(tr):]
        self._z, self._z_next = tr.observations / self.scale_, tr.next_observations / self.scale_
        self.tree_ = NeighborSearch(self._z)
        self.step_ = _median_step(self._z, self._z_next)
        self._sources = None
        self._goals = OrderedDict()  # goal -> distances of states_ (shared with variants)
        self._scores = OrderedDict()  # goal -> each sample's score
        self.goal_seconds_ = 0.0
        self._paths = {}  # escapes under way: batch row -> its path (see _follow)
        self._waits = {}  # batch row -> [goal, steps before it may search again]
        self._marks = {}  # batch row -> [goal, steps since its mark, its distance then]
        # the episode (chained run) of each row: an escape scores one row per episode
        self._run = np.r_[0, np.cumsum(self._run_end[1:] != self._run_end[:-1])]

    def _chain(self, distance, transitions, waypoints):
        """``distance``, or its chain through the waypoints the setting asks for."""
        n = waypoint_count(distance, waypoints)
        if n is None:
            return distance
        return WaypointDistance.from_transitions(distance, transitions, n, scale=self.scale_)

    def variant(self, **changes):
        """A GoalReacher on the same distance and transitions with some settings changed
        (GoalReacher's parameters), sharing this one's prepared goals (the distances to each,
        and the samples' scores where the horizon is the same): the distances to a goal do
        not depend on the settings, so comparing them on the same goals costs one search per
        goal. Returns the new policy."""
        params = dict(k=self.k, horizon=self.horizon, k_max=self.k_max, scale=self.scale,
                      follow=self.follow, waypoints=self.waypoints,
                      escape_radius=self.escape_radius,
                      escape_horizons=self.escape_horizons,
                      escape_samples=self.escape_samples, goal_check=self.goal_check,
                      cache=self.cache)
        unknown = sorted(set(changes) - set(params))
        if unknown:
            raise ValueError(f"variant takes GoalReacher's settings ({sorted(params)}); got "
                             f"{unknown}")
        params.update(changes)
        same = params["waypoints"] == self.waypoints and params["scale"] is self.scale
        # the same chain (its hops are computed once) unless the variant changes it
        new = GoalReacher(self.distance_ if same else self.distance, self.transitions,
                          **dict(params, waypoints=None) if same else params)
        if not same:
            return new
        new.distance, new.waypoints = self.distance, self.waypoints
        new.waypoints_ = self.waypoints_
        if self._sources is None:
            self._sources = self.distance_.sources(self.states_)
        new._sources, new._goals = self._sources, self._goals  # the same states, the same rows
        if new.horizon == self.horizon:  # and the same scores
            new._scores = self._scores
        return new

    def extra_repr(self):
        widen = f", k_max={self.k_max}" if self.k_max > self.k else ""
        scale = "" if isinstance(self.scale, str) and self.scale == "transitions" else (
            f", scale={self.scale!r}" if self.scale is None or isinstance(self.scale, str)
            else ", scale=<array>")
        escape = ", escape_radius=" + ("None" if self.escape_radius is None
                                       else f"{self.escape_radius:g}")
        way = f", waypoints={self.waypoints_}" if self.waypoints_ else (
            ", waypoints=None" if self.waypoints is None else "")
        return (f"k={self.k}{widen}, horizon={self.horizon}, follow={self.follow}{way}"
                f"{escape}{scale}")

    def __repr__(self):
        return f"GoalReacher({self.distance!r}, {self.extra_repr()})"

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
        """What acting toward goal ``g`` reads, cached per goal: the distance from every
        distinct state (``states_``) to it, and each sample's score (the least distance to
        it over the sample's next ``horizon`` states). A step then reads its candidates'
        entries alone, not passes over every sample."""
        key = g.tobytes()
        if key in self._scores:
            self._scores.move_to_end(key)
            return self._goals[key], self._scores[key]
        t0 = time.perf_counter()
        if key in self._goals:  # searched by a variant of another horizon
            d = self._goals[key]
        else:
            if self._sources is None:
                self._sources = self.distance_.sources(self.states_)
            d = self._goals[key] = self._sources.to(g[None])[:, 0]
        score = self._scores[key] = _window_min(d[self._next_row], self.horizon,
                                                self._run_end)
        for cache in (self._goals, self._scores):
            cache.move_to_end(key)
            while len(cache) > self.cache:
                cache.popitem(last=False)
        self.goal_seconds_ += time.perf_counter() - t0
        return d, score

    # -- acting -----------------------------------------------------------------------------
    def choose(self, obs, goal):
        """The sample whose action :meth:`act` copies, for each row: ``(n,)`` sample indices.
        With escapes (``escape_radius``), each call is a step of the rows' episodes: it moves
        their escapes on; a batch of another size starts afresh (:meth:`reset`).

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
        if max(self._paths.keys() | self._waits.keys() | self._marks.keys(),
               default=-1) >= len(X):
            self.reset()  # another batch: its rows are others
        free = np.ones(len(X), bool)  # rows not on an escape's path
        for i in list(self._paths):
            j = self._follow(i, z[i], G[i])
            if j >= 0:
                out[i], free[i] = j, False
        goals, which = np.unique(G, axis=0, return_inverse=True)
        for gi, g in enumerate(goals):
            rows = np.flatnonzero((which.reshape(-1) == gi) & free)
            stuck, here = self._choose(z, rows, g, out)
            if self.escape_radius is not None and len(rows):
                self._escapes(rows, stuck, here, z, g, out)
            if self.follow:
                self._start_follows(rows, z, g, out)
        return out

    def _start_follows(self, rows, z, g, out):
        """``follow``: each of ``rows`` not on a path takes its chosen sample's episode, up to
        its state nearest ``g`` within the horizon, as a path, and steps along it."""
        d, _ = self._distances(g)
        key = g.tobytes()
        for i in rows.tolist():
            if i in self._paths:
                continue
            c = int(out[i])
            seg = np.arange(c, min(c + self.horizon - 1, self._run_end[c]) + 1)
            end = int(seg[np.argmin(d[self._next_row[seg]])])
            if end - c > self._LEAD:  # a path too short to steer along: the copied action
                self._paths[i] = dict(goal=key, row=c, end=end, left=2 * self.horizon)
                j = self._follow(i, z[i], g)
                if j >= 0:
                    out[i] = j

    def _choose(self, z, rows, g, out):
        """Fill ``out[rows]`` for the rows of ``z`` (scaled states) heading to goal ``g``;
        returns the rows where no candidate promises progress, even widened, and each row's
        distance to ``g`` (by its ``k`` nearest candidates)."""
        d, score = self._distances(g)
        k, here0 = self.k, None
        while len(rows):
            k = min(k, self.tree_.n)
            cand = self._nearest(z[rows], k)
            here = d[self._obs_row[cand]].min(axis=1)  # how far the goal is, by the nearest
            here0 = here if here0 is None else here0
            s = score[cand]
            out[rows] = cand[np.arange(len(rows)), np.argmin(s, axis=1)]  # ties: the nearest
            top = s.min(axis=1)
            stuck = ~(top < here)  # no candidate gets nearer: a cluster that stands still
            if k >= min(self.k_max, self.tree_.n):
                return rows[stuck], here0
            rows, k = rows[stuck], 2 * k  # widen where no candidate promises the progress
        return rows, here0

    def _nearest(self, z, k):
        """The ``k`` samples nearest to each row of ``z`` ``(n, d)``: ``(n, k)`` indices. An
        approximate search (HNSW) that found fewer repeats a row's nearest in the gaps."""
        _, cand = self.tree_.query(z, k=k)
        cand = np.asarray(cand).reshape(len(z), k)
        return np.where(cand < 0, cand[:, :1], cand)

    def reset(self):
        """Forget the escapes under way (a new episode); returns ``self``."""
        self._paths.clear()
        self._waits.clear()
        self._marks.clear()
        return self

    def _escapes(self, rows, stuck, here, z, g, out):
        """Start escapes for the trapped ``rows`` (``stuck``, or whose distance to ``g`` grew
        over their last ``horizon`` steps), except those waiting after a failed search."""
        key = g.tobytes()
        far = dict(zip(rows.tolist(), here.tolist()))
        trapped = set(stuck.tolist())
        for i, h in far.items():
            m = self._marks.get(i)
            if m is None or m[0] != key:
                self._marks[i] = [key, 0, h]
                continue
            m[1] += 1
            if m[1] >= self.horizon:  # copied actions that a corner stops
                if h > m[2]:
                    trapped.add(i)
                self._marks[i] = [key, 0, h]
            wait = self._waits.get(i)  # a failed search waits the row's steps
            if wait is not None:
                wait[1] -= 1
                if wait[0] != key or wait[1] < 0:
                    del self._waits[i]
        for i in sorted(trapped):
            if i not in self._waits:
                self._escape(i, z[i], g, far[i], out)

    # an escape's path: its episode's rows from `row` to `end`; each step steers toward the
    # state _LEAD rows past the agent's place on it (the nearest of the next _WINDOW rows)
    _LEAD, _WINDOW = 5, 20

    def _escape(self, i, zi, g, here, out):
        """Start an escape for row ``i`` (scaled state ``zi``, ``here`` from goal ``g``) if a
        sample within the radius leads at least as near."""
        d, _ = self._distances(g)
        key = g.tobytes()
        # HNSW answers a ball with its nearest only: ask for as many as an escape scores
        cap = None if self.tree_.exact_ else self.escape_samples
        ball = np.sort(np.asarray(self.tree_.query_ball_point(
            zi, self.escape_radius * self.step_, cap=cap), np.int64))
        if len(ball):
            # an episode's first row within the radius: a cluster that stands still holds a
            # few episodes of many rows each, and the episodes that leave it would be drawn
            # rarely (rows and episodes ascend together: the sorted rows need no second sort)
            run = self._run[ball]
            ball = ball[np.r_[True, run[1:] != run[:-1]]]
        if len(ball) > self.escape_samples:
            ball = ball[np.linspace(0, len(ball) - 1, self.escape_samples).astype(np.int64)]
        best = None
        for h in self._escape_h:
            ahead = np.minimum(ball + h - 1, self._run_end[ball])
            s = d[self._next_row[ahead]]
            s[ahead - ball < self.horizon] = np.inf  # a path shorter than the look-ahead
            if not len(s):
                break
            j = int(np.argmin(s))
            if s[j] <= here and (best is None or s[j] < best[0]):
                best = (s[j], ball[j], ahead[j], h)
        if best is None:  # the search is the step's dearest part: not again at once
            self._waits[i] = [key, self.horizon]
            return
        self._paths[i] = dict(goal=key, row=int(best[1]), end=int(best[2]), left=2 * best[3])
        self._marks.pop(i, None)  # progress is measured afresh after the path
        j = self._follow(i, zi, g)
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
        cand = self._nearest(zi[None], min(self.k, self.tree_.n))[0]
        # where each candidate's move would take the agent (its move from here, not from
        # where the candidate was: a far candidate's own successor says little)
        lands = zi + self._z_next[cand] - self._z[cand]
        return int(cand[np.argmin(((lands - target) ** 2).sum(1))])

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
                    params=dict(k=self.k, horizon=self.horizon, k_max=self.k_max,
                                follow=self.follow, waypoints=self.waypoints,
                                escape_radius=self.escape_radius,
                                escape_horizons=(None if self.escape_horizons is None
                                                 else list(self._escape_h)),
                                escape_samples=self.escape_samples, cache=self.cache))

    @classmethod
    def _from_payload(cls, data, device=None):
        tr = Transitions._from_payload(data["transitions"])
        params = dict(data["params"])
        scale = arrays(data["scale"])
        version = data.get("params_version", 1)
        if not isinstance(version, int) or version > _PARAMS_VERSION:
            raise ValueError(f"GoalReacher file of parameter version {version!r}: this "
                             f"tsdl_torch reads versions 1 to {_PARAMS_VERSION}; upgrade it")
        if version == 1 and scale is None:  # version 1 searched raw states by default
            scale = np.ones(tr.state_dim)
        removed = _REMOVED
        if version == 1:  # its escape radius was in raw units, not steps
            removed += ("escape_radius", "escape_horizons", "escape_samples")
        dropped = sorted(n for n in params if n in removed)
        unknown = sorted(set(params) - set(_SAVED) - set(removed))
        if unknown:
            raise ValueError(f"GoalReacher file of parameter version {version} holds "
                             f"parameters {unknown} that no version had")
        if dropped:
            warnings.warn(f"GoalReacher file of parameter version {version}: dropping "
                          f"{', '.join(dropped)}, which version {_PARAMS_VERSION} no longer "
                          f"has (the policy acts by its remaining settings); save it again "
                          f"to keep the new form", UserWarning, stacklevel=2)
        params = {n: v for n, v in params.items() if n in _SAVED and n not in removed}
        if version < 4:  # the escapes as saved: off, unless version 2 had them on
            params.setdefault("escape_radius", None)
        if version < 5:  # no path following before version 5
            params.setdefault("follow", False)
        if version < 6:  # no waypoints before version 6
            params.setdefault("waypoints", None)
        return cls(object_from_payload(data["distance"], device), tr, scale=scale, **params)


_SAVED = ("k", "horizon", "k_max", "follow", "waypoints", "escape_radius", "escape_horizons",
          "escape_samples", "cache")


def waypoint_count(distance, waypoints):
    """The waypoints GoalReacher's setting ``waypoints`` asks for ``distance`` (a Distance,
    or its class): "auto" reads the distance's ``goal_waypoints``; None where nothing is
    chained (the setting None, or a distance already chained)."""
    if waypoints == "auto":
        n = getattr(distance, "goal_waypoints", None)
    elif waypoints is None:
        n = None
    else:
        if isinstance(waypoints, (bool, np.bool_)):
            raise ValueError(f"waypoints must be 'auto', an integer >= 2 or None; got "
                             f"{waypoints!r}")
        n = check_scalar(waypoints, "waypoints", numbers.Integral, low=2)
    chained = isinstance(distance, WaypointDistance) or (
        isinstance(distance, type) and issubclass(distance, WaypointDistance))
    return None if chained else n


def _search_scale(tr, scale):
    """The candidate search's feature scale (see GoalReacher's ``scale``)."""
    d = tr.state_dim
    if scale is None or isinstance(scale, str):
        if scale is not None:
            check_choice(scale, "scale", ("transitions", "std"))
        return feature_scale(tr, scale)
    arr = np.asarray(scale, np.float64)
    if arr.shape != (d,) or not np.all(np.isfinite(arr) & (arr > 0)):
        raise ValueError(f"scale must be 'transitions', 'std', None or {d} positive numbers; "
                         f"got {scale!r}")
    return arr


def _median_step(z, z_next):
    """The median length of a moving transition from ``z`` to ``z_next`` (1 if none moves)."""
    moves = np.sqrt(((z_next - z) ** 2).sum(1))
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


def _window_min(v, horizon, run_end):
    """``out[i] = min(v[i : min(i + horizon, run_end[i] + 1)])``: the least of each row's
    next ``horizon`` values within its run, by doubling windows (log2(horizon) passes over
    the rows, not horizon)."""
    n = len(v)
    i = np.arange(n)
    m, width = v.copy(), 1  # m[i]: the least over i .. min(i + width - 1, run_end[i])
    while 2 * width <= horizon:
        m = np.minimum(m, m[np.minimum(i + width, run_end)])
        width *= 2
    if width == horizon:
        return m
    last = np.minimum(i + horizon - 1, run_end)  # two windows of `width` cover the rest
    return np.minimum(m, m[np.maximum(i, last - width + 1)])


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


def seed_action_space(env, seed):
    """Seed ``env``'s action space, and pin it where the env makes a new one at each access.

    OGBench's manipulation envs build a fresh, unseeded ``Box`` whenever ``action_space`` is
    read, and settle each goal's scene with two steps of ``action_space.sample()`` before they
    record the goal observation; so with ``reset(seed=...)`` alone the goal's arm pose, and
    every distance to it, differed from run to run. One seeded ``Box`` is set on the instance's
    class (a subclass made for it) in place of the property."""
    u = env.unwrapped
    space = u.action_space
    space.seed(int(seed))
    cls = type(u)
    if isinstance(getattr(cls, "action_space", None), property):
        u.__class__ = type(cls.__name__, (cls,), {"action_space": space,
                                                  "__module__": cls.__module__})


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
    the first reset, the action space's generator (the manipulation envs draw two random
    actions to settle a goal's scene) and numpy's global generator, since OGBench draws the
    reset noise from it; the caller's global state is restored afterwards.

    Returns
    -------
    dict
        ``success`` (mean over all episodes, in [0, 1]), ``steps_to_success`` (mean over the
        successful episodes), ``episodes``, ``seconds``, ``seconds_per_step`` (the
        simulator's steps included) and ``policy_seconds_per_step`` (the policy's ``act`` and
        ``reset`` alone; a goal's preparation inside them included). With task ids,
        each task's success and steps (``task<i>``, ``task<i>_steps``); with task dicts, each
        task's success in order (``per_task``) and, for tasks that carry a ``band``, the
        success per band, short to long (``bands``, with ``band_tasks``: how many tasks each
        holds). With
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
    out, trajectories, total_steps, acting = {}, {}, 0, 0.0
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
                if first:
                    seed_action_space(env, seed)
                first = False
                obs, info = env.reset(options=options, **kw)
                t_act = time.perf_counter()
                if callable(getattr(policy, "reset", None)):  # a stateful policy's new episode
                    policy.reset()
                acting += time.perf_counter() - t_act
                goal = np.asarray(info["goal"], np.float64)
                path, success, steps = [obs], False, 0
                done = False
                while not done:
                    t_act = time.perf_counter()
                    action = act(obs, goal)
                    acting += time.perf_counter() - t_act
                    obs, _, term, trunc, info = env.step(action)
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
        if bands:  # short to long: bands named by their least length ("1-4 cells", "6+ ...")
            order = sorted(bands, key=lambda b: (int(re.match(r"\d*", b).group() or 10**9), b))
            out["bands"] = {b: float(np.mean(bands[b])) for b in order}
            out["band_tasks"] = {b: len(bands[b]) for b in order}
    out.update(success=float(np.mean(all_wins)), episodes=len(all_wins),
               steps_to_success=float(np.mean(all_steps)) if all_steps else float("nan"),
               seconds=seconds, seconds_per_step=seconds / max(1, total_steps),
               policy_seconds_per_step=acting / max(1, total_steps))
    if record:
        out["trajectories"] = trajectories
    return out
