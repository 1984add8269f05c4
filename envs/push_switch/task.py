"""The Push & Switch task: what is on the table, the goals, the object states, reward and success.

Object attributes (in layout order):

* box    -- colour (one-hot), shape (one-hot), position (3), velocity (3), goal position (3)
* switch -- colour (one-hot), shape (one-hot), position (3), angle (1), goal angle (1)

Latent parameters θ of every object: mass and friction, drawn from the appendix's sets (D.2.2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from envs.errors import LayoutError
from envs.push_switch.sim import ANGLE_LIMIT, BOX_HALF, Simulation
from envs.spec import Attribute, EnvSpec, ObjectClass, pattern, template

COLOURS: dict[str, tuple[float, float, float]] = {
    "red": (0.9, 0.15, 0.15),
    "green": (0.15, 0.8, 0.2),
    "blue": (0.2, 0.35, 0.95),
    "yellow": (0.95, 0.85, 0.1),
    "purple": (0.6, 0.2, 0.8),
    "cyan": (0.1, 0.8, 0.85),
}
SHAPES = ("cube", "cylinder")  # a box is a cube; a switch is a cylindrical post with a lever

#: latent sets of D.2.2; "test" is the union of the extrapolation and interpolation sets
LATENT_SETS: dict[str, dict[str, tuple[float, ...]]] = {
    "train": {"mass": (4, 6, 8, 10), "friction": (0.4, 0.6, 0.8, 1.0)},
    "test": {"mass": (1, 2, 3, 11, 13, 5, 7, 9), "friction": (0.1, 0.2, 1.1, 1.3, 0.5, 0.7, 0.9)},
    "test-extrapolate": {"mass": (1, 2, 3, 11, 13), "friction": (0.1, 0.2, 1.1, 1.3)},
    "test-interpolate": {"mass": (3, 5, 7, 9), "friction": (0.5, 0.7, 0.9)},
}
TRAIN_COUNT = 2  # the training tasks have two objects of a kind; more is the O split

CELL = 0.12  # objects start on a 5 × 5 grid of cells (jittered) so a layout is always feasible
GRID = np.array([(x, y) for x in (-2, -1, 0, 1, 2) for y in (-2, -1, 0, 1, 2)], float) * CELL
JITTER = 0.015
CAPACITY = len(GRID) - 1  # every box needs a goal cell of its own besides the occupied ones
SUCCESS_DISTANCE = 0.05
GOAL_WIDTH = 3  # an object's goal in the goal-conditioned view: a box's position, a switch's angle and two zeros
GOAL_ANGLE_RANGE = (0.2, 0.6)  # |goal angle| (rad) of ``switch_goals="range"`` (v1), away from the start angle 0
#: where a switch's goal angle lies: at one of the lever's stops, ±ANGLE_LIMIT, as in the Fetch N-Switch
#: task the appendix's benchmark builds on (v2; a switch is flipped to one side), or anywhere in
#: ±GOAL_ANGLE_RANGE (v1; the lever has to be stopped mid-swing within the tolerance)
SWITCH_GOALS = ("stops", "range")


def _build_spec(max_objects: int) -> EnvSpec:
    nc, ns = len(COLOURS), len(SHAPES)
    latents = ("mass", "friction")
    box_attrs = ("colour", "shape", "position", "velocity", "goal")
    box = ObjectClass(
        "box",
        (
            Attribute("colour", nc, True),
            Attribute("shape", ns, True),
            Attribute("position", 3),
            Attribute("velocity", 3),
            Attribute("goal", 3),
        ),
        latents,
        # velocity carries the box; friction decelerates it; the gripper's push (action) changes
        # both within one step; mass and friction decide how much (Fig. A5.A1). Whether a push
        # lands depends on where the box is relative to the gripper, so position → velocity too.
        template(
            box_attrs,
            latents,
            ss={
                "colour": ["colour"],
                "shape": ["shape"],
                "position": ["position", "velocity"],
                "velocity": ["position", "velocity"],
                "goal": ["goal"],
            },
            action=["position", "velocity"],
            latent={"position": ["mass", "friction"], "velocity": ["mass", "friction"]},
            # r^t = -|position^{t+1} - goal|: a function of the state the step leads to
            reward=["position", "goal"],
            action_reward=False,
        ),
    )
    sw_attrs = ("colour", "shape", "position", "angle", "goal_angle")
    switch = ObjectClass(
        "switch",
        (
            Attribute("colour", nc, True),
            Attribute("shape", ns, True),
            Attribute("position", 3),
            Attribute("angle", 1),
            Attribute("goal_angle", 1),
        ),
        latents,
        # the post is fixed, so its position never changes (Fig. A5.A2); where it stands relative to the
        # gripper decides whether a push reaches the lever, so position → angle
        template(
            sw_attrs,
            latents,
            ss={
                "colour": ["colour"],
                "shape": ["shape"],
                "position": ["position"],
                "angle": ["position", "angle"],
                "goal_angle": ["goal_angle"],
            },
            action=["angle"],
            latent={"angle": ["mass", "friction"]},
            reward=["angle", "goal_angle"],
            action_reward=False,
        ),
    )
    interactions = (
        # boxes collide: each one's position and velocity move the other's (Fig. A5.B)
        pattern(box, box, {"position": ["position", "velocity"], "velocity": ["position", "velocity"]}),
        # a box sliding into a lever turns it
        pattern(box, switch, {"angle": ["position", "velocity"]}),
        # a lever (fixed post, swinging arm) blocks a box
        pattern(switch, box, {"position": ["position", "angle"], "velocity": ["position", "angle"]}),
    )
    return EnvSpec(
        "push_switch", (box, switch), action_size=4, agent_size=7, max_objects=max_objects, interactions=interactions
    )


SPEC = _build_spec(max_objects=CAPACITY)


def split_name(n_boxes: int, n_switches: int, latents: str) -> str:
    """The appendix's name of a setting: ``2-P``, ``3-S (L+O)``, ``2-P+2-S (L+S)``, …"""
    parts = ([f"{n_boxes}-P"] if n_boxes else []) + ([f"{n_switches}-S"] if n_switches else [])
    tags = []
    if latents != "train":
        tags.append("L")
    if max(n_boxes, n_switches) > TRAIN_COUNT:
        tags.append("O")
    if n_boxes and n_switches:
        tags.append("S")
    return "+".join(parts) + (f" ({'+'.join(tags)})" if tags else "")


