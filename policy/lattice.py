"""Breadth-first search on the agent's lattice, through a world model and the reward and termination head.

Spriteworld's reach tasks (object goal and the two comparisons) move the agent 0.05 a step in four
directions, pay once when it first touches the answer sprite and end unsuccessfully when it first
touches another. A sampled planner (discrete CEM) meets that badly: an answer is about 13 moves away,
longer than its horizon, and every candidate of a horizon that falls short scores 0. The moves form a
lattice, though, and a search over it is exhaustive and cheap: the root is the real state; each level
expands every node by the four moves in one batched call of the model (the agent's and the sprites'
next states, the recurrent state carried per node) and of the head (P(success), P(failure) of
arriving there). A child the head calls a success ends the search (the first level that has one:
the shortest path, the likeliest success among them); a failure, a wall (the agent did not move) or a
lattice cell already seen is not expanded. The plan is the path's moves; it is followed while the
real agent is where the model said it would be, and searched again from the real state when not.

Through the true simulator (:class:`SimulatorLattice`, nodes are env snapshots) the same search is
the table's ceiling; through a world model (:class:`ModelLattice`) it is that model's row. Nodes are
keyed by the agent's cell alone, so the search assumes what the reach tasks make true: the sprites
stay where they are (ObjectInteraction's pushes are not searched this way).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, replace
from typing import Any, Protocol

import numpy as np
import torch
from torch import Tensor

from envs.spriteworld.lattice import _MOVES, GRID, MARGIN, N, cell, clearance
from envs.spriteworld.scripted import EXTENT
from envs.spriteworld.sim import AGENT_BOUNDING, AGENT_HALF, DIRECTIONS, STEP
from envs.spriteworld.task import NC, NS, POS, SHAPES
from policy.networks import Observation
from policy.options import ModelRollouts
from worldmodel.base import Context, State, WorldModel

MOVES = 4  # up, down, left, right: the env's action indices


@dataclass(frozen=True)
class LatticeSettings:
    """How far the search goes, what counts as an end, and when the real state asks for a new plan."""

    step: float = 0.05
    """the lattice's spacing: one move of the agent (env units)"""
    depth: int = 60
    """levels searched at most (moves of a path); the episode's own limit is 100"""
    threshold: float = 0.5
    """P(success) above it ends the search there; P(failure) above it prunes the node"""
    departure: float = 0.25
    """× step: the real agent this far from where the plan put it means search again"""
    retry: int = 5
    """after a search that found no success, random safe moves for this many steps before the next (a
    search from a neighbouring cell sees the same model, and a whole lattice costs ~60 batched calls)"""


class LatticeSource(Protocol):
    """Nodes of the search, and their children by each of the four moves."""

    def root(self, obs: Observation) -> Any: ...

    def expand(self, nodes: Any, count: int) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray]:
        """Children of ``count`` nodes, node-major ([count · 4]); P(success), P(failure) [count, 4];
        the agent's position after each move [count, 4, 2]."""
        ...

    def select(self, nodes: Any, idx: np.ndarray) -> Any: ...

    def observe(self, obs: Observation, action: Tensor) -> None: ...

    def reset(self) -> None: ...


class SimulatorLattice:
    """The true simulator as the model: a node is a snapshot of the (unwrapped) env."""

    def __init__(self, env):
        self.base = env.unwrapped

    def reset(self) -> None:
        pass

    def observe(self, obs: Observation, action: Tensor) -> None:
        pass

    def root(self, obs: Observation) -> list:
        return [self.base.snapshot()]

    def select(self, nodes: list, idx: np.ndarray) -> list:
        return [nodes[i] for i in idx]

    def expand(self, nodes: list, count: int) -> tuple[list, np.ndarray, np.ndarray, np.ndarray]:
        base, now = self.base, self.base.snapshot()
        children, ps, pf, agents = [], np.zeros((count, MOVES)), np.zeros((count, MOVES)), np.zeros((count, MOVES, 2))
        for i, snap in enumerate(nodes):
            for a in range(MOVES):
                base.restore(snap)
                _, _, _, _, info = base.step(a)
                ps[i, a], pf[i, a] = float(info["is_success"]), float(info["is_failure"])
                agents[i, a] = base.arena.agent_position()
                children.append(base.snapshot())
        base.restore(now)
        return children, ps, pf, agents


