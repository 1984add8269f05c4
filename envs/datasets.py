"""HDF5 trajectory datasets: collect them from an env, read them back as windows of object batches.

One file holds the episodes of one env variant. Per episode ``e`` with ``L = length[e]`` steps:

* ``attrs [E, S, M, D]``, ``agent [E, S, G]`` -- states s^0 … s^L (S = max steps + 1, zero-padded)
* ``actions [E, S-1, A]``, ``rewards [E, S-1, M]`` -- a^t taken in s^t and each object's reward for it
* ``contacts_gripper [E, S-1, M]``, ``contacts_objects [E, S-1, M, M]`` -- who touched during step t
* ``successes [E, S-1]``, ``failures [E, S-1]`` -- the env's ``is_success`` / ``is_failure`` after step t
  (what a learned reward and termination head is trained on; files from before them lack both)
* ``cls [E, M]``, ``present [E, M]``, ``latents [E, M, K]`` (true θ), ``length [E]``, ``success [E]``,
  ``returns [E]``
* pixels only: ``frames [E, S, H, W, 3]`` uint8 and ``masks [E, S, H, W]`` (object index, -1 none, -2 gripper);
  for an env whose goal is an image (Stacking), ``goal_frames [E, H, W, 3]`` and ``goal_masks [E, H, W]``

The file's attributes carry the spec (JSON), env id and arguments, split, seed, policy and counts. It
is written as ``NAME.partial`` and renamed when complete, so a file with the final name is whole; an
interrupted collection keeps its finished episodes in the partial file and resumes from them.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Protocol

import h5py
import numpy as np

from envs.errors import DatasetError, LayoutError
from envs.registry import make
from envs.spec import EnvSpec, ObjectBatch

FORMAT_VERSION = 1
POLICIES = ("random", "scripted", "noisy", "decoy", "sweep", "rearrange", "probe")


class LockstepActor(Protocol):
    """A caller's policy for several episodes at once (a planner batching its searches)."""

    def reset(self) -> None:
        """New episodes begin."""

    def __call__(self, states: list[dict]) -> np.ndarray:
        """One action per running episode, [len(states), A]."""

    def keep(self, rows: list[int]) -> None:
        """Only the episodes at ``rows`` of the last call run on."""


@dataclass
class DatasetSummary:
    path: Path
    env_id: str
    split: str
    episodes: int
    steps: int
    objects: int
    success_rate: float
    mean_return: float
    contact_rate: float  # fraction of steps in which the gripper touched some object
    object_contact_rate: float  # fraction of steps in which two objects touched
    obs_mode: str
    bytes: int
    seconds: float = 0.0


#: noisy: the expert, but each step with this probability a uniform random action instead, and
#: Gaussian noise of this scale on the rest, so the data covers contacts *and* varied states
NOISY_RANDOM, NOISY_SIGMA = 0.05, 0.05
#: noisy, where a box has another object to hit: in this share of episodes the expert pushes one box
#: straight into another object instead of to its goal, so object–object contacts are in the data
NOISY_COLLIDE = 0.5
#: decoy: the share of switches whose own goal is a mid-swing angle (±0.2-0.6 rad) rather than a stop,
#: so the data holds levers at rest anywhere in their swing, not only at the ends the task asks for
DECOY_MID_SWING = 0.5
#: sweep: decoy, but the fingers push a lever where and as fast as the policy drew for it: a point
#: this far from the pivot along the arm (m; the arm spans 1.2-4.5 cm, so some pushes meet the post
#: or pass the tip), a top speed (m per step, up to the gripper's 5 cm) and a gain on the angle
#: error, redrawn with this probability each step; half the draws are the expert's own push. With
#: the fingers low within SWEEP_NEAR of a pivot, a burst of swipes starts with probability
#: SWEEP_SWIPE each step: moves to random points near the pivot at random speeds. The expert alone
#: pushes slowly at 3.4 cm from the pivot, and a model learned from its data predicted turns for fast
#: pushes behind the pivot, where the lever never moves; CEM, whose pushes are fast, planned
#: through them (README, Policies).
SWEEP_CONTACT, SWEEP_SPEED, SWEEP_GAIN, SWEEP_REDRAW = (-0.02, 0.07), (0.003, 0.05), (0.5, 3.0), 0.1
SWEEP_NEAR, SWEEP_LOW, SWEEP_SWIPE, SWEEP_BURST = 0.07, 0.07, 0.15, (3, 10)