def episode_steps(n_boxes: int, n_switches: int, single_object: bool = False) -> int:
    """The appendix's episode length (D.2.2): 50·N (push), 20·M (switch), 70·max(N, M) (both), 100 (D_single)."""
    if single_object:
        return 100
    if n_boxes and n_switches:
        return 70 * max(n_boxes, n_switches)
    return 50 * n_boxes if n_boxes else 20 * n_switches


@dataclass
class Layout:
    """One episode's scene: per object its class, cell position, colour, goal and latents."""

    cls: np.ndarray  # [M] 0 box, 1 switch
    position: np.ndarray  # [M, 2]
    colour: np.ndarray  # [M] index into COLOURS
    goal: np.ndarray  # [M, 3] goal position (boxes) or [goal angle, 0, 0] (switches)
    latents: np.ndarray  # [M, 2] mass, friction


class PushSwitchTask:
    """N boxes to push onto goal positions and M switches to turn to goal angles."""

    def __init__(
        self,
        n_boxes: int,
        n_switches: int,
        latents: str = "train",
        single_object: bool = False,
        max_steps: int | None = None,
        switch_goals: str = "stops",
    ):
        if switch_goals not in SWITCH_GOALS:
            raise LayoutError(f"switch_goals must be one of {SWITCH_GOALS}, got {switch_goals!r}")
        self.switch_goals = switch_goals
        if max_steps is not None and (not isinstance(max_steps, (int, np.integer)) or max_steps <= 0):
            raise LayoutError(f"max_steps must be a positive integer or None, got {max_steps!r}")
        self._max_steps = max_steps
        for name, v in (("n_boxes", n_boxes), ("n_switches", n_switches)):
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 0:
                raise LayoutError(f"{name} must be a non-negative integer, got {v!r}")
        if latents not in LATENT_SETS:
            raise LayoutError(f"unknown latent set {latents!r}; choose one of {sorted(LATENT_SETS)}")
        if single_object:
            n_boxes, n_switches = 0, 0
        elif n_boxes + n_switches == 0:
            raise LayoutError("a Push & Switch task needs at least one box or switch")
        elif n_boxes + n_switches > CAPACITY:
            raise LayoutError(
                f"{n_boxes} boxes + {n_switches} switches do not fit on the table: at most {CAPACITY} objects"
            )
        self.n_boxes, self.n_switches = int(n_boxes), int(n_switches)
        self.single_object = single_object
        self.latent_set = latents
        self.n_objects = 1 if single_object else self.n_boxes + self.n_switches
        self.spec = SPEC.with_max_objects(self.n_objects)
        self.bodies: list[int] = []
        self.layout: Layout | None = None

    @property
    def max_steps(self) -> int:
        """Episode length: 50·N (push), 20·M (switch), 70·max(N, M) (both); 100 for D_single (C.1.1).

        ``max_steps`` given to the task overrides it (the appendix's D_multi uses 50-step trajectories).
        """
        if self._max_steps is not None:
            return self._max_steps
        return episode_steps(self.n_boxes, self.n_switches, self.single_object)

    @property
    def split(self) -> str:
        if self.single_object:
            return "single" + (" (L)" if self.latent_set != "train" else "")
        return split_name(self.n_boxes, self.n_switches, self.latent_set)

    # ----------------------------------------------------------------- reset
    def sample(self, rng: np.random.Generator) -> Layout:
        if self.single_object:
            cls = np.array([rng.integers(2)])
        else:
            cls = np.array([0] * self.n_boxes + [1] * self.n_switches)
        M = len(cls)
        cells = rng.permutation(len(GRID))
        own = cells[:M]
        position = GRID[own] + rng.uniform(-JITTER, JITTER, (M, 2))
        # goals go to empty cells first; only a crowded table puts a goal on another box's start
        boxes_own = [int(c) for c, k in zip(own, cls) if k == 0]
        candidates = [int(c) for c in cells[M:]] + boxes_own
        goal = np.zeros((M, 3))
        taken: set[int] = set()
        for i in range(M):
            if cls[i] == 0:
                cell = next(c for c in candidates if c != own[i] and c not in taken)
                taken.add(cell)
                goal[i, :2] = GRID[cell] + rng.uniform(-JITTER, JITTER, 2)
                goal[i, 2] = BOX_HALF
            elif self.switch_goals == "stops":
                goal[i, 0] = rng.choice([-1, 1]) * ANGLE_LIMIT
            else:
                goal[i, 0] = rng.choice([-1, 1]) * rng.uniform(*GOAL_ANGLE_RANGE)
        sets = LATENT_SETS[self.latent_set]
        latents = np.stack([rng.choice(sets["mass"], M), rng.choice(sets["friction"], M)], -1).astype(float)
        colour = rng.integers(len(COLOURS), size=M)
        return Layout(cls, position, colour, goal, latents)

    def build(self, sim: Simulation, layout: Layout) -> None:
        """Place the sampled objects in a freshly reset world."""
        self.layout = layout
        self.bodies = []
        names = list(COLOURS)
        for i, c in enumerate(layout.cls):
            rgba = [*COLOURS[names[layout.colour[i]]], 1.0]
            mass, friction = layout.latents[i]
            add = sim.add_box if c == 0 else sim.add_switch
            self.bodies.append(add(layout.position[i], rgba, mass, friction))

    # ------------------------------------------------------------- observe
    def object_states(self, sim: Simulation) -> np.ndarray:
        """The padded attribute rows of every object: [M, D] float32."""
        lay = self.layout
        assert lay is not None, "build() a layout first"
        out = np.zeros((self.n_objects, SPEC.D), np.float32)
        nc = len(COLOURS)
        for i, body in enumerate(self.bodies):
            row = out[i]
            row[lay.colour[i]] = 1.0
            row[nc + lay.cls[i]] = 1.0  # shape: cube for boxes, cylinder for switches
            k = nc + len(SHAPES)
            if lay.cls[i] == 0:
                st = sim.base_state(body)
                row[k : k + 3] = st.position
                row[k + 3 : k + 6] = st.velocity
                row[k + 6 : k + 9] = lay.goal[i]
            else:
                row[k : k + 2] = lay.position[i]
                row[k + 2] = 0.0  # the pivot sits on the table
                row[k + 3] = sim.lever_angle(body)
                row[k + 4] = lay.goal[i, 0]
        return out

    def object_rewards(self, states: np.ndarray) -> np.ndarray:
        """Per-object dense reward: minus the distance of position (box) or angle (switch) to its goal."""
        return -self.goal_distances(states)

    def goal_distances(self, states: np.ndarray) -> np.ndarray:
        k = len(COLOURS) + len(SHAPES)
        box = np.linalg.norm(states[:, k : k + 3] - states[:, k + 6 : k + 9], axis=-1)
        switch = np.abs(states[:, k + 3] - states[:, k + 4])
        return np.where(self.layout.cls == 0, box, switch).astype(np.float32)

    def goal_vectors(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Achieved and desired goals ``[M, GOAL_WIDTH]`` (a switch's angle padded with zeros), and the
        rows with their goals zeroed, for the goal-conditioned observation."""
        k = len(COLOURS) + len(SHAPES)
        M = len(states)
        achieved, desired = np.zeros((M, GOAL_WIDTH)), np.zeros((M, GOAL_WIDTH))
        rows = states.copy()
        for i, c in enumerate(self.layout.cls):
            if c == 0:
                achieved[i], desired[i] = states[i, k : k + 3], states[i, k + 6 : k + 9]
                rows[i, k + 6 : k + 9] = 0.0
            else:
                achieved[i, 0], desired[i, 0] = states[i, k + 3], states[i, k + 4]
                rows[i, k + 4] = 0.0
        return achieved, desired, rows

    def is_success(self, states: np.ndarray) -> bool:
        return bool(np.all(self.goal_distances(states) < SUCCESS_DISTANCE))
