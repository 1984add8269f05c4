"""A scripted expert for Push & Switch, read off the symbolic state: for data collection and tests.

It solves one object at a time and keeps no memory: every decision is read off the current state,
so it recovers from slips and overshoot by approaching again.

* Boxes: push the nearest unfinished box whose goal is free, detouring around objects on the way.
  On a crowded table a goal may lie on another box's start; when every open goal is taken, the first
  box is parked beside the other's goal until that one has moved in.
* Switches: put the fingers against the side of the lever arm and push it tangentially by a
  fraction of the angle error, so that the arm, which coasts once it leaves the fingers, stops short.

Where the gripper is a spring toward its target (v3's impedance drive, :class:`Drive`), the force
of a push is the command's offset times the stiffness, so the expert, which is privileged, reads
each object's θ and commands the offset whose force moves that object as it wants it to move.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from envs.push_switch.sim import ACTION_SCALE, BOX_HALF, LEVER_LENGTH, MASS_UNIT, Physics
from envs.push_switch.task import COLOURS, SHAPES, SUCCESS_DISTANCE

K = len(COLOURS) + len(SHAPES)  # first non-categorical column of an object row
CLOSED = -1.0  # finger command: keep the fingers closed
FINGER_HALF = np.array([0.01, 0.012])  # half extents in x, y of the closed finger pair (m)
STEP_DT = 10 / 240  # seconds per env step
GRAVITY = 9.81

TRAVEL_Z = 0.085  # fingertips 2.5 cm above the posts (6 cm), the highest things on the table
PUSH_Z = 0.035  # fingers cover a box's side from 1.5 cm up; the palm (2 cm above the grip) clears its top
LEVER_Z = 0.042  # fingers cover the lever arm (2–4 cm high); the palm clears the post top (6 cm)
LOW = 0.012  # the gripper counts as down when within this of its working height
DESCEND_RADIUS = 0.008  # go down only once this close (xy) to the point above the target
SETTLED = 0.1  # … and moving slower than this (m/s)
ARRIVE_GAIN = 0.7  # fraction of the distance to a travel point covered per step

DONE_FRACTION = 0.6  # an object counts as done at this fraction of the success tolerance
OCCUPIED = 0.09  # another box this close to a goal takes it; parking moves a box a bit further
PARK = 0.11  # how far beside the other box's goal a box waits in the swap
CLEARANCE = 0.065  # a pushed box passes other boxes' centres no closer than this
SWITCH_CLEARANCE = 0.08  # … and a switch's pivot (the arm reaches 4.5 cm, mostly toward +x)
DETOUR = 0.085  # a detour's waypoint lies this far beside the obstacle, off the path
TABLE_EDGE = 0.27  # parking points stay this close to the table centre

APPROACH_GAP = 0.012  # the pusher waits this far behind a box before pushing
ALIGN = 0.012  # how far off the push line the pusher may be while pushing
MU_MIN = 0.3  # a lower bound on box friction, for the speed at which a released box still stops in time
STOP_SLACK = 0.012  # aim to stop the box this far short of its goal: pushes resume, overshoot does not
MIN_PUSH, MAX_PUSH = 0.003, 0.03  # pusher displacement per step while pushing (m)
PUSH_ACCEL = 0.008  # how much faster (m per step) the pusher may move than the box already does
LATERAL_GAIN = 0.5  # fraction of the lateral error corrected per push step

LEVER_HALF_THICKNESS = 0.006
LEVER_CONTACT = 0.75 * LEVER_LENGTH  # where on the arm the fingers push
LEVER_GAP = 0.004  # the fingers wait this far from the arm before pushing
LEVER_GAIN = 0.5  # fraction of the angle error pushed per step: the arm coasts the rest of the way
MIN_TURN, MAX_TURN = 0.0015, 0.01  # fingertip displacement per step while turning (m)


PUSH_RESPONSE = 0.5  # share of a speed error the impedance expert's push force corrects per step


@dataclass
class Drive:
    """What the impedance expert knows: the drive's constants and every object's θ (mass, friction)."""

    physics: Physics
    latents: np.ndarray  # [M, 2]

    def push_force(self, i: int, speed: float, wanted: float) -> float:
        """The force (N) that keeps box ``i`` sliding and brings its ``speed`` toward ``wanted`` (m/s)."""
        mass, friction = MASS_UNIT * self.latents[i, 0], self.latents[i, 1]
        carried = mass + sum(self.physics.gantry_masses) + 0.1  # the box, the carriages and the fingers
        accel = PUSH_RESPONSE * (wanted - speed) / STEP_DT
        force = friction * mass * GRAVITY * (wanted > 0) + carried * accel
        return float(np.clip(force, 0.0, self.physics.gripper_force))

    def offset(self, force: float, speed: float) -> float:
        """How far ahead of the grip site a target pulls with ``force`` against the drive's damping at ``speed``."""
        ph = self.physics
        return (force + ph.damping * speed) / ph.stiffness + speed * STEP_DT / 2

    def lever_force(self, i: int, contact_at: float) -> float:
        """The push (N) at ``contact_at`` from the pivot that overcomes lever ``i``'s joint friction."""
        torque = self.physics.switch_friction_torque * self.latents[i, 1]
        return float(min(1.5 * torque / max(contact_at, LEVER_HALF_THICKNESS), self.physics.gripper_force))


