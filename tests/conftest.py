import numpy as np
import pytest

from tsdl_torch import Transitions


def make_batch(obs, actions, nxt, rewards=None, terminated=None, truncated=None, n_actions=None):
    obs = np.asarray(obs, float).reshape(len(obs), -1)
    nxt = np.asarray(nxt, float).reshape(len(nxt), -1)
    n = len(obs)
    return Transitions(obs, np.asarray(actions), np.zeros(n) if rewards is None else rewards, nxt,
                       np.zeros(n, bool) if terminated is None else terminated,
                       np.zeros(n, bool) if truncated is None else truncated, n_actions=n_actions)


def grid_batch(width, height, walls=()):
    """Every cell of a grid with the four moves; a move into a wall or off the grid stays put."""
    moves = [(0, 1), (0, -1), (-1, 0), (1, 0)]
    walls = set(walls)
    obs, act, nxt = [], [], []
    for x in range(width):
        for y in range(height):
            if (x, y) in walls:
                continue
            for a, (dx, dy) in enumerate(moves):
                t = (x + dx, y + dy)
                if not (0 <= t[0] < width and 0 <= t[1] < height) or t in walls:
                    t = (x, y)
                obs.append((x, y))
                act.append(a)
                nxt.append(t)
    return make_batch(obs, act, nxt, n_actions=4)


def bfs_counts(transitions, source):
    """Transition counts from ``source`` to every state, by breadth-first search."""
    from collections import deque
    succ = {}
    for s, t in zip(map(tuple, transitions.observations), map(tuple, transitions.next_observations)):
        succ.setdefault(s, set()).add(t)
    dist = {tuple(source): 0}
    q = deque([tuple(source)])
    while q:
        u = q.popleft()
        for v in succ.get(u, ()):
            if v not in dist:
                dist[v] = dist[u] + 1
                q.append(v)
    return dist


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
