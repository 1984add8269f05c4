"""Perception: FG-ARI and matching on hand-computed cases, SA shapes/gradients/fitting, tracks, the pretrain stage."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import lightning as L
import numpy as np
import pytest
import torch
from conftest import fit_on_two_ranks, fit_steps

from envs.errors import CheckpointError, DaftError
from perception.extract import encode_episode, extract
from perception.metrics import (
    adjusted_rand_index,
    class_accuracy,
    fg_ari,
    hard_masks,
    match_slots,
    reconstruction_mse,
    track_consistency,
)
from perception.slot_attention import SlotAttentionAE, load_encoder, save_encoder
from pipelines.cli import main
from pipelines.collect import run_collect
from pipelines.config import ConfigError, load_config
from pipelines.pretrain import run_pretrain

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "spriteworld.yaml"
TINY = dict(
    resolution=16,
    slots=3,
    slot_dim=16,
    mlp_hidden=32,
    encoder_channels=16,
    encoder_layers=2,
    encoder_kernel=3,
    decoder="cnn",
    decoder_channels=32,
    decoder_kernel=3,
    decoder_layers=1,
    broadcast=4,
    class_names=["background", "sprite", "agent"],
)


# ------------------------------------------------------------------ metrics
def test_ari_of_identical_and_permuted_labelings_is_one():
    a = np.array([0, 0, 1, 1, 2, 2])
    assert adjusted_rand_index(a, a) == pytest.approx(1.0)
    assert adjusted_rand_index(a, np.array([5, 5, 9, 9, 7, 7])) == pytest.approx(1.0)


def test_ari_of_a_merged_segmentation_is_below_one_and_hand_computed():
    # true {0,0,1,1}, pred all one cluster: index 0+... pairs: table [[2],[2]] → Σ C(n_ij,2) = 2,
    # a = 2, b = C(4,2) = 6, expected = 2·6/6 = 2, max = 4 → ARI = (2−2)/(4−2) = 0
    assert adjusted_rand_index([0, 0, 1, 1], [0, 0, 0, 0]) == pytest.approx(0.0)
    # true {0,0,0,1,1,1} vs pred {0,0,1,1,2,2}: Σ C(n_ij,2) = 1+0+0+1 = 2 (cells 2,1,1,2), a = 6, b = 3,
    # expected = 6·3/15 = 1.2, max = 4.5 → (2−1.2)/(4.5−1.2) = 0.2424…
    assert adjusted_rand_index([0, 0, 0, 1, 1, 1], [0, 0, 1, 1, 2, 2]) == pytest.approx(0.8 / 3.3)


def test_fg_ari_ignores_background_pixels():
    gt = np.array([[-1, -1, 0, 0], [-1, -1, 1, 1]])
    pred = np.array([[7, 3, 0, 0], [2, 2, 1, 1]])  # background labelled anyhow: no effect
    assert fg_ari(gt, pred) == pytest.approx(1.0)
    merged = np.array([[0, 0, 0, 0], [0, 0, 0, 0]])
    assert fg_ari(gt, merged) < 1.0
    assert np.isnan(fg_ari(np.full((2, 2), -1), np.zeros((2, 2), int)))


def test_hungarian_matching_pairs_slots_and_objects_by_iou():
    gt = np.full((4, 4), -1)
    gt[:2, :2] = 0
    gt[2:, 2:] = -2  # the agent is an object too
    slots = np.zeros((3, 4, 4), bool)
    slots[2, :2, :2] = True  # slot 2 covers object 0
    slots[0, 2:, 2:] = True  # slot 0 covers the agent
    slots[1] = ~(slots[0] | slots[2])  # slot 1: background
    assert match_slots(slots, gt) == {0: 2, -2: 0}
    assert match_slots(slots, np.full((4, 4), -1)) == {}
    soft = np.stack([slots[0] * 0.9, slots[1] * 0.8, slots[2] * 0.7]) + 0.05
    assert (hard_masks(soft) == slots).all()


def test_track_consistency_class_accuracy_and_mse():
    assert track_consistency([{0: 1, 1: 2}, {0: 1, 1: 2}]) == 1.0
    assert track_consistency([{0: 1, 1: 2}, {0: 2, 1: 1}, {0: 1, 1: 2}]) == pytest.approx(4 / 6)
    assert np.isnan(track_consistency([{}]))
    assert class_accuracy(np.array([0, 1, 1]), np.array([0, 1, 0])) == pytest.approx(2 / 3)
    assert class_accuracy(np.array([0, 1, 1]), np.array([0, 1, 0]), np.array([0, 1, 0])) == 1.0
    assert reconstruction_mse(np.ones((2, 2)), np.zeros((2, 2))) == 1.0


# ------------------------------------------------------------------ the model
def squares(T: int = 8, size: int = 16, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Two coloured 4×4 squares moving one pixel a frame on black: frames [T, H, W, 3] and id masks [T, H, W]."""
    rng = np.random.default_rng(seed)
    frames = np.zeros((T, size, size, 3), np.uint8)
    masks = np.full((T, size, size), -1, np.int16)
    starts = [rng.integers(0, 4, 2), rng.integers(8, 12, 2)]
    colours = [(255, 40, 40), (40, 255, 40)]
    for t in range(T):
        for i, (p, c) in enumerate(zip(starts, colours)):
            y, x = (p + [0, t // 2]) % (size - 4)
            frames[t, y : y + 4, x : x + 4] = c
            masks[t, y : y + 4, x : x + 4] = i
    return frames, masks


def test_shapes_and_every_parameter_gets_a_gradient():
    torch.manual_seed(0)
    m = SlotAttentionAE(**TINY)
    x = torch.from_numpy(squares(4)[0])
    out = m(x)
    assert out["recon"].shape == (4, 3, 16, 16)
    assert out["masks"].shape == (4, 3, 16, 16)
    assert out["rgb"].shape == (4, 3, 3, 16, 16)
    assert out["slots"].shape == (4, 3, 16)
    assert out["class_logits"].shape == (4, 3, 3)
    torch.testing.assert_close(out["masks"].sum(1), torch.ones(4, 16, 16))
    loss = ((out["recon"] - out["target"]) ** 2).mean() + out["class_logits"].logsumexp(-1).mean()
    loss.backward()
    missing = [n for n, p in m.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert not missing
    # given slots initialise SA (tracks); the CNN decoder upsamples from its broadcast grid
    out2 = m(x, slots=out["slots"].detach())
    assert out2["slots"].shape == (4, 3, 16)
    assert m.decoder.broadcast == 4
    with pytest.raises(ValueError, match="power of 2"):
        SlotAttentionAE(**{**TINY, "broadcast": 5})
    with pytest.raises(ValueError, match="decoder 'mlp': one of 'cnn', 'attention'"):  # retired
        SlotAttentionAE(**{**TINY, "decoder": "mlp"})


def test_strided_encoder_keeps_the_image_size():
    x = torch.randint(0, 256, (2, 16, 16, 3), dtype=torch.uint8)
    m = SlotAttentionAE(**{**TINY, "encoder_stride": 2, "decoder_layers": 2})
    out = m(x)
    assert out["attn"].shape == (2, 3, 8 * 8)  # SA attends over the halved grid
    assert out["masks"].shape == (2, 3, 16, 16) and out["rgb"].shape == (2, 3, 3, 16, 16)
    torch.testing.assert_close(out["masks"].sum(1), torch.ones(2, 16, 16))
    out["recon"].sum().backward()
    assert all(p.grad is not None for n, p in m.named_parameters() if not n.startswith("class_head"))
    with pytest.raises(ValueError, match="stride 3"):
        SlotAttentionAE(**{**TINY, "encoder_stride": 3})


def test_locality_prior_keeps_each_slot_but_the_background_near_its_centroid():
    from perception.slot_attention import SlotAttention, position_grid

    torch.manual_seed(0)
    xy = position_grid(16)[..., :2].reshape(-1, 2)
    inputs = torch.randn(2, 256, 16)
    free, local = SlotAttention(4, 16), SlotAttention(4, 16, locality=0.08)
    local.load_state_dict(free.state_dict())
    g = torch.Generator().manual_seed(0)
    _, a_free = free(inputs, generator=g, positions=xy)
    _, a_local = local(inputs, generator=torch.Generator().manual_seed(0), positions=xy)

    def spread(attn: torch.Tensor) -> torch.Tensor:
        w = attn / attn.sum(-1, keepdim=True)
        centre = w @ xy
        return (w * (xy[None, None] - centre[:, :, None]).square().sum(-1)).sum(-1).sqrt()  # [B, K]

    assert (spread(a_local)[:, 1:] < 0.6 * spread(a_free)[:, 1:]).all()  # object slots are compact
    assert spread(a_local)[:, 0].min() > 0.2  # the first slot still spans the image
    with pytest.raises(ValueError, match="positions"):
        local(inputs)


def test_attention_decoder_masks_are_slot_attention_and_colours_are_flat():
    torch.manual_seed(0)
    opts = {"decoder": "attention", "encoder_stride": 2, "locality": 0.1, "colour_augment": True}
    m = SlotAttentionAE(**{**TINY, **opts})
    frames, masks = squares(4)
    out = m(torch.from_numpy(frames))
    assert out["masks"].shape == (4, 3, 16, 16)
    torch.testing.assert_close(out["masks"].sum(1), torch.ones(4, 16, 16))
    # the masks are SA's attention over the 8×8 grid, each cell covering 2×2 pixels
    torch.testing.assert_close(out["masks"][:, :, ::2, ::2], out["attn"].reshape(4, 3, 8, 8))
    assert torch.equal(out["rgb"][..., :1, :1].expand_as(out["rgb"]), out["rgb"])  # one colour per slot
    # each slot's attention centroid, which a carried slot's locality prior starts from in the next frame
    assert out["centres"].shape == (4, 3, 2) and ((out["centres"] >= 0) & (out["centres"] <= 1)).all()
    carried = m(torch.from_numpy(frames), slots=out["slots"], centres=out["centres"])
    assert carried["masks"].shape == (4, 3, 16, 16)
    batch = {"frames": torch.from_numpy(frames), "masks": torch.from_numpy(masks), "obj_cls": torch.ones(4, 2).long()}
    m.log = lambda *a, **k: None  # no Trainer attached
    loss = m.training_step(batch, 0)  # with the colour augmentation
    loss.backward()
    assert torch.isfinite(loss) and m.encoder.convs[0].weight.grad.abs().sum() > 0


def test_posterior_masks_weigh_the_attention_by_each_pixels_colour():
    torch.manual_seed(0)
    m = SlotAttentionAE(**{**TINY, "decoder": "attention", "encoder_stride": 2})
    x = torch.from_numpy(squares(2)[0])
    g = lambda: torch.Generator().manual_seed(0)  # noqa: E731 -- the same initial slots each call
    prior = m(x, generator=g())
    m.mask_posterior_std = 1e3  # a flat colour likelihood: the attention, bilinearly upsampled
    flat = m(x, generator=g())
    up = torch.nn.functional.interpolate(prior["attn"].reshape(2, 3, 8, 8), size=(16, 16), mode="bilinear")
    torch.testing.assert_close(flat["masks"], up / up.sum(1, keepdim=True), atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(flat["recon"], prior["recon"])  # the reconstruction (and loss) keep the attention
    m.mask_posterior_std = 1e-3  # a sharp one: every pixel goes to the slot of the nearest colour
    sharp = m(x, generator=g())
    colour = (sharp["rgb"][:, :, :, 0, 0] + 1) / 2  # [B, K, 3]
    pixels = (sharp["target"] + 1) / 2  # [B, 3, H, W]
    nearest = (pixels[:, None] - colour[..., None, None]).square().sum(2).argmin(1)
    assert torch.equal(sharp["masks"].argmax(1), nearest)


def test_a_tiny_sa_lowers_its_loss_in_a_few_dozen_steps():
    L.seed_everything(0, verbose=False)
    frames, masks = squares(8)
    m = SlotAttentionAE(**TINY, lr=2e-3, warmup_steps=5)
    x = torch.from_numpy(frames)
    g = torch.Generator().manual_seed(0)

    def loss() -> float:
        with torch.no_grad():
            o = m(x, generator=g)
            return float(((o["recon"] - o["target"]) ** 2).mean())

    before = loss()
    fit_steps(m, frames, masks, 40)
    assert loss() < 0.5 * before


class ColourFeatures(torch.nn.Module):
    """An encoder that already separates the squares (one-hot colour per pixel), so the test isolates the tracking."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        f = torch.zeros(x.shape[0], 16, *x.shape[2:])
        f[:, 1], f[:, 2] = (x[:, 0] > 0).float(), (x[:, 1] > 0).float()
        f[:, 0] = 1 - f[:, 1] - f[:, 2]
        return f.flatten(2).transpose(1, 2)


def colour_sa(seed: int) -> SlotAttentionAE:
    """SA with hand-set weights that segments by colour: identity q/k/v, GRU passing tanh(update), MLP off.

    Training SA until it segments takes thousands of steps; these weights make a segmenting SA in no time.
    """
    torch.manual_seed(seed)
    m = SlotAttentionAE(**TINY)
    m.encoder = ColourFeatures()
    sa, D = m.slot_attention, 16
    with torch.no_grad():
        for lin, scale in ((sa.to_q, 1.0), (sa.to_k, 3.0), (sa.to_v, 1.0)):
            lin.weight.copy_(torch.eye(D) * scale)
        for p in (sa.gru.weight_hh, sa.gru.bias_hh, sa.gru.weight_ih, sa.gru.bias_ih, sa.mlp[2].weight, sa.mlp[2].bias):
            p.zero_()
        sa.gru.bias_ih[D : 2 * D] = -10.0  # update gate shut: h' = n = tanh(update)
        sa.gru.weight_ih[2 * D :] = torch.eye(D)
    return m


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_carried_slots_keep_each_moving_square_on_one_slot(seed):
    frames, gt = squares(12, seed=seed)
    m = colour_sa(seed)
    carried = encode_episode(m, frames, carry=True, seed=seed)
    fresh = encode_episode(m, frames, carry=False, seed=seed)
    matches = [match_slots(hard_masks(carried["attn"][t]), gt[t]) for t in range(len(frames))]
    assert all(sorted(mt) == [0, 1] for mt in matches)  # both squares segmented in every frame
    assert fg_ari(gt, carried["attn"].argmax(1)) == pytest.approx(1.0)
    assert track_consistency(matches) == 1.0
    # fresh noise every frame: the same segmentation, but slots take objects in another order
    assert track_consistency([match_slots(hard_masks(fresh["attn"][t]), gt[t]) for t in range(len(frames))]) < 0.8


def test_extract_gives_an_object_batch_of_tracks():
    L.seed_everything(0, verbose=False)
    frames, masks = squares(12)
    m = SlotAttentionAE(**TINY, lr=2e-3, warmup_steps=5)
    fit_steps(m, frames, masks, 10)
    batch = extract(m, frames, groups={"a": 10, "b": 6}, presence_threshold=0.01)
    assert batch.attrs.shape == (1, 12, 3, 16)
    assert batch.cls.shape == (1, 3) and batch.present.shape == (1, 3)
    assert set(np.unique(batch.cls)) <= {0, 1, 2} and set(np.unique(batch.present)) <= {0, 1}
    assert batch.extras["groups"] == {"a": slice(0, 10), "b": slice(10, 16)}
    assert batch.extras["masks"].shape == (1, 12, 3, 16, 16)
    assert batch.extras["present_t"].shape == (1, 12, 3)
    again = extract(m, frames, groups={"a": 10, "b": 6}, presence_threshold=0.01)
    np.testing.assert_array_equal(batch.attrs, again.attrs)  # seeded: same frames, same tracks
    # frames of another size are resized to the encoder's resolution (scikit-image)
    big = np.repeat(np.repeat(frames, 2, 1), 2, 2)
    assert extract(m, big).attrs.shape == (1, 12, 3, 16)
    with pytest.raises(ValueError, match="sum to"):
        extract(m, frames, groups={"a": 3})


# ------------------------------------------------------------------ the stage
@pytest.fixture(scope="module")
def tiny_pretrain(tmp_path_factory):
    run = tmp_path_factory.mktemp("pretrain")
    cfg = load_config(CONFIG, "tiny")
    run_collect(cfg, run, progress=False)  # the frames: the collect stage's
    return cfg, run, run_pretrain(cfg, run, progress=False)


def test_pretrain_writes_metrics_and_figures(tiny_pretrain):
    _, run, metrics = tiny_pretrain
    saved = json.loads((run / "metrics" / "pretrain-sa.json").read_text())
    for key in ("fg_ari", "mse", "class_accuracy", "count_accuracy", "track_consistency"):
        assert key in saved and np.isfinite(saved[key])
    assert saved["class_names"] == ["background", "sprite", "agent"]
    assert all(Path(p).exists() for p in saved["figures"])
    assert (run / "models" / "sa.pt").exists() and (run / "models" / "lightning" / "pretrain-sa" / "last.ckpt").exists()
    assert not metrics.get("skipped")


def test_pretrain_skips_when_complete_and_resumes_from_its_checkpoint(tiny_pretrain):
    cfg, run, metrics = tiny_pretrain
    again = run_pretrain(cfg, run, progress=False)
    assert again["skipped"] and again["fg_ari"] == metrics["fg_ari"]
    # with the final model gone, training resumes from last.ckpt at its step (nothing left to do) and re-measures
    (run / "models" / "sa.pt").unlink()
    (run / "metrics" / "pretrain-sa.json").unlink()
    resumed = run_pretrain(cfg, run, progress=False)
    assert not resumed.get("skipped")
    ck = torch.load(run / "models" / "lightning" / "pretrain-sa" / "last.ckpt", weights_only=False)
    assert ck["global_step"] == cfg.pretrain.steps


def test_a_checkpoint_of_another_resolution_or_encoder_is_a_clear_error(tiny_pretrain, tmp_path):
    cfg, run, _ = tiny_pretrain
    m, _ = load_encoder(run / "models" / "sa.pt", 16)
    with pytest.raises(CheckpointError, match="16×16 pixels"):
        load_encoder(run / "models" / "sa.pt", 32)
    other = load_config(CONFIG, "tiny", ["pretrain.sa.resolution=8"])
    with pytest.raises(CheckpointError, match="trained at 16×16"):
        run_pretrain(other, run, progress=False)
    with pytest.raises(CheckpointError, match="slots=4"):
        run_pretrain(load_config(CONFIG, "tiny", ["pretrain.sa.slots=5"]), run, progress=False)
    blob = torch.load(run / "models" / "sa.pt", weights_only=False)
    blob["kind"] = "air"
    torch.save(blob, tmp_path / "air.pt")
    with pytest.raises(CheckpointError, match="'air' encoder"):
        load_encoder(tmp_path / "air.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable"):
        load_encoder(tmp_path / "junk.pt")
    wider = SlotAttentionAE(**{**TINY, "slot_dim": 8})
    save_encoder(wider, tmp_path / "ok.pt")
    assert load_encoder(tmp_path / "ok.pt", 16)[0].slot_dim == 8
    # a resume from a last.ckpt of another architecture is refused too
    mixed = tmp_path / "mixed"
    shutil.copytree(run / "data", mixed / "data")
    (mixed / "models" / "lightning" / "pretrain-sa").mkdir(parents=True)
    ck = torch.load(run / "models" / "lightning" / "pretrain-sa" / "last.ckpt", weights_only=False)
    ck["hyper_parameters"]["slots"] = 7
    torch.save(ck, mixed / "models" / "lightning" / "pretrain-sa" / "last.ckpt")
    with pytest.raises(CheckpointError, match="slots=7"):
        run_pretrain(cfg, mixed, progress=False)


@pytest.mark.parametrize(
    "key, off, on", [("subpixel", 1, 4), ("decoder", "cnn", "mlp"), ("decoder", "attention", "mlp")]
)
def test_a_checkpoint_with_a_retired_option_loads_when_off_and_names_it_when_on(tmp_path, key, off, on):
    """The sub-pixel MLP decoder (``decoder: mlp``, ``subpixel``) is retired (docs/experiments.md): a
    checkpoint saved before with it off loads as the same encoder; one trained with it is refused."""
    torch.manual_seed(0)
    m = SlotAttentionAE(**{**TINY, "decoder": off} if key == "decoder" else TINY)
    path = save_encoder(m, tmp_path / "sa.pt")
    blob = torch.load(path, weights_only=False)
    blob["hparams"].setdefault("subpixel", 1)  # as a checkpoint of the version before saved it
    blob["hparams"][key] = off
    torch.save(blob, path)
    again, _ = load_encoder(path, 16)
    assert "subpixel" not in again.hparams and again.hparams["decoder"] == m.hparams["decoder"]
    assert all(torch.equal(a, b) for a, b in zip(m.state_dict().values(), again.state_dict().values()))
    blob["hparams"][key] = on
    torch.save(blob, path)
    with pytest.raises(CheckpointError, match=re.escape(f"pretrain.sa.{key}={on!r}") + ".*retired"):
        load_encoder(path, 16)


def test_a_retired_option_in_a_config_or_a_last_ckpt_is_refused_naming_it(tiny_pretrain, tmp_path):
    cfg, run, _ = tiny_pretrain
    with pytest.raises(ConfigError, match=re.escape("unknown key 'pretrain.sa.subpixel'")):
        load_config(CONFIG, "tiny", ["pretrain.sa.subpixel=1"])
    with pytest.raises(ConfigError, match=re.escape("pretrain.sa.decoder: expected one of ['cnn', 'attention']")):
        load_config(CONFIG, "tiny", ["pretrain.sa.decoder=mlp"])
    # a resume from a last.ckpt trained with the sub-pixel MLP decoder is refused before any training
    mixed = tmp_path / "mixed"
    shutil.copytree(run / "data", mixed / "data")
    (mixed / "models" / "lightning" / "pretrain-sa").mkdir(parents=True)
    ck = torch.load(run / "models" / "lightning" / "pretrain-sa" / "last.ckpt", weights_only=False)
    ck["hyper_parameters"].update(decoder="mlp", subpixel=4)
    torch.save(ck, mixed / "models" / "lightning" / "pretrain-sa" / "last.ckpt")
    with pytest.raises(CheckpointError, match=r"pretrain\.sa\.(subpixel=4|decoder='mlp'), .*retired"):
        run_pretrain(cfg, mixed, progress=False)


def test_cli_pretrain_prints_the_table_and_bad_usage_is_a_clear_error(tiny_pretrain, capsys):
    _, run, _ = tiny_pretrain
    args = ["pretrain", "--config", str(CONFIG), "--profile", "tiny", "--run-dir", str(run), "--no-progress"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "FG-ARI" in out and "track consistency" in out
    assert main([*args, "--set", "pretrain.test=nope"]) == 2
    assert "nope" in capsys.readouterr().err
    assert issubclass(CheckpointError, DaftError)


def test_sa_under_ddp_ends_with_the_same_weights_on_both_ranks(tmp_path):
    from perception.data import collate_frames

    frames, masks = squares(8)
    items = [{"frames": f, "masks": k, "obj_cls": np.ones(2, np.int64)} for f, k in zip(frames, masks)]
    loader = torch.utils.data.DataLoader(items, batch_size=2, shuffle=True, collate_fn=collate_frames)
    torch.manual_seed(0)
    module = SlotAttentionAE(**TINY)
    start = {k: v.clone() for k, v in module.state_dict().items()}
    a, b = fit_on_two_ranks(module, loader, tmp_path)
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k])
    assert any(not torch.equal(a[k], start[k]) for k in a if a[k].dtype.is_floating_point)