def behaviour_policy(
    policy: str,
    action_size: int,
    rng: np.random.Generator,
    expert: Callable[[dict], np.ndarray] | None = None,
    continuous: bool = True,
    rearrange: Callable[[dict, np.random.Generator], np.ndarray] | None = None,
    drive: Callable[[], Any] | None = None,
    decoy: Callable[[dict, np.random.Generator, dict], np.ndarray] | None = None,
) -> Callable[[dict], np.ndarray]:
    """Build a data-collection policy; ``rng`` is the episode's own, so an episode replays alone.

    Without ``expert`` the scripted policy is the Push & Switch one. An env with an expert of its own
    (``env.unwrapped.expert_action``) passes it; with ``continuous=False`` actions are one-hot moves,
    random ones uniform over the moves, and ``noisy`` swaps the expert's move for a random one at times.
    ``rearrange`` is an env's own (``env.unwrapped.rearrange_action``: Stacking moves a random block somewhere).
    ``drive`` gives the Push & Switch expert the env's impedance drive and θ as they are at each step
    (:func:`envs.push_switch.scripted.env_drive`; None where the gripper is a velocity servo).
    ``decoy`` is an env's own too where it has one (``env.unwrapped.decoy_action``: Spriteworld walks to
    sprites drawn at random, the answer among them), its episode memory in a dict, then ``noisy``'s moves.
    """

    def random(state: dict) -> np.ndarray:
        if not continuous:
            a = np.zeros(action_size, np.float32)
            a[rng.integers(action_size)] = 1.0
            return a
        return rng.uniform(-1.0, 1.0, action_size).astype(np.float32)

    if policy == "random":
        return random
    if policy == "rearrange":
        if rearrange is None:
            raise LayoutError("the rearrange policy needs an env that rearranges its objects itself (Stacking)")
        return lambda state: np.asarray(rearrange(state, rng), np.float32)
    if expert is not None:
        if policy == "scripted":
            return expert

        def noisy_expert(state: dict) -> np.ndarray:
            if rng.random() < NOISY_RANDOM:
                return random(state)
            a = np.asarray(expert(state), np.float32)
            if continuous:
                a = np.clip(a + rng.normal(0.0, NOISY_SIGMA, action_size), -1.0, 1.0).astype(np.float32)
            return a

        if policy == "noisy":
            return noisy_expert
        if policy == "decoy" and decoy is not None:
            memo: dict = {}

            def decoy_walk(state: dict) -> np.ndarray:
                a = np.asarray(decoy(state, rng, memo), np.float32)  # drawn every step: the episode replays
                return random(state) if rng.random() < NOISY_RANDOM else a

            return decoy_walk
        if policy in ("decoy", "sweep"):
            raise LayoutError(f"the {policy} policy draws Push & Switch goals; this env's expert has no decoy mode")
        raise LayoutError(f"unknown policy {policy!r}; choose one of {POLICIES}")
    from envs.push_switch.scripted import LEVER_CONTACT, LEVER_GAIN, LEVER_Z, MAX_TURN, K, Probe, scripted_action
    from envs.push_switch.sim import ACTION_SCALE, ANGLE_LIMIT
    from envs.push_switch.task import GOAL_ANGLE_RANGE, GRID, JITTER

    lever_push: list[np.ndarray] = []  # sweep: per object (contact point, top speed, gain)

    def draw_push(n: int) -> np.ndarray:
        drawn = np.stack(
            [rng.uniform(*SWEEP_CONTACT, n), rng.uniform(*SWEEP_SPEED, n), rng.uniform(*SWEEP_GAIN, n)], -1
        )
        own = rng.random(n) < 0.5
        drawn[own] = (LEVER_CONTACT, MAX_TURN, LEVER_GAIN)
        return drawn

    now = drive or (lambda: None)

    def scripted(state: dict) -> np.ndarray:
        if policy != "sweep":
            return scripted_action(state["objects"], state["cls"], state["agent"], drive=now())
        M = len(state["objects"])
        if not lever_push:
            lever_push.append(draw_push(M))
        redraw = rng.random(M) < SWEEP_REDRAW
        lever_push[0][redraw] = draw_push(int(redraw.sum()))
        return scripted_action(state["objects"], state["cls"], state["agent"], lever_push[0], now())

    collide: list[int] = []  # [box, target] once drawn for the episode

    def collision(state: dict) -> np.ndarray | None:
        """The expert pushing one box at another object: the box alone, its goal beyond the target."""
        objects, cls = state["objects"], state["cls"]
        boxes = np.flatnonzero(cls == 0)
        if not collide:
            if len(objects) < 2 or not len(boxes) or rng.random() >= NOISY_COLLIDE:
                collide.append(-1)
            else:
                i = int(rng.choice(boxes))
                collide.extend([i, int(rng.choice([j for j in range(len(objects)) if j != i]))])
        if collide[0] < 0:
            return None
        i, j = collide
        row = objects[i].copy()
        pos, target = row[K : K + 2], objects[j, K : K + 2]
        row[K + 6 : K + 8] = target + (target - pos) / max(float(np.linalg.norm(target - pos)), 1e-6) * 0.1
        d = now()
        alone = None if d is None else replace(d, latents=d.latents[i : i + 1])
        return scripted_action(row[None], cls[i : i + 1], state["agent"], drive=alone)

    if policy == "scripted":
        return scripted
    if policy == "probe":
        return Probe(rng)

    decoys: list[np.ndarray] = []  # the episode's own goals, drawn once

    def decoyed(state: dict) -> dict:
        """The state with each object's goal replaced by one the policy drew itself (``decoy``).

        The dataset still records the env's goals. Pushes toward them would make goal → velocity
        predict the push, and a structure learner would take the policy's habit for physics.
        """
        objects, cls = state["objects"].copy(), state["cls"]
        if not decoys:
            for row, c in zip(objects, cls, strict=True):
                if c == 0:  # a cell other than the box's own, as the task draws goals
                    far = np.linalg.norm(GRID - row[K : K + 2], axis=1) > 0.05
                    goal = GRID[rng.choice(np.flatnonzero(far))] + rng.uniform(-JITTER, JITTER, 2)
                    decoys.append(np.array([*goal, row[K + 8]]))
                else:  # a stop, as the task draws goals, or (DECOY_MID_SWING) a mid-swing angle
                    size = rng.uniform(*GOAL_ANGLE_RANGE) if rng.random() < DECOY_MID_SWING else ANGLE_LIMIT
                    decoys.append(np.array([rng.choice([-1, 1]) * size]))
        for i, (goal, c) in enumerate(zip(decoys, cls, strict=True)):
            if c == 0:
                objects[i, K + 6 : K + 9] = goal
            else:
                objects[i, K + 4] = goal[0]
        return {**state, "objects": objects}

    def nearest_pivot(state: dict) -> tuple[np.ndarray, float] | None:
        """The nearest switch's pivot and its distance from the grip site (xy), or None without switches."""
        grip, rows = state["agent"][:2], state["objects"][state["cls"] == 1, K : K + 2]
        if not len(rows):
            return None
        d = np.linalg.norm(rows - grip, axis=1)
        return rows[d.argmin()], float(d.min())

    def near_lever(state: dict) -> bool:
        near = nearest_pivot(state)
        return near is not None and state["agent"][2] <= SWEEP_LOW and near[1] < SWEEP_NEAR

    def swipe(state: dict) -> np.ndarray:
        """A move at the lever's height, fingers closed, toward a random point near the nearest pivot
        at a random speed: swipes cross the lever's neighbourhood from every side, and stay in it."""
        grip, (pivot, _) = state["agent"][:3], nearest_pivot(state)
        r, phi = SWEEP_NEAR * np.sqrt(rng.random()), rng.uniform(-np.pi, np.pi)
        to = pivot + r * np.array([np.cos(phi), np.sin(phi)]) - grip[:2]
        xy = (
            to / max(float(np.linalg.norm(to)), 1e-6) * min(float(np.linalg.norm(to)), rng.uniform(0.005, ACTION_SCALE))
        )
        z = (LEVER_Z - grip[2]) / ACTION_SCALE
        return np.clip(np.array([*(xy / ACTION_SCALE), z, -1.0]), -1.0, 1.0).astype(np.float32)

    goals = decoyed if policy in ("decoy", "sweep") else (lambda state: state)
    swiping = [0]  # swipes left in the current burst (sweep)

    def noisy(state: dict) -> np.ndarray:
        if rng.random() < NOISY_RANDOM:
            return random(state)
        if policy == "sweep" and swiping[0] == 0 and near_lever(state) and rng.random() < SWEEP_SWIPE:
            swiping[0] = int(rng.integers(SWEEP_BURST[0], SWEEP_BURST[1] + 1))
        if swiping[0] > 0:
            swiping[0] -= 1
            return swipe(state)
        state = goals(state)
        push = collision(state)
        a = scripted(state) if push is None else push
        if not np.any(a[:3]):  # the expert is done: wander (and disturb) until it has work again
            return random(state)
        a = a + rng.normal(0.0, NOISY_SIGMA, action_size)
        return np.clip(a, -1.0, 1.0).astype(np.float32)

    if policy in ("noisy", "decoy", "sweep"):
        return noisy
    raise LayoutError(f"unknown policy {policy!r}; choose one of {POLICIES}")