class ModelLattice(ModelRollouts):
    """A world model and the head as the model: a node is a predicted state and the model's context
    (its recurrent state, θ̂), first warmed up on the last real steps (the options' memory)."""

    def __init__(self, model: WorldModel, outcome, latents: Tensor | None, memory: int = 9):
        super().__init__(model, latents, memory)
        self.outcome = outcome

    @torch.no_grad()
    def root(self, obs: Observation) -> tuple[State, Context]:
        ctx = self.model.start_context(self.latents)
        for s, a in self.memory:
            _, _, ctx = self.model.predict(s, a, ctx)
        return State(obs.attrs, obs.cls, obs.present, obs.agent), ctx

    def select(self, nodes: tuple[State, Context], idx: np.ndarray) -> tuple[State, Context]:
        state, ctx = nodes
        rows = torch.as_tensor(idx, dtype=torch.long)
        return _take_state(state, rows), _take_context(ctx, rows, state.attrs.shape[0])

    @torch.no_grad()
    def expand(self, nodes: tuple[State, Context], count: int):
        state, ctx = nodes
        rows = torch.arange(count).repeat_interleave(MOVES)
        tiled, tctx = _take_state(state, rows), _take_context(ctx, rows, count)
        actions = torch.eye(MOVES).repeat(count, 1)
        nxt, _, nctx = self.model.predict(tiled, actions, tctx)
        p_s, p_f = self.outcome(nxt)
        agents = nxt.agent[:, :2].numpy().reshape(count, MOVES, 2)
        return (nxt, nctx), p_s.numpy().reshape(count, MOVES), p_f.numpy().reshape(count, MOVES), agents


def _take_state(state: State, rows: Tensor) -> State:
    return State(state.attrs[rows], state.cls[rows], state.present[rows], state.agent[rows])


def _take_context(ctx: Context, rows: Tensor, B: int) -> Context:
    """The context of the batch rows ``rows``: tensors whose first dim is the batch (or a multiple of
    it, as DAFT's per-object GRU state) are indexed; the rest (counters) carried over."""

    def take(v: Any) -> Any:
        if not isinstance(v, Tensor) or v.dim() == 0 or v.shape[0] % B:
            return v
        return v.reshape(B, -1, *v.shape[1:])[rows].reshape(-1, *v.shape[1:])

    return Context(
        latents=take(ctx.latents), hidden=take(ctx.hidden), extras={k: take(v) for k, v in ctx.extras.items()}
    )


def search(source: LatticeSource, obs: Observation, s: LatticeSettings) -> tuple[list[int], list[np.ndarray]]:
    """The moves of the shortest path to a predicted success, and the agent's predicted positions
    along it; empty when no success is found within ``s.depth`` levels."""
    nodes = source.root(obs)
    start = obs.agent[0, :2].numpy().astype(np.float64)
    seen = {_cell(start, s.step)}
    paths: list[list[int]] = [[]]
    where: list[list[np.ndarray]] = [[]]
    last = [start]
    count = 1
    for _ in range(s.depth):
        children, ps, pf, agents = source.expand(nodes, count)
        wins = np.argwhere(ps > s.threshold)
        if len(wins):
            i, a = max(wins, key=lambda ia: ps[ia[0], ia[1]] - pf[ia[0], ia[1]])
            return paths[i] + [int(a)], where[i] + [agents[i, a]]
        keep, new_paths, new_where, new_last = [], [], [], []
        for i in range(count):
            for a in range(MOVES):
                p = agents[i, a]
                if pf[i, a] > s.threshold or np.linalg.norm(p - last[i]) < s.step / 2:
                    continue  # ends badly, or a wall
                key = _cell(p, s.step)
                if key in seen:
                    continue
                seen.add(key)
                keep.append(i * MOVES + a)
                new_paths.append(paths[i] + [a])
                new_where.append(where[i] + [p])
                new_last.append(p)
        if not keep:
            break
        nodes, count = source.select(children, np.array(keep)), len(keep)
        paths, where, last = new_paths, new_where, new_last
    return [], []


def _cell(p: np.ndarray, step: float) -> tuple[int, int]:
    return int(np.rint(p[0] / step)), int(np.rint(p[1] / step))


