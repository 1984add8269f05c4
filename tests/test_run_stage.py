"""`daft-rl run` end to end in the tiny profile: every stage, resume after an interruption, bad input."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import pytest
import torch

from envs.errors import DaftError
from pipelines.cli import main
from pipelines.config import ConfigError, load_config
from pipelines.evaluate import slug
from pipelines.policy import base_method, base_methods, is_her, is_options, run_policy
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


def _same_weights(a: Path, b: Path) -> bool:
    """Two policy.pt files hold the same net, tensor for tensor."""
    na, nb = (torch.load(p, weights_only=False)["net"] for p in (a, b))
    return na.keys() == nb.keys() and all(torch.equal(na[k], nb[k]) for k in na)


def _outputs(run: Path) -> dict[str, bytes]:
    """Every file a run leaves that says what it computed (TensorBoard events and figures aside)."""
    kept = (".json", ".pt", ".h5", ".md", ".csv", ".yaml")
    return {str(f.relative_to(run)): f.read_bytes() for f in sorted(run.rglob("*")) if f.suffix in kept}


@pytest.mark.slow
def test_tiny_run_writes_every_stage_and_the_table(modelled, tmp_path):
    run = _copy(modelled, tmp_path / "run")
    cfg = load_config(CONFIG, "tiny")
    out = run_all(cfg, run, progress=False)
    ev, pc = cfg.evaluate, cfg.policy
    evaluated = json.loads((run / "metrics" / "evaluate.json").read_text())
    table = evaluated["table"]
    assert list(table) == pc.methods
    splits = list(next(iter(table.values())))
    assert len(splits) == len(ev.splits)
    assert {"2-P", "2-S", "3-P (O)", "2-P+2-S (L+S)", "3-P+3-S (L+O+S)"} <= set(splits)
    for method in pc.methods:
        assert list(table[method]) == splits
        if is_options(method):  # planned at evaluation time: no policy, no curve
            assert not (run / "policies" / method).exists()
        else:
            curve = json.loads((run / "policies" / method / "seed0" / "curve.json").read_text())
            iterations = pc.her.iterations if is_her(method) else pc.iterations
            assert [p["iteration"] for p in curve["curve"]] == list(range(1, iterations + 1))  # checkpoint_every 1
            for point in curve["curve"]:
                assert list(point["success"]) == pc.real_envs and all(0 <= v <= 1 for v in point["success"].values())
            assert curve["meta"]["n_latents"] == (2 if base_method(method) == "daft" else 0)  # θ: DAFT's mass, friction
            assert list((run / "policies" / method / "tensorboard").rglob("events.*"))
        for env_id in ev.splits:
            name = f"{slug(env_id)}-seed0.json"
            r = json.loads((run / "evaluate" / method / name).read_text())
            assert r == evaluated["runs"][f"{method}/{slug(env_id)}/seed0"]
            assert len(r["successes"]) == ev.episodes and set(r["successes"]) <= {0.0, 1.0}
            assert r["success"] == sum(r["successes"]) / ev.episodes  # the rate is what it counts
            cell = table[method][r["split"]]
            assert (cell["mean"], cell["std"], cell["seeds"]) == (r["success"], 0.0, 1)  # one seed
            assert cell["return_mean"] == r["return"] and r["length"] >= 1
            a = json.loads((run / "adapt" / base_method(method) / name).read_text())  # daft@her reads daft's
            assert a["env"] == env_id and all(len(m) == 2 for m in a["true_latents"])  # mass, friction per object
            if base_method(method) == "daft":  # θ̂ per object of the new env, two latents each
                assert len(a["theta"]) == len(a["true_latents"]) and all(len(t) == 2 for t in a["theta"])
            else:
                assert a["theta"] is None
    md = (run / "report.md").read_text()
    assert "| 3-S (L+O) |" in md and "deep_sets" in md
    assert md.index("Object-indexed options") < md.index("| daft | gnn")  # the planner's table first
    with open(run / "report.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(splits) * len(pc.methods)
    for row in rows:  # the table's cells, to the digits the report keeps
        cell = table[row["method"]][row["split"]]
        assert row["success_mean"] == f"{cell['mean']:.4f}" and row["return_mean"] == f"{cell['return_mean']:.2f}"
    for fig in out["report"]["figures"]:
        assert Path(fig).stat().st_size > 1000
    # a complete run is skipped stage by stage: nothing is trained or measured again, every output the same
    before = _outputs(run)
    stamps = {p: p.stat().st_mtime_ns for p in run.rglob("*") if p.suffix in (".pt", ".h5")}
    again = run_all(cfg, run, progress=False)
    assert _outputs(run) == before
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    assert again["evaluate"]["table"] == table


def test_a_model_stage_interrupted_while_measuring_measures_again_without_training(modelled, tmp_path):
    run = _copy(modelled, tmp_path / "run")
    metrics = run / "metrics" / "model.json"
    kept = json.loads(metrics.read_text())
    metrics.unlink()
    before = {p: p.stat().st_mtime_ns for p in (run / "models").rglob("*.pt")}
    run_all(load_config(CONFIG, "tiny"), run, until="model", progress=False)
    assert {p: p.stat().st_mtime_ns for p in (run / "models").rglob("*.pt")} == before
    assert json.loads(metrics.read_text())["one_step_error"] == kept["one_step_error"]


@pytest.mark.slow
def test_an_interrupted_policy_stage_resumes_to_the_same_metrics(modelled, tmp_path):
    sets = ["policy.methods=[daft, gnn]", "policy.iterations=3", "policy.checkpoint_every=2"]
    cfg = load_config(CONFIG, "tiny", sets)
    clean = _copy(modelled, tmp_path / "clean")
    cut = _copy(modelled, tmp_path / "cut")
    run_all(cfg, clean, progress=False)
    with pytest.raises(KeyboardInterrupt):
        run_policy(cfg, cut, progress=False, stop_after=2)
    learner = torch.load(cut / "policies" / "daft" / "seed0" / "learner.pt", weights_only=False)
    assert learner["learner"]["iterations"] == 2 and [p["iteration"] for p in learner["curve"]] == [2]
    assert not (cut / "policies" / "daft" / "seed0" / "policy.pt").exists()
    run_all(cfg, cut, progress=False)
    for method in ("daft", "gnn"):
        a = json.loads((clean / "policies" / method / "seed0" / "curve.json").read_text())["curve"]
        b = json.loads((cut / "policies" / method / "seed0" / "curve.json").read_text())["curve"]
        assert a == b and [p["iteration"] for p in a] == [2, 3]  # every 2nd iteration, and the last
        assert _same_weights(clean / f"policies/{method}/seed0/policy.pt", cut / f"policies/{method}/seed0/policy.pt")
    ta = json.loads((clean / "metrics" / "evaluate.json").read_text())["runs"]
    tb = json.loads((cut / "metrics" / "evaluate.json").read_text())["runs"]
    strip = lambda runs: {k: {f: v for f, v in r.items() if f != "seconds"} for k, r in runs.items()}  # noqa: E731
    assert strip(ta) == strip(tb)


@pytest.mark.slow
@pytest.mark.parametrize("method", ["daft@her", "model_free@her"])
def test_an_interrupted_goal_conditioned_learner_resumes_to_the_same_policy(modelled, tmp_path, method):
    sets = [f"policy.methods=[{method}]", "policy.her.iterations=3", "policy.checkpoint_every=2", "policy.her.data=0.5"]
    cfg = load_config(CONFIG, "tiny", sets)
    clean = _copy(modelled, tmp_path / "clean")
    cut = _copy(modelled, tmp_path / "cut")
    run_policy(cfg, clean, progress=False)
    with pytest.raises(KeyboardInterrupt):
        run_policy(cfg, cut, progress=False, stop_after=2)
    learner = torch.load(cut / "policies" / method / "seed0" / "learner.pt", weights_only=False)
    assert learner["learner"]["iterations"] == 2 and learner["learner"]["buffer"]["size"] > 0  # the replay is kept
    run_policy(cfg, cut, progress=False)
    assert not (cut / "policies" / method / "seed0" / "learner.pt").exists()  # the replay goes once it is done
    a = json.loads((clean / "policies" / method / "seed0" / "curve.json").read_text())
    b = json.loads((cut / "policies" / method / "seed0" / "curve.json").read_text())
    assert [p["iteration"] for p in b["curve"]] == [p["iteration"] for p in a["curve"]] == [2, 3]
    if method == "model_free@her":
        # real episodes restart after a resume (the simulators' states are not kept), so only the part
        # before the cut is the same; its real env steps are iterations × horizon × envs
        assert a["curve"][0] == b["curve"][0]
        assert a["meta"]["env_steps"] == b["meta"]["env_steps"] == 3 * 4 * 2 == a["curve"][-1]["env_steps"]
    else:  # imagined branches restart every iteration anyway: the resumed run is the same run
        assert a["curve"] == b["curve"]
        assert _same_weights(clean / f"policies/{method}/seed0/policy.pt", cut / f"policies/{method}/seed0/policy.pt")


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


@pytest.mark.slow
def test_every_shipped_config_with_a_policy_runs_its_tiny_profile(modelled, tmp_path):
    """Configs of the whole pipeline; perception-only configs are run by their own stage's tests."""
    for path in sorted((ROOT / "configs").glob("*.yaml")):
        cfg = load_config(path, "tiny")
        if cfg.policy is None:
            continue
        run = _copy(modelled, tmp_path / path.stem) if path == CONFIG else tmp_path / path.stem
        out = run_all(cfg, run, progress=False)
        # a config of several tasks runs one sub-run per task (its tables: tests/test_spriteworld_pipeline.py)
        for task_out in out["tasks"].values() if cfg.tasks else [out]:
            table = task_out["evaluate"]["table"]
            assert list(table) == cfg.policy.methods, path
            assert all(len(row) == len(cfg.evaluate.splits) for row in table.values()), path
        assert (run / "report.md").read_text().count("\n| ") >= len(cfg.evaluate.splits), path
        if cfg.benchmark == "stacking":  # the scene, the goal and each method's last frame
            assert (run / "figures" / "episodes.png").exists(), path
        if cfg.evaluate.horizons:  # Table A9: each world model planned at each horizon on its splits
            horizons = out["evaluate"]["horizons"]
            planned = {m for m in cfg.policy.methods if is_options(m)}  # options have no CEM horizon
            assert set(horizons) == set(cfg.policy.methods) - {"random", "simulator"} - planned, path
            assert all(len(h) == len({cfg.policy.cem.horizon, *cfg.evaluate.horizons}) for h in horizons.values())
            assert "## Table A9" in (run / "report.md").read_text(), path


