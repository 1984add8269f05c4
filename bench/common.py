"""What the timing scripts share: their common arguments, and the config and threads they set up."""

from __future__ import annotations

import argparse

import torch

from pipelines.config import Config, load_config


def add_run_arguments(ap: argparse.ArgumentParser, repeats: int = 3) -> None:
    """``--threads``, ``--repeats``, ``--config``, ``--profile`` and ``--set``, as every timing script takes them."""
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=repeats)
    ap.add_argument("--config", default="configs/push_switch.yaml")
    ap.add_argument("--profile", default="cpu")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config overrides")


def setup(args: argparse.Namespace) -> Config:
    """Torch on ``--threads`` threads, seeded; the config the arguments name."""
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    return load_config(args.config, args.profile, args.set)
