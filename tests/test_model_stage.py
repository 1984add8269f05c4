"""The model stage on a run directory: a tiny run of every step, skipping and resuming, stage order,
what each option of the stage reaches, bad data, DDP."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from conftest import fit_on_two_ranks

from envs.errors import DaftError
from pipelines.cli import main
from pipelines.collect import dataset_path, run_collect
from pipelines.config import VARIANTS, ConfigError, load_config
from pipelines.model import run_model
from worldmodel.training import CheckpointError, load_model

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "push_switch.yaml"


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("run")
    cfg = load_config(CONFIG, "tiny")
    run_collect(cfg, run, progress=False)
    metrics = run_model(cfg, run, stage="all", progress=False)
    return cfg, run, metrics


def test_the_model_stage_collects_nothing_itself(tmp_path):
    """The datasets are the collect stage's: without them the model stage says which to run."""
    with pytest.raises(DaftError, match=r"the model stage reads single, multi_push, multi_switch.*daft-rl collect"):
        run_model(load_config(CONFIG, "tiny"), tmp_path / "empty", stage="1", progress=False)
    assert not (tmp_path / "empty" / "data").exists()


def test_tiny_run_trains_every_step_and_writes_metrics(tiny_run):
    cfg, run, metrics = tiny_run
    steps = {"1": cfg.model.step1.steps, "2.1": cfg.model.step2_1.steps, "2.2": cfg.model.step2_2.steps}
    for step, n in steps.items():  # each step ran its configured number of optimisation steps
        model, meta = load_model(run / "models" / "daft" / f"step{step}.pt")
        assert model.stage == step and meta["steps"] == n
        ckpt = torch.load(run / "models" / "daft" / "lightning" / step / "last.ckpt", weights_only=False)
        assert ckpt["global_step"] == n
    assert metrics["daft_stage"] == "2.2" and metrics["daft_model"] == "step2.2.pt"
    assert set(metrics["one_step_error"]) == {"daft", *cfg.model.baselines}
    assert set(metrics["rollout_error"]) == set(metrics["one_step_error"])
    assert all(np.isfinite(v) and v > 0 for v in metrics["one_step_error"].values())
    assert all(
        np.isfinite([v["state"], v["return"]]).all() and v["state"] > 0 for v in metrics["rollout_error"].values()
    )
    # graph recovery: each group compared edge by edge with the spec's true graph
    assert set(metrics["graphs"]) == {
        "template box",
        "template switch",
        *(f"pattern {a}→{b}" for a in ("box", "switch") for b in ("box", "switch")),
    }
    for g in metrics["graphs"].values():
        assert 0 < g["edges"] and 0 <= g["wrong"] <= g["edges"] and g["nshd"] == pytest.approx(g["wrong"] / g["edges"])
    assert 0 <= metrics["binding_accuracy"] <= 1
    assert 0 <= metrics["edge_base_rate"] <= 1 and 0 <= metrics["edge_accuracy"] <= 1
    # one probe per latent of the spec over every object, and per class where a class has enough objects
    per_class = {f"{k}, {c}" for k in ("mass", "friction") for c in ("box", "switch")}
    assert {"mass", "friction"} <= set(metrics["latent_r2"]) <= {"mass", "friction"} | per_class
    assert set(metrics["action_reach"]) == {"box", "switch"} and all(r > 0 for r in metrics["action_reach"].values())
    assert Path(metrics["figure"]).stat().st_size > 0
    assert json.loads(Path(metrics["path"]).read_text())["one_step_error"] == metrics["one_step_error"]


def test_the_learned_graphs_have_the_true_graphs_shape_and_are_binary(tiny_run):
    from worldmodel.graphs import true_patterns, true_template
    from worldmodel.metrics import learned_graphs

    _, run, _ = tiny_run
    model, _ = load_model(run / "models" / "daft" / "step2.2.pt")
    learned = learned_graphs(model)
    truth = {**true_template(model.spec, model.L), "patterns": true_patterns(model.spec, model.L)}
    assert set(learned) == set(truth)
    for name, g in learned.items():
        assert g.dtype == bool and g.shape == truth[name].shape, name
    # where an edge cannot exist (a slot the class lacks) it is off; s_l → s_l is always on
    valid = model.tensors.valid.numpy()
    assert not learned["G_ss"][~valid].any() and not learned["G_as"][~valid].any()
    for c in range(model.spec.n_classes):
        n = len(model.spec.classes[c].attributes)
        assert learned["G_ss"][c, range(n), range(n)].all()