class LatticeAgent:
    """Acts in a reach task by the moves of :func:`search`, searched again when the real agent leaves
    the plan's path or the path ran out. With no success in sight, seeded random moves that the source
    does not call a failure (``retry`` of them before the next search)."""

    def __init__(self, source: LatticeSource, settings: LatticeSettings | None = None, seed: int = 0):
        self.source, self.s = source, settings or LatticeSettings()
        self.rng = np.random.default_rng([seed, 43])
        self.plan: list[int] = []
        self.where: list[np.ndarray] = []
        self.expected: np.ndarray | None = None
        self.searches = 0
        self.idle = 0  # random moves left before the next search

    def reset(self) -> None:
        self.plan, self.where, self.expected, self.idle = [], [], None, 0
        self.source.reset()

    @torch.no_grad()
    def act(self, obs: Observation) -> Tensor:
        agent = obs.agent[0, :2].numpy().astype(np.float64)
        off = self.expected is not None and np.linalg.norm(agent - self.expected) > self.s.departure * self.s.step
        if (not self.plan or off) and self.idle <= 0:
            self.plan, self.where = search(self.source, obs, self.s)
            self.searches += 1
            self.idle = 0 if self.plan else self.s.retry
        self.idle -= 1
        if self.plan:
            move, self.expected = self.plan.pop(0), self.where.pop(0)
        else:
            move, self.expected = self._wander(obs), None
        action = torch.nn.functional.one_hot(torch.tensor(move), MOVES).float()
        self.source.observe(obs, action)
        return action[None]

    def _wander(self, obs: Observation) -> int:
        _, _, pf, _ = self.source.expand(self.source.root(obs), 1)
        safe = np.flatnonzero(pf[0] <= self.s.threshold)
        return int(self.rng.choice(safe if len(safe) else np.arange(MOVES)))


# ------------------------------------------------------------------------------ ObjectInteraction
@dataclass(frozen=True)
class PushSettings:
    """ObjectInteraction's pushes: along each of the four moves, held for 1 … ``longest`` steps."""

    longest: int = 10
    """moves of one push at most (the walk up to the target among them)"""
    step_cost: float = 0.004
    """subtracted per move (the approach's and the push's) from a candidate's score, the target's
    distance to its goal: of pushes that end alike, the one that costs fewest of the 100 steps"""
    moved: float = 0.005
    """the real target this far from where a decision saw it means decide again"""


class PushSource(Protocol):
    """Where the target ends after each push: ``[4, longest, 2]``, from the agent at ``starts[d]``."""

    def push(self, obs: Observation, starts: np.ndarray, longest: int) -> np.ndarray: ...

    def reset(self) -> None: ...


class SimulatorPushes:
    """Pushes played out in the true env from a snapshot with the agent put at the push's start."""

    def __init__(self, env):
        self.base = env.unwrapped

    def reset(self) -> None:
        pass

    def push(self, obs: Observation, starts: np.ndarray, longest: int) -> np.ndarray:
        base, now = self.base, self.base.snapshot()
        target = base.task.layout.answer
        out = np.zeros((len(starts), longest, 2))
        for d, start in enumerate(starts):
            base.restore(replace(now, arena=(now.arena[0], np.asarray(start, np.float64))))
            for h in range(longest):
                base.step(d)
                out[d, h] = base.arena.positions()[target]
        base.restore(now)
        return out


class ModelPushes:
    """Pushes imagined through a world model, all four in one batched rollout from the real state with
    the agent put at each push's start (a fresh context: the approach is not imagined)."""

    def __init__(self, model: WorldModel, latents: Tensor | None):
        self.model, self.latents = model.eval(), latents

    def reset(self) -> None:
        pass

    @torch.no_grad()
    def push(self, obs: Observation, starts: np.ndarray, longest: int) -> np.ndarray:
        D = len(starts)
        tile = State(*(x.repeat(D, *([1] * (x.dim() - 1))) for x in (obs.attrs, obs.cls, obs.present, obs.agent)))
        tile.agent[:, :2] = torch.as_tensor(starts, dtype=torch.float32)
        lat = None if self.latents is None else self.latents.repeat(D, 1, 1)
        actions = torch.eye(MOVES)[:D, None].expand(D, longest, MOVES)
        attrs, _, _ = self.model.rollout(tile, actions.contiguous(), self.model.start_context(lat))
        i = int(_target_row(obs))
        return attrs[:, :, i, POS : POS + 2].numpy().astype(np.float64)


def _target_row(obs: Observation) -> int:
    return int(obs.attrs[0, :, -1].argmax())


