"""The Spriteworld tasks of the OCRL benchmark: what is in the arena, the splits, reward and success.

Every sprite is of one object class, ``sprite``, so an unseen colour or shape is an unseen one-hot
entry rather than an unseen class. Its attributes (in layout order):

* colour (one-hot over green, red, yellow, blue), shape (one-hot over circle, box, triangle)
* position (2), velocity (2: the displacement of the last step)
* goal (2, object interaction only): where the target must go, the same for every sprite
* target (1, object goal and object interaction only): 1 for the target sprite

The comparison tasks carry no target flag: the agent has to infer the odd sprite from the others.
Rewards are sparse: 1 on success, put on the sprite that decided it (the target or the odd one).

In the reach tasks (object goal and both comparisons) sprites are fixed and the agent passes over
them; touching any sprite but the answer ends the episode unsuccessfully. With two sprites neither
is "the one that differs", so the comparison tasks' unseen-count split draws 4, 6 or 8 sprites.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from envs.errors import LayoutError
from envs.spec import Attribute, EnvSpec, ObjectClass, pattern, template
from envs.spriteworld.lattice import GRID, clearance, plan_reach
from envs.spriteworld.sim import AGENT_BOUNDING

#: RGB 0-255; white and grey are the agent's and the goal marker's, never a sprite's
COLOURS: dict[str, tuple[int, int, int]] = {
    "green": (40, 200, 60),
    "red": (220, 40, 40),
    "yellow": (230, 210, 30),
    "blue": (40, 90, 230),
}
SHAPES = ("circle", "box", "triangle")
TASKS = ("object_goal", "object_interaction", "object_comparison", "property_comparison")


@dataclass(frozen=True)
class Split:
    """Which colours, shapes and object counts a split's episodes draw from (Appendix D.2.2)."""

    name: str
    colours: tuple[str, ...]
    shapes: tuple[str, ...]
    counts: tuple[int, ...]
    require_unseen: bool = False  # at least one sprite shows an unseen colour or shape


TRAIN_COLOURS, TRAIN_SHAPES = ("green", "red", "yellow"), ("circle", "box")
SPLITS: dict[str, Split] = {
    "train": Split("train", TRAIN_COLOURS, TRAIN_SHAPES, (3, 5, 7)),
    "unseen_count": Split("unseen_count", TRAIN_COLOURS, TRAIN_SHAPES, (2, 4, 6, 8)),
    "unseen_colour_shape": Split("unseen_colour_shape", tuple(COLOURS), SHAPES, (3, 5, 7), require_unseen=True),
}
UNSEEN_COLOURS = tuple(c for c in COLOURS if c not in TRAIN_COLOURS)
UNSEEN_SHAPES = tuple(s for s in SHAPES if s not in TRAIN_SHAPES)
MIN_COMPARISON = 3  # with two sprites neither is "the one that differs"

MAX_STEPS = 100
LOW, HIGH = 0.15, 0.85  # sprite centres start here: room to get behind any of them and push
GOAL_LOW, GOAL_HIGH = 0.2, 0.8
SEPARATION = 0.16  # sprite centres start at least this far apart
GOAL_CLEAR = 0.16  # no distractor starts this close to the goal
GOAL_FAR = 0.2  # the goal is at least this far from the target's start
SUCCESS_RADIUS = 0.05  # object interaction: the target's centre this close to the goal
NC, NS = len(COLOURS), len(SHAPES)
POS = NC + NS  # first column of position; velocity follows


def _build_spec(task: str, max_objects: int) -> EnvSpec:
    attrs = [Attribute("colour", NC, True), Attribute("shape", NS, True), Attribute("position", 2)]
    attrs.append(Attribute("velocity", 2))
    if task == "object_interaction":
        attrs.append(Attribute("goal", 2))
    if task in ("object_goal", "object_interaction"):
        attrs.append(Attribute("target", 1))
    names = [a.name for a in attrs]
    constant = {n: [n] for n in names if n not in ("position", "velocity")}
    if task == "object_interaction":
        # the agent pushes a sprite when it walks into it; whether and how far depends on where the
        # sprite is and its shape (contact geometry), never on how it moved before (overdamped floor)
        moved = {"position": ["position", "shape"], "velocity": ["position", "shape"]}
        graph = template(
            names,
            (),
            ss={**constant, **moved},
            action=["position", "velocity"],
            latent={},
            reward=["position", "goal", "target"],
            action_reward=False,
        )
    else:
        # sprites are fixed: the agent passes over them. Reaching one is rewarded through the agent's
        # move (action) onto where the sprite is and how big it is; for the comparison tasks the odd
        # sprite is a set-level property (the others' colours and shapes), which no class graph holds
        reward = ["position", "shape", "target"] if task == "object_goal" else ["colour", "shape", "position"]
        graph = template(
            names,
            (),
            ss={**constant, "position": ["position"], "velocity": ["velocity"]},
            action=[],
            latent={},
            reward=reward,
            action_reward=True,
        )
    sprite = ObjectClass("sprite", tuple(attrs), (), graph)
    interactions = ()
    if task == "object_interaction":
        # a pushed sprite pushes the one in its way; sprites block each other
        interactions = (
            pattern(sprite, sprite, {"position": ["position", "shape"], "velocity": ["position", "shape"]}),
        )
    return EnvSpec(
        f"spriteworld-{task}",
        (sprite,),
        action_size=4,
        agent_size=2,
        max_objects=max_objects,
        interactions=interactions,
        continuous_actions=False,
    )