def test_daft_learns_in_the_tiny_profile_at_a_rate_that_moves_it(tiny_run, tmp_path):
    """At the tiny profile's steps but a learning rate of 1e-2, DAFT's held-out one-step error falls
    below a trivial predictor's: no change for continuous attributes, no preference among categories."""
    import shutil

    from pipelines.model import _check_datasets, _datamodule
    from worldmodel import losses

    cfg, run, _ = tiny_run
    fast = load_config(CONFIG, "tiny", [f"model.{s}.lr=1e-2" for s in ("step1", "step2_1", "step2_2")])
    copy = tmp_path / "run"
    shutil.copytree(run / "data", copy / "data")
    metrics = run_model(fast, copy, stage="all", progress=False, baselines=[])
    spec = _check_datasets(cfg, run, [cfg.model.single, *cfg.model.multi])
    dm = _datamodule(cfg, run, cfg.model.multi, cfg.model.step2_2, spec)
    dm.setup()
    model, _ = load_model(copy / "models" / "daft" / "step2.2.pt")
    trivial = []
    for b in [b for _, b in zip(range(cfg.model.eval_batches), dm.eval_dataloader())]:
        cls, present, layout = b.cls.long(), b.present.bool(), model.tensors
        out = torch.zeros(b.attrs[:, 1:].shape)
        nll = losses.attribute_nll(out, b.attrs, layout.member[cls], layout.categorical[cls], model.norm.delta_std[cls])
        slots = (present[:, None, :, None] & layout.valid[cls][:, None]).expand_as(nll)
        trivial.append(float(losses.prediction_nll(nll, slots)))
    assert metrics["one_step_error"]["daft"] < 0.9 * float(np.mean(trivial)), (metrics["one_step_error"], trivial)


def test_complete_steps_are_skipped(tiny_run):
    cfg, run, metrics = tiny_run
    before = {p: p.stat().st_mtime_ns for p in (run / "models").rglob("*.pt")}
    again = run_model(cfg, run, stage="all", progress=False)
    assert {p: p.stat().st_mtime_ns for p in (run / "models").rglob("*.pt")} == before
    assert again["one_step_error"] == metrics["one_step_error"]


def test_an_interrupted_step_resumes_from_its_lightning_checkpoint(tiny_run, tmp_path):
    """Step 2.2's model file gone, its last checkpoint kept: the step resumes from the checkpoint (a
    weight marked in it comes back) rather than training again from Step 2.1. A step2.3.pt from an
    earlier version of the code is not read."""
    import shutil

    cfg, run, _ = tiny_run
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    mdir = copy / "models" / "daft"
    (mdir / "step2.2.pt").unlink()
    (mdir / "step2.3.pt").write_bytes(b"not a model")
    ckpt_path = mdir / "lightning" / "2.2" / "last.ckpt"
    ckpt = torch.load(ckpt_path, weights_only=False)
    ckpt["state_dict"]["model.interaction.node1.0.bias"].fill_(0.125)
    torch.save(ckpt, ckpt_path)
    metrics = run_model(cfg, copy, stage="all", progress=False)
    assert metrics["daft_model"] == "step2.2.pt"
    model, _ = load_model(mdir / "step2.2.pt")
    assert bool((model.interaction.node1[0].bias == 0.125).all())
    assert {p.name for p in mdir.glob("*.pt")} == {"step1.pt", "step2.1.pt", "step2.2.pt", "step2.3.pt"}


class _Stop(Exception):
    """Raised by a stand-in Trainer once it has seen what a step would train on."""


def test_each_step_trains_on_its_datasets_with_its_stage_settings(tiny_run, tmp_path, monkeypatch):
    """model.single (Step 1) and model.multi (Step 2), each step's steps, batch_size, window, and the
    trainer and val_fraction of the model section reach the Trainer and the data it is given."""
    import shutil

    import pipelines.trainer
    from pipelines.collect import dataset_path

    seen = []

    def make_trainer(steps, trainer_cfg, work, progress):
        class Trainer:
            def fit(self, module, dm, ckpt_path=None):
                seen.append((steps, trainer_cfg, module.stage, dm.paths, dm.batch_size, dm.window, dm.val_fraction))
                raise _Stop

        return Trainer()

    monkeypatch.setattr(pipelines.trainer, "make_trainer", make_trainer)
    cfg = load_config(
        CONFIG, "tiny", ["model.val_fraction=0.25", "model.trainer.threads=1", "model.step2_1.batch_size=5"]
    )
    _, run, _ = tiny_run
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    for step in ("1", "2.1"):
        (copy / "models" / "daft" / f"step{step}.pt").unlink()
        with pytest.raises(_Stop):
            run_model(cfg, copy, stage=step, progress=False)
        shutil.copy(run / "models" / "daft" / "step1.pt", copy / "models" / "daft" / "step1.pt")
    mc = cfg.model
    assert seen == [
        (mc.step1.steps, mc.trainer, "1", [dataset_path(copy, mc.single)], mc.step1.batch_size, mc.step1.window, 0.25),
        (
            mc.step2_1.steps,
            mc.trainer,
            "2.1",
            [dataset_path(copy, n) for n in mc.multi],
            5,
            mc.step2_1.window,
            0.25,
        ),
    ]