def test_a_stage_runs_no_other_stage_and_names_the_one_missing(modelled, tmp_path):
    """Stages read what earlier ones wrote and produce nothing of theirs; the runner orders them."""
    from pipelines.evaluate import run_adapt, run_evaluate
    from pipelines.report import run_report
    from pipelines.run import plan

    cfg = load_config(CONFIG, "tiny")
    empty = tmp_path / "empty"
    with pytest.raises(DaftError, match=r"run `daft-rl evaluate` first"):
        run_report(cfg, empty)
    with pytest.raises(DaftError, match=r"no world model at .*run `daft-rl model`"):
        run_adapt(cfg, empty, progress=False)
    run = shutil.copytree(modelled, tmp_path / "run")  # datasets and world models, nothing after
    with pytest.raises(DaftError, match=r"no adaptation at .*run `daft-rl adapt`"):
        run_evaluate(cfg, run, progress=False)
    assert not (run / "policies").exists() and not (run / "adapt").exists()
    assert not empty.exists()
    assert plan("evaluate") == ["collect", "outcome", "model", "policy", "adapt", "evaluate"]
    assert plan("adapt") == ["collect", "model", "adapt"] and plan("pretrain") == ["collect", "pretrain"]
    # a stage command runs what its stage needs first: adapt on the modelled run trains no policy
    code = main(["adapt", "--config", str(CONFIG), "--profile", "tiny", "--run-dir", str(run), "--no-progress"])
    # one adaptation per world model: daft and daft@her share it
    n = len(base_methods(cfg.policy.methods)) * len(cfg.evaluate.splits) * len(cfg.policy.seeds)
    assert code == 0 and len(list((run / "adapt").rglob("*.json"))) == n
    assert not (run / "policies").exists()


