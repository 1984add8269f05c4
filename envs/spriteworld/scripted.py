"""Scripted experts for the Spriteworld tasks, read off the symbolic state: for data collection and tests.

They keep no memory; every decision is re-planned from the current state:

* reach tasks (object goal, the comparisons): find the answer sprite (the flagged target, or the one
  whose appearance nobody else shares) and walk the agent's 0.05-lattice to it by breadth-first
  search, keeping every other sprite's bounding circle clear;
* object interaction: push the target along one axis at a time (x, then y) toward the goal. The
  agent's flat face meets the sprite, so a push moves it straight; the agent walks around the target
  (and the distractors) to get behind it.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from envs.spriteworld.sim import AGENT_BOUNDING, AGENT_HALF, BOUNDING, DIRECTIONS, SHAPE_VERTICES, SIZE, STEP
from envs.spriteworld.task import LATTICE, NC, NS, POS, SHAPES, _clearance, _unique

N = len(LATTICE)
MARGIN = 0.005  # planned cells keep this much more than touching distance from other sprites
AXIS_TOL = 0.025  # per axis: the target is done along an axis this close to its goal coordinate
#: half extent of each shape along x and y, for where the agent meets it
EXTENT = {name: np.array([SIZE, SIZE]) if v is None else np.abs(v).max(0) for name, v in SHAPE_VERTICES.items()}
#: how close the agent's centre must be to a sprite's centre to surely touch it (inscribed radius)
INSCRIBED = {"circle": SIZE, "box": SIZE * 0.9, "triangle": SIZE * 1.25 / 2}
_GRID = np.stack(np.meshgrid(LATTICE, LATTICE, indexing="ij"), -1).reshape(-1, 2)  # flat index ix * N + iy
_MOVES = [(0, 1), (0, -1), (-1, 0), (1, 0)]  # (dix, diy) of DIRECTIONS' order


def _cell(p: np.ndarray) -> int:
    ix, iy = np.clip(np.rint(p / STEP).astype(int) - 1, 0, N - 1)
    return int(ix * N + iy)


def _bfs(start: int, free: np.ndarray, goal: np.ndarray) -> int | None:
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


def _greedy(agent: np.ndarray, point: np.ndarray) -> int:
    d = point - agent
    if abs(d[0]) >= abs(d[1]):
        return 3 if d[0] > 0 else 2
    return 0 if d[1] > 0 else 1


def plan_reach(agent: np.ndarray, position: np.ndarray, shapes: list[str], answer: int) -> int | None:
    """First move toward touching sprite ``answer`` without touching another; None if there is no way."""
    clear = _clearance(_GRID, position, shapes) > AGENT_BOUNDING + MARGIN  # [P, n]
    others = np.arange(len(position)) != answer
    free = clear[:, others].all(1)
    near = np.linalg.norm(_GRID - position[answer], axis=1) < INSCRIBED[shapes[answer]] + AGENT_HALF * 0.9
    goal = near & free
    start = _cell(agent)
    if goal[start] and np.linalg.norm(agent - _GRID[start]) < 1e-6:
        return _greedy(agent, position[answer])  # already there: step onto its centre
    if not goal.any():
        return None
    return _bfs(start, free, goal)


def plan_push(agent: np.ndarray, position: np.ndarray, shapes: list[str], target: int, goal: np.ndarray) -> int:
    """The next move to push sprite ``target`` toward ``goal``: x first, then y."""
    p = position[target]
    err = goal - p
    if abs(err[0]) > AXIS_TOL:
        axis = 0
    elif abs(err[1]) > AXIS_TOL:
        axis = 1
    else:  # done: step back from the target
        return _greedy(p, agent)
    lat, sign = 1 - axis, float(np.sign(err[axis]))
    contact = EXTENT[shapes[target]][axis] + AGENT_HALF
    along = (p[axis] - agent[axis]) * sign
    if abs(agent[lat] - p[lat]) <= STEP / 2 + 1e-3 and contact - 0.012 <= along <= contact + STEP + 0.01:
        return {(0, 1.0): 3, (0, -1.0): 2, (1, 1.0): 0, (1, -1.0): 1}[(axis, sign)]
    g_along = (p[axis] - _GRID[:, axis]) * sign
    ready = (np.abs(_GRID[:, lat] - p[lat]) <= STEP / 2 + 1e-9) & (g_along >= contact + MARGIN)
    ready &= g_along <= contact + MARGIN + STEP
    clear = _clearance(_GRID, position, shapes) > AGENT_BOUNDING + MARGIN
    others = np.arange(len(position)) != target
    ready &= clear[:, others].all(1)
    start = _cell(agent)
    for free in (clear.all(1), clear[:, target]):  # around everything; else only around the target
        move = _bfs(start, free, ready)
        if move is not None:
            return move
    stage = p.copy()
    stage[axis] -= sign * (contact + MARGIN + STEP / 2)
    return _greedy(agent, stage)


def expert_move(task: str, objects: np.ndarray, present: np.ndarray, agent: np.ndarray) -> int:
    """The expert's move (index into the four directions) for a symbolic state of ``task``."""
    rows = objects[np.asarray(present).astype(bool)]
    position = rows[:, POS : POS + 2].astype(np.float64)
    colour = rows[:, :NC].argmax(1)
    shape_idx = rows[:, NC : NC + NS].argmax(1)
    shapes = [SHAPES[s] for s in shape_idx]
    agent = np.asarray(agent, np.float64)[:2]
    if task in ("object_goal", "object_interaction"):
        answer = int(rows[:, -1].argmax())
    elif task == "object_comparison":
        combo = colour * NS + shape_idx
        answer = int(np.flatnonzero(_unique(combo))[0]) if _unique(combo).any() else 0
    else:
        unique = _unique(colour) | _unique(shape_idx)
        answer = int(np.flatnonzero(unique)[0]) if unique.any() else 0
    if task == "object_interaction":
        return plan_push(agent, position, shapes, answer, rows[answer, POS + 4 : POS + 6].astype(np.float64))
    move = plan_reach(agent, position, shapes, answer)
    return _greedy(agent, position[answer]) if move is None else move


def expert_action(task: str, objects: np.ndarray, present: np.ndarray, agent: np.ndarray) -> np.ndarray:
    """The expert's move as the datasets store actions: a one-hot float32 vector of the four directions."""
    a = np.zeros(len(DIRECTIONS), np.float32)
    a[expert_move(task, objects, present, agent)] = 1.0
    return a


__all__ = ["BOUNDING", "expert_action", "expert_move", "plan_push", "plan_reach"]
