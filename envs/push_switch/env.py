"""The Push & Switch gymnasium env: the simulation and the task joined, with symbolic or pixel observations."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from envs.errors import LayoutError
from envs.observation import check_rendering, observation_spaces
from envs.push_switch.sim import ACTION_SCALE, GRIPPER_MAX_OPEN, PHYSICS, Simulation
from envs.push_switch.task import GOAL_WIDTH, SUCCESS_DISTANCE, PushSwitchTask

WORKSPACE_LOW = np.array([-0.35, -0.35, 0.025])  # grip-site bounds: fingertips stay off the table
WORKSPACE_HIGH = np.array([0.35, 0.35, 0.25])
GRIPPER_START = np.array([0.0, 0.0, 0.1])
#: how an action moves the servo target: from where the grip site is now (v1, v2), or from the last target (v0)
SERVOS = ("relative", "accumulate")
#: a lever's ±0.7 rad stops: held exactly (v2), or pybullet's soft joint limit, which a hard push overruns (v0, v1)
LEVER_STOPS = ("hard", "soft")


@dataclass
class EnvSnapshot:
    """What :meth:`PushSwitchEnv.snapshot` keeps: the simulation's state and the env's own counters."""

    sim: tuple[int, np.ndarray]
    target: np.ndarray
    t: int
    states: np.ndarray


class PushSwitchEnv(gym.Env):
    """Push N boxes onto goals and turn M switches to goal angles with a floating gripper.

    Action: 3-D end-effector displacement (× 0.05 m) and a finger command in [-1, 1] (closed → open).
    With ``servo="relative"`` (the ``-v1`` and ``-v2`` ids) the displacement is taken from where the grip site
    is, as in Fetch, so the next state follows from the observed one and the action. ``"accumulate"``
    (the ``-v0`` ids) adds it to the last servo target instead, which the observation does not show:
    a gripper lagging behind it keeps moving with no action. ``switch_goals="stops"`` and
    ``lever_stops="hard"`` (``-v2``) ask for a switch to be flipped to one of its ±0.7 rad stops and
    hold a lever there; ``"range"`` and ``"soft"`` (``-v0``, ``-v1``) draw goals mid-swing and leave
    the stops to pybullet's soft joint limit.
    ``symbolic`` observations are the object batch of the spec (``objects`` [M, D], ``cls``,
    ``present``, ``agent`` [7]); ``pixels`` observations are a TinyRenderer image with the same
    object batch, instance masks and class labels in ``info``. ``info`` always carries per-object
    rewards, the true latents θ and the contacts of the step (gripper–object, object–object).

    ``goal_conditioned=True`` speaks gymnasium-robotics' goal convention, so that hindsight relabelling
    works with any library's (SB3's ``HerReplayBuffer``): the observation is a dict of ``observation``
    (the agent state and every object row, goals zeroed), ``achieved_goal`` and ``desired_goal`` (per
    object three numbers: a box's position and goal, a switch's angle and goal angle padded with
    zeros), and the reward is :meth:`compute_reward`, minus the share of objects off their goal. The
    object batch stays in ``info["objects"]``.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 24}

    def __init__(
        self,
        n_boxes: int = 2,
        n_switches: int = 0,
        latents: str = "train",
        obs_mode: str = "symbolic",
        single_object: bool = False,
        image_size: int = 64,
        render_mode: str | None = None,
        max_steps: int | None = None,
        terminate_on_success: bool = True,
        servo: str = "relative",
        switch_goals: str = "stops",
        lever_stops: str = "hard",
        physics: str = "v2",
        goal_conditioned: bool = False,
    ):
        if servo not in SERVOS:
            raise LayoutError(f"servo must be one of {SERVOS}, got {servo!r}")
        if lever_stops not in LEVER_STOPS:
            raise LayoutError(f"lever_stops must be one of {LEVER_STOPS}, got {lever_stops!r}")
        if physics not in PHYSICS:
            raise LayoutError(f"physics must be one of {sorted(PHYSICS)}, got {physics!r}")
        check_rendering(obs_mode, image_size, render_mode)
        if goal_conditioned and obs_mode != "symbolic":
            raise LayoutError("goal_conditioned observations are symbolic: obs_mode must be 'symbolic'")
        self.goal_conditioned = bool(goal_conditioned)
        self.task = PushSwitchTask(n_boxes, n_switches, latents, single_object, max_steps, switch_goals)
        # world-model datasets keep going after success, so every trajectory has its full length
        self.terminate_on_success = bool(terminate_on_success)
        self.servo = servo
        self.spec_ = self.task.spec
        self.obs_mode, self.image_size, self.render_mode = obs_mode, image_size, render_mode
        self.sim = Simulation(hard_stops=lever_stops == "hard", physics=PHYSICS[physics])
        M = self.task.n_objects
        self.action_space = spaces.Box(-1.0, 1.0, (4,), np.float32)
        self._symbolic_space, self.observation_space = observation_spaces(self.spec_, M, obs_mode, image_size)
        if self.goal_conditioned:
            flat = spaces.Box(-np.inf, np.inf, (self.spec_.agent_size + M * self.spec_.D,), np.float32)
            goal = spaces.Box(-np.inf, np.inf, (M * GOAL_WIDTH,), np.float32)
            self.observation_space = spaces.Dict({"observation": flat, "achieved_goal": goal, "desired_goal": goal})
        self._t = 0
        self._target = GRIPPER_START.copy()
        self._states: np.ndarray | None = None
        self._last_masks = np.full((image_size, image_size), -1, np.int16)

    @property
    def object_spec(self):
        """The :class:`~envs.spec.EnvSpec` of this variant (named so as not to clash with gym's ``spec``)."""
        return self.spec_

    # ------------------------------------------------------------------ api
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode; ``options={"latents": [[mass, friction], …]}`` fixes every object's θ."""
        super().reset(seed=seed)
        self.sim.reset_world()
        self.sim.add_gripper(GRIPPER_START)
        layout = self.task.sample(self.np_random)
        if options and "latents" in options:
            latents = np.asarray(options["latents"], float)
            if latents.shape != layout.latents.shape or not np.all(latents > 0):
                raise LayoutError(
                    f"options['latents'] must be positive with shape {layout.latents.shape} "
                    f"(mass, friction per object), got {latents.tolist()}"
                )
            layout.latents = latents
        self.task.build(self.sim, layout)
        self._t = 0
        self._target = GRIPPER_START.copy()
        self._states = self.task.object_states(self.sim)
        M = self.task.n_objects
        obs = self._observe()
        return obs, self._info(np.zeros(M, bool), np.zeros((M, M), bool))

    def step(self, action):
        if self._states is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, np.float64)
        if a.shape != (4,) or not np.isfinite(a).all():
            raise ValueError(f"action must be 4 finite numbers (dx, dy, dz, fingers), got {action!r}")
        a = np.clip(a, -1.0, 1.0)
        # relative: a target that accumulated commands would run ahead of the gripper unobserved
        origin = self.sim.gripper_state()[0] if self.servo == "relative" else self._target
        self._target = np.clip(origin + a[:3] * ACTION_SCALE, WORKSPACE_LOW, WORKSPACE_HIGH)
        self.sim.move_gripper(self._target)
        self.sim.set_fingers((a[3] + 1.0) / 2.0 * GRIPPER_MAX_OPEN)
        touch_gripper, touch_objects = self._contacts(self.sim.step())
        self._t += 1
        self._states = self.task.object_states(self.sim)
        rewards = self.task.object_rewards(self._states)
        success = self.task.is_success(self._states)
        obs = self._observe()
        info = self._info(touch_gripper, touch_objects)
        terminated = success and self.terminate_on_success
        truncated = self._t >= self.task.max_steps and not terminated
        if self.goal_conditioned:
            reward = float(self.compute_reward(obs["achieved_goal"], obs["desired_goal"], info))
            return obs, reward, terminated, truncated, info
        return obs, float(rewards.sum()), terminated, truncated, info

    def compute_reward(self, achieved_goal, desired_goal, info=None):
        """Minus the share of objects off their goal (0: solved), for goals ``[..., M·3]`` (batched, as
        HER relabelling calls it); an object is on its goal within the task's success distance."""
        a = np.asarray(achieved_goal, np.float64)
        d = np.asarray(desired_goal, np.float64)
        dist = np.linalg.norm((a - d).reshape(*a.shape[:-1], -1, GOAL_WIDTH), axis=-1)
        return -(dist >= SUCCESS_DISTANCE).mean(-1)

    def render(self):
        if self.render_mode == "rgb_array":
            return self.sim.render(self.image_size, self.image_size)[0]
        return None

    def close(self):
        self.sim.close()

    # ------------------------------------------------------------ snapshots
    def snapshot(self) -> EnvSnapshot:
        """The episode's whole state, to come back to with :meth:`restore` (planning with the true
        simulator, as the oracle-MPC benchmark does); free it with :meth:`release`."""
        if self._states is None:
            raise RuntimeError("call reset() before snapshot()")
        return EnvSnapshot(self.sim.save(), self._target.copy(), self._t, self._states.copy())

    def restore(self, snap: EnvSnapshot) -> None:
        self.sim.restore(snap.sim)
        self._target, self._t, self._states = snap.target.copy(), snap.t, snap.states.copy()

    def release(self, snap: EnvSnapshot) -> None:
        self.sim.forget(snap.sim)

    # -------------------------------------------------------------- helpers
    def symbolic(self) -> dict[str, np.ndarray]:
        """The current object batch (one time step) as a dict of arrays."""
        M = self.task.n_objects
        pos, vel, opening = self.sim.gripper_state()
        return {
            "objects": self._states.copy(),
            "cls": self.task.layout.cls.astype(np.int64),
            "present": np.ones(M, np.int8),
            "agent": np.concatenate([pos, vel, [opening]]).astype(np.float32),
        }

    def _observe(self):
        if self.goal_conditioned:
            return self._goal_observation()
        if self.obs_mode == "symbolic":
            return self.symbolic()
        rgb, body = self.sim.render(self.image_size, self.image_size)
        # instance masks: object index, -2 for the gripper, -1 for the table and background
        lut = {b: i for i, b in enumerate(self.task.bodies)}
        lut[self.sim.gripper] = -2
        masks = np.full(body.shape, -1, np.int16)
        for b, i in lut.items():
            masks[body == b] = i
        self._last_masks = masks
        return rgb

    def _goal_observation(self) -> dict[str, np.ndarray]:
        sym = self.symbolic()
        achieved, desired, rows = self.task.goal_vectors(sym["objects"])
        flat = np.concatenate([sym["agent"], rows.reshape(-1)]).astype(np.float32)
        return {
            "observation": flat,
            "achieved_goal": achieved.reshape(-1).astype(np.float32),
            "desired_goal": desired.reshape(-1).astype(np.float32),
        }

    def _info(self, touch_gripper: np.ndarray, touch_objects: np.ndarray) -> dict[str, Any]:
        info: dict[str, Any] = {
            "latents": self.task.layout.latents.astype(np.float32),
            "contacts_gripper": touch_gripper,
            "contacts_objects": touch_objects,
            "rewards": self.task.object_rewards(self._states),
            "is_success": self.task.is_success(self._states),
            "split": self.task.split,
        }
        if self.obs_mode == "pixels" or self.goal_conditioned:
            info["objects"] = self.symbolic()
        if self.obs_mode == "pixels":
            info["masks"] = self._last_masks
        return info

    def _contacts(self, pairs: list[tuple[int, int]]) -> tuple[np.ndarray, np.ndarray]:
        index = {b: i for i, b in enumerate(self.task.bodies)}
        M = self.task.n_objects
        grip = np.zeros(M, bool)
        objs = np.zeros((M, M), bool)
        for a, b in pairs:
            ia, ib = index.get(a), index.get(b)
            if ia is not None and ib is not None:
                objs[ia, ib] = objs[ib, ia] = True
            elif ia is not None and b == self.sim.gripper:
                grip[ia] = True
            elif ib is not None and a == self.sim.gripper:
                grip[ib] = True
        return grip, objs
