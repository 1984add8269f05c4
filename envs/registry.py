"""The gymnasium registration grid and a ``make`` that turns gymnasium's errors into clear ones."""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from envs.errors import DaftError, LayoutError

PUSH_SWITCH = "envs.push_switch.env:PushSwitchEnv"
SPRITEWORLD = "envs.spriteworld.env:SpriteworldEnv"
STACKING = "envs.stacking.env:StackingEnv"

#: Push & Switch tasks of the appendix's tables: name → (boxes, switches)
PUSH_SWITCH_TASKS: dict[str, tuple[int, int]] = {
    "2P": (2, 0),
    "3P": (3, 0),
    "2S": (0, 2),
    "3S": (0, 3),
    "2P2S": (2, 2),
    "3P3S": (3, 3),
}


#: Spriteworld (OCRL) tasks and splits: id part → kwarg value
SPRITEWORLD_TASKS: dict[str, str] = {
    "ObjectGoal": "object_goal",
    "ObjectInteraction": "object_interaction",
    "ObjectComparison": "object_comparison",
    "PropertyComparison": "property_comparison",
}
SPRITEWORLD_SPLITS: dict[str, str] = {
    "Train": "train",
    "UnseenCount": "unseen_count",
    "UnseenColourShape": "unseen_colour_shape",
}


def _spriteworld_grid() -> dict[str, dict[str, Any]]:
    grid: dict[str, dict[str, Any]] = {"daft/Spriteworld-v0": {}}
    for name, task in SPRITEWORLD_TASKS.items():
        for split_name, split in SPRITEWORLD_SPLITS.items():
            grid[f"daft/Spriteworld-{name}-{split_name}-v0"] = {"task": task, "split": split}
        # D_single of each task (D.2.3): one sprite of the training colours and shapes
        grid[f"daft/Spriteworld-{name}-Single-v0"] = {"task": task, "single_object": True}
    # the object-interaction one under its first name: one sprite to push onto a goal
    grid["daft/Spriteworld-Single-v0"] = {"task": "object_interaction", "single_object": True}
    return grid


#: Stacking block counts (D.2.1: stacks of m blocks); the tables report 2, 4 and 8
STACKING_BLOCKS = tuple(range(2, 9))


def _stacking_grid() -> dict[str, dict[str, Any]]:
    grid: dict[str, dict[str, Any]] = {"daft/Stacking-v0": {}}
    for n in STACKING_BLOCKS:
        grid[f"daft/Stacking-{n}B-v0"] = {"n_blocks": n}
        grid[f"daft/Stacking-{n}B-UnseenMass-v0"] = {"n_blocks": n, "masses": "test"}
    # D_single (D.2.3): one block a trajectory, training masses
    grid["daft/Stacking-Single-v0"] = {"single_object": True}
    return grid


def _grid(version: int, extra: dict[str, Any]) -> dict[str, dict[str, Any]]:
    v = f"v{version}"
    grid: dict[str, dict[str, Any]] = {f"daft/PushSwitch-{v}": {**extra}}
    for name, (n, m) in PUSH_SWITCH_TASKS.items():
        grid[f"daft/PushSwitch-{name}-{v}"] = {"n_boxes": n, "n_switches": m, **extra}
        grid[f"daft/PushSwitch-{name}-L-{v}"] = {"n_boxes": n, "n_switches": m, "latents": "test", **extra}
    grid[f"daft/PushSwitch-Single-{v}"] = {"single_object": True, **extra}
    grid[f"daft/PushSwitch-Single-L-{v}"] = {"single_object": True, "latents": "test", **extra}
    return grid


_SPRITEWORLD_IDS = _spriteworld_grid()
_STACKING_IDS = _stacking_grid()
#: the current ids: Push & Switch v2 (switch goals at the lever's stops, held exactly) and v3 (v2 with a
#: gripper whose push is a force, so θ acts: envs/push_switch/sim.py, PHYSICS), Spriteworld, Stacking
ENV_IDS: dict[str, dict[str, Any]] = {
    **_grid(2, {}),
    **_grid(3, {"physics": "v3"}),
    **_SPRITEWORLD_IDS,
    **_STACKING_IDS,
}
#: earlier versions, made on request but not listed, whose datasets and results are not comparable
#: with v2's: v1 drew switch goals anywhere in ±(0.2–0.6) rad and let a hard push overrun a lever's
#: stop; v0 also accumulated the servo target, which the observation does not show
_V1 = {"switch_goals": "range", "lever_stops": "soft"}
LEGACY_IDS: dict[str, dict[str, Any]] = {**_grid(1, _V1), **_grid(0, {"servo": "accumulate", **_V1})}
_ALL_IDS = {**ENV_IDS, **LEGACY_IDS}
#: env id → the gymnasium entry point of its env class
ENTRY_POINTS: dict[str, str] = {
    i: SPRITEWORLD if i in _SPRITEWORLD_IDS else STACKING if i in _STACKING_IDS else PUSH_SWITCH for i in _ALL_IDS
}


def episode_limit(env_id: str, kwargs: dict[str, Any] | None = None) -> int | None:
    """The ``max_episode_steps`` of a Push & Switch id (made with ``kwargs``), for gymnasium's TimeLimit:
    ``max_steps`` where given, else the appendix's length of its task; None for the other benchmarks,
    and for the bare id (its task is whatever its arguments say) unless they are given."""
    if ENTRY_POINTS.get(env_id) != PUSH_SWITCH:
        return None
    from envs.push_switch.task import episode_steps

    args = {**_ALL_IDS[env_id], **(kwargs or {})}
    steps = args.get("max_steps")
    if steps is not None:  # a bad value is the env's to name
        return steps if isinstance(steps, int) and not isinstance(steps, bool) and steps > 0 else None
    if not {"n_boxes", "single_object"} & set(args):
        return None  # the bare id as registered: its layout comes with make's arguments
    return episode_steps(args.get("n_boxes", 2), args.get("n_switches", 0), bool(args.get("single_object")))


def register_all() -> None:
    for env_id, kwargs in _ALL_IDS.items():
        if env_id not in gym.registry:
            gym.register(
                env_id,
                entry_point=ENTRY_POINTS[env_id],
                kwargs=kwargs,
                disable_env_checker=True,
                max_episode_steps=episode_limit(env_id),
            )


def make(env_id: str, **kwargs: Any) -> gym.Env:
    """``gymnasium.make`` for the project's ids, with an error naming the id or argument that is wrong;
    gymnasium's TimeLimit follows the arguments (``max_steps``, the task's objects)."""
    if env_id not in _ALL_IDS:
        raise LayoutError(f"unknown env id {env_id!r}; known ids: {', '.join(ENV_IDS)}")
    limit = episode_limit(env_id, kwargs)
    try:
        if limit is not None:
            return gym.make(env_id, max_episode_steps=limit, **kwargs)
        return gym.make(env_id, **kwargs)
    except TypeError as e:  # an unknown keyword argument
        raise LayoutError(f"bad argument for {env_id}: {e}") from e
    except DaftError:
        raise