def test_a_missing_method_model_is_named():
    with pytest.raises(ConfigError, match="unknown method 'daft-wings'"):
        from pipelines.policy import check_methods

        check_methods(load_config(CONFIG, "tiny"), ["daft-wings"])


@pytest.mark.slow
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
        assert _same_weights(one / f"policies/{method}/seed0/policy.pt", two / f"policies/{method}/seed0/policy.pt")
    ta = json.loads((one / "metrics" / "evaluate.json").read_text())["table"]
    tb = json.loads((two / "metrics" / "evaluate.json").read_text())["table"]
    assert ta == tb


@pytest.mark.slow
def test_models_and_policies_trained_side_by_side_match_the_stages_in_turn(modelled, tmp_path):
    """With two workers ``run`` trains the models and policies as jobs side by side, each policy after
    its own model: the models, their metrics, the curves and the table are those of one worker
    running the stages in turn (``modelled``: the model stage alone, one worker)."""
    base = ["policy.methods=[daft, gnn]", "evaluate.splits=[daft/PushSwitch-2S-v2]"]
    one, two = _copy(modelled, tmp_path / "one"), tmp_path / "two"
    out_one = run_all(load_config(CONFIG, "tiny", [*base, "workers=1"]), one, progress=False)
    out_two = run_all(load_config(CONFIG, "tiny", [*base, "workers=2"]), two, progress=False)
    assert "model" in out_one["seconds"] and "policy" in out_one["seconds"]
    assert "model+policy" in out_two["seconds"] and "policy" not in out_two["seconds"]
    for path in ("models/daft/step2.2.pt", "models/baseline-gnn.pt"):
        a, b = torch.load(one / path, weights_only=False)["state"], torch.load(two / path, weights_only=False)["state"]
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a), path
    ma, mb = (json.loads((d / "metrics" / "model.json").read_text())["one_step_error"] for d in (one, two))
    assert {m: ma[m] for m in ("daft", "gnn")} == mb
    for method in ("daft", "gnn"):
        a = (one / "policies" / method / "seed0" / "curve.json").read_text()
        b = (two / "policies" / method / "seed0" / "curve.json").read_text()
        assert json.loads(a)["curve"] == json.loads(b)["curve"]
        assert _same_weights(one / f"policies/{method}/seed0/policy.pt", two / f"policies/{method}/seed0/policy.pt")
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
    assert list(out["evaluate"]["table"]) == ["daft", "deep_sets"]
    assert not (run / "policies").exists()
    for method in ("daft", "deep_sets"):
        r = json.loads((run / "evaluate" / method / "PushSwitch-2S-v2-seed0.json").read_text())
        assert len(r["successes"]) == cfg.evaluate.episodes
        assert r["success"] == sum(r["successes"]) / cfg.evaluate.episodes
        assert out["evaluate"]["table"][method]["2-S"]["mean"] == r["success"]


