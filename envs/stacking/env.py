"""The Stacking gymnasium env: the simulation and the task joined, with symbolic or pixel observations."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from envs.errors import LayoutError
from envs.observation import check_rendering, observation_spaces
from envs.stacking.scripted import expert_action
from envs.stacking.sim import WORKSPACE, Simulation
from envs.stacking.task import StackingTask


@dataclass
class EnvSnapshot:
    """What :meth:`StackingEnv.snapshot` keeps: the simulation's state and the env's own counters."""

    sim: int
    t: int
    states: np.ndarray
    gripper: np.ndarray


class StackingEnv(gym.Env):
    """Stack blocks into goal stacks with a pick-and-place gripper (OP3's block stacking).

    Action: pick (x, y) and place (x, y) on the table, each in [-1, 1] (× 0.2 m). The gripper
    grasps the topmost block under the pick point, lifts it, carries it above the place point, lowers
    it onto whatever lies there and lets go; a pick on empty table does nothing. A block's mass acts
    through the grasp's bounded force (sim.py). ``symbolic`` observations are the object batch
    (``objects`` [N, D], ``cls``, ``present``, ``agent`` = the gripper's x, y); ``pixels``
    observations are an oblique 64×64 (``image_size``) camera image of the scene, with the object
    batch, instance masks and the image of the goal arrangement (``goal_image``) in ``info``.
    ``info`` always carries per-block rewards, the true masses θ, the block grasped and the blocks
    in contact after the step. ``observe_mass`` puts each block's true mass in its state too (the last
    attribute; Table A11's "true latent").
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(
        self,
        n_blocks: int = 2,
        masses: str = "train",
        obs_mode: str = "symbolic",
        single_object: bool = False,
        image_size: int = 64,
        render_mode: str | None = None,
        max_steps: int | None = None,
        terminate_on_success: bool = True,
        observe_mass: bool = False,
    ):
        check_rendering(obs_mode, image_size, render_mode)
        self.task = StackingTask(n_blocks, masses, single_object, max_steps, observe_mass)
        self.terminate_on_success = bool(terminate_on_success)
        self.spec_ = self.task.spec
        self.obs_mode, self.image_size, self.render_mode = obs_mode, image_size, render_mode
        self.sim = Simulation()
        M = self.task.n_objects
        self.action_space = spaces.Box(-1.0, 1.0, (4,), np.float32)
        self._symbolic_space, self.observation_space = observation_spaces(self.spec_, M, obs_mode, image_size)
        self._t = 0
        self._states: np.ndarray | None = None
        self._gripper = np.zeros(2, np.float32)
        self._goal_image: np.ndarray | None = None
        self._goal_masks: np.ndarray | None = None
        self._masks: np.ndarray | None = None

    @property
    def object_spec(self):
        """The :class:`~envs.spec.EnvSpec` of this variant (named so as not to clash with gym's ``spec``)."""
        return self.spec_

    # ------------------------------------------------------------------ api
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode; ``options={"latents": [[mass], …]}`` fixes every block's θ."""
        super().reset(seed=seed)
        layout = self.task.sample(self.np_random)
        if options and "latents" in options:
            latents = np.asarray(options["latents"], float)
            if latents.shape != layout.latents.shape or not np.all(latents > 0):
                raise LayoutError(
                    f"options['latents'] must be positive with shape {layout.latents.shape} (mass per block), "
                    f"got {latents.tolist()}"
                )
            layout.mass = latents[:, 0]
        self.task.build(self.sim, layout)
        self._t = 0
        self._gripper = np.zeros(2, np.float32)
        self._states = self.task.object_states(self.sim)
        self._goal_image = self._goal_masks = None
        if self._needs_pixels():
            self._goal_image, self._goal_masks = self._render_goal()
        M = self.task.n_objects
        obs = self._observe()
        return obs, self._info(np.zeros(M, bool))

    def step(self, action):
        if self._states is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, np.float64)
        if a.shape != (4,) or not np.isfinite(a).all():
            raise ValueError(f"action must be 4 finite numbers (pick x, y, place x, y), got {action!r}")
        a = np.clip(a, -1.0, 1.0) * WORKSPACE
        done = self.sim.pick_and_place(a[:2], a[2:])
        grasped = np.zeros(self.task.n_objects, bool)
        if done.picked >= 0:
            grasped[done.picked] = True
            self._gripper = a[2:].astype(np.float32)
        self._t += 1
        self._states = self.task.object_states(self.sim)
        rewards = self.task.object_rewards(self._states)
        success = self.task.is_success(self._states)
        obs = self._observe()
        info = self._info(grasped)
        terminated = success and self.terminate_on_success
        truncated = self._t >= self.task.max_steps and not terminated
        return obs, float(rewards.sum()), terminated, truncated, info

    def render(self):
        if self.render_mode == "rgb_array" and self._states is not None:
            return self.sim.render(self.image_size, self.image_size)[0]
        return None

    def close(self):
        self.sim.close()

    # ------------------------------------------------------------ snapshots
    def snapshot(self) -> EnvSnapshot:
        """The episode's whole state, to come back to with :meth:`restore` (planning with the true simulator)."""
        if self._states is None:
            raise RuntimeError("call reset() before snapshot()")
        return EnvSnapshot(self.sim.save(), self._t, self._states.copy(), self._gripper.copy())

    def restore(self, snap: EnvSnapshot) -> None:
        self.sim.restore(snap.sim)
        self._t, self._states, self._gripper = snap.t, snap.states.copy(), snap.gripper.copy()

    def release(self, snap: EnvSnapshot) -> None:
        self.sim.forget(snap.sim)

    # -------------------------------------------------------------- helpers
    def expert_action(self, state: dict[str, np.ndarray]) -> np.ndarray:
        """The scripted stacker's pick-and-place for a symbolic state (data collection)."""
        return expert_action(state["objects"])

    def rearrange_action(self, state: dict[str, np.ndarray], rng: np.random.Generator) -> np.ndarray:
        """Pick a random block; place it at a random point, or on top of another block half the time.

        Uniform random actions grasp a block in about 1 % of steps (a 5 cm block on a 40 cm table);
        this policy moves one every step, and stacks, so Step 1 and Step 2 see what a place does.
        """
        pos = state["objects"][:, self.task.spec.classes[0].slices()["position"]]
        i = int(rng.integers(len(pos)))
        others = [j for j in range(len(pos)) if j != i]
        if others and rng.random() < 0.5:
            place = pos[int(rng.choice(others)), :2] + rng.normal(0.0, 0.005, 2)
        else:
            place = rng.uniform(-WORKSPACE, WORKSPACE, 2)
        a = np.concatenate([pos[i, :2] + rng.normal(0.0, 0.005, 2), place]) / WORKSPACE
        return np.clip(a, -1.0, 1.0).astype(np.float32)

    def symbolic(self) -> dict[str, np.ndarray]:
        """The current object batch (one time step) as a dict of arrays."""
        M = self.task.n_objects
        return {
            "objects": self._states.copy(),
            "cls": np.zeros(M, np.int64),
            "present": np.ones(M, np.int8),
            "agent": self._gripper.copy(),
        }

    def goal_image(self) -> np.ndarray:
        """The image of the goal arrangement: every block at its goal position, as the camera sees it."""
        if self._goal_image is None:
            self._goal_image, self._goal_masks = self._render_goal()
        return self._goal_image.copy()

    def render_state(self, objects: np.ndarray, size: int = 64) -> np.ndarray:
        """The camera's image of this episode's blocks at the poses of a symbolic state ``objects [N, D]``
        (an episode's last state, for the report's figure); the simulation is left as it was."""
        sl = self.task.spec.classes[0].slices()
        saved = self.sim.save()
        self.sim.set_poses(objects[:, sl["position"]], objects[:, sl["orientation"]])
        image = self.sim.render(size, size)[0]
        self.sim.restore(saved)
        self.sim.forget(saved)
        return image

    def _render_goal(self) -> tuple[np.ndarray, np.ndarray]:
        saved = self.sim.save()
        upright = np.tile([0.0, 0.0, 0.0, 1.0], (self.task.n_blocks, 1))
        self.sim.set_poses(self.task.layout.goal, upright)
        image = self.sim.render(self.image_size, self.image_size)
        self.sim.restore(saved)
        self.sim.forget(saved)
        return image

    def _needs_pixels(self) -> bool:
        return self.obs_mode == "pixels" or self.render_mode == "rgb_array"

    def _observe(self):
        if self.obs_mode == "symbolic":
            return self.symbolic()
        rgb, self._masks = self.sim.render(self.image_size, self.image_size)
        return rgb

    def _info(self, grasped: np.ndarray) -> dict[str, Any]:
        M = self.task.n_objects
        touch = np.zeros((M, M), bool)
        for i, j in self.sim.contacts():
            touch[i, j] = touch[j, i] = True
        info: dict[str, Any] = {
            "latents": self.task.layout.latents,
            "contacts_gripper": grasped,
            "contacts_objects": touch,
            "rewards": self.task.object_rewards(self._states),
            "is_success": self.task.is_success(self._states),
            "split": self.task.split,
        }
        if self.obs_mode == "pixels":
            info["objects"] = self.symbolic()
            info["masks"] = self._masks
            info["goal_image"] = self._goal_image.copy()
            info["goal_masks"] = self._goal_masks.copy()
        return info