def _toward(grip: np.ndarray, target: np.ndarray, gain: float = 1.0) -> np.ndarray:
    return np.clip(gain * (target - grip) / ACTION_SCALE, -1.0, 1.0)


def _pusher_reach(u: np.ndarray) -> float:
    """How far the closed fingers' edge sticks out of the grip site in direction ``u`` (xy)."""
    return float(FINGER_HALF @ np.abs(u))


def _box_reach(u: np.ndarray) -> float:
    """Grip site to box centre, along ``u``, when the fingers touch an axis-aligned box."""
    return float(np.min((BOX_HALF + FINGER_HALF) / np.maximum(np.abs(u), 1e-6)))


def _push_start(pos: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Where the grip site waits, at push height, to push the box at ``pos`` along ``u``."""
    return np.array([*(pos - u * (_box_reach(u) + APPROACH_GAP)), PUSH_Z])


def _lever_contact(pivot: np.ndarray, radial: np.ndarray, tangent: np.ndarray, contact_at: float) -> np.ndarray:
    """The grip site (xy) with the fingers against the arm ``contact_at`` from the pivot, pushing along ``tangent``."""
    standoff = LEVER_HALF_THICKNESS + _pusher_reach(tangent)  # arm centreline to grip site at contact
    return pivot + contact_at * radial - tangent * standoff


def _approach(grip: np.ndarray, velocity: np.ndarray, pre: np.ndarray) -> np.ndarray:
    """Up, over, down: reach ``pre`` without sweeping through objects.

    The gripper's servo lags its target after a fast move, so it closes in on a point in steps that
    shrink geometrically and goes down only once it has settled above it.
    """
    if np.linalg.norm(grip[:2] - pre[:2]) > DESCEND_RADIUS or np.linalg.norm(velocity[:2]) > SETTLED:
        if grip[2] < TRAVEL_Z - 0.02:
            return _toward(grip, np.array([grip[0], grip[1], TRAVEL_Z]))
        return _toward(grip, np.array([pre[0], pre[1], TRAVEL_Z]), ARRIVE_GAIN)
    return _toward(grip, pre, ARRIVE_GAIN)


def _segment_distance(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> tuple[float, float]:
    """Distance of ``p`` from the segment a→b and where along it (0..1) the closest point lies."""
    ab = b - a
    s = float(np.clip((p - a) @ ab / max(float(ab @ ab), 1e-9), 0.0, 1.0))
    return float(np.linalg.norm(a + s * ab - p)), s


def _obstacles(objects: np.ndarray, cls: np.ndarray, skip: int) -> list[tuple[np.ndarray, float]]:
    """Every other object as a (centre, clearance) disc that a pushed box must keep out of."""
    out = []
    for j, (row, c) in enumerate(zip(objects, cls, strict=True)):
        if j != skip:
            out.append((row[K : K + 2], CLEARANCE if c == 0 else SWITCH_CLEARANCE))
    return out


def _waypoint(pos: np.ndarray, goal: np.ndarray, obstacles: list[tuple[np.ndarray, float]]) -> np.ndarray:
    """The goal, or a point beside the first obstacle on the straight path to it."""
    hits = []
    for centre, clear in obstacles:
        d, s = _segment_distance(pos, goal, centre)
        if d < clear and 0.0 < s < 1.0:
            hits.append((s, centre))
    if not hits:
        return goal
    _, centre = min(hits, key=lambda h: h[0])
    u = (goal - pos) / max(float(np.linalg.norm(goal - pos)), 1e-9)
    normal = np.array([-u[1], u[0]])
    side = -1.0 if float((centre - pos) @ normal) > 0 else 1.0  # pass on the side the obstacle is not
    return centre + side * normal * DETOUR


def _park_point(goal_other: np.ndarray, goal_own: np.ndarray) -> np.ndarray:
    """Beside the other box's goal, off the line between the two goals, on the table's inner side."""
    axis = goal_own - goal_other
    normal = np.array([-axis[1], axis[0]]) / max(float(np.linalg.norm(axis)), 1e-9)
    options = [goal_other + normal * PARK, goal_other - normal * PARK]
    inside = [o for o in options if np.max(np.abs(o)) <= TABLE_EDGE]
    return min(inside or options, key=lambda o: float(np.max(np.abs(o))))


def push_action(
    agent: np.ndarray,
    pos: np.ndarray,
    box_velocity: np.ndarray,
    target: np.ndarray,
    remaining: float,
    drive: Drive | None = None,
    i: int = 0,
) -> np.ndarray:
    """Push the box at ``pos`` toward ``target`` (xy), slow enough to stop within ``remaining``; with an
    impedance ``drive``, by the force that box ``i`` needs."""
    grip = agent[:3]
    d = target - pos
    u = d / max(float(np.linalg.norm(d)), 1e-9)
    # grip site to box centre at contact with a face-on box; a finger pushing along y gives way under
    # load (it is position-servoed), so the gripper may get closer than this
    reach = BOX_HALF + _pusher_reach(u)
    rel = pos - grip[:2]
    along, across = float(rel @ u), float(rel[0] * u[1] - rel[1] * u[0])
    low = grip[2] < PUSH_Z + LOW
    pre = _push_start(pos, u)
    if low and along > BOX_HALF and abs(across) < 0.03 + max(along - reach, 0.0):
        if abs(across) > ALIGN or along > reach + 2 * APPROACH_GAP or grip[2] > PUSH_Z + 0.004:
            return _toward(grip, pre, ARRIVE_GAIN)  # behind the box already: slide into line, staying low
        # a box released at speed v slides v²/(2 μ g): never faster than it can stop in time, and
        # speeding up gradually from the box's own speed, so the fingers do not knock it askew
        speed = max(float(box_velocity @ u), 0.0)
        if drive is not None:  # the push is a force: the offset that brings the box to a speed it stops from
            mu = float(drive.latents[i, 1])
            wanted = min(np.sqrt(2 * mu * GRAVITY * max(remaining - STOP_SLACK, 0.0)), MAX_PUSH / STEP_DT)
            step = drive.offset(drive.push_force(i, speed, wanted), speed)
        else:
            v = np.sqrt(2 * MU_MIN * GRAVITY * max(remaining - STOP_SLACK, 0.0))
            ramp = speed * STEP_DT + PUSH_ACCEL
            step = float(np.clip(min(v * STEP_DT, ramp), MIN_PUSH, MAX_PUSH))
        move = u * (step + max(along - reach, 0.0))
        move += np.array([u[1], -u[0]]) * across * LATERAL_GAIN
        return np.array([*(move / ACTION_SCALE), (PUSH_Z - grip[2]) / ACTION_SCALE])
    return _approach(grip, agent[3:6], pre)


def box_action(
    objects: np.ndarray, cls: np.ndarray, agent: np.ndarray, i: int, target: np.ndarray, drive: Drive | None = None
) -> np.ndarray:
    """Push box ``i`` toward ``target``, via a detour where another object is in the way."""
    pos = objects[i, K : K + 2]
    via = _waypoint(pos, target, _obstacles(objects, cls, i))
    remaining = float(np.linalg.norm(via - pos) + np.linalg.norm(target - via))
    return push_action(agent, pos, objects[i, K + 3 : K + 5], via, remaining, drive, i)


def switch_action(
    agent: np.ndarray,
    switch: np.ndarray,
    contact_at: float = LEVER_CONTACT,
    max_turn: float = MAX_TURN,
    gain: float = LEVER_GAIN,
    drive: Drive | None = None,
    i: int = 0,
) -> np.ndarray:
    """Push the lever arm tangentially, by a fraction (``gain``) of the angle error per step.

    ``contact_at`` (m from the pivot, along the arm; past the tip or behind the post misses) and
    ``max_turn`` (m per step) are where and how fast the fingers push: data collection varies them
    (the ``sweep`` policy), the expert keeps its own.
    """
    grip = agent[:3]
    pivot, angle, goal = switch[K : K + 2], float(switch[K + 3]), float(switch[K + 4])
    err = goal - angle
    radial = np.array([np.cos(angle), np.sin(angle)])
    tangent = np.array([-radial[1], radial[0]]) * np.sign(err)  # the way the arm must move
    contact = _lever_contact(pivot, radial, tangent, contact_at)
    rel = grip[:2] - contact
    behind, off = float(rel @ tangent), float(rel @ radial)
    low = grip[2] < LEVER_Z + LOW
    if low and -3 * LEVER_GAP < behind < 0.004 and abs(off) < 0.01:
        turn = float(np.clip(gain * abs(err) * max(contact_at, LEVER_HALF_THICKNESS), MIN_TURN, max_turn))
        if drive is not None:  # a force: the joint's friction overcome, then a turn at the top speed, since
            # a lever that friction stops as soon as the fingers leave it does not coast past its goal
            turn = max_turn + drive.offset(drive.lever_force(i, contact_at), max_turn / STEP_DT)
        move = tangent * (turn - behind) - radial * off
        return np.array([*(move / ACTION_SCALE), (LEVER_Z - grip[2]) / ACTION_SCALE])
    return _approach(grip, agent[3:6], np.array([*(contact - tangent * LEVER_GAP), LEVER_Z]))


def _box_done(row: np.ndarray) -> bool:
    return float(np.linalg.norm(row[K : K + 3] - row[K + 6 : K + 9])) < SUCCESS_DISTANCE * DONE_FRACTION


def _occupant(objects: np.ndarray, cls: np.ndarray, i: int) -> int | None:
    """The other box sitting on box ``i``'s goal, if any."""
    goal = objects[i, K + 6 : K + 8]
    for j, (row, c) in enumerate(zip(objects, cls, strict=True)):
        if j != i and c == 0 and np.linalg.norm(row[K : K + 2] - goal) < OCCUPIED:
            return j
    return None


def scripted_action(
    objects: np.ndarray,
    cls: np.ndarray,
    agent: np.ndarray,
    lever_push: np.ndarray | None = None,
    drive: Drive | None = None,
) -> np.ndarray:
    """The expert's action for one time step of the symbolic observation.

    ``lever_push`` [M, 3], if given, is each switch's (contact point, top speed, gain) for :func:`switch_action`.
    ``drive``: the env's impedance drive and θ, where it has one (v3; :func:`env_drive`).
    """
    grip = agent[:2]
    boxes = [i for i, c in enumerate(cls) if c == 0 and not _box_done(objects[i])]
    free = [i for i in boxes if _occupant(objects, cls, i) is None]
    if free:  # the nearest: the one being pushed, even once the box it swaps with has left its goal
        i = min(free, key=lambda b: float(np.linalg.norm(objects[b, K : K + 2] - grip)))
        move = box_action(objects, cls, agent, i, objects[i, K + 6 : K + 8], drive)
    elif boxes:  # every open goal is taken: park the first box beside the goal of the box on its own
        i = boxes[0]
        j = _occupant(objects, cls, i)
        park = _park_point(objects[j, K + 6 : K + 8], objects[i, K + 6 : K + 8])
        move = box_action(objects, cls, agent, i, park, drive)
    else:
        switches = [
            i
            for i, (row, c) in enumerate(zip(objects, cls, strict=True))
            if c == 1 and abs(row[K + 3] - row[K + 4]) >= SUCCESS_DISTANCE * DONE_FRACTION
        ]
        if not switches:
            move = np.zeros(3)
        elif lever_push is None:
            move = switch_action(agent, objects[switches[0]], drive=drive, i=switches[0])
        else:
            contact_at, max_turn, gain = (float(v) for v in lever_push[switches[0]])
            move = switch_action(agent, objects[switches[0]], contact_at, max_turn, gain, drive, switches[0])
    return np.append(np.clip(move, -1.0, 1.0), CLOSED).astype(np.float32)


def env_drive(base) -> Drive | None:
    """The expert's privileged view of an (unwrapped) Push & Switch env: its drive and the objects' θ as
    they are now, or None where the gripper is a velocity servo (v0–v2), which needs neither."""
    sim, task = getattr(base, "sim", None), getattr(base, "task", None)
    physics = getattr(sim, "physics", None)
    if physics is None or physics.stiffness <= 0 or getattr(task, "layout", None) is None:
        return None
    return Drive(physics, task.layout.latents)


PROBE_PUSH = 0.03  # m per step the probe commands while it pushes a box (the same for every θ)
PROBE_TURN = 0.025  # m per step it commands while it pushes a lever arm
PROBE_STEPS = (4, 4, 25)  # steps of push, of watching the object coast, and at most of approach


class Probe:
    """A θ-blind experiment on every object in turn, for adaptation contexts (``adapt_policy: probe``).

    For each object: approach it as the expert does, push it with one fixed command for a few steps
    (a box along a random direction towards the table's middle, a lever towards its far stop), then
    hold still while it coasts. The command is the same whatever the object's mass and friction, so
    how far and how fast the object goes is θ's doing alone; an expert that compensates for θ (the
    impedance expert) leaves its effect in the actions instead.
    """

    def __init__(self, rng: np.random.Generator):
        self.rng = rng
        self.target, self.phase, self.t, self.u = 0, "approach", 0, np.zeros(2)

    def _next(self, objects: np.ndarray, cls: np.ndarray) -> None:
        self.target = (self.target + 1) % len(objects)
        self.phase, self.t = "approach", 0
        self._aim(objects, cls)

    def _aim(self, objects: np.ndarray, cls: np.ndarray) -> None:
        i = self.target
        if cls[i] == 0:  # towards the table's middle, within ±60°
            pos = objects[i, K : K + 2]
            base = np.arctan2(-pos[1], -pos[0]) if np.linalg.norm(pos) > 0.03 else self.rng.uniform(-np.pi, np.pi)
            phi = base + self.rng.uniform(-np.pi / 3, np.pi / 3)
            self.u = np.array([np.cos(phi), np.sin(phi)])
        else:  # towards the stop farther from the lever's angle
            angle = float(objects[i, K + 3])
            self.u = np.array([-np.sign(angle) if abs(angle) > 0.05 else self.rng.choice([-1.0, 1.0]), 0.0])

    def __call__(self, state: dict) -> np.ndarray:
        objects, cls, agent = state["objects"], state["cls"], state["agent"]
        if self.t == 0 and self.phase == "approach" and not self.u.any():
            self._aim(objects, cls)
        i, grip = self.target, agent[:3]
        push, watch, approach = PROBE_STEPS
        self.t += 1
        if self.phase == "approach":
            move, ready = self._approach(objects[i], int(cls[i]), agent)
            if ready:
                self.phase, self.t = "push", 0
            elif self.t > approach:
                self._next(objects, cls)
            return np.append(np.clip(move, -1.0, 1.0), CLOSED).astype(np.float32)
        if self.phase == "push":
            if cls[i] == 0:
                z = PUSH_Z
                move = self.u * PROBE_PUSH
            else:
                z = LEVER_Z
                move = self._lever_tangent(objects[i]) * PROBE_TURN
            if self.t >= push:
                self.phase, self.t = "watch", 0
            return np.append(np.clip([*(move / ACTION_SCALE), (z - grip[2]) / ACTION_SCALE], -1, 1), CLOSED).astype(
                np.float32
            )
        if self.t >= watch:
            self._next(objects, cls)
        return np.array([0.0, 0.0, 0.0, CLOSED], np.float32)

    def _lever_tangent(self, switch: np.ndarray) -> np.ndarray:
        angle = float(switch[K + 3])
        radial = np.array([np.cos(angle), np.sin(angle)])
        return np.array([-radial[1], radial[0]]) * self.u[0]

    def _approach(self, row: np.ndarray, c: int, agent: np.ndarray) -> tuple[np.ndarray, bool]:
        """The expert's approach to the push's start, and whether the fingers are there."""
        grip = agent[:3]
        if c == 0:
            pos = row[K : K + 2]
            rel = pos - grip[:2]
            along, across = float(rel @ self.u), float(rel[0] * self.u[1] - rel[1] * self.u[0])
            reach = BOX_HALF + _pusher_reach(self.u)
            pre = _push_start(pos, self.u)
            low = grip[2] < PUSH_Z + LOW
            if low and BOX_HALF < along <= reach + 2 * APPROACH_GAP and abs(across) <= ALIGN:
                return np.zeros(3), True
            if low and along > BOX_HALF and abs(across) < 0.03 + max(along - reach, 0.0):
                return _toward(grip, pre, ARRIVE_GAIN), False
            return _approach(grip, agent[3:6], pre), False
        pivot, angle = row[K : K + 2], float(row[K + 3])
        radial = np.array([np.cos(angle), np.sin(angle)])
        tangent = self._lever_tangent(row)
        contact = _lever_contact(pivot, radial, tangent, LEVER_CONTACT)
        rel = grip[:2] - contact
        behind, off = float(rel @ tangent), float(rel @ radial)
        if grip[2] < LEVER_Z + LOW and -3 * LEVER_GAP < behind < 0.004 and abs(off) < 0.01:
            return np.zeros(3), True
        return _approach(grip, agent[3:6], np.array([*(contact - tangent * LEVER_GAP), LEVER_Z])), False
