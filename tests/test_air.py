"""AIR: the spatial transformer, shapes/gradients/fitting, tracks across frames, extract, the pretrain stage."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import lightning as L
import numpy as np
import pytest
import torch
from conftest import fit_steps

from perception import air, slot_attention
from perception.air import AIR, match_tracks, read_glimpse, write_glimpse
from perception.extract import extract
from perception.metrics import hard_masks, match_slots, track_consistency
from pipelines.cli import main
from pipelines.collect import run_collect
from pipelines.config import ConfigError, load_config
from pipelines.pretrain import run_pretrain
from worldmodel.training import CheckpointError

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "spriteworld.yaml"
TINY = dict(
    resolution=16,
    max_objects=3,
    z_what=4,
    glimpse=6,
    lstm_hidden=32,
    encoder_channels=8,
    mlp_hidden=32,
    class_names=["background", "sprite", "agent"],
)


def squares(T: int = 8, size: int = 16, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two coloured 3×3 squares moving on black: frames, id masks and centres ``[T, 2, 2]`` in [−1, 1]."""
    rng = np.random.default_rng(seed)
    frames = np.zeros((T, size, size, 3), np.uint8)
    masks = np.full((T, size, size), -1, np.int16)
    centres = np.zeros((T, 2, 2))
    starts = [rng.integers(1, 4, 2), rng.integers(9, 12, 2)]  # (y, x)
    colours = [(255, 40, 40), (40, 255, 40)]
    for t in range(T):
        for i, (p, c) in enumerate(zip(starts, colours)):
            # square 0 drifts right, square 1 left, past each other; neither leaves the frame
            y, x = np.clip(p + [0, (-1) ** i * (t // 2)], 0, size - 3)
            frames[t, y : y + 3, x : x + 3] = c
            masks[t, y : y + 3, x : x + 3] = i
            centres[t, i] = (np.array([x, y]) + 1.5) / size * 2 - 1
    return frames, masks, centres


# ------------------------------------------------------------------ the spatial transformer
def test_a_written_glimpse_reads_back_where_it_was_written():
    ramp = torch.linspace(0.2, 0.9, 8)
    g = (ramp[None, :] * ramp[:, None]).expand(2, 4, 8, 8).contiguous()  # smooth: bilinear sampling keeps it
    where = torch.tensor([[0.5, -0.3, 0.2], [0.25, 0.5, -0.5]])
    canvas = write_glimpse(g, where, 32)
    # outside the window the canvas is empty; inside, reading the same window gives the glimpse back
    assert canvas[1, :, 28:, :4].abs().max() == 0
    back = read_glimpse(canvas, where, 8)
    torch.testing.assert_close(back[..., 1:-1, 1:-1], g[..., 1:-1, 1:-1], atol=0.05, rtol=0)


# ------------------------------------------------------------------ the model
def test_shapes_masks_and_every_parameter_gets_a_gradient():
    torch.manual_seed(0)
    m = AIR(**TINY)
    x = torch.from_numpy(squares(4)[0])
    out = m(x)
    N = TINY["max_objects"]
    assert out["recon"].shape == (4, 3, 16, 16) and out["masks"].shape == (4, N, 16, 16)
    assert out["rgb"].shape == (4, N, 3, 16, 16) and out["z_where"].shape == (4, N, 3)
    assert out["z_what"].shape == (4, N, 4) and out["class_logits"].shape == (4, N, 3)
    torch.testing.assert_close(out["z_pres"], out["z_pres"].round())  # straight-through: hard forward
    # z_pres is cumulative: once a step is not taken, none after it is
    assert (out["z_pres"][:, 1:] <= out["z_pres"][:, :-1]).all()
    visible = out["masks"].sum(1)
    assert visible.min() >= 0 and visible.max() <= 1 + 1e-5
    loss = (out["nll"] + out["kl_pres"] + out["kl_where"] + out["kl_what"]).mean()
    loss = loss + out["class_logits"].logsumexp(-1).mean()
    loss.backward()
    missing = [n for n, p in m.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert not missing
    # eval: the posterior modes, so the same frames give the same scene
    m.eval()
    a, b = m(x), m(x)
    torch.testing.assert_close(a["z_where"], b["z_where"])
    with pytest.raises(ValueError, match="this encoder takes 16×16"):
        m(torch.zeros(1, 8, 8, 3, dtype=torch.uint8))


def test_a_tiny_air_lowers_its_loss_in_a_few_dozen_steps():
    L.seed_everything(0, verbose=False)
    frames, masks, _ = squares(8)
    # σ = 0.1: 3×3-pixel squares are worth drawing only under a sharp likelihood
    m = AIR(**TINY, lr=1e-2, warmup_steps=5, likelihood_std=0.1, prior_anneal_steps=1000)
    x = torch.from_numpy(frames)

    def measure() -> tuple[float, float]:
        m.train()
        torch.manual_seed(1)
        with torch.no_grad():
            o = m(x)
            elbo = float((o["nll"] + o["kl_pres"] + o["kl_where"] + o["kl_what"]).mean())
            return elbo, float(((o["recon"] - o["target"]) ** 2).mean())

    loss0, mse0 = measure()
    fit_steps(m, frames, masks, 60)
    loss1, mse1 = measure()
    assert loss1 < 0.75 * loss0 and mse1 < 0.75 * mse0


# ------------------------------------------------------------------ tracks
class ShuffledSquares(AIR):
    """An AIR whose inference is the truth (the squares' centres and masks), steps in a new order every frame.

    Training AIR until it finds the squares takes thousands of steps; this isolates the matching across frames.
    """

    def __init__(self, frames: np.ndarray, masks: np.ndarray, centres: np.ndarray, seed: int):
        super().__init__(**TINY)
        T, N = len(frames), TINY["max_objects"]
        rng = np.random.default_rng(seed)
        self.perm = np.stack([rng.permutation(N) for _ in range(T)])
        self.truth = (masks, centres)

    def forward(self, frames: torch.Tensor, generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
        masks, centres = self.truth
        T, N = len(frames), TINY["max_objects"]
        where = np.zeros((T, N, 3), np.float32)
        obj_masks = np.zeros((T, N, 16, 16), np.float32)
        pres = np.zeros((T, N), np.float32)
        for t in range(T):
            for i in range(2):  # step perm[t, i] holds square i; the third step is empty
                k = self.perm[t, i]
                where[t, k] = (0.2, *centres[t, i])
                obj_masks[t, k] = masks[t] == i
                pres[t, k] = 1.0
        return {
            "z_pres": torch.from_numpy(pres),
            "z_where": torch.from_numpy(where),
            "z_what": torch.zeros(T, N, 4),
            "masks": torch.from_numpy(obj_masks),
            "rgb": torch.zeros(T, N, 3, 16, 16),
            "recon": self.to_input(frames),
            "class_logits": torch.zeros(T, N, 3),
        }


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matched_steps_keep_each_moving_square_on_one_track(seed):
    frames, masks, centres = squares(12, seed=seed)
    m = ShuffledSquares(frames, masks, centres, seed)

    def consistency(enc: dict[str, np.ndarray]) -> float:
        return track_consistency([match_slots(enc["masks"][t] > 0.5, masks[t]) for t in range(len(frames))])

    tracked = air.encode_episode(m, frames, track=True)
    assert consistency(tracked) == 1.0
    assert (tracked["z_pres"] == tracked["z_pres"][:1]).all()  # the empty step is one track too
    # the order AIR's steps take objects in changes from frame to frame
    assert consistency(air.encode_episode(m, frames, track=False)) < 0.9


def test_a_track_without_a_detection_waits_and_a_new_object_starts_a_track():
    prev, alive = np.array([[0.0, 0.0], [0.5, 0.5], [0.0, 0.0]]), np.array([True, True, False])
    # the object of track 0 is gone, track 1's moved a little, a new one appeared far away
    where, pres = np.array([[-0.9, 0.9], [0.55, 0.5], [0.0, 0.0]]), np.array([True, True, False])
    perm = match_tracks(prev, alive, where, pres, gate=0.3)
    assert perm[1] == 1  # kept
    assert perm[2] == 0  # the free track takes the newcomer
    assert perm[0] == 2  # track 0 gets the empty step


def test_extract_gives_position_scale_and_appearance_groups():
    L.seed_everything(0, verbose=False)
    frames, masks, _ = squares(6)
    m = AIR(**TINY)
    batch = extract(m, frames)
    assert batch.attrs.shape == (1, 6, 3, 3 + 4)
    assert batch.extras["groups"] == {"position": slice(0, 2), "scale": slice(2, 3), "appearance": slice(3, 7)}
    pos = batch.attrs[..., :2]
    assert pos.min() >= 0 and pos.max() <= 1
    assert batch.cls.shape == (1, 3) and batch.present.shape == (1, 3)
    assert batch.extras["masks"].shape == (1, 6, 3, 16, 16)
    np.testing.assert_array_equal(batch.attrs, extract(m, frames).attrs)  # deterministic
    with pytest.raises(ValueError, match="fixed"):
        extract(m, frames, groups={"a": 7})


# ------------------------------------------------------------------ the stage
@pytest.fixture(scope="module")
def tiny_air(tmp_path_factory):
    run = tmp_path_factory.mktemp("pretrain-air")
    cfg = load_config(CONFIG, "tiny")
    run_collect(cfg, run, progress=False)  # the frames: the collect stage's
    return cfg, run, run_pretrain(cfg, run, encoder="air", progress=False)


def test_pretrain_air_writes_metrics_and_figures_then_skips_and_resumes(tiny_air):
    cfg, run, metrics = tiny_air
    saved = json.loads((run / "metrics" / "pretrain-air.json").read_text())
    for key in ("fg_ari", "mse", "class_accuracy", "count_accuracy"):
        assert key in saved and np.isfinite(saved[key])
    assert "track_consistency" in saved and saved["encoder"] == "air"
    assert [Path(p).name for p in saved["figures"]] == ["pretrain-air-reconstructions.png", "pretrain-air-objects.png"]
    assert all(Path(p).exists() for p in saved["figures"])
    assert saved["train"]["steps"] == cfg.pretrain.air.steps
    again = run_pretrain(cfg, run, encoder="air", progress=False)
    assert again["skipped"]
    # with the final model gone, training resumes from last.ckpt at its step (nothing left to do) and re-measures
    (run / "models" / "air.pt").unlink()
    (run / "metrics" / "pretrain-air.json").unlink()
    resumed = run_pretrain(cfg, run, encoder="air", progress=False)
    assert not resumed.get("skipped") and resumed["count_accuracy"] == metrics["count_accuracy"]
    ck = torch.load(run / "models" / "lightning" / "pretrain-air" / "last.ckpt", weights_only=False)
    assert ck["global_step"] == cfg.pretrain.air.steps and ck["daft_encoder"] == "air"


def test_air_and_sa_refuse_each_others_checkpoints(tiny_air, tmp_path):
    cfg, run, _ = tiny_air
    with pytest.raises(CheckpointError, match="'air' encoder, not a Slot Attention"):
        slot_attention.load_encoder(run / "models" / "air.pt")
    sa = slot_attention.SlotAttentionAE(resolution=16, slots=3, slot_dim=8, encoder_channels=8)
    slot_attention.save_encoder(sa, tmp_path / "sa.pt")
    with pytest.raises(CheckpointError, match="'sa' encoder, not an AIR"):
        air.load_encoder(tmp_path / "sa.pt")
    with pytest.raises(CheckpointError, match="16×16 pixels"):
        air.load_encoder(run / "models" / "air.pt", 32)
    # a run directory whose AIR last.ckpt is really SA's is refused before any training
    mixed = tmp_path / "mixed"
    shutil.copytree(run / "data", mixed / "data")
    (mixed / "models" / "lightning" / "pretrain-air").mkdir(parents=True)
    ck = torch.load(run / "models" / "lightning" / "pretrain-air" / "last.ckpt", weights_only=False)
    ck["daft_encoder"] = "sa"
    torch.save(ck, mixed / "models" / "lightning" / "pretrain-air" / "last.ckpt")
    with pytest.raises(CheckpointError, match="'sa' encoder"):
        run_pretrain(cfg, mixed, encoder="air", progress=False)
    # another architecture in the config is refused too
    with pytest.raises(CheckpointError, match="max_objects=3"):
        run_pretrain(load_config(CONFIG, "tiny", ["pretrain.air.max_objects=4"]), run, encoder="air", progress=False)


def test_a_checkpoint_with_the_retired_flat_colour_loads_when_off_and_names_it_when_on(tiny_air, tmp_path):
    """``colour: flat`` is retired (docs/experiments.md): a checkpoint saved before with the decoded colour
    loads as the same encoder; one trained with the flat colour is refused, as a model or as a last.ckpt."""
    cfg, run, _ = tiny_air
    torch.manual_seed(0)
    m = AIR(**TINY)
    path = air.save_encoder(m, tmp_path / "air.pt")
    blob = torch.load(path, weights_only=False)
    blob["hparams"]["colour"] = "decoded"  # as a checkpoint of the version before saved it
    torch.save(blob, path)
    again, _ = air.load_encoder(path, 16)
    assert "colour" not in again.hparams
    assert all(torch.equal(a, b) for a, b in zip(m.state_dict().values(), again.state_dict().values()))
    blob["hparams"]["colour"] = "flat"
    torch.save(blob, path)
    with pytest.raises(CheckpointError, match=r"pretrain\.air\.colour='flat', .*retired"):
        air.load_encoder(path, 16)
    with pytest.raises(ConfigError, match=r"unknown key 'pretrain\.air\.colour'"):
        load_config(CONFIG, "tiny", ["pretrain.air.colour=decoded"])
    mixed = tmp_path / "mixed"
    shutil.copytree(run / "data", mixed / "data")
    (mixed / "models" / "lightning" / "pretrain-air").mkdir(parents=True)
    ck = torch.load(run / "models" / "lightning" / "pretrain-air" / "last.ckpt", weights_only=False)
    ck["hyper_parameters"]["colour"] = "flat"
    torch.save(ck, mixed / "models" / "lightning" / "pretrain-air" / "last.ckpt")
    with pytest.raises(CheckpointError, match=r"pretrain\.air\.colour='flat', .*retired"):
        run_pretrain(cfg, mixed, encoder="air", progress=False)


def test_cli_pretrain_air_and_config_errors_name_the_key(tiny_air, capsys):
    _, run, _ = tiny_air
    args = ["pretrain", "--config", str(CONFIG), "--profile", "tiny", "--run-dir", str(run), "--no-progress"]
    assert main([*args, "--encoder", "air"]) == 0
    out = capsys.readouterr().out
    assert "perception encoder air" in out and "count accuracy" in out
    with pytest.raises(ConfigError, match=r"pretrain\.air\.bogus"):
        load_config(CONFIG, "tiny", ["pretrain.air.bogus=1"])
    with pytest.raises(ConfigError, match=r"pretrain\.air\.glimpse"):
        load_config(CONFIG, "tiny", ["pretrain.air.glimpse=big"])
    assert main([*args, "--encoder", "air", "--set", "pretrain.air.resolution=12"]) == 2
    assert "pretrain.air.resolution" in capsys.readouterr().err


def test_hard_masks_with_background_label_empty_steps_as_nothing():
    m = AIR(**TINY)
    masks = torch.zeros(1, 3, 4, 4)
    masks[0, 1, :2, :2] = 0.9
    gt = torch.full((1, 4, 4), -1)
    gt[0, :2, :2] = -2
    labels = m.object_labels(masks, gt, torch.ones(1, 2, dtype=torch.long))
    assert labels.tolist() == [[0, 2, 0]]  # step 1 is the agent; the others cover nothing
    assert hard_masks(np.ones((2, 2, 2))).shape == (2, 2, 2)


def test_air_trains_and_tests_on_its_own_datasets_when_its_block_names_them(tmp_path):
    from pipelines.pretrain import datasets

    cfg = load_config(CONFIG, "cpu")
    assert datasets(cfg.pretrain, "air") == (["air_frames"], "air_test_frames")  # rendered at AIR's 32×32
    assert datasets(cfg.pretrain, "sa") == (["frames"], "test_frames")
    assert cfg.collect.datasets["air_frames"].image_size == cfg.pretrain.air.resolution
    tiny = load_config(CONFIG, "tiny")
    assert datasets(tiny.pretrain, "air") == (["frames"], "test_frames")  # unset: the shared ones
    bad = load_config(CONFIG, "tiny", ["pretrain.air.test=nowhere"])
    with pytest.raises(ConfigError, match="'nowhere'"):
        run_pretrain(bad, tmp_path, encoder="air", progress=False)