def env_behaviour(base, policy: str, rng: np.random.Generator) -> Callable[[dict], np.ndarray]:
    """:func:`behaviour_policy` for an (unwrapped) env, with the expert and exploration it has of its own."""
    spec = base.object_spec
    expert = getattr(base, "expert_action", None)
    rearrange = getattr(base, "rearrange_action", None)
    from envs.push_switch.scripted import env_drive

    drive = (lambda: env_drive(base)) if expert is None and rearrange is None else None
    decoy = getattr(base, "decoy_action", None)
    return behaviour_policy(policy, spec.action_size, rng, expert, spec.continuous_actions, rearrange, drive, decoy)


def collect(
    env_id: str,
    episodes: int,
    out: str | os.PathLike,
    policy: str = "random",
    seed: int = 0,
    overwrite: bool = False,
    env_kwargs: dict[str, Any] | None = None,
    progress: bool = True,
    actor: Callable[[], Callable[[dict], np.ndarray]] | None = None,
    lockstep: LockstepActor | None = None,
    together: int = 1,
) -> DatasetSummary:
    """Run ``episodes`` episodes of ``env_id`` with ``policy`` and write them to the HDF5 file ``out``.

    Episode ``e`` is reset with seed ``seed + e`` and its policy draws from its own generator, so
    every episode is reproducible on its own. Work goes to ``out.partial``, which records how many
    episodes are done: an interrupted collection, asked again for the same thing, resumes there.

    ``actor``, if given, makes the caller's own policy for each episode (a planner through a world
    model, say) in place of a named one; ``policy`` is then only the name the file records for it.
    """
    out = Path(out)
    if not isinstance(episodes, int) or isinstance(episodes, bool) or episodes <= 0:
        raise LayoutError(f"--episodes must be a positive integer, got {episodes!r}")
    if not isinstance(seed, int) or seed < 0:
        raise LayoutError(f"--seed must be a non-negative integer, got {seed!r}")
    if actor is not None and lockstep is not None:
        raise LayoutError("pass a caller's actor or a lockstep actor, not both")
    if not isinstance(together, int) or together < 1:
        raise LayoutError(f"together must be a positive integer, got {together!r}")
    actor_given = actor is not None or lockstep is not None
    if not actor_given and policy not in POLICIES:
        raise LayoutError(f"unknown policy {policy!r}; choose one of {POLICIES}")
    if actor_given and policy in POLICIES:
        raise LayoutError(f"a caller's actor needs a name of its own, not the built-in policy {policy!r}")
    if out.exists() and not overwrite:
        raise DatasetError(f"{out} already exists; pass --overwrite to replace it")
    env_kwargs = dict(env_kwargs or {})
    env = make(env_id, **env_kwargs)
    base = env.unwrapped
    spec: EnvSpec = base.object_spec
    task = base.task
    S, M, D = task.max_steps + 1, task.n_objects, spec.D
    pixels = base.obs_mode == "pixels"
    if lockstep is not None and pixels:
        env.close()
        raise LayoutError("a lockstep actor runs symbolic envs only (obs_mode='symbolic')")
    request = json.dumps(
        {
            "env_id": env_id,
            "env_kwargs": env_kwargs,
            "policy": policy,
            "seed": seed,
            "episodes": episodes,
            "format_version": FORMAT_VERSION,
        },
        sort_keys=True,
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".partial")
    t0 = time.perf_counter()
    try:
        f = open_partial(tmp, request)
        with f:
            E = episodes
            if "attrs" not in f:
                goal = pixels and hasattr(base, "goal_image")  # an env whose goal is an image (Stacking)
                create_arrays(f, E, S, M, D, spec, base.image_size if pixels else 0, goal=goal)
                f.attrs.update({"request": request, "episodes_done": 0})
            start = int(f.attrs["episodes_done"])
            bar = _progress(progress, E, f"collect {env_id}", start)
            if lockstep is not None:
                envs = [env] + [make(env_id, **env_kwargs) for _ in range(min(together, E - start) - 1)]
                try:
                    for e in range(start, E, together):
                        n = min(together, E - e)
                        _write_episodes_together(f, e, envs[:n], seed, spec, S, M, D, lockstep)
                        f.attrs["episodes_done"] = e + n
                        f.flush()
                        for _ in range(n):
                            bar.advance()
                finally:
                    for other in envs[1:]:
                        other.close()
            else:
                for e in range(start, E):
                    _write_episode(f, e, env, seed, policy, spec, S, M, D, pixels, actor)
                    f.attrs["episodes_done"] = e + 1
                    f.flush()
                    bar.advance()
            bar.close()
            f.attrs.update(
                {
                    "format_version": FORMAT_VERSION,
                    "spec": spec.to_json(),
                    "env_id": env_id,
                    "env_kwargs": json.dumps(env_kwargs, sort_keys=True),
                    "split": task.split,
                    "seed": seed,
                    "policy": policy,
                    "n_episodes": E,
                    "n_steps": int(f["length"][:].sum()),
                    "max_steps": S - 1,
                    "obs_mode": base.obs_mode,
                    "complete": True,
                }
            )
        os.replace(tmp, out)
    finally:
        env.close()
    summary = summarize(out)
    summary.seconds = time.perf_counter() - t0
    return summary


