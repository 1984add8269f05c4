"""The Spriteworld gymnasium env: the arena and a task joined, with symbolic or pixel observations."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from envs.observation import check_rendering, observation_spaces
from envs.spriteworld.scripted import decoy_move, expert_action
from envs.spriteworld.sim import BOUNDING, DIRECTIONS, STEP, Arena, Renderer
from envs.spriteworld.task import COLOURS, SpriteworldTask


@dataclass
class EnvSnapshot:
    """What :meth:`SpriteworldEnv.snapshot` keeps: the arena's positions and the env's own counters."""

    arena: tuple[np.ndarray, np.ndarray]
    t: int
    states: np.ndarray
    success: bool
    failure: bool


_PALETTE = np.array(list(COLOURS.values()), np.uint8)
_AGENT_LOW, _AGENT_HIGH = STEP, 1.0 - STEP


class SpriteworldEnv(gym.Env):
    """Sprites in the unit square and an agent that moves in four directions, 0.05 a step.

    ``symbolic`` observations are the object batch of the spec (``objects`` [M, D], ``cls``,
    ``present``, ``agent`` [2]); ``pixels`` observations are a 64×64 (``image_size``) RGB image with
    the object batch, instance masks and class labels in ``info``. Actions are an index into
    (up, down, left, right) or any length-4 vector, whose argmax is taken (the datasets' one-hots).
    ``info`` carries per-object rewards (sparse: 1 on the target / odd sprite in the success step),
    ``is_success`` and ``is_failure`` of the step, its contacts and, to fit the data contract,
    latents of width 0.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        task: str = "object_goal",
        split: str = "train",
        n_objects: int | None = None,
        target: tuple[str, str] | list[str] = ("red", "circle"),
        obs_mode: str = "symbolic",
        single_object: bool = False,
        image_size: int = 64,
        render_mode: str | None = None,
        max_steps: int | None = None,
        terminate_on_success: bool = True,
        terminate_on_failure: bool = True,
    ):
        check_rendering(obs_mode, image_size, render_mode)
        self.task = SpriteworldTask(task, split, n_objects, tuple(target), single_object, max_steps)
        # world-model datasets keep going after success or a wrong touch, so trajectories have full length
        self.terminate_on_success = bool(terminate_on_success)
        self.terminate_on_failure = bool(terminate_on_failure)
        self.spec_ = self.task.spec
        self.obs_mode, self.image_size, self.render_mode = obs_mode, image_size, render_mode
        self.arena = Arena()
        M = self.task.n_objects
        self.action_space = spaces.Discrete(len(DIRECTIONS))
        self._symbolic_space, self.observation_space = observation_spaces(self.spec_, M, obs_mode, image_size)
        self._t = 0
        self._states: np.ndarray | None = None
        self._renderer: Renderer | None = None
        self._frame: np.ndarray | None = None
        self._masks = np.full((image_size, image_size), -1, np.int16)
        self._present = np.zeros(M, np.int8)
        self._cls = np.zeros(M, np.int64)
        self._latents = np.zeros((M, 0), np.float32)

    @property
    def object_spec(self):
        """The :class:`~envs.spec.EnvSpec` of this variant (named so as not to clash with gym's ``spec``)."""
        return self.spec_

    # ------------------------------------------------------------------ api
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        lay = self.task.sample(self.np_random)
        self.task.layout = lay
        shapes = lay.shape_names()
        self.arena.reset(lay.position, shapes, lay.agent, self.task.pushable)
        self._pair_bound = np.array([BOUNDING[s] for s in shapes])
        self._renderer = Renderer(self.image_size, shapes, _PALETTE[lay.colour]) if self._needs_pixels() else None
        self._present = np.zeros(self.task.n_objects, np.int8)
        self._present[: lay.n] = 1
        self._t = 0
        self._positions = lay.position.copy()
        self._states = self.task.object_states(self._positions, np.zeros_like(self._positions))
        M = self.task.n_objects
        self._success = self._failure = False
        obs = self._observe()
        return obs, self._info(np.zeros(M, bool), np.zeros((M, M), bool), np.zeros(M, np.float32))

    def step(self, action):
        if self._states is None:
            raise RuntimeError("call reset() before step()")
        move = self._move(action)
        before = self._positions
        self.arena.step(move)
        agent = self.arena.agent_position()
        clamped = np.clip(agent, _AGENT_LOW, _AGENT_HIGH)
        if np.any(clamped != agent):
            self.arena.agent.position = float(clamped[0]), float(clamped[1])
            self.arena.space.reindex_shapes_for_body(self.arena.agent)  # so contact queries see the move
        n = self.task.layout.n
        M = self.task.n_objects
        after = self.arena.positions() if self.task.pushable else before
        self._positions = after
        touch = np.zeros(M, bool)
        touch[:n] = self.arena.agent_contacts()
        touch_objects = np.zeros((M, M), bool)
        if self.task.pushable and n > 1:  # queried only for sprites whose bounding circles meet another's
            d = np.linalg.norm(after[:, None] - after[None], axis=-1)
            close = d < self._pair_bound[:, None] + self._pair_bound[None] + 1e-3
            np.fill_diagonal(close, False)
            touch_objects[:n, :n] = self.arena.object_contacts(close.any(1))
        self._t += 1
        self._states = self.task.object_states(after, after - before)
        success, failure = self.task.outcome(after, touch)
        self._success, self._failure = success, failure
        rewards = self.task.object_rewards(success)
        obs = self._observe()
        info = self._info(touch, touch_objects, rewards)
        terminated = (success and self.terminate_on_success) or (failure and self.terminate_on_failure)
        truncated = self._t >= self.task.max_steps and not terminated
        return obs, float(rewards.sum()), terminated, truncated, info

    def render(self):
        if self.render_mode != "rgb_array" or self._states is None:
            return None
        if self.obs_mode == "pixels":
            return self._frame.copy()
        if self._renderer is None:
            lay = self.task.layout
            self._renderer = Renderer(self.image_size, lay.shape_names(), _PALETTE[lay.colour])
        return self._draw()[0]

    def close(self):
        self.arena = Arena()

    # ------------------------------------------------------------ snapshots
    def snapshot(self) -> EnvSnapshot:
        """The episode's whole state, to come back to with :meth:`restore` (planning with the true
        simulator, the ceiling of the table's planner rows)."""
        if self._states is None:
            raise RuntimeError("call reset() before snapshot()")
        return EnvSnapshot(self.arena.save(), self._t, self._states.copy(), self._success, self._failure)

    def restore(self, snap: EnvSnapshot) -> None:
        self.arena.restore(snap.arena)
        self._positions = snap.arena[0].copy()
        self._t, self._states = snap.t, snap.states.copy()
        self._success, self._failure = snap.success, snap.failure

    def release(self, snap: EnvSnapshot) -> None:
        """Nothing to free: a snapshot is plain arrays (the same call as the other benchmarks')."""

    # -------------------------------------------------------------- helpers
    def expert_action(self, state: dict[str, np.ndarray]) -> np.ndarray:
        """The scripted expert's one-hot move for a symbolic state of this env's task (data collection)."""
        return expert_action(self.task.task, state["objects"], state["present"], state["agent"])

    def decoy_action(self, state: dict[str, np.ndarray], rng: np.random.Generator, memo: dict) -> np.ndarray:
        """A one-hot move toward a sprite drawn at random (the answer as likely as any), a new one drawn
        each time the agent reaches it: data where the agent touches the answer and the others alike,
        in many scenes, for the reward and termination head (``memo`` holds the episode's sprite)."""
        a = np.zeros(len(DIRECTIONS), np.float32)
        a[decoy_move(self.task.task, state["objects"], state["present"], state["agent"], rng, memo)] = 1.0
        return a

    def symbolic(self) -> dict[str, np.ndarray]:
        """The current object batch (one time step) as a dict of arrays."""
        return {
            "objects": self._states.copy(),
            "cls": self._cls.copy(),
            "present": self._present.copy(),
            "agent": self.arena.agent_position().astype(np.float32),
        }

    def _needs_pixels(self) -> bool:
        return self.obs_mode == "pixels" or self.render_mode == "rgb_array"

    def _move(self, action) -> int:
        if isinstance(action, (int, np.integer)) and not isinstance(action, bool):
            if not 0 <= action < len(DIRECTIONS):
                raise ValueError(f"action must be 0-3 (up, down, left, right), got {action!r}")
            return int(action)
        a = np.asarray(action)
        if a.shape == ():
            return self._move(int(a)) if np.issubdtype(a.dtype, np.integer) else self._bad(action)
        if a.shape != (len(DIRECTIONS),) or not np.isfinite(a.astype(np.float64)).all():
            self._bad(action)
        return int(np.argmax(a))

    @staticmethod
    def _bad(action) -> int:
        raise ValueError(f"action must be an index 0-3 or a length-4 vector (its argmax is taken), got {action!r}")

    def _draw(self) -> tuple[np.ndarray, np.ndarray]:
        lay = self.task.layout
        return self._renderer.render(self._positions, self.arena.agent_position(), lay.goal)

    def _observe(self):
        if self.obs_mode == "symbolic":
            return self.symbolic()
        self._frame, self._masks = self._draw()
        return self._frame

    def _info(self, touch: np.ndarray, touch_objects: np.ndarray, rewards: np.ndarray) -> dict[str, Any]:
        info: dict[str, Any] = {
            "latents": self._latents,
            "contacts_gripper": touch,
            "contacts_objects": touch_objects,
            "rewards": rewards,
            "is_success": self._success,
            "is_failure": self._failure,  # the agent touched a sprite other than the answer
            "split": self.task.split,
        }
        if self.obs_mode == "pixels":
            info["objects"] = self.symbolic()
            info["masks"] = self._masks
        return info
