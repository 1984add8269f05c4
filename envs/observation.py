"""The observation spaces every env of the project shares, built from its spec."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from envs.spec import EnvSpec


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
