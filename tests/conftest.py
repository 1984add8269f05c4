"""Shared fixtures: small datasets collected once per test session."""

from __future__ import annotations

import warnings

import pytest
import torch

import envs  # noqa: F401  (registers the env grid)
from envs.datasets import collect

# the suite's models are small: one thread is as fast, and two oversubscribe a 2-core machine that
# also runs a training in the background
torch.set_num_threads(1)
warnings.filterwarnings("ignore", message=".*observation space (minimum|maximum) value is.*")


@pytest.fixture(scope="session")
def multi_dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "2p2s.h5"
    collect("daft/PushSwitch-2P2S-v0", episodes=4, out=path, policy="random", seed=3, progress=False)
    return path


@pytest.fixture(scope="session")
def pixel_dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "2p_pixels.h5"
    collect(
        "daft/PushSwitch-2P-v0",
        episodes=2,
        out=path,
        policy="scripted",
        seed=0,
        progress=False,
        env_kwargs={"obs_mode": "pixels", "image_size": 32},
    )
    return path
