"""A thin pybullet (DIRECT) wrapper: the table, a mocap-driven floating gripper, boxes and switches.

The task decides *what* is in the scene; this module only knows how to build and read it. Latent
parameters are physical: a box's mass and lateral friction and a lever's mass and joint friction are
set with ``changeDynamics`` / a velocity motor, so they change what the solver computes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from envs.bullet import BulletClient, p
from envs.bullet import quiet_stdout as _quiet_stdout

BOX_HALF = 0.025  # cube half-size (m)
GRIPPER_MAX_OPEN = 0.04  # finger gap at full opening (m)
LEVER_LENGTH = 0.045  # switch arm length from the pivot (m)
LEVER_HEIGHT = 0.03  # height of the arm above the table (m)
ANGLE_LIMIT = 0.7  # lever angle range [-0.7, 0.7] (rad)
PALM_TO_GRIP = 0.028  # the palm's centre sits this far above the grip site (m)
FINGER_HALF_WIDTH = 0.006  # a finger's half thickness: joint position = gap / 2 + this
FINGER_FORCE = 60.0  # finger servo force (N): stiffer than the arm's 30 N, so closed fingers push rigidly
ACTION_SCALE = 0.05  # end-effector displacement per env step at |action| = 1 (m), as in Fetch
MASS_UNIT = 0.1  # kg per unit of the mass latent: a 5 cm cube of mass 4 weighs 0.4 kg


@dataclass(frozen=True)
class Physics:
    """The constants by which θ acts, per env version: what a push can do against a box's mass and
    friction, and a lever's. Everything else about the scene is the same in every version."""

    gripper_force: float = 30.0  # N: each gantry axis's servo bound
    gantry_masses: tuple[float, float, float] = (0.1, 0.1, 0.3)  # kg of the x, y, z carriages (x carries all)
    lever_mass_scale: float = 0.05  # kg of lever per unit of the mass latent (a 10-unit lever weighs 0.5 kg)
    switch_friction_torque: float = 0.15  # N·m of joint friction per unit of the friction latent
    switch_damping: float = 0.05  # joint damping per unit of the friction latent
    stiffness: float = (
        0.0  # N/m: > 0 drives the gantry as a spring toward the target (impedance), 0 as a velocity servo
    )
    damping: float = 0.0  # N·s/m of the impedance drive


#: v2's constants (and v0's, v1's): a 30 N velocity servo moves a box of any training mass at about the
#: commanded speed and turns a lever of any friction, so θ barely shows in a trajectory. v3's gantry is a
#: 400 N/m spring toward the commanded target (25 N at most) on light carriages: a push's force is its
#: command, so a box accelerates by what its friction leaves, per its mass, and a lever turns by what
#: its joint friction leaves (docs/experiments.md, 2026-12-21: "Push & Switch v3")
PHYSICS: dict[str, Physics] = {
    "v2": Physics(),
    "v3": Physics(gripper_force=25.0, gantry_masses=(0.05, 0.05, 0.1), stiffness=400.0, damping=10.0),
}


@dataclass
class BodyState:
    position: np.ndarray  # [3]
    velocity: np.ndarray  # [3]


