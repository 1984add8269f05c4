"""Configs: profiles overlay defaults, overrides reach any field, bad input names the key before any work."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
import yaml

from envs.datasets import summarize
from pipelines.cli import main
from pipelines.collect import run_collect
from pipelines.config import ConfigError, for_task, load_config

CONFIGS = sorted(Path(__file__).resolve().parents[1].joinpath("configs").glob("*.yaml"))


def write(tmp_path, data) -> Path:
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


BASE = {
    "defaults": {
        "benchmark": "b",
        "collect": {"datasets": {"single": {"env": "daft/PushSwitch-Single-v2", "episodes": 10}}},
    },
    "profiles": {"tiny": {"collect": {"datasets": {"single": {"episodes": 2, "max_steps": 5}}}}},
}


def test_profile_overlays_and_overrides_reach_any_field(tmp_path):
    cfg = load_config(write(tmp_path, BASE), "tiny", ["collect.datasets.single.seed=7", "seed=3"])
    d = cfg.collect.datasets["single"]
    assert (d.episodes, d.max_steps, d.seed, d.policy, cfg.seed) == (2, 5, 7, "noisy", 3)
    assert load_config(write(tmp_path, BASE)).collect.datasets["single"].episodes == 10


@pytest.mark.parametrize(
    "overrides, message",
    [
        (["collect.datasets.single.epsodes=3"], "unknown key 'collect.datasets.single.epsodes'"),
        (["colect.x=1"], "unknown key 'colect'"),
        (["collect.datasets.single.episodes=many"], "collect.datasets.single.episodes: expected int"),
        (["collect.datasets.single.policy=greedy"], "collect.datasets.single.policy: expected one of"),
        (["collect.datasets.single.max_steps=1.5"], "collect.datasets.single.max_steps"),
        (["seed"], "must look like key.path=value"),
        (["collect.datasets.extra.episodes=3"], "missing key 'collect.datasets.extra.env'"),
    ],
)
def test_bad_config_names_the_key(tmp_path, overrides, message):
    with pytest.raises(ConfigError, match=message.replace(".", r"\.")):
        load_config(write(tmp_path, BASE), "tiny", overrides)


def test_unknown_profile_and_file(tmp_path):
    with pytest.raises(ConfigError, match="no profile 'huge'"):
        load_config(write(tmp_path, BASE), "huge")
    with pytest.raises(ConfigError, match="no config file"):
        load_config(tmp_path / "none.yaml")


def test_bad_config_fails_before_any_work(tmp_path, capsys):
    run_dir = tmp_path / "run"
    code = main(
        [
            "collect",
            "--config",
            str(write(tmp_path, BASE)),
            "--profile",
            "tiny",
            "--run-dir",
            str(run_dir),
            "--set",
            "collect.datasets.single.episodes=-",
        ]
    )
    assert code == 2 and "collect.datasets.single.episodes" in capsys.readouterr().err
    assert not run_dir.exists()


@pytest.mark.parametrize("config", CONFIGS, ids=[c.stem for c in CONFIGS])
def test_every_shipped_config_collects_in_its_tiny_profile(config, tmp_path):
    cfg = load_config(config, "tiny")
    for profile in ("cpu", "paper"):
        load_config(config, profile)  # every profile validates
    # a config of several tasks collects its task-free datasets here and each task's in RUN_DIR/TASK/
    runs = [(cfg, tmp_path)] + [(for_task(cfg, t), tmp_path / t) for t in cfg.tasks]
    for sub, where in runs:
        summaries = run_collect(sub, where, progress=False)
        names = [n for n, d in sub.collect.datasets.items() if not (sub.tasks and "{task}" in d.env)]
        assert [s.path.stem for s in summaries] == names and names
        # a second run finds every dataset complete and skips it
        again = run_collect(sub, where, progress=False)
        assert [s.seconds for s in again] == [0.0] * len(again)


def test_run_dir_collect_skips_complete_and_refuses_changed_settings(tmp_path, capsys):
    cfg_path = write(tmp_path, BASE)
    run = tmp_path / "run"
    args = ["collect", "--config", str(cfg_path), "--profile", "tiny", "--run-dir", str(run), "--no-progress"]
    assert main(args) == 0
    assert (run / "config.yaml").exists() and summarize(run / "data" / "single.h5").episodes == 2
    before = (run / "data" / "single.h5").read_bytes()
    assert main(args) == 0 and "complete, skipped" in capsys.readouterr().out
    assert main([*args, "--set", "collect.datasets.single.episodes=3"]) == 2
    assert "other settings (episodes" in capsys.readouterr().err
    assert (run / "data" / "single.h5").read_bytes() == before
    assert yaml.safe_load((run / "config.yaml").read_text())["collect"]["datasets"]["single"]["episodes"] == 2


@pytest.mark.parametrize(
    "override",
    [
        "policy.reach=-1",
        "policy.reach_threshold=0",
        "policy.ppo.relative=-0.1",
        "model.daft.relative_scale=-0.02",
    ],
)
def test_a_meaningless_shaping_or_penalty_weight_is_refused_naming_the_key(override):
    config = Path(__file__).resolve().parents[1] / "configs" / "push_switch.yaml"
    with pytest.raises(ConfigError, match=override.split("=")[0].replace(".", r"\.")):
        load_config(config, "tiny", [override])


@pytest.mark.parametrize(
    "override",
    [
        "policy.bc_steps=10",
        "policy.bc_lr=0.001",
        "policy.ppo_reach=potential",
        "policy.reach_bonus=0.5",
        "policy.members=[elsewhere]",
        "policy.disagreement=1",
        "policy.cem.disagreement=1",
        "policy.ppo.goal_offset=0.1",
        "policy.ppo.value_norm=true",
        "policy.ppo.actor_init=0.01",
        "evaluate.refine_steps=10",
        "evaluate.refine_lr=0.1",
        "evaluate.finetune_iterations=1",
        "evaluate.adapt_policy=explore",
    ],
)
def test_a_retired_option_is_refused_naming_the_key(override):
    """Options retired for want of a measured gain (README): a config that still sets one fails at once."""
    config = Path(__file__).resolve().parents[1] / "configs" / "push_switch.yaml"
    with pytest.raises(ConfigError, match=re.escape(override.split("=")[0])):
        load_config(config, "tiny", [override])


@pytest.mark.parametrize(
    "override",
    [
        "model.step2_3={steps: 0}",
        "model.step2_2.open_loop=0",
        "model.step2_2.hold_patterns=false",
        "model.baseline_relative_scale=0",
        "model.daft.null_binding=false",
        "model.daft.hard_reach=false",
    ],
)
def test_a_retired_world_model_option_is_refused_naming_the_key_even_when_off(override):
    """Step 2.3, the open-loop term, held patterns, the baselines' own relative scale, null binding and
    the 0/1 reach gate: retired for want of a measured gain (README)."""
    config = Path(__file__).resolve().parents[1] / "configs" / "push_switch.yaml"
    with pytest.raises(ConfigError, match="unknown key " + re.escape(repr(override.split("=")[0]))):
        load_config(config, "tiny", [override])


def test_a_float_in_exponent_notation_is_a_float():
    """YAML 1.1 reads 3e-3 (no dot) as a string; a float field takes it as the number it means."""
    config = Path(__file__).resolve().parents[1] / "configs" / "push_switch.yaml"
    cfg = load_config(config, "tiny", ["model.step1.lr=3e-3", "model.step2_1.lr=1E-4"])
    assert (cfg.model.step1.lr, cfg.model.step2_1.lr) == (0.003, 0.0001)
    with pytest.raises(ConfigError, match=r"model\.step1\.lr: expected float, got 'e-3'"):
        load_config(config, "tiny", ["model.step1.lr=e-3"])


def test_run_dir_collect_refuses_data_from_an_earlier_env(tmp_path, capsys):
    """A file whose spec is not the env's own now (an attribute, a graph or the action changed since) is not
    taken for complete: its records were made by another env."""
    import h5py

    cfg_path = write(tmp_path, BASE)
    run = tmp_path / "run"
    args = ["collect", "--config", str(cfg_path), "--profile", "tiny", "--run-dir", str(run), "--no-progress"]
    assert main(args) == 0
    with h5py.File(run / "data" / "single.h5", "r+") as f:
        spec = json.loads(f.attrs["spec"])
        spec["action_size"] += 1  # as if the env's action had grown since
        f.attrs["spec"] = json.dumps(spec)
    assert main(args) == 2
    assert "earlier version of the env" in capsys.readouterr().err