def test_ppo_without_imagination_and_without_curve_probes(modelled, tmp_path):
    """policy.imagination=false: PPO on real env steps, so the policy reads no θ; policy.curve_episodes=0:
    the learning curve has the reward and the real env steps so far, no success probe."""
    run = _copy(modelled, tmp_path / "real")
    sets = [
        "policy.imagination=false",
        "policy.methods=[daft]",
        "policy.curve_episodes=0",
        "evaluate.splits=[daft/PushSwitch-3P-L-v2]",
    ]
    out = run_all(load_config(CONFIG, "tiny", sets), run, progress=False)
    curve = json.loads((run / "policies" / "daft" / "seed0" / "curve.json").read_text())
    assert curve["meta"]["n_latents"] == 0
    assert [sorted(p) for p in curve["curve"]] == [["env_steps", "iteration", "reward"]] * 2
    pc = load_config(CONFIG, "tiny", sets).policy
    assert [p["env_steps"] for p in curve["curve"]] == [k * pc.horizon * pc.envs for k in (1, 2)]  # real steps so far
    assert torch.load(run / "policies" / "daft" / "seed0" / "policy.pt", weights_only=False)["config"]["n_latents"] == 0
    assert out["evaluate"]["table"]["daft"]["3-P (L+O)"]["seeds"] == 1


def test_a_damaged_policy_checkpoint_is_a_clear_error(modelled, tmp_path):
    from envs.errors import CheckpointError

    run = _copy(modelled, tmp_path / "damaged")
    cfg = load_config(CONFIG, "tiny", ["policy.methods=[gnn]"])
    seed_dir = run / "policies" / "gnn" / "seed0"
    seed_dir.mkdir(parents=True)
    (seed_dir / "learner.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="cannot be resumed"):
        run_policy(cfg, run, progress=False)
    assert (seed_dir / "learner.pt").read_bytes() == b"not a checkpoint"  # nothing overwritten
    # a learner started by the retired behaviour cloning: its start cannot be described any more
    torch.save({"learner": {}, "source": {}, "curve": [], "bc_loss": 0.4}, seed_dir / "learner.pt")
    with pytest.raises(
        CheckpointError, match=r"cannot be resumed \(it was started by behaviour cloning \(policy\.bc_steps\)"
    ):
        run_policy(cfg, run, progress=False)
