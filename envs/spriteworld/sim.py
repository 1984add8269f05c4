"""The Spriteworld arena: pymunk physics in the unit square and an OpenCV renderer with instance masks.

Objects never rotate (infinite moment), so a sprite's pose is its position alone. The floor is
"overdamped": an object moves only while something pushes it and stops at the end of every step, so
position and the last step's displacement are the whole physical state (no hidden momentum).
"""

from __future__ import annotations

import cv2
import numpy as np
import pymunk

SIZE = 0.05  # a sprite's characteristic size: circle radius; box and triangle are scaled to match
AGENT_HALF = 0.03  # the agent's collision square (half side); it is drawn as a cross within it
STEP = 0.05  # agent displacement per action
SUBSTEPS = 5
DT = 0.02  # seconds per substep, so one action takes 0.1 s at speed STEP / 0.1
AGENT_SPEED = STEP / (SUBSTEPS * DT)
AGENT_MASS, OBJECT_MASS = 50.0, 1.0
#: the agent's four moves, in the order of the action index (up = +y)
DIRECTIONS = np.array([(0.0, 1.0), (0.0, -1.0), (-1.0, 0.0), (1.0, 0.0)])

#: shape name → polygon vertices around the centre (None: a circle of radius SIZE)
SHAPE_VERTICES: dict[str, np.ndarray | None] = {
    "circle": None,
    "box": np.array([(-1, -1), (1, -1), (1, 1), (-1, 1)], float) * SIZE * 0.9,
    "triangle": np.array([(np.cos(a), np.sin(a)) for a in np.pi / 2 + np.arange(3) * 2 * np.pi / 3], float)
    * SIZE
    * 1.25,
}
#: radius of each shape's bounding circle, for planning and sampling clearances
BOUNDING = {name: SIZE if v is None else float(np.linalg.norm(v, axis=1).max()) for name, v in SHAPE_VERTICES.items()}
AGENT_BOUNDING = AGENT_HALF * np.sqrt(2.0)
_SQUARE = np.array([(-1, -1), (1, -1), (1, 1), (-1, 1)], float)


class Arena:
    """The unit square with walls, sprites (pushable or sensors) and the agent, stepped by pymunk."""

    def __init__(self) -> None:
        self.space: pymunk.Space | None = None
        self.bodies: list[pymunk.Body] = []
        self.shapes: list[pymunk.Shape] = []
        self.agent: pymunk.Body | None = None
        self.agent_shape: pymunk.Shape | None = None
        self.pushable = False
        self.names: list[str] = []

    def reset(self, positions: np.ndarray, shapes: list[str], agent: np.ndarray, pushable: bool) -> None:
        """A fresh world: walls, one body per sprite, the agent. Sensors let the agent pass over sprites."""
        self.names = list(shapes)
        space = pymunk.Space()
        space.iterations = 10
        space.collision_slop = 0.0005  # the default (0.1) is a tenth of the arena
        walls = [((0, 0), (1, 0)), ((1, 0), (1, 1)), ((1, 1), (0, 1)), ((0, 1), (0, 0))]
        for a, b in walls:
            w = pymunk.Segment(space.static_body, a, b, 0.0)
            w.friction, w.elasticity = 0.0, 0.0
            space.add(w)
        self.bodies, self.shapes, self.pushable = [], [], pushable
        for pos, name in zip(positions, shapes):
            body = pymunk.Body(OBJECT_MASS, float("inf"))
            body.position = float(pos[0]), float(pos[1])
            verts = SHAPE_VERTICES[name]
            shape = pymunk.Circle(body, SIZE) if verts is None else pymunk.Poly(body, [tuple(v) for v in verts])
            shape.friction, shape.elasticity, shape.sensor = 0.0, 0.0, not pushable
            space.add(body, shape)
            self.bodies.append(body)
            self.shapes.append(shape)
        self.agent = pymunk.Body(AGENT_MASS, float("inf"))
        self.agent.position = float(agent[0]), float(agent[1])
        self.agent_shape = pymunk.Poly(self.agent, [tuple(v) for v in _SQUARE * AGENT_HALF])
        self.agent_shape.friction, self.agent_shape.elasticity = 0.0, 0.0
        space.add(self.agent, self.agent_shape)
        self.space = space
        self._index = {shape: i for i, shape in enumerate(self.shapes)}

    def step(self, direction: int) -> None:
        """Drive the agent one move; whatever it pushes moves with it, then everything comes to rest.

        Each move starts from a fresh space built from the positions, so pymunk's contact cache (the
        warm-started impulses of the last move) carries nothing over: the positions are the whole state,
        as the floor is meant to make them, and :meth:`restore` of a snapshot steps as the original did
        (with the cache kept, a push re-stepped from the same positions differed by up to 1.3 mm)."""
        self.restore(self.save())
        v = DIRECTIONS[direction] * AGENT_SPEED
        vel = (float(v[0]), float(v[1]))
        space, agent = self.space, self.agent
        for _ in range(SUBSTEPS):
            agent.velocity = vel
            space.step(DT)
        agent.velocity = (0.0, 0.0)
        if self.pushable:
            for b in self.bodies:
                b.velocity = (0.0, 0.0)

    def save(self) -> tuple[np.ndarray, np.ndarray]:
        """The arena's whole state: the sprites' and the agent's positions (everything is at rest)."""
        return self.positions(), self.agent_position()

    def restore(self, saved: tuple[np.ndarray, np.ndarray]) -> None:
        self.reset(saved[0], self.names, saved[1], self.pushable)

    def positions(self) -> np.ndarray:
        return np.array([tuple(b.position) for b in self.bodies], np.float64).reshape(-1, 2)

    def agent_position(self) -> np.ndarray:
        return np.array(tuple(self.agent.position), np.float64)

    def agent_contacts(self) -> np.ndarray:
        """[M] bool: the agent's square overlaps sprite i."""
        out = np.zeros(len(self.shapes), bool)
        index = self._index
        for hit in self.space.shape_query(self.agent_shape):
            i = index.get(hit.shape)
            if i is not None:
                out[i] = True
        return out

    def object_contacts(self, candidates: np.ndarray) -> np.ndarray:
        """[M, M] bool: sprites i and j touch (queried only for sprites ``candidates`` [M] says may touch)."""
        M = len(self.shapes)
        out = np.zeros((M, M), bool)
        index = self._index
        for i in np.flatnonzero(candidates):
            for hit in self.space.shape_query(self.shapes[i]):
                j = index.get(hit.shape)
                if j is not None and j != i:
                    out[i, j] = out[j, i] = True
        return out