class Simulation:
    """One pybullet world in DIRECT mode; ``substeps`` physics steps of ``timestep`` per env step."""

    def __init__(
        self,
        timestep: float = 1.0 / 240.0,
        substeps: int = 10,
        hard_stops: bool = True,
        physics: Physics = PHYSICS["v2"],
    ):
        with _quiet_stdout():
            self.client = BulletClient(connection_mode=p.DIRECT)
        # pybullet's joint limit is a soft constraint: a full-speed push carried a lever 0.1 rad past
        # its ±0.7 stop. With hard stops a lever past one is put back on it, at rest, every substep.
        self.hard_stops = hard_stops
        self.switches: list[int] = []
        self.timestep = timestep
        self.substeps = substeps
        self.physics = physics
        self.gripper = -1
        self._target = np.zeros(3)

    # ------------------------------------------------------------------ build
    def reset_world(self) -> None:
        """Empty the world (so contact caches from earlier episodes cannot leak) and lay the table."""
        c = self.client
        c.resetSimulation()
        self.switches = []
        c.setTimeStep(self.timestep)
        c.setGravity(0, 0, -9.81)
        c.setPhysicsEngineParameter(numSolverIterations=20, deterministicOverlappingPairs=1)
        plane = c.createCollisionShape(p.GEOM_PLANE)
        vis = c.createVisualShape(p.GEOM_BOX, halfExtents=[0.4, 0.4, 0.001], rgbaColor=[0.55, 0.45, 0.35, 1])
        self.table = c.createMultiBody(0, plane, vis, basePosition=[0, 0, 0])
        c.changeDynamics(self.table, -1, lateralFriction=1.0)

    def add_gripper(self, position: np.ndarray) -> int:
        """A palm with two fingers on an x-y-z gantry, like Fetch's mocap-driven end effector.

        The gantry keeps the palm upright; each axis is a velocity servo with a bounded force, so a
        heavy or high-friction box slows the gripper down instead of being moved kinematically.
        """
        c = self.client
        palm_half = [0.012, 0.03, 0.008]
        finger_half = [0.01, 0.006, 0.02]
        palm_col = c.createCollisionShape(p.GEOM_BOX, halfExtents=palm_half)
        palm_vis = c.createVisualShape(p.GEOM_BOX, halfExtents=palm_half, rgbaColor=[0.3, 0.3, 0.3, 1])
        f_col = c.createCollisionShape(p.GEOM_BOX, halfExtents=finger_half)
        f_vis = c.createVisualShape(p.GEOM_BOX, halfExtents=finger_half, rgbaColor=[0.2, 0.2, 0.2, 1])
        zero, ident = [0, 0, 0], [0, 0, 0, 1]
        self.gripper = c.createMultiBody(
            baseMass=0,
            basePosition=zero,
            linkMasses=[*self.physics.gantry_masses, 0.05, 0.05],
            linkCollisionShapeIndices=[-1, -1, palm_col, f_col, f_col],
            linkVisualShapeIndices=[-1, -1, palm_vis, f_vis, f_vis],
            linkPositions=[zero, zero, zero, [0, 0, -PALM_TO_GRIP], [0, 0, -PALM_TO_GRIP]],
            linkOrientations=[ident] * 5,
            linkInertialFramePositions=[zero] * 5,
            linkInertialFrameOrientations=[ident] * 5,
            linkParentIndices=[0, 1, 2, 3, 3],
            linkJointTypes=[p.JOINT_PRISMATIC] * 5,
            linkJointAxis=[[1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 1, 0], [0, -1, 0]],
        )
        for j in range(5):
            c.changeDynamics(
                self.gripper, j, lateralFriction=1.0, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0
            )
        start = np.asarray(position, float) + [0, 0, PALM_TO_GRIP]
        for j in range(3):
            c.resetJointState(self.gripper, j, start[j])
        for j in (3, 4):
            c.resetJointState(self.gripper, j, GRIPPER_MAX_OPEN / 2 + FINGER_HALF_WIDTH)
        self._target = np.asarray(position, float)
        self._lifted = self.physics.gantry_masses[2] + 0.1  # kg on the z axis: its carriage and the fingers
        self.set_fingers(GRIPPER_MAX_OPEN)
        self.move_gripper(self._target)
        return self.gripper

    def add_box(self, position: np.ndarray, rgba: list[float], mass: float, friction: float) -> int:
        c = self.client
        col = c.createCollisionShape(p.GEOM_BOX, halfExtents=[BOX_HALF] * 3)
        vis = c.createVisualShape(p.GEOM_BOX, halfExtents=[BOX_HALF] * 3, rgbaColor=rgba)
        body = c.createMultiBody(MASS_UNIT * mass, col, vis, basePosition=[position[0], position[1], BOX_HALF])
        c.changeDynamics(
            body,
            -1,
            mass=MASS_UNIT * mass,
            lateralFriction=friction,
            spinningFriction=0.001,
            rollingFriction=0.0,
            linearDamping=0.0,
            angularDamping=0.0,
        )
        return body

    def add_switch(self, position: np.ndarray, rgba: list[float], mass: float, friction: float) -> int:
        """A fixed cylindrical post with a lever arm on a vertical revolute joint (angle in ±0.7 rad).

        The arm turns in the table plane, so gravity exerts no torque on it: only the gripper (or a
        box) pushing the arm, the joint friction and the damping decide how far it turns.
        """
        c = self.client
        post_col = c.createCollisionShape(p.GEOM_CYLINDER, radius=0.012, height=2 * LEVER_HEIGHT)
        post_vis = c.createVisualShape(p.GEOM_CYLINDER, radius=0.012, length=2 * LEVER_HEIGHT, rgbaColor=rgba)
        arm_half = [LEVER_LENGTH / 2, 0.006, 0.01]
        arm_col = c.createCollisionShape(
            p.GEOM_BOX, halfExtents=arm_half, collisionFramePosition=[LEVER_LENGTH / 2, 0, 0]
        )
        arm_vis = c.createVisualShape(
            p.GEOM_BOX, halfExtents=arm_half, visualFramePosition=[LEVER_LENGTH / 2, 0, 0], rgbaColor=rgba
        )
        body = c.createMultiBody(
            baseMass=0,
            baseCollisionShapeIndex=post_col,
            baseVisualShapeIndex=post_vis,
            basePosition=[position[0], position[1], LEVER_HEIGHT],
            linkMasses=[self.physics.lever_mass_scale * mass],
            linkCollisionShapeIndices=[arm_col],
            linkVisualShapeIndices=[arm_vis],
            linkPositions=[[0, 0, 0]],
            linkOrientations=[[0, 0, 0, 1]],
            linkInertialFramePositions=[[LEVER_LENGTH / 2, 0, 0]],
            linkInertialFrameOrientations=[[0, 0, 0, 1]],
            linkParentIndices=[0],
            linkJointTypes=[p.JOINT_REVOLUTE],
            linkJointAxis=[[0, 0, 1]],
        )
        c.changeDynamics(
            body,
            0,
            mass=self.physics.lever_mass_scale * mass,
            jointLowerLimit=-ANGLE_LIMIT,
            jointUpperLimit=ANGLE_LIMIT,
            jointDamping=self.physics.switch_damping * friction,
            lateralFriction=0.5,
            linearDamping=0.0,
            angularDamping=0.0,
        )
        # joint friction: a velocity motor holding zero speed with a bounded torque
        c.setJointMotorControl2(
            body, 0, p.VELOCITY_CONTROL, targetVelocity=0.0, force=self.physics.switch_friction_torque * friction
        )
        self.switches.append(body)
        return body

    # ---------------------------------------------------------------- control
    def move_gripper(self, target: np.ndarray) -> None:
        """Servo the grip site toward ``target`` over one env step with a bounded force per axis."""
        self._target = np.asarray(target, float)
        if self.physics.stiffness > 0:  # the force is set every substep (step)
            self.client.setJointMotorControlArray(self.gripper, [0, 1, 2], p.VELOCITY_CONTROL, forces=[0.0] * 3)
            return
        pos = np.asarray([s[0] for s in self.client.getJointStates(self.gripper, [0, 1, 2])])
        vel = (self._target + [0, 0, PALM_TO_GRIP] - pos) / (self.timestep * self.substeps)
        # the commanded speed is the speed limit: a lagging gripper catches up no faster than it
        # was told to move, so a heavy box is never flung ahead by a catch-up spurt
        limit = ACTION_SCALE / (self.timestep * self.substeps)
        vel = np.clip(vel, -limit, limit)
        self.client.setJointMotorControlArray(
            self.gripper,
            [0, 1, 2],
            p.VELOCITY_CONTROL,
            targetVelocities=vel.tolist(),
            forces=[self.physics.gripper_force] * 3,
        )

    def set_fingers(self, opening: float) -> None:
        half = float(np.clip(opening, 0.0, GRIPPER_MAX_OPEN)) / 2 + FINGER_HALF_WIDTH
        self.client.setJointMotorControlArray(
            self.gripper, [3, 4], p.POSITION_CONTROL, targetPositions=[half, half], forces=[FINGER_FORCE, FINGER_FORCE]
        )

    # -------------------------------------------------------------- snapshots
    def save(self) -> tuple[int, np.ndarray]:
        """The physics state and the servo target, to come back to with :meth:`restore`."""
        return self.client.saveState(), self._target.copy()

    def restore(self, saved: tuple[int, np.ndarray]) -> None:
        self.client.restoreState(saved[0])
        self._target = saved[1].copy()

    def forget(self, saved: tuple[int, np.ndarray]) -> None:
        """Free a state kept by :meth:`save`."""
        self.client.removeState(saved[0])

    def step(self) -> list[tuple[int, int]]:
        """Advance one env step; return the body pairs that touched during any of its substeps."""
        c = self.client
        touched: set[tuple[int, int]] = set()
        for _ in range(self.substeps):
            if self.physics.stiffness > 0:
                self._drive()
            c.stepSimulation()
            if self.hard_stops:
                self._hold_levers_at_stops()
            for pt in c.getContactPoints():
                a, b = pt[1], pt[2]
                touched.add((a, b) if a < b else (b, a))
        return sorted(touched)

    def _drive(self) -> None:
        """The impedance drive: per axis F = k (target − x) − d ẋ, bounded, plus the carried weight on z; the
        box in front of the gripper is accelerated by what is left after its friction, per its mass."""
        ph = self.physics
        js = self.client.getJointStates(self.gripper, [0, 1, 2])
        x, v = np.array([j[0] for j in js]), np.array([j[1] for j in js])
        f = ph.stiffness * (self._target + [0, 0, PALM_TO_GRIP] - x) - ph.damping * v
        f = np.clip(f, -ph.gripper_force, ph.gripper_force)
        f[2] += self._lifted * 9.81
        self.client.setJointMotorControlArray(self.gripper, [0, 1, 2], p.TORQUE_CONTROL, forces=f.tolist())

    def _hold_levers_at_stops(self) -> None:
        for body in self.switches:
            angle = self.client.getJointState(body, 0)[0]
            if abs(angle) > ANGLE_LIMIT:
                self.client.resetJointState(body, 0, float(np.sign(angle)) * ANGLE_LIMIT, 0.0)

    # ------------------------------------------------------------------- read
    def base_state(self, body: int) -> BodyState:
        pos, _ = self.client.getBasePositionAndOrientation(body)
        lin, _ = self.client.getBaseVelocity(body)
        return BodyState(np.asarray(pos), np.asarray(lin))

    def gripper_state(self) -> tuple[np.ndarray, np.ndarray, float]:
        """Grip-site position, velocity and finger opening."""
        js = self.client.getJointStates(self.gripper, [0, 1, 2, 3, 4])
        pos = np.asarray([j[0] for j in js[:3]]) - [0, 0, PALM_TO_GRIP]
        vel = np.asarray([j[1] for j in js[:3]])
        opening = js[3][0] + js[4][0] - 2 * FINGER_HALF_WIDTH
        return pos, vel, float(opening)

    def lever_angle(self, body: int) -> float:
        return float(self.client.getJointState(body, 0)[0])

    def set_lever_angle(self, body: int, angle: float) -> None:
        self.client.resetJointState(body, 0, angle, 0.0)

    def place_gripper(self, position: np.ndarray, opening: float) -> None:
        """Put the grip site at ``position`` at rest with the fingers ``opening`` apart (probes, tests)."""
        start = np.asarray(position, float) + [0, 0, PALM_TO_GRIP]
        for j in range(3):
            self.client.resetJointState(self.gripper, j, start[j], 0.0)
        half = float(np.clip(opening, 0.0, GRIPPER_MAX_OPEN)) / 2 + FINGER_HALF_WIDTH
        for j in (3, 4):
            self.client.resetJointState(self.gripper, j, half, 0.0)
        self._target = np.asarray(position, float)

    def render(self, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
        """TinyRenderer RGB image [H, W, 3] uint8 and body-id segmentation [H, W] (-1 background)."""
        c = self.client
        view = c.computeViewMatrix(
            cameraEyePosition=[0.0, -0.42, 0.62], cameraTargetPosition=[0, -0.02, 0], cameraUpVector=[0, 0, 1]
        )
        proj = c.computeProjectionMatrixFOV(fov=55, aspect=width / height, nearVal=0.05, farVal=2.0)
        _, _, rgba, _, seg = c.getCameraImage(width, height, view, proj, renderer=p.ER_TINY_RENDERER)
        rgb = np.asarray(rgba, np.uint8).reshape(height, width, 4)[..., :3].copy()
        seg = np.asarray(seg, np.int64).reshape(height, width)
        body = np.where(seg >= 0, seg & ((1 << 24) - 1), -1)
        return rgb, body

    def close(self) -> None:
        try:
            self.client.disconnect()
        except p.error:
            pass
