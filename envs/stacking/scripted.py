"""A scripted stacker: builds the goal stacks bottom first, clearing what stands in the way.

It reads only the symbolic state (each block's position and goal), so it runs on any layout, and it
is closed-loop: a block that landed off its goal, or a stack knocked over, is simply redone.
"""

from __future__ import annotations

import numpy as np

from envs.stacking.sim import BLOCK_HALF, WORKSPACE
from envs.stacking.task import COLOURS, GRID, SUCCESS_DISTANCE

K = len(COLOURS)
NEAR = 2.2 * BLOCK_HALF  # two blocks whose centres are closer than this in x, y stand on one another
CLEAR = 0.06  # a parking cell keeps this far from every block and every goal


def _action(pick: np.ndarray, place: np.ndarray) -> np.ndarray:
    return np.clip(np.concatenate([pick[:2], place[:2]]) / WORKSPACE, -1.0, 1.0).astype(np.float32)


def _park(pos: np.ndarray, goal: np.ndarray, near: np.ndarray) -> np.ndarray:
    """The free grid cell nearest ``near``: away from every block and every goal stack."""
    taken = np.concatenate([pos[:, :2], goal[:, :2]])
    free = [c for c in GRID if np.min(np.linalg.norm(taken - c, axis=1)) > CLEAR]
    if not free:  # a crowded table: the cell farthest from everything
        return max(GRID, key=lambda c: float(np.min(np.linalg.norm(taken - c, axis=1))))
    return min(free, key=lambda c: float(np.linalg.norm(c - near[:2])))


def _topmost(pos: np.ndarray, at: np.ndarray, above: float, skip: int) -> int:
    """The highest block (other than ``skip``) standing at ``at`` (x, y) higher than ``above``, or -1."""
    idx = [j for j in range(len(pos)) if j != skip and np.linalg.norm(pos[j, :2] - at[:2]) < NEAR and pos[j, 2] > above]
    return max(idx, key=lambda j: pos[j, 2]) if idx else -1


def expert_action(objects: np.ndarray) -> np.ndarray:
    """The next pick-and-place of the stacker for a symbolic state ``objects`` [N, D]."""
    pos, goal = objects[:, K : K + 3], objects[:, K + 7 : K + 10]
    done = np.linalg.norm(pos - goal, axis=1) < SUCCESS_DISTANCE
    same_stack = np.linalg.norm(goal[:, None, :2] - goal[None, :, :2], axis=-1) < 1e-6
    below = same_stack & (goal[None, :, 2] < goal[:, None, 2] - 1e-6)  # [i, j]: j belongs under i
    # a block is in place when it and everything under it in its goal stack is
    placed = np.array([done[i] and done[below[i]].all() for i in range(len(pos))])
    todo = [i for i in range(len(pos)) if not placed[i] and placed[below[i]].all()]
    if not todo:  # every stack stands: a pick on empty table, which changes nothing
        return _action(_park(pos, goal, np.zeros(2)), np.zeros(2))
    i = min(todo, key=lambda j: goal[j, 2])
    on_top = _topmost(pos, pos[i], pos[i, 2] + BLOCK_HALF, i)  # something stands on the block: move it off
    if on_top >= 0:
        return _action(pos[on_top], _park(pos, goal, pos[on_top]))
    blocker = _topmost(pos, goal[i], goal[i, 2] - BLOCK_HALF, i)  # something stands where the block goes
    if blocker >= 0:
        return _action(pos[blocker], _park(pos, goal, pos[blocker]))
    return _action(pos[i], goal[i])