def write_dataset(
    out: str | os.PathLike,
    spec: EnvSpec,
    attrs: np.ndarray,
    cls: np.ndarray,
    present: np.ndarray | None = None,
    actions: np.ndarray | None = None,
    agent: np.ndarray | None = None,
    rewards: np.ndarray | None = None,
    latents: np.ndarray | None = None,
    lengths: np.ndarray | None = None,
    source: str = "arrays",
    overwrite: bool = False,
) -> DatasetSummary:
    """Write your own trajectories as a dataset the world models train on (``daft-rl dataset``).

    ``attrs [E, S, M, spec.D]``: the states s^0 … s^L of each episode in the spec's padded layout
    (each class's attributes in its order, :meth:`ObjectClass.slices`), zero-padded past its length; ``cls [E, M]``
    (or ``[M]``, the same in every episode). The rest may be left out: ``present`` (all objects),
    ``actions [E, S-1, A]`` and ``agent [E, S, G]`` (zeros; required when the spec has an action or an
    agent), ``rewards [E, S-1, M]`` (zeros), ``latents [E, M, K]`` (true θ where known, else zeros: the
    θ probe then has nothing to score), ``lengths [E]`` (S - 1 steps each). Shapes and values are checked
    before anything is written; a file already at ``out`` is kept unless ``overwrite``.
    """
    out = Path(out)
    if out.exists() and not overwrite:
        raise DatasetError(f"{out} exists; pass overwrite=True (--overwrite) to replace it")

    def arr(name: str, x: Any, shape: tuple[int, ...], dtype: Any) -> np.ndarray:
        a = np.asarray(x, dtype=dtype)
        if a.shape != shape:
            raise DatasetError(f"{name}: expected shape {shape}, got {a.shape}")
        if a.dtype.kind == "f" and not np.isfinite(a).all():
            raise DatasetError(f"{name}: holds NaN or infinite values")
        return a

    a = np.asarray(attrs, np.float32)
    if a.ndim != 4 or a.shape[-1] != spec.D or a.shape[1] < 2:
        raise DatasetError(
            f"attrs: expected [episodes, steps + 1 ≥ 2, objects, {spec.D}] for spec {spec.name!r}, got {a.shape}"
        )
    E, S, M, _ = a.shape
    A, G, K = spec.action_size, spec.agent_size, len(spec.latent_names)
    if M > spec.max_objects:
        raise DatasetError(f"attrs: {M} objects, spec {spec.name!r} allows {spec.max_objects}")
    for name, x, size in (("actions", actions, A), ("agent", agent, G)):
        if x is None and size:
            raise DatasetError(f"{name}: spec {spec.name!r} has {size} numbers of it per step; pass them")
    c = np.asarray(cls)
    c = arr("cls", np.broadcast_to(c, (E, M)) if c.shape == (M,) else c, (E, M), np.int64)
    if ((c < 0) | (c >= spec.n_classes)).any():
        raise DatasetError(f"cls: class ids must lie in 0..{spec.n_classes - 1}")
    pres = arr("present", np.ones((E, M)) if present is None else present, (E, M), np.int8)
    acts = arr("actions", np.zeros((E, S - 1, A)) if actions is None else actions, (E, S - 1, A), np.float32)
    ag = arr("agent", np.zeros((E, S, G)) if agent is None else agent, (E, S, G), np.float32)
    rew = arr("rewards", np.zeros((E, S - 1, M)) if rewards is None else rewards, (E, S - 1, M), np.float32)
    lat = arr("latents", np.zeros((E, M, K)) if latents is None else latents, (E, M, K), np.float32)
    lng = arr("lengths", np.full(E, S - 1) if lengths is None else lengths, (E,), np.int64)
    if ((lng < 1) | (lng > S - 1)).any():
        raise DatasetError(f"lengths: each episode has 1 to {S - 1} steps (attrs holds {S} states)")
    arr("attrs", a, (E, S, M, spec.D), np.float32)
    tmp = out.with_name(out.name + ".partial")
    out.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(tmp, "w") as f:
        create_arrays(f, E, S, M, spec.D, spec, 0)
        f["attrs"][:], f["agent"][:], f["actions"][:], f["rewards"][:] = a, ag, acts, rew
        f["cls"][:], f["present"][:], f["latents"][:], f["length"][:] = c, pres, lat, lng
        f["success"][:] = False
        f["returns"][:] = np.array([rew[e, : lng[e]].sum() for e in range(E)], np.float32)
        f.attrs.update(
            {
                "format_version": FORMAT_VERSION,
                "spec": spec.to_json(),
                "env_id": source,
                "env_kwargs": "{}",
                "split": source,
                "seed": 0,
                "policy": source,
                "n_episodes": E,
                "n_steps": int(lng.sum()),
                "max_steps": S - 1,
                "obs_mode": "symbolic",
                "complete": True,
            }
        )
    os.replace(tmp, out)
    return summarize(out)


