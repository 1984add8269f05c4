"""`daft-rl run` end to end in the tiny profile: every stage, resume after an interruption, bad input."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest

from pipelines.cli import main
from pipelines.config import ConfigError, load_config
from pipelines.policy import run_policy
from pipelines.run import run_all

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "push_switch.yaml"


@pytest.fixture(scope="module")
def modelled(tmp_path_factory):
    """A tiny run directory up to the model stage (shared; tests copy it)."""
    run = tmp_path_factory.mktemp("modelled")
    run_all(load_config(CONFIG, "tiny"), run, until="model", progress=False)
    return run


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def test_tiny_run_writes_every_stage_and_the_table(modelled, tmp_path):
    run = _copy(modelled, tmp_path / "run")
    cfg = load_config(CONFIG, "tiny")
    out = run_all(cfg, run, progress=False)
    table = json.loads((run / "metrics" / "evaluate.json").read_text())["table"]
    assert set(table) == set(cfg.policy.methods)
    splits = set(next(iter(table.values())))
    assert {"2-P", "2-S", "3-P (O)", "2-P+2-S (L+S)", "3-P+3-S (L+O+S)"} <= splits
    for method in cfg.policy.methods:
        assert (run / "policies" / method / "seed0" / "policy.pt").exists()
        assert list((run / "policies" / method / "tensorboard").rglob("events.*"))
    md = (run / "report.md").read_text()
    assert "| 3-S (L+O) |" in md and "deep_sets" in md
    assert (run / "report.csv").read_text().count("\n") == 1 + len(splits) * len(cfg.policy.methods)
    for fig in out["report"]["figures"]:
        assert Path(fig).stat().st_size > 1000
    a = json.loads(next((run / "adapt" / "daft").glob("PushSwitch-2P-L-v2-seed0.json")).read_text())
    assert len(a["theta"]) == 2 and len(a["true_latents"]) == 2  # θ̂ per object of the new env
    # a complete run is skipped stage by stage
    before = {p: p.stat().st_mtime_ns for p in run.rglob("*.pt")}
    run_all(cfg, run, progress=False)
    assert {p: p.stat().st_mtime_ns for p in run.rglob("*.pt")} == before


def test_a_model_stage_interrupted_while_measuring_measures_again_without_training(modelled, tmp_path):
    run = _copy(modelled, tmp_path / "run")
    metrics = run / "metrics" / "model.json"
    kept = json.loads(metrics.read_text())
    metrics.unlink()
    before = {p: p.stat().st_mtime_ns for p in (run / "models").rglob("*.pt")}
    run_all(load_config(CONFIG, "tiny"), run, until="model", progress=False)
    assert {p: p.stat().st_mtime_ns for p in (run / "models").rglob("*.pt")} == before
    assert json.loads(metrics.read_text())["one_step_error"] == kept["one_step_error"]


def test_a_step_the_config_adds_is_trained_and_measured_in_a_modelled_run(modelled, tmp_path):
    """Step 2.3 turned on in a run directory modelled without it: ``run`` trains it, and the metrics
    measured before are replaced by the refined model's."""
    run = _copy(modelled, tmp_path / "run")
    (run / "models" / "daft" / "step2.3.pt").unlink()
    shutil.rmtree(run / "models" / "daft" / "lightning" / "2.3")
    metrics = run / "metrics" / "model.json"
    stale = json.loads(metrics.read_text())
    stale["one_step_error"]["daft"] = -1.0
    metrics.write_text(json.dumps(stale))
    cfg = load_config(CONFIG, "tiny", ["policy.methods=[daft]", "workers=2"])
    run_all(cfg, run, until="policy", progress=False)
    assert (run / "models" / "daft" / "step2.3.pt").exists()
    assert json.loads(metrics.read_text())["one_step_error"]["daft"] >= 0


def test_an_interrupted_policy_stage_resumes_to_the_same_metrics(modelled, tmp_path):
    cfg = load_config(CONFIG, "tiny", ["policy.methods=[daft, gnn]", "policy.iterations=3"])
    clean = _copy(modelled, tmp_path / "clean")
    cut = _copy(modelled, tmp_path / "cut")
    run_all(cfg, clean, progress=False)
    with pytest.raises(KeyboardInterrupt):
        run_policy(cfg, cut, progress=False, stop_after=2)
    assert (cut / "policies" / "daft" / "seed0" / "learner.pt").exists()
    assert not (cut / "policies" / "daft" / "seed0" / "policy.pt").exists()
    run_all(cfg, cut, progress=False)
    for method in ("daft", "gnn"):
        a = json.loads((clean / "policies" / method / "seed0" / "curve.json").read_text())["curve"]
        b = json.loads((cut / "policies" / method / "seed0" / "curve.json").read_text())["curve"]
        assert a == b
    ta = json.loads((clean / "metrics" / "evaluate.json").read_text())["runs"]
    tb = json.loads((cut / "metrics" / "evaluate.json").read_text())["runs"]
    strip = lambda runs: {k: {f: v for f, v in r.items() if f != "seconds"} for k, r in runs.items()}  # noqa: E731
    assert strip(ta) == strip(tb)


