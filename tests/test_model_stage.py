"""The model stage on a run directory: a tiny run of every step, skipping, stage order, bad data, DDP."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from conftest import fit_on_two_ranks

from envs.errors import DaftError
from pipelines.cli import main
from pipelines.collect import dataset_path
from pipelines.config import VARIANTS, ConfigError, load_config
from pipelines.model import run_model
from worldmodel.training import CheckpointError

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "push_switch.yaml"


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("run")
    cfg = load_config(CONFIG, "tiny")
    metrics = run_model(cfg, run, stage="all", progress=False)
    return cfg, run, metrics


def test_tiny_run_trains_every_step_and_writes_metrics(tiny_run):
    cfg, run, metrics = tiny_run
    for step in ("1", "2.1", "2.2", "2.3"):  # the tiny profile runs the open-loop refinement too
        assert (run / "models" / "daft" / f"step{step}.pt").exists()
    assert metrics["daft_stage"] == "2.2" and metrics["daft_model"] == "step2.3.pt"
    assert set(metrics["one_step_error"]) == {"daft", "gnn", "self_attention", "deep_sets"}
    assert set(metrics["rollout_error"]) == set(metrics["one_step_error"])
    assert all(v["state"] >= 0 and v["return"] >= 0 for v in metrics["rollout_error"].values())
    assert {"template box", "template switch", "pattern box→box"} <= set(metrics["graphs"])
    assert "binding_accuracy" in metrics and "edge_accuracy" in metrics and "latent_r2" in metrics
    assert Path(metrics["figure"]).exists() and Path(metrics["path"]).exists()


def test_complete_steps_are_skipped(tiny_run):
    cfg, run, metrics = tiny_run
    before = {p: p.stat().st_mtime_ns for p in (run / "models").rglob("*.pt")}
    again = run_model(cfg, run, stage="all", progress=False)
    assert {p: p.stat().st_mtime_ns for p in (run / "models").rglob("*.pt")} == before
    assert again["one_step_error"] == pytest.approx(metrics["one_step_error"])


def test_a_refinement_the_config_no_longer_asks_for_is_not_what_is_measured(tiny_run, tmp_path):
    import shutil

    _, run, _ = tiny_run
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    off = load_config(CONFIG, "tiny", ["model.step2_3.steps=0"])
    assert run_model(off, copy, stage="all", progress=False)["daft_model"] == "step2.2.pt"


def test_a_step_before_its_predecessor_is_a_clear_error(tmp_path):
    cfg = load_config(CONFIG, "tiny")
    run = tmp_path / "run"
    with pytest.raises(CheckpointError, match=r"step 2\.1 needs step 1 first"):
        run_model(cfg, run, stage="2.1", progress=False)
    run_model(cfg, run, stage="1", progress=False)
    with pytest.raises(CheckpointError, match=r"step 2\.2 needs step 2\.1 first"):
        run_model(cfg, run, stage="2.2", progress=False)
    with pytest.raises(CheckpointError, match=r"step 2\.3 needs step 2\.2 first"):
        run_model(cfg, run, stage="2.3", progress=False)
    off = load_config(CONFIG, "tiny", ["model.step2_3.steps=0"])
    with pytest.raises(ConfigError, match=r"model\.step2_3\.steps > 0"):
        run_model(off, run, stage="2.3", progress=False)
    assert (
        main(
            [
                "model",
                "--config",
                str(CONFIG),
                "--profile",
                "tiny",
                "--run-dir",
                str(run),
                "--stage",
                "2.2",
                "--no-progress",
            ]
        )
        == 2
    )


def test_dataset_of_another_spec_is_refused(tmp_path):
    cfg = load_config(CONFIG, "tiny")
    run = tmp_path / "run"
    from pipelines.collect import run_collect

    run_collect(cfg, run, progress=False)
    with h5py.File(dataset_path(run, "multi_push"), "a") as f:
        f.attrs["spec"] = f.attrs["spec"].replace('"colour", 6', '"colour", 7')
    with pytest.raises(DaftError, match="another spec"):
        run_model(cfg, run, stage="1", progress=False)


def test_cli_model_prints_the_table(tiny_run, capsys):
    cfg, run, _ = tiny_run
    assert main(["model", "--config", str(CONFIG), "--profile", "tiny", "--run-dir", str(run), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "nSHD template box" in out and "one-step error: gnn" in out


def test_step_1_under_ddp_ends_with_the_same_weights_on_both_ranks(tiny_run, tmp_path):
    from envs.datamodule import TrajectoryDataModule
    from envs.push_switch import SPEC
    from worldmodel.daft import DAFTWorldModel
    from worldmodel.training import WorldModelModule

    cfg, run, _ = tiny_run
    dm = TrajectoryDataModule([dataset_path(run, "single")], window=6, batch_size=4, seed=0)
    dm.setup()
    model = DAFTWorldModel(SPEC.with_max_objects(1), cfg.model.daft)
    model.norm.fit([next(iter(dm.train_dataloader()))], model.tensors)
    module = WorldModelModule(model, "1", lr=1e-3, gamma_sparse=0.003)
    a, b = fit_on_two_ranks(module, dm, tmp_path, part="model")
    start = DAFTWorldModel(SPEC.with_max_objects(1), cfg.model.daft).state_dict()
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k])
    assert any(not torch.equal(a[k], start[k]) for k in a if a[k].dtype.is_floating_point)


@pytest.mark.parametrize("variant", [None, *sorted(VARIANTS)])
def test_every_ablation_and_the_end_to_end_variant_train_in_the_tiny_profile(tmp_path, variant):
    cfg = load_config(CONFIG, "tiny")
    run = tmp_path / "run"
    if variant is None:  # end to end: everything at once on D_multi (Table A8)
        metrics = run_model(cfg, run, stage="e2e", progress=False)
        assert metrics["daft_stage"] == "e2e" and (run / "models" / "daft" / "e2e.pt").exists()
        return
    for stage in ("1", "2.1", "2.2"):
        metrics = run_model(cfg, run, stage=stage, variant=variant, progress=False)
    assert metrics["variant"] == variant and metrics["daft_stage"] == "2.2"
    assert (run / "models" / f"daft-{variant}" / "step2.2.pt").exists()
    assert all(np.isfinite(v) for v in metrics["one_step_error"].values())
