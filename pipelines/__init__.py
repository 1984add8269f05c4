"""Stages, configs, run directories and the `daft-rl` command line."""