class Renderer:
    """Anti-aliased filled sprites on black, and each sprite's instance mask drawn in the same pass.

    Coordinates are drawn with 4 bits of sub-pixel precision (``shift``), so sprites move smoothly.
    """

    SHIFT = 4

    def __init__(self, size: int, shapes: list[str], colours: np.ndarray):
        self.size = size
        self.scale = size * (1 << self.SHIFT)
        self.shapes = shapes
        self.colours = [tuple(int(c) for c in col) for col in colours]  # RGB 0-255
        self.radius = round(SIZE * self.scale)
        # polygon offsets in image units (y flipped: row 0 is the top of the arena)
        flip = np.array([1.0, -1.0])
        self.offsets = [None if SHAPE_VERTICES[s] is None else SHAPE_VERTICES[s] * flip * self.scale for s in shapes]
        arm = AGENT_HALF * self.scale
        thick = max(AGENT_HALF * 0.35 * self.scale, 0.75 * (1 << self.SHIFT))
        self.cross = [
            np.array([(-arm, -thick), (arm, -thick), (arm, thick), (-arm, thick)]),
            np.array([(-thick, -arm), (thick, -arm), (thick, arm), (-thick, arm)]),
        ]
        self.image = np.zeros((size, size, 3), np.uint8)
        self.mask = np.full((size, size), -1, np.int16)

    def _to_image(self, pos: np.ndarray) -> np.ndarray:
        return np.stack([pos[..., 0], 1.0 - pos[..., 1]], -1) * self.scale

    def render(
        self, positions: np.ndarray, agent: np.ndarray, goal: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """RGB image [H, W, 3] uint8 and masks [H, W] int16 (sprite index, -2 agent, -1 background)."""
        img, mask = self.image, self.mask
        img.fill(0)
        mask.fill(-1)
        sh, aa = self.SHIFT, cv2.LINE_AA
        if goal is not None:  # a grey outline the size of a sprite; background in the masks
            g = self._to_image(goal)
            r = SIZE * self.scale
            p0 = (int(g[0] - r), int(g[1] - r))
            p1 = (int(g[0] + r), int(g[1] + r))
            cv2.rectangle(img, p0, p1, (110, 110, 110), max(1, self.size // 64), aa, sh)
        centres = self._to_image(positions)
        for i, (c, off) in enumerate(zip(centres, self.offsets)):
            colour = self.colours[i]
            if off is None:
                centre = (int(c[0]), int(c[1]))
                cv2.circle(img, centre, self.radius, colour, -1, aa, sh)
                cv2.circle(mask, centre, self.radius, i, -1, cv2.LINE_8, sh)
            else:
                pts = [(c + off).astype(np.int32)]
                cv2.fillPoly(img, pts, colour, aa, sh)
                cv2.fillPoly(mask, pts, i, cv2.LINE_8, sh)
        a = self._to_image(agent)
        pts = [(a + arm).astype(np.int32) for arm in self.cross]
        cv2.fillPoly(img, pts, (255, 255, 255), aa, sh)
        cv2.fillPoly(mask, pts, -2, cv2.LINE_8, sh)
        return img.copy(), mask.copy()
