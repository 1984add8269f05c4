"""Smoke tests of ``experiments/`` and ``bench/``: each script's ``main`` on tiny settings prints its tables.

The experiments that read a run directory share one tiny run (the ``tiny`` profile's data and DAFT's
Steps 1 to 2.2). These check that the scripts run against the package as it is, not their numbers.
"""

from __future__ import annotations

import importlib
from pathlib import Path

import numpy as np
import pytest

from pipelines.collect import run_collect
from pipelines.config import load_config
from pipelines.model import run_model

ROOT = Path(__file__).resolve().parents[1]
CONFIG = str(ROOT / "configs" / "push_switch.yaml")
TINY = ["--config", CONFIG, "--profile", "tiny"]

EXPERIMENTS = (
    "oracle_mpc",
    "ppo_probe",
    "imagined_expert",
    "lever_map",
    "latents",
    "identifiability",
    "interactions",
    "sparse_outcomes",
)
BENCHMARKS = ("envs", "worldmodel", "mpc", "scripted", "learners")


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """A tiny run directory with its datasets and DAFT's world model (no baselines, no policies)."""
    run = tmp_path_factory.mktemp("experiments-run")
    cfg = load_config(CONFIG, "tiny")
    run_collect(cfg, run, progress=False)
    for stage in ("1", "2.1", "2.2"):
        run_model(cfg, run, stage=stage, progress=False)
    return run


@pytest.mark.parametrize("name", [f"experiments.{n}" for n in EXPERIMENTS] + [f"bench.{n}" for n in BENCHMARKS])
def test_every_script_has_a_main_with_help(name, capsys):
    module = importlib.import_module(name)
    with pytest.raises(SystemExit) as exit:
        module.main(["--help"])
    assert exit.value.code == 0
    assert "usage:" in capsys.readouterr().out


def test_the_experiments_package_lists_every_experiment():
    import experiments

    for name in EXPERIMENTS:
        assert f"``{name}``" in experiments.__doc__


def test_oracle_mpc_plans_through_the_simulator(capsys):
    from experiments import oracle_mpc

    oracle_mpc.main(
        ["--episodes", "1", "--horizon", "2", "--samples", "4", "--iterations", "1", "--max-steps", "3", "--reach", "1"]
    )
    out = capsys.readouterr().out
    assert "CEM-MPC through the true simulator" in out and "2-S" in out


def test_an_oracle_episode_runs_past_its_first_step():
    """Candidates step the unwrapped env: through gymnasium's TimeLimit (40 steps on 2-S) the 48
    candidates of the first search were counted as real steps and ended the episode at step 1."""
    from experiments import oracle_mpc
    from policy.config import CEMSettings

    settings = CEMSettings(horizon=1, samples=48, iterations=1)
    _, _, steps = oracle_mpc.episode("daft/PushSwitch-2S-v3", 500, settings, max_steps=3)
    assert steps == 3
    assert oracle_mpc.options_episode("daft/PushSwitch-2S-v3", 500, max_steps=3)[2] == 3


def test_sparse_outcomes_reads_a_spriteworld_run(tmp_path, capsys):
    from experiments import sparse_outcomes
    from pipelines.run import run_all

    config = str(ROOT / "configs" / "spriteworld.yaml")
    cfg = load_config(config, "tiny", ["tasks=[ObjectGoal]", "policy.methods=[daft]"])
    run_all(cfg, tmp_path, "policy", progress=False)
    args = ["--run-dir", str(tmp_path / "ObjectGoal"), "--config", config, "--profile", "tiny", "--episodes", "1"]
    sparse_outcomes.main([*args, "--set", "tasks=[ObjectGoal]", "--set", "policy.methods=[daft]"])
    out = capsys.readouterr().out
    assert "wrong touch" in out and "predictions read by the head" in out


def test_ppo_probe_trains_and_probes(run_dir, capsys):
    from experiments import ppo_probe

    ppo_probe.main(["--run-dir", str(run_dir), *TINY, "--iterations", "1", "--every", "1", "--episodes", "1"])
    out = capsys.readouterr().out
    assert "iteration 1:" in out and "PPO in imagination through daft" in out


def test_imagined_expert_plays_in_the_model(run_dir, capsys):
    from experiments import imagined_expert

    imagined_expert.main(["--run-dir", str(run_dir), *TINY, "--episodes", "1"])
    assert "the scripted expert in the real env" in capsys.readouterr().out


def test_lever_map_compares_the_model_with_pybullet(run_dir, capsys):
    from experiments import lever_map

    lever_map.main(["--run-dir", str(run_dir), *TINY])
    out = capsys.readouterr().out
    assert "false turns" in out and "passes:" in out


def test_latents_measures_theta_and_its_supervised_bound(run_dir, capsys):
    from experiments import latents

    latents.main(["--episodes", "1", "--max-steps", "6", "--run-dir", str(run_dir), *TINY, "--steps", "2"])
    out = capsys.readouterr().out
    assert "effect of θ on replayed trajectories" in out and "θ encoder trained on the true latents" in out


def test_identifiability_reads_theta_off_adaptation_contexts(capsys):
    from experiments import identifiability

    scores = identifiability.main(["--envs", "2", "--held-out", "1", "--steps", "2", *TINY])
    assert set(scores) == {"training latents", "unseen latents (L)", "the training envs (fit)"}
    assert "θ encoder trained on the true θ of 4 envs" in capsys.readouterr().out


def test_identifiability_scores_r2_per_latent_and_class():
    from experiments.identifiability import r2_table

    true = np.array([[4.0, 0.4], [6.0, 0.6], [8.0, 0.8], [10.0, 1.0]])
    cls = np.array([0, 0, 1, 1])
    exact = r2_table(true, true, cls)
    assert all(v == pytest.approx(1.0) for v in exact.values())
    mean = r2_table(np.broadcast_to(true.mean(0), true.shape), true, cls)
    assert mean["mass"] == pytest.approx(0.0) and mean["friction, boxes"] < 0  # the boxes' own mean differs


def test_interactions_prints_a_row_per_variant(capsys):
    from experiments import interactions

    interactions.main(["--episodes", "8", "--held-out", "4", "--length", "21", "--steps", "2"])
    out = capsys.readouterr().out
    assert "Springs, 3 balls" in out and out.count("pair") >= 2 and out.count("sum") >= 2


def test_bench_envs(capsys):
    from bench import envs

    envs.main(["--steps", "4", "--image-size", "16"])
    out = capsys.readouterr().out
    assert "daft/PushSwitch-2P-v2" in out and "Spriteworld" in out


def test_bench_worldmodel(capsys):
    from bench import worldmodel

    worldmodel.main(["--batch", "2", "--window", "3", "--repeats", "1"])
    assert "DAFT step 2.2" in capsys.readouterr().out


def test_bench_mpc(capsys):
    from bench import mpc

    sets = ["--set", "policy.cem.samples=4", "--set", "policy.cem.iterations=1", "--set", "policy.cem.horizon=2"]
    mpc.main(["--batches", "1,2", "--repeats", "1", *TINY, *sets])
    assert "one CEM decision" in capsys.readouterr().out


def test_bench_learners(capsys):
    from bench import learners

    learners.main(["--batches", "4", "--repeats", "1", *TINY])
    out = capsys.readouterr().out
    assert "imagined through daft" in out and "TD3 + HER" in out


def test_bench_scripted(capsys):
    from bench import scripted

    scripted.main(["--episodes", "1"])
    assert "daft/PushSwitch-2P-v2" in capsys.readouterr().out
