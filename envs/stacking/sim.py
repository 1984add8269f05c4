"""A thin pybullet (DIRECT) wrapper for Stacking: a table, cubes, and a pick-and-place gripper primitive.

The gripper is a force-limited grasp: a fixed constraint between the picked block and a target
that the primitive moves (lift, carry, lower), with at most ``GRIP_FORCE`` newtons. A block's mass
therefore acts through the physics the way D.2.2 describes: a heavier block accelerates upward
more slowly ((F − m·g) / m), lags further behind the carried target and lands further from where it
was to go; air drag (a force −c·v, the same for every block) slows a light block's fall more than a
heavy one's, so a heavy block falls faster. The primitive's phases have fixed durations, as a robot
that does not know the mass would run them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from envs.bullet import BulletClient, p, quiet_stdout

BLOCK_HALF = 0.025  # cube half-size (m)
WORKSPACE = 0.2  # the table plane's reachable square is [-0.2, 0.2]² m; actions in [-1, 1] scale to it
MASS_UNIT = 0.1  # kg per unit of the mass latent: a mass-2 block weighs 0.2 kg
GRIP_FORCE = 4.5  # N the grasp can exert: lifts the heaviest test block (0.3 kg, 2.9 N) at 5 m/s²
DRAG = 0.5  # N·s/m of air drag on every block: terminal speed m·g / c, 1 m/s at 0.05 kg, 6 m/s at 0.3 kg
CARRY_Z = 0.26  # height the grasp carries a block at: above a stack of four
DROP_GAP = 0.015  # a block is released this far above what it is placed on
PICK_TOLERANCE = 0.006  # a pick point this far outside a block's footprint still grasps it (m)
TIMESTEP = 1.0 / 240.0
#: physics steps of each phase of one pick-and-place: lift, carry, lower, settle after release
PHASES = {"lift": 48, "carry": 60, "lower": 20, "settle": 90}
TABLE_RGBA = (0.55, 0.45, 0.35, 1.0)


@dataclass
class Primitive:
    """What one pick-and-place did: the block grasped (-1 for none) and its height through the lift."""

    picked: int
    lift_heights: np.ndarray  # the grasped block's height at each lift step (empty when none)


class Simulation:
    """One pybullet world: blocks on a table, moved only by :meth:`pick_and_place`."""

    def __init__(self, solver_iterations: int = 20):
        with quiet_stdout():
            self.client = BulletClient(connection_mode=p.DIRECT)
        self.solver_iterations = solver_iterations
        self.blocks: list[int] = []

    # ------------------------------------------------------------------ build
    def reset_world(self) -> None:
        c = self.client
        c.resetSimulation()
        self.blocks = []
        c.setTimeStep(TIMESTEP)
        c.setGravity(0, 0, -9.81)
        c.setPhysicsEngineParameter(numSolverIterations=self.solver_iterations, deterministicOverlappingPairs=1)
        plane = c.createCollisionShape(p.GEOM_PLANE)
        vis = c.createVisualShape(p.GEOM_BOX, halfExtents=[0.3, 0.3, 0.001], rgbaColor=list(TABLE_RGBA))
        self.table = c.createMultiBody(0, plane, vis, basePosition=[0, 0, 0])
        c.changeDynamics(self.table, -1, lateralFriction=0.8)

    def add_block(self, position: np.ndarray, yaw: float, rgba: tuple[float, ...], mass: float) -> int:
        c = self.client
        col = c.createCollisionShape(p.GEOM_BOX, halfExtents=[BLOCK_HALF] * 3)
        vis = c.createVisualShape(p.GEOM_BOX, halfExtents=[BLOCK_HALF] * 3, rgbaColor=list(rgba))
        orn = c.getQuaternionFromEuler([0, 0, yaw])
        body = c.createMultiBody(MASS_UNIT * mass, col, vis, basePosition=list(position), baseOrientation=orn)
        c.changeDynamics(
            body, -1, lateralFriction=0.8, spinningFriction=0.001, restitution=0.0, linearDamping=0, angularDamping=0
        )
        self.blocks.append(body)
        return body

    # ---------------------------------------------------------------- control
    def pick_and_place(self, pick: np.ndarray, place: np.ndarray) -> Primitive:
        """Grasp the topmost block under ``pick`` (x, y in m), carry it to above ``place``, lower, release, settle.

        A pick on empty table grasps nothing and runs no physics, so nothing changes.
        """
        i = self.block_under(pick)
        if i < 0:
            return Primitive(-1, np.zeros(0))
        c = self.client
        body = self.blocks[i]
        start, orn = c.getBasePositionAndOrientation(body)
        start = np.asarray(start)
        cid = c.createConstraint(
            body, -1, -1, -1, p.JOINT_FIXED, [0, 0, 0], [0, 0, 0], start.tolist(), [0, 0, 0, 1], orn
        )
        heights = []

        def servo(target: np.ndarray) -> None:
            c.changeConstraint(
                cid, jointChildPivot=target.tolist(), jointChildFrameOrientation=orn, maxForce=GRIP_FORCE
            )

        carry = np.array([start[0], start[1], CARRY_Z])
        for k in range(1, PHASES["lift"] + 1):
            servo(start + (carry - start) * k / PHASES["lift"])
            self._step(body)
            heights.append(c.getBasePositionAndOrientation(body)[0][2])
        above = np.array([place[0], place[1], CARRY_Z])
        for k in range(1, PHASES["carry"] + 1):
            servo(carry + (above - carry) * k / PHASES["carry"])
            self._step(body)
        # the landing height: the top of whatever lies under the place point (the block itself excluded)
        below = self.top_under(place, exclude=i)
        down = np.array([place[0], place[1], below + BLOCK_HALF + DROP_GAP])
        for k in range(1, PHASES["lower"] + 1):
            servo(above + (down - above) * k / PHASES["lower"])
            self._step(body)
        c.removeConstraint(cid)
        for _ in range(PHASES["settle"]):
            self._step(body)
        return Primitive(i, np.asarray(heights))

    def _step(self, moving: int | None = None) -> None:
        """One physics step, with air drag (a force against the velocity, the same for every block) on the
        block the primitive moves: lifted, carried, released and falling. Blocks it knocks over fall a few
        centimetres, where drag is negligible, and querying every block each step doubled the step's cost."""
        c = self.client
        if moving is not None:
            v = np.asarray(c.getBaseVelocity(moving)[0])
            if v @ v > 1e-8:
                pos = c.getBasePositionAndOrientation(moving)[0]
                c.applyExternalForce(moving, -1, (-DRAG * v).tolist(), pos, p.WORLD_FRAME)
        c.stepSimulation()

    # ------------------------------------------------------------------- read
    def poses(self) -> tuple[np.ndarray, np.ndarray]:
        """Every block's position [N, 3] and orientation quaternion [N, 4] (x, y, z, w; w ≥ 0)."""
        pos, orn = [], []
        for b in self.blocks:
            x, q = self.client.getBasePositionAndOrientation(b)
            q = np.asarray(q)
            pos.append(x)
            orn.append(-q if q[3] < 0 else q)  # q and -q are one rotation: keep one of them
        return np.asarray(pos).reshape(-1, 3), np.asarray(orn).reshape(-1, 4)

    def set_poses(self, positions: np.ndarray, orientations: np.ndarray) -> None:
        for b, x, q in zip(self.blocks, positions, orientations):
            self.client.resetBasePositionAndOrientation(b, list(x), list(q))
            self.client.resetBaseVelocity(b, [0, 0, 0], [0, 0, 0])

    def block_under(self, point: np.ndarray) -> int:
        """The index of the topmost block whose footprint holds ``point`` (x, y), or -1."""
        pos, orn = self.poses()
        best, best_z = -1, -np.inf
        for i, (x, q) in enumerate(zip(pos, orn)):
            if self._inside(point, x, q, BLOCK_HALF + PICK_TOLERANCE) and x[2] > best_z:
                best, best_z = i, x[2]
        return best

    def top_under(self, point: np.ndarray, exclude: int = -1) -> float:
        """The height of the highest surface under ``point``: the table (0) or a block's top face."""
        pos, orn = self.poses()
        top = 0.0
        for i, (x, q) in enumerate(zip(pos, orn)):
            if i != exclude and self._inside(point, x, q, BLOCK_HALF):
                top = max(top, x[2] + BLOCK_HALF)
        return top

    def _inside(self, point: np.ndarray, centre: np.ndarray, q: np.ndarray, half: float) -> bool:
        """Whether ``point`` lies in the square of half-size ``half`` around ``centre``, turned by the block's yaw."""
        yaw = self.client.getEulerFromQuaternion(q.tolist())[2]
        d = np.asarray(point[:2], float) - centre[:2]
        cs, sn = np.cos(yaw), np.sin(yaw)
        local = np.array([cs * d[0] + sn * d[1], -sn * d[0] + cs * d[1]])
        return bool(np.all(np.abs(local) <= half))

    def contacts(self) -> list[tuple[int, int]]:
        """Block pairs in contact now, as indices (i < j)."""
        index = {b: i for i, b in enumerate(self.blocks)}
        out = set()
        for pt in self.client.getContactPoints():
            a, b = index.get(pt[1]), index.get(pt[2])
            if a is not None and b is not None and a != b:
                out.add((min(a, b), max(a, b)))
        return sorted(out)

    # -------------------------------------------------------------- snapshots
    def save(self) -> int:
        return self.client.saveState()

    def restore(self, saved: int) -> None:
        self.client.restoreState(saved)

    def forget(self, saved: int) -> None:
        self.client.removeState(saved)

    # ----------------------------------------------------------------- render
    def render(self, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
        """An oblique RGB image [H, W, 3] uint8 (so heights show) and its block-index mask [H, W] (-1: none)."""
        c = self.client
        view = c.computeViewMatrix(
            cameraEyePosition=[0.0, -0.36, 0.42], cameraTargetPosition=[0, 0.02, 0.02], cameraUpVector=[0, 0, 1]
        )
        proj = c.computeProjectionMatrixFOV(fov=50, aspect=width / height, nearVal=0.05, farVal=2.0)
        _, _, rgba, _, seg = c.getCameraImage(width, height, view, proj, renderer=p.ER_TINY_RENDERER)
        rgb = np.asarray(rgba, np.uint8).reshape(height, width, 4)[..., :3].copy()
        seg = np.asarray(seg, np.int64).reshape(height, width)
        body = np.where(seg >= 0, seg & ((1 << 24) - 1), -1)
        lut = np.full(max(self.blocks + [self.table]) + 2, -1, np.int16)
        lut[self.blocks] = np.arange(len(self.blocks))
        return rgb, np.where(body >= 0, lut[np.clip(body, 0, len(lut) - 1)], -1).astype(np.int16)

    def close(self) -> None:
        try:
            self.client.disconnect()
        except p.error:
            pass
