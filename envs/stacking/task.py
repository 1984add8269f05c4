"""The Stacking task: blocks on a table, goal stacks, the object states, reward and success.

Block attributes (in layout order): colour (one-hot), position (3), orientation (quaternion, 4),
goal position (3). Latent θ of every block: its mass, from D.2.2's sets. The goal is a set of
stacks of at most ``STACK_MAX`` blocks at cells of the table; every block has its own place in them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from envs.errors import LayoutError
from envs.spec import Attribute, EnvSpec, ObjectClass, pattern, template
from envs.stacking.sim import BLOCK_HALF, WORKSPACE, Simulation

#: one colour per block, so a goal image says which block goes where
COLOURS: dict[str, tuple[float, float, float]] = {
    "red": (0.9, 0.15, 0.15),
    "green": (0.15, 0.75, 0.2),
    "blue": (0.2, 0.35, 0.95),
    "yellow": (0.95, 0.85, 0.1),
    "purple": (0.6, 0.2, 0.8),
    "cyan": (0.1, 0.8, 0.85),
    "orange": (1.0, 0.55, 0.05),
    "white": (0.95, 0.95, 0.95),
}
MAX_BLOCKS = len(COLOURS)
#: D.2.2: block masses for training and for the unseen-mass tests
MASS_SETS: dict[str, tuple[float, ...]] = {"train": (1.0, 1.5, 2.0, 2.5), "test": (0.5, 1.25, 2.25, 3.0)}
STACK_MAX = 3  # blocks per goal stack: 2 blocks make one stack, 4 two, 8 three (3 + 3 + 2)
CELL = 0.08  # blocks start, and stacks stand, on a 5 × 5 grid of cells (jittered)
GRID = np.array([(x, y) for x in (-2, -1, 0, 1, 2) for y in (-2, -1, 0, 1, 2)], float) * CELL
JITTER = 0.01
YAW = 0.4  # start orientations are turned by up to this much (rad)
SUCCESS_DISTANCE = 0.03  # every block within 3 cm of its goal position
#: a block within SUCCESS_DISTANCE of its goal earns this on top of its dense reward, so a planner that looks
#: one pick-and-place ahead builds stacks bottom first: by distance alone, a top block put on its stack's
#: empty spot gains more than the bottom block put in place, and greedy CEM stopped there (docs/experiments.md)
PLACED_BONUS = 1.0


def _build_spec(max_objects: int, observe_mass: bool = False) -> EnvSpec:
    """The block's spec; ``observe_mass`` adds its true mass as a state attribute (Table A11's "true
    latent parameter as part of the state"), the last column, so every other column stays put."""
    attrs = ("colour", "position", "orientation", "goal") + (("mass",) if observe_mass else ())
    seen = ["mass"] if observe_mass else []
    block = ObjectClass(
        "block",
        (
            Attribute("colour", len(COLOURS), True),
            Attribute("position", 3),
            Attribute("orientation", 4),
            Attribute("goal", 3),
            *([Attribute("mass", 1)] if observe_mass else []),
        ),
        ("mass",),
        # a pick-and-place moves the block under its pick point (position) to its place point (action);
        # a block's mass sets how high it is carried and how it lands (sim.py); its reward is its distance
        # to its goal after the step
        template(
            attrs,
            ("mass",),
            ss={
                "colour": ["colour"],
                "position": ["position", *seen],
                "orientation": ["position", "orientation", *seen],
                "goal": ["goal"],
                **({"mass": ["mass"]} if observe_mass else {}),
            },
            action=["position", "orientation"],
            latent={"position": ["mass"], "orientation": ["mass"]},
            reward=["position", "goal"],
            action_reward=False,
        ),
    )
    # a block lands on what lies under its place point, and one carried low knocks what stands in its way
    interactions = (pattern(block, block, {"position": ["position"], "orientation": ["position"]}),)
    return EnvSpec(
        "stacking-mass" if observe_mass else "stacking",
        (block,),
        action_size=4,
        agent_size=2,
        max_objects=max_objects,
        interactions=interactions,
        action_points=2,  # pick (x, y) and place (x, y)
        action_scale=WORKSPACE,
    )


SPEC = _build_spec(max_objects=MAX_BLOCKS)
SPEC_WITH_MASS = _build_spec(max_objects=MAX_BLOCKS, observe_mass=True)


def split_name(n_blocks: int, masses: str) -> str:
    """The name of a setting in the tables: ``8 blocks`` or ``8 blocks (unseen masses)``."""
    return f"{n_blocks} block{'s' if n_blocks > 1 else ''}" + (" (unseen masses)" if masses == "test" else "")


