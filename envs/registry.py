"""The gymnasium registration grid and a ``make`` that turns gymnasium's errors into clear ones."""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from envs.errors import DaftError, LayoutError

PUSH_SWITCH = "envs.push_switch.env:PushSwitchEnv"

#: Push & Switch tasks of the appendix's tables: name → (boxes, switches)
PUSH_SWITCH_TASKS: dict[str, tuple[int, int]] = {
    "2P": (2, 0),
    "3P": (3, 0),
    "2S": (0, 2),
    "3S": (0, 3),
    "2P2S": (2, 2),
    "3P3S": (3, 3),
}


def _grid() -> dict[str, dict[str, Any]]:
    grid: dict[str, dict[str, Any]] = {"daft/PushSwitch-v0": {}}
    for name, (n, m) in PUSH_SWITCH_TASKS.items():
        grid[f"daft/PushSwitch-{name}-v0"] = {"n_boxes": n, "n_switches": m}
        grid[f"daft/PushSwitch-{name}-L-v0"] = {"n_boxes": n, "n_switches": m, "latents": "test"}
    grid["daft/PushSwitch-Single-v0"] = {"single_object": True}
    grid["daft/PushSwitch-Single-L-v0"] = {"single_object": True, "latents": "test"}
    return grid


ENV_IDS: dict[str, dict[str, Any]] = _grid()


def register_all() -> None:
    for env_id, kwargs in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(env_id, entry_point=PUSH_SWITCH, kwargs=kwargs, disable_env_checker=True)


def make(env_id: str, **kwargs: Any) -> gym.Env:
    """``gymnasium.make`` for the project's ids, with an error naming the id or argument that is wrong."""
    if env_id not in ENV_IDS:
        raise LayoutError(f"unknown env id {env_id!r}; known ids: {', '.join(ENV_IDS)}")
    try:
        return gym.make(env_id, **kwargs)
    except TypeError as e:  # an unknown keyword argument
        raise LayoutError(f"bad argument for {env_id}: {e}") from e
    except DaftError:
        raise
