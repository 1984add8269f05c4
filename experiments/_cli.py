"""The command-line options the experiments share."""

from __future__ import annotations

import argparse


def run_parser(description: str, method: bool = True) -> argparse.ArgumentParser:
    """The options of an experiment that studies a run directory's models: ``--run-dir``, ``--method``
    (the world model: daft or a baseline), ``--config`` and ``--profile`` (those the run directory was
    made with) and ``--set`` overrides."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--run-dir", required=True, help="a run directory with trained world models (`daft-rl model`)")
    if method:
        ap.add_argument("--method", default="daft", help="whose world model: daft (default) or a baseline")
    add_config_options(ap)
    return ap


def add_config_options(ap: argparse.ArgumentParser) -> None:
    """``--config``, ``--profile`` and repeatable ``--set KEY=VALUE`` overrides, as the pipeline takes them."""
    ap.add_argument("--config", default="configs/push_switch.yaml")
    ap.add_argument("--profile", default="cpu")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config overrides (repeatable)")