@dataclass
class Layout:
    """One episode's scene: per block its start cell, yaw, colour, goal and mass."""

    position: np.ndarray  # [N, 2]
    yaw: np.ndarray  # [N]
    colour: np.ndarray  # [N] index into COLOURS
    goal: np.ndarray  # [N, 3]
    mass: np.ndarray  # [N]
    stacks: list[list[int]]  # block indices of each goal stack, bottom first

    @property
    def latents(self) -> np.ndarray:
        """θ of every block, [N, 1]: its mass."""
        return self.mass[:, None].astype(np.float32)


class StackingTask:
    """Stack N blocks into goal stacks at given cells with pick-and-place actions."""

    def __init__(
        self,
        n_blocks: int = 2,
        masses: str = "train",
        single_object: bool = False,
        max_steps: int | None = None,
        observe_mass: bool = False,
    ):
        if not isinstance(n_blocks, (int, np.integer)) or isinstance(n_blocks, bool) or not 1 <= n_blocks <= MAX_BLOCKS:
            raise LayoutError(f"n_blocks must be an integer in 1..{MAX_BLOCKS}, got {n_blocks!r}")
        if masses not in MASS_SETS:
            raise LayoutError(f"unknown mass set {masses!r}; choose one of {sorted(MASS_SETS)}")
        if max_steps is not None and (not isinstance(max_steps, (int, np.integer)) or max_steps <= 0):
            raise LayoutError(f"max_steps must be a positive integer or None, got {max_steps!r}")
        self.n_blocks = 1 if single_object else int(n_blocks)
        self.n_objects = self.n_blocks
        self.masses, self.split = masses, split_name(self.n_blocks, masses)
        self.single_object = single_object
        self._max_steps = max_steps
        self.observe_mass = bool(observe_mass)
        self.spec = (SPEC_WITH_MASS if self.observe_mass else SPEC).with_max_objects(self.n_objects)
        self.layout: Layout | None = None

    @property
    def max_steps(self) -> int:
        """Two pick-and-places per block: one to put it in place, one to spare for a correction."""
        return self._max_steps if self._max_steps is not None else 2 * self.n_blocks

    # ---------------------------------------------------------------- layout
    def sample(self, rng: np.random.Generator) -> Layout:
        n = self.n_blocks
        n_stacks = -(-n // STACK_MAX)
        cells = rng.permutation(len(GRID))[: n + n_stacks]
        start = GRID[cells[:n]] + rng.uniform(-JITTER, JITTER, (n, 2))
        bases = GRID[cells[n:]] + rng.uniform(-JITTER, JITTER, (n_stacks, 2))
        order = rng.permutation(n)
        stacks = [order[k::n_stacks].tolist() for k in range(n_stacks)]  # sizes differ by at most one
        goal = np.zeros((n, 3))
        for base, stack in zip(bases, stacks):
            for level, i in enumerate(stack):
                goal[i] = [base[0], base[1], BLOCK_HALF * (1 + 2 * level)]
        colour = rng.permutation(len(COLOURS))[:n]
        mass = rng.choice(MASS_SETS[self.masses], n)
        return Layout(start, rng.uniform(-YAW, YAW, n), colour, goal, mass, stacks)

    def build(self, sim: Simulation, layout: Layout) -> None:
        sim.reset_world()
        rgb = list(COLOURS.values())
        for i in range(self.n_blocks):
            x, y = layout.position[i]
            sim.add_block(
                np.array([x, y, BLOCK_HALF]), float(layout.yaw[i]), (*rgb[layout.colour[i]], 1.0), layout.mass[i]
            )
        self.layout = layout

    # ---------------------------------------------------------------- states
    def object_states(self, sim: Simulation) -> np.ndarray:
        pos, orn = sim.poses()
        colour = np.eye(len(COLOURS))[self.layout.colour]
        mass = [self.layout.latents] if self.observe_mass else []
        return np.concatenate([colour, pos, orn, self.layout.goal, *mass], axis=1).astype(np.float32)

    def distances(self, states: np.ndarray) -> np.ndarray:
        k = len(COLOURS)
        return np.linalg.norm(states[:, k : k + 3] - states[:, k + 7 : k + 10], axis=1)

    def object_rewards(self, states: np.ndarray) -> np.ndarray:
        """Each block's negative distance to its goal position, plus ``PLACED_BONUS`` once it is in place."""
        d = self.distances(states)
        return (-d + PLACED_BONUS * (d < SUCCESS_DISTANCE)).astype(np.float32)

    def is_success(self, states: np.ndarray) -> bool:
        return bool(np.all(self.distances(states) < SUCCESS_DISTANCE))