def open_partial(tmp: Path, request: str) -> h5py.File:
    """The partial file of this very request, to resume; anything else there is started afresh."""
    if tmp.exists():
        try:
            f = h5py.File(tmp, "a")
            if f.attrs.get("request") == request:
                return f
            f.close()
        except OSError:  # cut off mid-write: nothing in it can be trusted
            pass
        tmp.unlink()
    return h5py.File(tmp, "w")


def create_arrays(
    f: h5py.File,
    E: int,
    S: int,
    M: int,
    D: int,
    spec: EnvSpec,
    image_size: int,
    extra: dict[str, tuple[tuple[int, ...], Any]] | None = None,
    goal: bool = False,
) -> None:
    """The arrays of a dataset file (the module doc), one episode a chunk; ``extra``: name → (shape, dtype)
    of arrays a writer adds (the encode stage's per-step presence); ``goal``: each episode's goal image
    and its masks (pixel files of an env whose goal is an image)."""

    def ds(name: str, shape: tuple[int, ...], dtype: Any) -> None:
        if 0 in shape:  # e.g. latents of an env without any: HDF5 cannot chunk (or compress) an empty dim
            f.create_dataset(name, shape=shape, dtype=dtype)
            return
        chunks = (1, *shape[1:]) if len(shape) > 1 else None  # one episode a chunk
        f.create_dataset(
            name, shape=shape, dtype=dtype, chunks=chunks, compression="gzip", compression_opts=4, shuffle=True
        )

    ds("attrs", (E, S, M, D), np.float32)
    ds("agent", (E, S, spec.agent_size), np.float32)
    ds("actions", (E, S - 1, spec.action_size), np.float32)
    ds("rewards", (E, S - 1, M), np.float32)
    ds("contacts_gripper", (E, S - 1, M), bool)
    ds("contacts_objects", (E, S - 1, M, M), bool)
    ds("successes", (E, S - 1), bool)
    ds("failures", (E, S - 1), bool)
    ds("cls", (E, M), np.int64)
    ds("present", (E, M), np.int8)
    ds("latents", (E, M, len(spec.latent_names)), np.float32)
    ds("length", (E,), np.int64)
    ds("success", (E,), bool)
    ds("returns", (E,), np.float32)
    if image_size:
        ds("frames", (E, S, image_size, image_size, 3), np.uint8)
        ds("masks", (E, S, image_size, image_size), np.int16)
        if goal:
            ds("goal_frames", (E, image_size, image_size, 3), np.uint8)
            ds("goal_masks", (E, image_size, image_size), np.int16)
    for name, (shape, dtype) in (extra or {}).items():
        ds(name, shape, dtype)