@dataclass
class Layout:
    """One episode's scene: per sprite its colour, shape and start; the goal; which sprite is the answer."""

    colour: np.ndarray  # [n] index into COLOURS
    shape: np.ndarray  # [n] index into SHAPES
    position: np.ndarray  # [n, 2]
    agent: np.ndarray  # [2]
    answer: int  # the target (goal, interaction) or the odd sprite (comparisons)
    goal: np.ndarray | None = None  # [2], object interaction

    @property
    def n(self) -> int:
        return len(self.colour)

    def shape_names(self) -> list[str]:
        return [SHAPES[s] for s in self.shape]


class SpriteworldTask:
    """One of the four OCRL tasks on one split; the number of sprites is drawn per episode."""

    def __init__(
        self,
        task: str = "object_goal",
        split: str = "train",
        n_objects: int | None = None,
        target: tuple[str, str] | list[str] = ("red", "circle"),
        single_object: bool = False,
        max_steps: int | None = None,
    ):
        if task not in TASKS:
            raise LayoutError(f"unknown task {task!r}; choose one of {TASKS}")
        if split not in SPLITS:
            raise LayoutError(f"unknown split {split!r}; choose one of {tuple(SPLITS)}")
        if max_steps is not None and (not isinstance(max_steps, (int, np.integer)) or max_steps <= 0):
            raise LayoutError(f"max_steps must be a positive integer or None, got {max_steps!r}")
        self.task, self.split_def, self.single_object = task, SPLITS[split], bool(single_object)
        self._max_steps = max_steps
        sp = self.split_def
        if len(target) != 2 or target[0] not in COLOURS or target[1] not in SHAPES:
            raise LayoutError(f"target must be (colour, shape) from {tuple(COLOURS)} × {SHAPES}, got {target!r}")
        if task in ("object_goal", "object_interaction") and (
            target[0] not in sp.colours or target[1] not in sp.shapes
        ):
            raise LayoutError(
                f"target {tuple(target)} is not in split {split!r}: colours {sp.colours}, shapes {sp.shapes}"
            )
        self.target = (COLOURS_INDEX[target[0]], SHAPES.index(target[1]))
        if self.single_object:  # D_single: one sprite, which is the answer (the comparisons' trivially)
            counts: tuple[int, ...] = (1,)
        else:
            counts = sp.counts
            if task in ("object_comparison", "property_comparison"):
                counts = tuple(c for c in counts if c >= MIN_COMPARISON)
            if n_objects is not None:
                if (
                    not isinstance(n_objects, (int, np.integer))
                    or isinstance(n_objects, bool)
                    or n_objects not in counts
                ):
                    raise LayoutError(
                        f"n_objects={n_objects!r} is outside split {split!r} for {task}: choose one of {counts}"
                    )
                counts = (int(n_objects),)
        self.counts = counts
        self.n_objects = max(counts)  # observation capacity: fewer sprites leave rows absent
        self.spec = _build_spec(task, self.n_objects)
        self.layout: Layout | None = None

    @property
    def max_steps(self) -> int:
        return MAX_STEPS if self._max_steps is None else int(self._max_steps)

    @property
    def split(self) -> str:
        return "single" if self.single_object else self.split_def.name

    @property
    def pushable(self) -> bool:
        return self.task == "object_interaction"

    # ----------------------------------------------------------------- reset
    def sample(self, rng: np.random.Generator) -> Layout:
        """A solvable scene: retry until the sprites are apart and (reach tasks) the answer is reachable."""
        for _ in range(1000):
            n = int(rng.choice(self.counts))
            colour, shape, answer = self._appearance(rng, n)
            position = self._positions(rng, n)
            if position is None:
                continue
            shapes = [SHAPES[s] for s in shape]
            agent = self._agent_start(rng, position, shapes)
            if agent is None:
                continue
            goal = None
            if self.task == "object_interaction":
                goal = self._goal(rng, position, answer)
                if goal is None:
                    continue
            elif not _reachable(agent, position, shapes, answer):
                continue
            return Layout(colour, shape, position, agent, answer, goal)
        raise LayoutError(f"could not lay out a {self.task} scene on split {self.split!r}")  # pragma: no cover

    def _appearance(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, int]:
        sp = self.split_def
        cols = np.array([COLOURS_INDEX[c] for c in sp.colours])
        shps = np.array([SHAPES.index(s) for s in sp.shapes])
        unseen_c = [COLOURS_INDEX[c] for c in UNSEEN_COLOURS]
        unseen_s = [SHAPES.index(s) for s in UNSEEN_SHAPES]
        if self.single_object:
            return np.array([rng.choice(cols)]), np.array([rng.choice(shps)]), 0
        for _ in range(10000):
            if self.task in ("object_goal", "object_interaction"):
                colour, shape = rng.choice(cols, n), rng.choice(shps, n)
                answer = int(rng.integers(n))
                colour[answer], shape[answer] = self.target
                others = np.arange(n) != answer
                if np.any(others & (colour == self.target[0]) & (shape == self.target[1])):
                    continue  # a distractor may share the target's colour or its shape, not both
            elif self.task == "object_comparison":
                base = (rng.choice(cols), rng.choice(shps))
                odd = (rng.choice(cols), rng.choice(shps))
                if odd == base:
                    continue
                answer = int(rng.integers(n))
                colour, shape = np.full(n, base[0]), np.full(n, base[1])
                colour[answer], shape[answer] = odd
            else:  # property comparison: exactly one sprite has a colour or a shape nobody else has
                colour, shape = rng.choice(cols, n), rng.choice(shps, n)
                unique = _unique(colour) | _unique(shape)
                if unique.sum() != 1:
                    continue
                answer = int(np.flatnonzero(unique)[0])
            if sp.require_unseen and not (np.isin(colour, unseen_c).any() or np.isin(shape, unseen_s).any()):
                continue
            return colour.astype(np.int64), shape.astype(np.int64), answer
        raise LayoutError(f"no {self.task} appearance with {n} sprites on split {self.split!r}")  # pragma: no cover

    def _positions(self, rng: np.random.Generator, n: int) -> np.ndarray | None:
        pos = np.zeros((n, 2))
        for i in range(n):
            for _ in range(200):
                p = rng.uniform(LOW, HIGH, 2)
                if i == 0 or np.min(np.linalg.norm(pos[:i] - p, axis=1)) >= SEPARATION:
                    pos[i] = p
                    break
            else:
                return None
        return pos

    def _agent_start(self, rng: np.random.Generator, position: np.ndarray, shapes: list[str]) -> np.ndarray | None:
        """A lattice point clear of every sprite, so the first step starts untouched."""
        clear = clearance(GRID, position, shapes) > AGENT_BOUNDING + 0.02
        ok = np.flatnonzero(clear.all(1))
        if not len(ok):
            return None
        return GRID[rng.choice(ok)].copy()

    def _goal(self, rng: np.random.Generator, position: np.ndarray, answer: int) -> np.ndarray | None:
        others = np.arange(len(position)) != answer
        for _ in range(200):
            g = rng.uniform(GOAL_LOW, GOAL_HIGH, 2)
            if np.linalg.norm(g - position[answer]) < GOAL_FAR:
                continue
            if others.any() and np.min(np.linalg.norm(position[others] - g, axis=1)) < GOAL_CLEAR:
                continue
            return g
        return None

    # ------------------------------------------------------------- observe
    def object_states(self, positions: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        """The padded attribute rows [M, D] float32; rows of absent sprites stay zero."""
        lay = self.layout
        out = np.zeros((self.n_objects, self.spec.D), np.float32)
        n = lay.n
        idx = np.arange(n)
        out[idx, lay.colour] = 1.0
        out[idx, NC + lay.shape] = 1.0
        out[:n, POS : POS + 2] = positions
        out[:n, POS + 2 : POS + 4] = velocity
        k = POS + 4
        if self.task == "object_interaction":
            out[:n, k : k + 2] = lay.goal
            k += 2
        if self.task in ("object_goal", "object_interaction"):
            out[lay.answer, k] = 1.0
        return out

    def outcome(self, positions: np.ndarray, touched: np.ndarray) -> tuple[bool, bool]:
        """(success, failure) after a step, from the sprites' positions and what the agent touches."""
        lay = self.layout
        if self.task == "object_interaction":
            return bool(np.linalg.norm(positions[lay.answer] - lay.goal) < SUCCESS_RADIUS), False
        wrong = bool(np.delete(touched[: lay.n], lay.answer).any())
        return bool(touched[lay.answer]) and not wrong, wrong

    def object_rewards(self, success: bool) -> np.ndarray:
        """Sparse: 1 on the answer sprite in the step that succeeds, 0 everywhere else."""
        r = np.zeros(self.n_objects, np.float32)
        if success:
            r[self.layout.answer] = 1.0
        return r


COLOURS_INDEX = {c: i for i, c in enumerate(COLOURS)}


def _unique(values: np.ndarray) -> np.ndarray:
    """[n] bool: this value occurs once."""
    _, inv, counts = np.unique(values, return_inverse=True, return_counts=True)
    return counts[inv] == 1


def _reachable(agent: np.ndarray, position: np.ndarray, shapes: list[str], answer: int) -> bool:
    return plan_reach(agent, position, shapes, answer) is not None
