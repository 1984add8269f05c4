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

import numpy as np

from envs.errors import LayoutError
from envs.spriteworld.lattice import GRID, INSCRIBED, MARGIN, bfs, cell, clearance, greedy, plan_reach
from envs.spriteworld.sim import AGENT_BOUNDING, AGENT_HALF, BOUNDING, DIRECTIONS, SHAPE_VERTICES, SIZE, STEP
from envs.spriteworld.task import NC, NS, POS, SHAPES, _unique

AXIS_TOL = 0.025  # per axis: the target is done along an axis this close to its goal coordinate
#: half extent of each shape along x and y, for where the agent meets it
EXTENT = {name: np.array([SIZE, SIZE]) if v is None else np.abs(v).max(0) for name, v in SHAPE_VERTICES.items()}


def plan_push(agent: np.ndarray, position: np.ndarray, shapes: list[str], target: int, goal: np.ndarray) -> int:
    """The next move to push sprite ``target`` toward ``goal``: x first, then y."""
    p = position[target]
    err = goal - p
    if abs(err[0]) > AXIS_TOL:
        axis = 0
    elif abs(err[1]) > AXIS_TOL:
        axis = 1
    else:  # done: step back from the target
        return greedy(p, agent)
    lat, sign = 1 - axis, float(np.sign(err[axis]))
    contact = EXTENT[shapes[target]][axis] + AGENT_HALF
    along = (p[axis] - agent[axis]) * sign
    if abs(agent[lat] - p[lat]) <= STEP / 2 + 1e-3 and contact - 0.012 <= along <= contact + STEP + 0.01:
        return {(0, 1.0): 3, (0, -1.0): 2, (1, 1.0): 0, (1, -1.0): 1}[(axis, sign)]
    g_along = (p[axis] - GRID[:, axis]) * sign
    ready = (np.abs(GRID[:, lat] - p[lat]) <= STEP / 2 + 1e-9) & (g_along >= contact + MARGIN)
    ready &= g_along <= contact + MARGIN + STEP
    clear = clearance(GRID, position, shapes) > AGENT_BOUNDING + MARGIN
    others = np.arange(len(position)) != target
    ready &= clear[:, others].all(1)
    start = cell(agent)
    for free in (clear.all(1), clear[:, target]):  # around everything; else only around the target
        move = bfs(start, free, ready)
        if move is not None:
            return move
    stage = p.copy()
    stage[axis] -= sign * (contact + MARGIN + STEP / 2)
    return greedy(agent, stage)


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
    return greedy(agent, position[answer]) if move is None else move


def decoy_move(
    task: str, objects: np.ndarray, present: np.ndarray, agent: np.ndarray, rng: np.random.Generator, memo: dict
) -> int:
    """The move toward ``memo["sprite"]``, drawn uniformly among the present sprites and drawn again once
    the agent is on it (reach tasks: the answer is one draw among all); around the others where it can."""
    if task == "object_interaction":
        raise LayoutError("the decoy walk is the reach tasks' (sprites the agent passes over); pushes have none")
    rows = objects[np.asarray(present).astype(bool)]
    position = rows[:, POS : POS + 2].astype(np.float64)
    shapes = [SHAPES[s] for s in rows[:, NC : NC + NS].argmax(1)]
    agent = np.asarray(agent, np.float64)[:2]
    i = memo.get("sprite")
    if i is not None and np.linalg.norm(agent - position[i]) < INSCRIBED[shapes[i]]:
        i = None  # on it: the next one
    if i is None or i >= len(rows):
        i = memo["sprite"] = int(rng.integers(len(rows)))
    move = plan_reach(agent, position, shapes, i)
    return greedy(agent, position[i]) if move is None else move


def expert_action(task: str, objects: np.ndarray, present: np.ndarray, agent: np.ndarray) -> np.ndarray:
    """The expert's move as the datasets store actions: a one-hot float32 vector of the four directions."""
    a = np.zeros(len(DIRECTIONS), np.float32)
    a[expert_move(task, objects, present, agent)] = 1.0
    return a


__all__ = ["BOUNDING", "decoy_move", "expert_action", "expert_move", "plan_push", "plan_reach"]