def _write_episode(
    f: h5py.File,
    e: int,
    env,
    seed: int,
    policy: str,
    spec: EnvSpec,
    S: int,
    M: int,
    D: int,
    pixels: bool,
    actor: Callable[[], Callable[[dict], np.ndarray]] | None = None,
) -> None:
    base = env.unwrapped
    if actor is not None:
        act = actor()
    else:
        act = env_behaviour(base, policy, np.random.default_rng([seed, e]))
    obs, info = env.reset(seed=seed + e)
    state = info["objects"] if pixels else obs
    ep = _Episode(S, M, D, spec, pixels, base.image_size)
    ep.record_state(0, state, obs if pixels else None, info)
    ep.goal = (info["goal_image"], info["goal_masks"]) if pixels and "goal_image" in info else None
    ret, t = 0.0, 0
    while True:
        a = np.asarray(act(state), np.float32)
        obs, r, terminated, truncated, info = env.step(a)
        state = info["objects"] if pixels else obs
        ep.record_step(t, a, info)
        t += 1
        ep.record_state(t, state, obs if pixels else None, info)
        ret += r
        if terminated or truncated:
            break
    _store(f, e, ep, state, info, t, ret, pixels)


def _write_episodes_together(
    f: h5py.File,
    start: int,
    envs: Sequence[Any],
    seed: int,
    spec: EnvSpec,
    S: int,
    M: int,
    D: int,
    actor: LockstepActor,
) -> None:
    """Episodes ``start … start + len(envs) - 1``, one per env, in lockstep: one batched decision of
    ``actor`` per step for the episodes still running (symbolic observations)."""
    n = len(envs)
    states = [env.reset(seed=seed + start + i)[0] for i, env in enumerate(envs)]
    eps = [_Episode(S, M, D, spec, False, 0) for _ in range(n)]
    infos: list[dict] = [{} for _ in range(n)]
    for ep, state in zip(eps, states, strict=True):
        ep.record_state(0, state, None, {})
    t, ret = np.zeros(n, int), np.zeros(n)
    actor.reset()
    active = list(range(n))
    while active:
        actions = np.asarray(actor([states[i] for i in active]), np.float32)
        still = []
        for row, i in enumerate(active):
            states[i], r, terminated, truncated, infos[i] = envs[i].step(actions[row])
            eps[i].record_step(t[i], actions[row], infos[i])
            t[i] += 1
            eps[i].record_state(t[i], states[i], None, infos[i])
            ret[i] += r
            if not (terminated or truncated):
                still.append(row)
        if len(still) < len(active):
            actor.keep(still)
            active = [active[row] for row in still]
    for i in range(n):
        _store(f, start + i, eps[i], states[i], infos[i], int(t[i]), float(ret[i]), False)


def _store(f: h5py.File, e: int, ep: _Episode, state: dict, info: dict, t: int, ret: float, pixels: bool) -> None:
    """Episode ``e``'s buffers into the file; ``state``/``info`` are its last step's."""
    f["attrs"][e], f["agent"][e], f["actions"][e], f["rewards"][e] = ep.attrs, ep.agent, ep.actions, ep.rewards
    f["contacts_gripper"][e], f["contacts_objects"][e] = ep.cg, ep.co
    if "successes" in f:  # a partial file begun before these arrays existed resumes without them
        f["successes"][e], f["failures"][e] = ep.successes, ep.failures
    f["cls"][e], f["present"][e], f["latents"][e] = state["cls"], state["present"], info["latents"]
    f["length"][e], f["success"][e], f["returns"][e] = t, bool(info["is_success"]), ret
    if pixels:
        f["frames"][e], f["masks"][e] = ep.frames, ep.masks
        if "goal_frames" in f and ep.goal is not None:
            f["goal_frames"][e], f["goal_masks"][e] = ep.goal