@pytest.mark.parametrize(
    "override, message",
    [
        ("policy.learning_rate=0.1", "unknown key 'policy.learning_rate'"),
        ("policy.iterations=many", "policy.iterations: expected int"),
        ("policy.starts=[nowhere]", "policy.starts: no dataset 'nowhere'"),
        ("policy.methods=[daft, transformer]", "unknown method 'transformer'"),
        ("evaluate.splits=[daft/PushSwitch-9P-v2]", "unknown env id 'daft/PushSwitch-9P-v2'"),
    ],
)
def test_bad_config_fails_before_any_work(tmp_path, capsys, override, message):
    run = tmp_path / "run"
    code = main(["run", "--config", str(CONFIG), "--profile", "tiny", "--run-dir", str(run), "--set", override])
    assert code == 2
    assert message in capsys.readouterr().err
    assert not run.exists()


def test_every_shipped_config_with_a_policy_runs_its_tiny_profile(modelled, tmp_path):
    """Configs of the whole pipeline; perception-only configs are run by their own stage's tests."""
    for path in sorted((ROOT / "configs").glob("*.yaml")):
        cfg = load_config(path, "tiny")
        if cfg.policy is None:
            continue
        run = _copy(modelled, tmp_path / path.stem) if path == CONFIG else tmp_path / path.stem
        run_all(cfg, run, progress=False)
        assert (run / "report.md").exists(), path


def test_report_without_an_evaluation_is_a_clear_error(tmp_path, capsys):
    code = main(["report", "--config", str(CONFIG), "--profile", "tiny", "--run-dir", str(tmp_path / "none")])
    assert code == 2
    assert "run `daft-rl evaluate` first" in capsys.readouterr().err


def test_a_missing_method_model_is_named():
    with pytest.raises(ConfigError, match="unknown method 'daft-wings'"):
        from pipelines.policy import check_methods

        check_methods(load_config(CONFIG, "tiny"), ["daft-wings"])


def test_two_workers_give_the_same_numbers_as_one(modelled, tmp_path):
    base = ["policy.methods=[daft, gnn]", "evaluate.splits=[daft/PushSwitch-2P-v2, daft/PushSwitch-3S-L-v2]"]
    one = _copy(modelled, tmp_path / "one")
    two = _copy(modelled, tmp_path / "two")
    run_all(load_config(CONFIG, "tiny", [*base, "workers=1"]), one, progress=False)
    run_all(load_config(CONFIG, "tiny", [*base, "workers=2"]), two, progress=False)
    for method in ("daft", "gnn"):
        a = (one / "policies" / method / "seed0" / "curve.json").read_text()
        b = (two / "policies" / method / "seed0" / "curve.json").read_text()
        assert json.loads(a)["curve"] == json.loads(b)["curve"]
    ta = json.loads((one / "metrics" / "evaluate.json").read_text())["table"]
    tb = json.loads((two / "metrics" / "evaluate.json").read_text())["table"]
    assert ta == tb


def test_models_and_policies_trained_side_by_side_match_the_stages_in_turn(modelled, tmp_path):
    """With two workers ``run`` trains the models and policies as jobs side by side, each policy after
    its own model: the models, their metrics, the curves and the table are those of one worker
    running the stages in turn (``modelled``: the model stage alone, one worker)."""
    import torch

    base = ["policy.methods=[daft, gnn]", "evaluate.splits=[daft/PushSwitch-2S-v2]"]
    one, two = _copy(modelled, tmp_path / "one"), tmp_path / "two"
    out_one = run_all(load_config(CONFIG, "tiny", [*base, "workers=1"]), one, progress=False)
    out_two = run_all(load_config(CONFIG, "tiny", [*base, "workers=2"]), two, progress=False)
    assert "model" in out_one["seconds"] and "policy" in out_one["seconds"]
    assert "model+policy" in out_two["seconds"] and "policy" not in out_two["seconds"]
    for path in ("models/daft/step2.2.pt", "models/daft/step2.3.pt", "models/baseline-gnn.pt"):
        a, b = torch.load(one / path, weights_only=False)["state"], torch.load(two / path, weights_only=False)["state"]
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a), path
    ma, mb = (json.loads((d / "metrics" / "model.json").read_text())["one_step_error"] for d in (one, two))
    assert {m: ma[m] for m in ("daft", "gnn")} == mb
    for method in ("daft", "gnn"):
        a = (one / "policies" / method / "seed0" / "curve.json").read_text()
        b = (two / "policies" / method / "seed0" / "curve.json").read_text()
        assert json.loads(a)["curve"] == json.loads(b)["curve"]
    ta = json.loads((one / "metrics" / "evaluate.json").read_text())["table"]
    tb = json.loads((two / "metrics" / "evaluate.json").read_text())["table"]
    assert ta == tb


