"""Profiles: overlays that stack, a `paper` profile that is the appendix's settings, `daft-rl config`."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from pipelines.cli import main
from pipelines.config import ConfigError, config_diff, load_config

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
PUSH_SWITCH = CONFIGS / "push_switch.yaml"
SHIPPED = sorted(CONFIGS.glob("*.yaml"))


def _profiles(path: Path) -> list[str]:
    return sorted(yaml.safe_load(path.read_text())["profiles"])


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_every_profile_of_every_config_loads_alone_and_under_tiny(path: Path):
    for name in _profiles(path):
        load_config(path, name)
        stacked, tiny = load_config(path, f"{name},tiny"), load_config(path, "tiny")
        # tiny stacked last keeps its sizes whatever it is stacked on
        for key, d in tiny.collect.datasets.items():
            assert (stacked.collect.datasets[key].episodes, stacked.collect.datasets[key].max_steps) == (
                d.episodes,
                d.max_steps,
            )


def test_profiles_stack_left_to_right():
    tiny, paper_tiny = load_config(PUSH_SWITCH, "tiny"), load_config(PUSH_SWITCH, "paper,tiny")
    assert paper_tiny.model.step1.steps == tiny.model.step1.steps == 4  # the sizes are tiny's
    assert paper_tiny.model.daft.action_reach is False and tiny.model.daft.action_reach is True
    # the later profile wins where both set a field: cpu's PPO learning rate over the paper's
    assert load_config(PUSH_SWITCH, "paper,cpu").policy.ppo.lr == 1.0e-3
    assert load_config(PUSH_SWITCH, "cpu,paper").policy.ppo.lr == 1.0e-3  # paper leaves it to the defaults
    with pytest.raises(ConfigError, match="no profile 'nope'"):
        load_config(PUSH_SWITCH, "tiny,nope")
    with pytest.raises(ConfigError, match="NAME,NAME"):
        load_config(PUSH_SWITCH, "tiny,")


def test_paper_profile_is_the_appendix():
    """D.2.3 and D.2.4 as printed, and every departure of the defaults that the appendix decides reverted."""
    paper = load_config(PUSH_SWITCH, "paper")
    ds = paper.collect.datasets
    assert (ds["single"].episodes, ds["single"].max_steps) == (400, None)  # 100-step episodes: the env's own
    assert ds["multi_push"].episodes + ds["multi_switch"].episodes == 500 and ds["multi_push"].max_steps == 50
    assert {d.policy for d in ds.values()} == {"random"}
    m = paper.model
    assert (m.step1.batch_size, m.step1.gamma_sparse, m.step1.lr) == (80, 0.015, 2.5e-5)
    assert (m.step2_1.batch_size, m.step2_2.batch_size) == (100, 100)
    assert (m.step2_2.gamma_kl, m.step2_2.gamma_sparse, m.step2_2.lr) == (0.9, 0.2, 2.5e-5)
    assert m.step2_2.decay_every == 100
    for stage in (m.step1, m.step2_2, m.e2e):
        assert stage.graph_lr is None and stage.sparse_warmup == 0.0
    assert m.step2_2.gamma_edge == m.step2_2.gamma_uniform == 0.0
    assert not (m.relative_action or m.daft.action_reach or m.daft.binding_interactions)
    p = paper.policy
    assert (p.ppo.lr, p.ppo.entropy, p.ppo.hidden) == (0.005, 0.05, [256, 128])
    assert p.reach == 0.0 and p.ppo.relative == 0.0 and p.seeds == [0, 1, 2]
    # and the defaults differ from it exactly in the departures docs/deviations.md lists
    keys = {k for k, _, _ in config_diff(load_config(PUSH_SWITCH), paper)}
    assert "model.daft.action_reach" in keys and "policy.reach" in keys
    assert not any(k.endswith((".steps", ".batch_size", ".episodes")) for k in keys)


def test_config_command_prints_the_resolved_config_and_its_diff(capsys):
    assert main(["config", "--config", str(PUSH_SWITCH), "--profile", "cpu"]) == 0
    printed = yaml.safe_load(capsys.readouterr().out)
    assert printed["model"]["step1"]["steps"] == 1500 and printed["workers"] == 2
    assert main(["config", "--config", str(PUSH_SWITCH), "--profile", "cpu", "--diff", "defaults"]) == 0
    out = capsys.readouterr().out
    assert "model.step1.steps" in out and "1500" in out and "20000" in out
    assert "model.step1.batch_size" not in out  # the same under both: not a difference
    assert main(["config", "--config", str(PUSH_SWITCH), "--profile", "nope"]) == 2
    assert "no profile 'nope'" in capsys.readouterr().err


@pytest.mark.slow
def test_paper_profile_runs_end_to_end(tmp_path: Path):
    """The appendix's settings at tiny sizes, through every stage (DAFT and one baseline)."""
    run_dir = tmp_path / "paper"
    argv = ["run", "--config", str(PUSH_SWITCH), "--profile", "paper,tiny", "--run-dir", str(run_dir)]
    argv += ["--no-progress", "--set", "policy.methods=[daft, gnn]"]
    argv += ["--set", "evaluate.splits=[daft/PushSwitch-2S-v2, daft/PushSwitch-3P-L-v2]"]
    assert main(argv) == 0
    saved = yaml.safe_load((run_dir / "config.yaml").read_text())
    assert saved["model"]["daft"]["action_reach"] is False and saved["policy"]["reach"] == 0.0
    table = json.loads((run_dir / "metrics" / "evaluate.json").read_text())["table"]
    assert set(table) == {"daft", "gnn"}
    for row in table.values():
        assert set(row) == {"2-S", "3-P (L+O)"}
        assert all(0.0 <= cell["mean"] <= 1.0 and cell["seeds"] == 1 for cell in row.values())