def test_a_stage_config_reaches_the_training_module():
    """lr, graph_lr, decay_every, gamma_sparse, gamma_kl, gamma_uniform, gamma_edge, sparse_warmup."""
    from envs.push_switch import SPEC
    from pipelines.config import StageConfig
    from pipelines.model import _module
    from worldmodel.daft import DAFTWorldModel

    s = StageConfig(
        steps=40,
        lr=1e-3,
        batch_size=2,
        window=3,
        graph_lr=2e-2,
        gamma_sparse=0.2,
        gamma_kl=0.9,
        gamma_uniform=1.5,
        gamma_edge=0.1,
        sparse_warmup=0.25,
        decay_every=7,
    )
    model = DAFTWorldModel(SPEC.with_max_objects(2))
    module = _module(model, "2.2", s)
    opt = module.configure_optimizers()
    assert [g["lr"] for g in opt["optimizer"].param_groups] == [1e-3, 2e-2]
    assert opt["lr_scheduler"]["scheduler"].step_size == 7
    assert module.gamma_kl == 0.9
    module.schedule(9)  # frac 0.225: in the warm-up
    assert module.weights == {"sparse": 0.0, "edge": 0.0, "kl_uniform": pytest.approx(1.5 * (1 - 0.225 / 0.6))}
    module.schedule(10)  # frac 0.25: the warm-up is over
    assert module.weights == {"sparse": 0.2, "edge": 0.1, "kl_uniform": pytest.approx(1.5 * (1 - 0.25 / 0.6))}


def test_the_metrics_read_eval_batches_held_out_windows_and_the_baselines_their_width(tiny_run, tmp_path, monkeypatch):
    import shutil

    import pipelines.model
    from worldmodel.metrics import one_step_error

    cfg, run, _ = tiny_run
    run = shutil.copytree(run, tmp_path / "run")
    gnn = load_model(run / "models" / "baseline-gnn.pt")[0]
    assert gnn.hidden_size == cfg.model.baseline_hidden and gnn.encoder[0].out_features == cfg.model.baseline_hidden
    # model.relative_action reaches every world model (DAFTConfig's own default is off)
    assert gnn.relative is load_model(run / "models" / "daft" / "step2.2.pt")[0].config.relative_action is True
    counts = []

    def counting(model, batches):
        counts.append(len(batches))
        return one_step_error(model, batches)

    monkeypatch.setattr(pipelines.model, "one_step_error", counting)
    one = load_config(CONFIG, "tiny", ["model.eval_batches=1", "model.baselines=[gnn]"])
    metrics = run_model(one, run, stage="baselines", progress=False)
    assert counts == [1, 1] and set(metrics["one_step_error"]) == {"daft", "gnn"}


def test_a_step_before_its_predecessor_is_a_clear_error(tmp_path):
    cfg = load_config(CONFIG, "tiny")
    run = tmp_path / "run"
    run_collect(cfg, run, progress=False)
    with pytest.raises(CheckpointError, match=r"step 2\.1 needs step 1 first"):
        run_model(cfg, run, stage="2.1", progress=False)
    run_model(cfg, run, stage="1", progress=False)
    with pytest.raises(CheckpointError, match=r"step 2\.2 needs step 2\.1 first"):
        run_model(cfg, run, stage="2.2", progress=False)
    with pytest.raises(ConfigError, match=r"unknown stage '2\.3'"):  # Step 2.3 is retired
        run_model(cfg, run, stage="2.3", progress=False)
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


def test_datasize_trains_daft_on_each_share_and_draws_fig_a4(tiny_run, tmp_path, capsys):
    """`daft-rl datasize` (Fig. A4): one sub-run per share reading the run's datasets in place, a
    table row per share, the figure; a share outside (0, 1] is refused before any training."""
    _, run, _ = tiny_run
    import shutil

    shutil.copytree(run / "data", tmp_path / "data")
    args = ["datasize", "--config", str(CONFIG), "--profile", "tiny", "--run-dir", str(tmp_path), "--no-progress"]
    assert main([*args, "--fractions", "0.5", "1"]) == 0
    out = json.loads((tmp_path / "metrics" / "datasize.json").read_text())
    assert [r["fraction"] for r in out["fractions"]] == [0.5, 1.0]
    assert all(r["nshd_template"] is not None and r["latent_r2"] for r in out["fractions"])
    assert (tmp_path / "figures" / "data_size.png").stat().st_size > 0
    assert (tmp_path / "datasize" / "p050" / "models" / "daft" / "step2.2.pt").exists()
    assert "50 %" in capsys.readouterr().out  # a column per share
    assert main([*args, "--fractions", "1.5"]) == 2
    assert "shares in (0, 1]" in capsys.readouterr().err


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
    run_collect(cfg, run, progress=False)
    if variant is None:  # end to end: everything at once on D_multi (Table A8)
        metrics = run_model(cfg, run, stage="e2e", progress=False)
        assert metrics["daft_stage"] == "e2e" and (run / "models" / "daft" / "e2e.pt").exists()
        return
    for stage in ("1", "2.1", "2.2"):
        metrics = run_model(cfg, run, stage=stage, variant=variant, progress=False)
    assert metrics["variant"] == variant and metrics["daft_stage"] == "2.2"
    assert (run / "models" / f"daft-{variant}" / "step2.2.pt").exists()
    assert all(np.isfinite(v) for v in metrics["one_step_error"].values())