def test_mpc_learner_plans_through_each_world_model(modelled, tmp_path):
    run = _copy(modelled, tmp_path / "mpc")
    cfg = load_config(
        CONFIG,
        "tiny",
        [
            "policy.learner=mpc",
            "policy.methods=[daft, deep_sets]",
            "policy.cem={horizon: 2, iterations: 1, samples: 8}",
            "evaluate.splits=[daft/PushSwitch-2S-v2]",
        ],
    )
    out = run_all(cfg, run, progress=False)
    assert set(out["evaluate"]["table"]) == {"daft", "deep_sets"}
    assert not (run / "policies").exists()


def test_no_imagination_and_finetuning_options_run(modelled, tmp_path):
    run = _copy(modelled, tmp_path / "real")
    cfg = load_config(
        CONFIG,
        "tiny",
        [
            "policy.imagination=false",
            "policy.methods=[daft]",
            "evaluate.finetune_iterations=1",
            "policy.bc_steps=2",
            "evaluate.splits=[daft/PushSwitch-3P-L-v2]",
        ],
    )
    out = run_all(cfg, run, progress=False)
    assert json.loads((run / "policies" / "daft" / "seed0" / "curve.json").read_text())["meta"]["n_latents"] == 0
    assert out["evaluate"]["table"]["daft"]["3-P (L+O)"]["seeds"] == 1


def test_ppo_through_an_ensemble_of_run_directories(modelled, tmp_path):
    """policy.members: another run's world model of the method joins the run's own in imagination."""
    run = _copy(modelled, tmp_path / "run")
    member = _copy(modelled, tmp_path / "member")
    sets = ["policy.methods=[daft]", f"policy.members=[{member}]", "policy.disagreement=1"]
    run_policy(load_config(CONFIG, "tiny", sets), run, progress=False)
    assert (run / "policies" / "daft" / "seed0" / "policy.pt").exists()

    with pytest.raises(ConfigError, match="disagreement prices an ensemble's spread"):
        load_config(CONFIG, "tiny", ["policy.disagreement=1"])
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ConfigError, match=re.escape(f"policy.members: {empty} has no world model for method 'daft'")):
        run_all(load_config(CONFIG, "tiny", [f"policy.members=[{empty}]"]), tmp_path / "fresh", progress=False)
    assert not (tmp_path / "fresh").exists()


def test_retraining_with_added_episodes_starts_from_step1_and_leaves_the_run_alone(modelled, tmp_path):
    """pipelines.model.retrain_with, the bench scripts' model-data aggregation."""
    import torch

    from pipelines.collect import dataset_path
    from pipelines.model import retrain_with
    from worldmodel.training import CheckpointError, load_model

    run = _copy(modelled, tmp_path / "run")
    cfg = load_config(CONFIG, "tiny")
    before = (run / "models" / "daft" / "step2.2.pt").read_bytes()
    extra = dataset_path(run, cfg.model.multi[0])
    model = retrain_with(cfg, run, [extra], 2, tmp_path / "r1")
    saved, _ = load_model(tmp_path / "r1" / "step2.2.pt")
    assert all(torch.equal(a, b) for a, b in zip(model.state_dict().values(), saved.state_dict().values()))
    assert (run / "models" / "daft" / "step2.2.pt").read_bytes() == before
    (run / "models" / "daft" / "step1.pt").unlink()
    with pytest.raises(CheckpointError, match="retraining from Step 1 needs"):
        retrain_with(cfg, run, [extra], 2, tmp_path / "r2")


def test_a_damaged_policy_checkpoint_is_a_clear_error(modelled, tmp_path):
    from worldmodel.training import CheckpointError

    run = _copy(modelled, tmp_path / "damaged")
    cfg = load_config(CONFIG, "tiny", ["policy.methods=[gnn]"])
    seed_dir = run / "policies" / "gnn" / "seed0"
    seed_dir.mkdir(parents=True)
    (seed_dir / "learner.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="cannot be resumed"):
        run_policy(cfg, run, progress=False)
    assert (seed_dir / "learner.pt").read_bytes() == b"not a checkpoint"  # nothing overwritten
