"""The observation spaces every env of the project shares, built from its spec."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from envs.errors import LayoutError
from envs.spec import EnvSpec

OBS_MODES = ("symbolic", "pixels")


def check_rendering(obs_mode: str, image_size: int, render_mode: str | None) -> None:
    """The observation and rendering arguments every env takes, checked alike: a clear error naming the bad one."""
    if obs_mode not in OBS_MODES:
        raise LayoutError(f"obs_mode must be one of {OBS_MODES}, got {obs_mode!r}")
    if not isinstance(image_size, int) or isinstance(image_size, bool) or image_size < 8:
        raise LayoutError(f"image_size must be an integer ≥ 8, got {image_size!r}")
    if render_mode not in (None, "rgb_array"):
        raise LayoutError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")


def observation_spaces(
    spec: EnvSpec, n_objects: int, obs_mode: str, image_size: int
) -> tuple[spaces.Dict, spaces.Space]:
    """The symbolic object batch's space, and the env's observation space (that one, or RGB frames)."""
    M, D = n_objects, spec.D
    symbolic = spaces.Dict(
        {
            "objects": spaces.Box(-np.inf, np.inf, (M, D), np.float32),
            "cls": spaces.MultiDiscrete([spec.n_classes] * M),
            "present": spaces.MultiBinary(M),
            "agent": spaces.Box(-np.inf, np.inf, (spec.agent_size,), np.float32),
        }
    )
    if obs_mode == "symbolic":
        return symbolic, symbolic
    return symbolic, spaces.Box(0, 255, (image_size, image_size, 3), np.uint8)