class PushAgent:
    """Acts in ObjectInteraction by pushes chosen through ``source``: each decision reads the target and
    its goal off the state, finds for each of the four moves the lattice cell behind the target that
    a push along it starts from (clear of every sprite, reached around them by breadth-first search),
    imagines every (move, length) push and queues the approach and the push that leave the target
    nearest its goal, less ``step_cost`` per move. It decides again when the queue runs out or the
    real target moved while it walked there."""

    def __init__(self, source: PushSource, settings: PushSettings | None = None, seed: int = 0):
        self.source, self.s = source, settings or PushSettings()
        self.rng = np.random.default_rng([seed, 47])
        self.queue: list[int] = []
        self.seen: np.ndarray | None = None
        self.pushing = False
        self.decisions = 0

    def reset(self) -> None:
        self.queue, self.seen, self.pushing = [], None, False
        self.source.reset()

    @torch.no_grad()
    def act(self, obs: Observation) -> Tensor:
        rows = obs.attrs[0, obs.present[0].bool()].numpy().astype(np.float64)
        i = int(rows[:, -1].argmax())
        target = rows[i, POS : POS + 2]
        if self.queue and not self.pushing and self.seen is not None:
            if np.linalg.norm(target - self.seen) > self.s.moved:
                self.queue = []
        if not self.queue:
            self._decide(obs, rows, i)
        move = self.queue.pop(0) if self.queue else int(self.rng.integers(MOVES))
        if self.queue and self.queue[0] == -1:  # the approach ends here: the push follows
            self.queue.pop(0)
            self.pushing = True
        return torch.nn.functional.one_hot(torch.tensor(move), MOVES).float()[None]

    def _decide(self, obs: Observation, rows: np.ndarray, i: int) -> None:
        self.decisions += 1
        position = rows[:, POS : POS + 2]
        shapes = [SHAPES[k] for k in rows[:, NC : NC + NS].argmax(1)]
        goal, agent = rows[i, POS + 4 : POS + 6], obs.agent[0, :2].numpy().astype(np.float64)
        starts, ways = np.zeros((MOVES, 2)), []
        for d in range(MOVES):
            cell, way = _push_start(agent, position, shapes, i, d)
            ways.append(way)
            starts[d] = GRID[cell] if cell is not None else agent
        ends = self.source.push(obs, starts, self.s.longest)  # [4, longest, 2]
        best, score = None, np.linalg.norm(position[i] - goal)  # a push must do better than none
        for d in range(MOVES):
            if ways[d] is None:
                continue
            for k in range(self.s.longest):
                v = np.linalg.norm(ends[d, k] - goal) + self.s.step_cost * (len(ways[d]) + k + 1)
                if v < score:
                    best, score = (d, k + 1), v
        self.seen, self.pushing = position[i].copy(), False
        if best is None:
            self.queue = []
            return
        d, k = best
        self.queue = [*ways[d], -1, *([d] * k)] if ways[d] else [d] * k
        self.pushing = not ways[d]


def _push_start(
    agent: np.ndarray, position: np.ndarray, shapes: list[str], i: int, d: int
) -> tuple[int | None, list[int] | None]:
    """The lattice cell a push of sprite ``i`` along move ``d`` starts from (behind it, on its line,
    clear of every sprite) and the moves that walk there around the sprites; (None, None): no way."""
    u = DIRECTIONS[d]
    axis, lat = (1, 0) if u[0] == 0 else (0, 1)
    p = position[i]
    contact = EXTENT[shapes[i]][axis] + AGENT_HALF
    along = (p[axis] - GRID[:, axis]) * u[axis]
    line = (np.abs(GRID[:, lat] - p[lat]) <= STEP / 2 + 1e-9) & (along >= contact + MARGIN)
    line &= along <= contact + MARGIN + BACK * STEP
    clear = clearance(GRID, position, shapes) > AGENT_BOUNDING + MARGIN
    start = cell(agent)
    for free in (clear.all(1), clear[:, i]):  # around every sprite; else around the target alone
        ready = line & free
        if ready[start] and np.linalg.norm(agent - GRID[start]) < 1e-6:
            return start, []
        path = _path(start, free, ready) if ready.any() else None
        if path is not None:
            return path
    return None, None


def _path(start: int, free: np.ndarray, goal: np.ndarray) -> tuple[int, list[int]] | None:
    """The goal cell a shortest lattice path from ``start`` reaches, and its moves."""
    back = {start: (-1, -1)}
    queue = deque([start])
    while queue:
        c = queue.popleft()
        if goal[c]:
            end, moves = c, []
            while back[c][0] >= 0:
                c, m = back[c]
                moves.append(m)
            return end, moves[::-1]
        ix, iy = divmod(c, N)
        for m, (dx, dy) in enumerate(_MOVES):
            jx, jy = ix + dx, iy + dy
            n = jx * N + jy
            if 0 <= jx < N and 0 <= jy < N and n not in back and (free[n] or goal[n]):
                back[n] = (c, m)
                queue.append(n)
    return None


#: a push may start up to this many moves back from touching (a sprite may hold the nearer cells)
BACK = 3