class _Episode:
    """Buffers of one episode, filled step by step and written to the file in one go."""

    def __init__(self, S: int, M: int, D: int, spec: EnvSpec, pixels: bool, size: int):
        self.attrs = np.zeros((S, M, D), np.float32)
        self.agent = np.zeros((S, spec.agent_size), np.float32)
        self.actions = np.zeros((S - 1, spec.action_size), np.float32)
        self.rewards = np.zeros((S - 1, M), np.float32)
        self.cg = np.zeros((S - 1, M), bool)
        self.co = np.zeros((S - 1, M, M), bool)
        self.successes = np.zeros(S - 1, bool)
        self.failures = np.zeros(S - 1, bool)
        self.goal: tuple[np.ndarray, np.ndarray] | None = None  # the goal image and its masks
        if pixels:
            self.frames = np.zeros((S, size, size, 3), np.uint8)
            self.masks = np.full((S, size, size), -1, np.int16)

    def record_state(self, t: int, state: dict[str, np.ndarray], frame: np.ndarray | None, info: dict) -> None:
        self.attrs[t], self.agent[t] = state["objects"], state["agent"]
        if frame is not None:
            self.frames[t], self.masks[t] = frame, info["masks"]

    def record_step(self, t: int, action: np.ndarray, info: dict) -> None:
        self.actions[t], self.rewards[t] = action, info["rewards"]
        self.cg[t], self.co[t] = info["contacts_gripper"], info["contacts_objects"]
        self.successes[t], self.failures[t] = bool(info["is_success"]), bool(info.get("is_failure", False))


class _progress:
    """A rich progress bar (or nothing), so collection shows how far it is."""

    def __init__(self, enabled: bool, total: int, label: str, done: int = 0):
        self.p = None
        if enabled:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

            self.p = Progress(
                "[progress.description]{task.description}",
                BarColumn(),
                MofNCompleteColumn(),
                TimeRemainingColumn(),
                transient=False,
            )
            self.p.start()
            self.task = self.p.add_task(label, total=total, completed=done)

    def advance(self) -> None:
        if self.p is not None:
            self.p.advance(self.task)

    def close(self) -> None:
        if self.p is not None:
            self.p.stop()


# --------------------------------------------------------------------------- reading
REQUIRED = ("attrs", "agent", "actions", "rewards", "cls", "present", "latents", "length", "success", "returns")


def open_dataset(path: str | os.PathLike, spec: EnvSpec | None = None) -> h5py.File:
    """Open a dataset file for reading, checking that it is whole and (optionally) of ``spec``."""
    path = Path(path)
    if not path.exists():
        partial = path.with_name(path.name + ".partial")
        hint = (
            f" ({partial.name} is there: its collection was interrupted; run the same collect again to resume)"
            if partial.exists()
            else ""
        )
        raise DatasetError(f"no dataset at {path}{hint}")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise DatasetError(f"{path} is not a readable HDF5 dataset (truncated or corrupt?): {e}") from e
    try:
        a = f.attrs
        if not a.get("complete", False):
            raise DatasetError(f"{path} is incomplete: its collection did not finish")
        if int(a.get("format_version", -1)) != FORMAT_VERSION:
            raise DatasetError(
                f"{path} has format version {a.get('format_version')}, this daft-rl reads version {FORMAT_VERSION}"
            )
        missing = [k for k in REQUIRED if k not in f]
        if missing:
            raise DatasetError(f"{path} lacks the arrays {missing}")
        E = int(a["n_episodes"])
        for k in REQUIRED:
            if f[k].shape[0] != E:
                raise DatasetError(f"{path}: {k} holds {f[k].shape[0]} episodes, the header says {E}")
        file_spec = EnvSpec.from_json(a["spec"])
        if spec is not None and not spec.compatible(file_spec):
            raise DatasetError(
                f"{path} was collected for spec {file_spec.name!r} with other classes or "
                f"attributes than the expected spec {spec.name!r}"
            )
        # reading the last chunk of every array touches the end of the file: a cut-off file fails here
        for k in REQUIRED:
            f[k][E - 1]
    except DatasetError:
        f.close()
        raise
    except (OSError, KeyError, ValueError) as e:
        f.close()
        raise DatasetError(f"{path} is damaged (truncated or corrupt?): {e}") from e
    return f


def file_spec(path: str | os.PathLike) -> EnvSpec:
    with open_dataset(path) as f:
        return EnvSpec.from_json(f.attrs["spec"])


def summarize(path: str | os.PathLike) -> DatasetSummary:
    with open_dataset(path) as f:
        a = f.attrs
        length = f["length"][:]
        cg, co = f["contacts_gripper"][:], f["contacts_objects"][:]
        touches = sum(int(cg[e, : length[e]].any(-1).sum()) for e in range(len(length)))
        bumps = sum(int(co[e, : length[e]].any((-1, -2)).sum()) for e in range(len(length)))
        steps = max(int(length.sum()), 1)
        return DatasetSummary(
            Path(path),
            a["env_id"],
            a["split"],
            int(a["n_episodes"]),
            int(a["n_steps"]),
            f["attrs"].shape[2],
            float(f["success"][:].mean()),
            float(f["returns"][:].mean()),
            touches / steps,
            bumps / steps,
            a["obs_mode"],
            Path(path).stat().st_size,
        )


