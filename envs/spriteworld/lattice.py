"""The agent's lattice of positions in the Spriteworld arena, and shortest collision-free paths on it.

The task needs it to draw only layouts whose answer sprite can be reached, the scripted experts to
walk there; it depends on the arena's geometry alone.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from envs.spriteworld.sim import AGENT_BOUNDING, AGENT_HALF, BOUNDING, SIZE, STEP

LATTICE = np.round(np.arange(1, 20) * STEP, 10)  # the agent's grid of positions, 0.05 … 0.95
N = len(LATTICE)
MARGIN = 0.005  # planned cells keep this much more than touching distance from other sprites
#: how close the agent's centre must be to a sprite's centre to surely touch it (inscribed radius)
INSCRIBED = {"circle": SIZE, "box": SIZE * 0.9, "triangle": SIZE * 1.25 / 2}
GRID = np.stack(np.meshgrid(LATTICE, LATTICE, indexing="ij"), -1).reshape(-1, 2)  # flat index ix * N + iy
_MOVES = [(0, 1), (0, -1), (-1, 0), (1, 0)]  # (dix, diy) of DIRECTIONS' order


def cell(p: np.ndarray) -> int:
    ix, iy = np.clip(np.rint(p / STEP).astype(int) - 1, 0, N - 1)
    return int(ix * N + iy)


def bfs(start: int, free: np.ndarray, goal: np.ndarray) -> int | None:
    """First move (index into DIRECTIONS) of a shortest lattice path from ``start`` to a goal cell."""
    if goal[start]:
        return None
    first = {start: -1}
    queue = deque([start])
    while queue:
        c = queue.popleft()
        ix, iy = divmod(c, N)
        for k, (dx, dy) in enumerate(_MOVES):
            jx, jy = ix + dx, iy + dy
            if not (0 <= jx < N and 0 <= jy < N):
                continue
            n = jx * N + jy
            if n in first or not (free[n] or goal[n]):
                continue
            first[n] = k if c == start else first[c]
            if goal[n]:
                return first[n]
            queue.append(n)
    return None


def greedy(agent: np.ndarray, point: np.ndarray) -> int:
    d = point - agent
    if abs(d[0]) >= abs(d[1]):
        return 3 if d[0] > 0 else 2
    return 0 if d[1] > 0 else 1


def plan_reach(agent: np.ndarray, position: np.ndarray, shapes: list[str], answer: int) -> int | None:
    """First move toward touching sprite ``answer`` without touching another; None if there is no way."""
    clear = clearance(GRID, position, shapes) > AGENT_BOUNDING + MARGIN  # [P, n]
    others = np.arange(len(position)) != answer
    free = clear[:, others].all(1)
    near = np.linalg.norm(GRID - position[answer], axis=1) < INSCRIBED[shapes[answer]] + AGENT_HALF * 0.9
    goal = near & free
    start = cell(agent)
    if goal[start] and np.linalg.norm(agent - GRID[start]) < 1e-6:
        return greedy(agent, position[answer])  # already there: step onto its centre
    if not goal.any():
        return None
    return bfs(start, free, goal)


def clearance(points: np.ndarray, position: np.ndarray, shapes: list[str]) -> np.ndarray:
    """[P, n]: distance from each point to each sprite's bounding circle."""
    bound = np.array([BOUNDING[s] for s in shapes])
    return np.linalg.norm(points[:, None, :] - position[None], axis=-1) - bound[None]
