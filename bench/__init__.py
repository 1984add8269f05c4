"""Benchmarks: speed, and the reference tables the README quotes beside them, printed as tables. Run
them from the repository root as modules::

    python -m bench.NAME [--help]

``envs``
    Env steps/s of every Push & Switch and Spriteworld variant, symbolic and pixels.
``worldmodel``
    One training step of DAFT (each stage) beside the baselines, and the data side of a step.
``mpc``
    One CEM-MPC decision through each world model, one episode at a time or many at once.
``scripted``
    The scripted expert's success rate on every Push & Switch variant (the quality of ``scripted`` data).

Exploratory diagnostics of models and policies are in ``experiments/``.
"""