class TrajectoryWindows:
    """All windows of ``window`` consecutive steps in some episodes of one file (a torch-style dataset).

    ``skip_success`` leaves out the windows with a step that reaches the goal (a sparse task's
    Step 1, D.2.3). Item ``k`` is a dict with ``attrs [T, M, D]``, ``agent [T, G]``, ``actions [T, A]``,
    ``rewards [T, M]``, ``cls [M]``, ``present [M]``, ``latents [M, K]``, ``contacts_gripper [T, M]``,
    ``contacts_objects [T, M, M]`` and, for pixel files, ``frames [T, H, W, 3]`` and ``masks [T, H, W]``.
    Every state in a window has its action, so the model pairs (s^t, a^t) → s^{t+1} inside a window of T states.
    The symbolic arrays are read into memory on first use (each process its own copy); frames and
    masks are read from the file per window.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        window: int,
        spec: EnvSpec | None = None,
        episodes: Sequence[int] | None = None,
        skip_success: bool = False,
    ):
        self.path = Path(path)
        if window < 1:
            raise DatasetError(f"window must be ≥ 1, got {window}")
        with open_dataset(self.path, spec) as f:
            self.spec = EnvSpec.from_json(f.attrs["spec"])
            length = f["length"][:]
            self.pixels = "frames" in f
            self.n_objects = f["attrs"].shape[2]
            # skip_success: no window holds a step that reaches the goal (D.2.3, Spriteworld's Step 1)
            hit = f["successes"][:] if skip_success and "successes" in f else None
        eps = range(len(length)) if episodes is None else episodes
        self.index = [
            (e, t)
            for e in eps
            for t in range(0, int(length[e]) - window + 1)
            if hit is None or not hit[e, t : t + window - 1].any()
        ]
        if not self.index:
            raise DatasetError(f"{self.path}: no episode has {window} steps (longest: {int(length.max())})")
        self.window = window
        self._f: h5py.File | None = None
        self._cache: dict[str, np.ndarray] | None = None

    def __len__(self) -> int:
        return len(self.index)

    _STEPWISE = ("attrs", "agent", "actions", "rewards", "contacts_gripper", "contacts_objects")
    _PER_EPISODE = ("cls", "present", "latents")

    def __getitem__(self, k: int) -> dict[str, np.ndarray]:
        if self._f is None:  # opened lazily, so each DataLoader worker has its own handle
            self._f = h5py.File(self.path, "r")
            # the symbolic arrays are small: read once, since an h5py read per field and window cost
            # more than the model's training step (Step 1: 0.36 s of reads against 0.23 s a batch)
            self._cache = {name: self._f[name][:] for name in (*self._STEPWISE, *self._PER_EPISODE)}
        f, c, (e, t) = self._f, self._cache, self.index[k]
        assert c is not None
        sl = slice(t, t + self.window)
        # copies, so a caller that edits an item in place cannot change the cache
        item = {name: c[name][e, sl].copy() for name in self._STEPWISE}
        item.update({name: c[name][e].copy() for name in self._PER_EPISODE})
        if self.pixels:  # frames stay on disk: they are the large part
            item["frames"], item["masks"] = f["frames"][e, sl], f["masks"][e, sl]
        return item

    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "_f": None, "_cache": None}


def collate(items: Sequence[dict[str, np.ndarray]]) -> ObjectBatch:
    """Stack windows into an :class:`ObjectBatch` of torch tensors, padding object slots to the largest M."""
    import torch

    M = max(it["cls"].shape[0] for it in items)

    def pad(x: np.ndarray, axes: Sequence[int], fill: float = 0) -> np.ndarray:
        if all(x.shape[ax] == M for ax in axes):
            return x
        widths = [(0, 0)] * x.ndim
        for ax in axes:
            widths[ax] = (0, M - x.shape[ax])
        return np.pad(x, widths, constant_values=fill)

    obj_axes = {
        "attrs": [1],
        "rewards": [1],
        "contacts_gripper": [1],
        "contacts_objects": [1, 2],
        "cls": [0],
        "present": [0],
        "latents": [0],
    }
    stacked = {}
    for name in items[0]:
        arrs = [pad(it[name], obj_axes[name]) if name in obj_axes else it[name] for it in items]
        stacked[name] = torch.from_numpy(np.stack(arrs))
    core = ("attrs", "cls", "present", "actions", "rewards", "agent")
    return ObjectBatch(
        attrs=stacked["attrs"],
        cls=stacked["cls"],
        present=stacked["present"].bool(),
        actions=stacked["actions"],
        rewards=stacked["rewards"],
        agent=stacked["agent"],
        extras={k: v for k, v in stacked.items() if k not in core},
    )
