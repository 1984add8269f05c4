"""From pixels to policy: object tracks (rows, presence, the agent), the read-out, the encode stage (its
files, resuming, wrong checkpoints), the online encoded env against the offline encode, and the tiny
pixel run that writes Tables A4–A7 with SA and AIR."""

from __future__ import annotations

import csv
from pathlib import Path
from types import SimpleNamespace

import h5py
import numpy as np
import pytest

import envs  # noqa: F401  (registers the grid)
from envs.datasets import collect, open_dataset
from envs.errors import CheckpointError, DatasetError
from envs.registry import make
from envs.spec import EnvSpec
from perception.tracks import EncodedEnv, ReadOut, Step, Tracker, encoded_spec
from pipelines import encode as encode_stage
from pipelines.collect import dataset_path, env_kwargs
from pipelines.config import encoded_config, for_task, load_config

ROOT = Path(__file__).resolve().parent.parent
SPRITEWORLD = ROOT / "configs" / "spriteworld.yaml"
ONE_TASK = ["tasks=[ObjectGoal]", "policy.methods=[daft,gnn,random]"]


@pytest.fixture(scope="module")
def encoded_run(tmp_path_factory) -> tuple[Path, object]:
    """The tiny pixel run of one task up to ``encode``: both encoders, their read-outs, the encoded data."""
    from pipelines.run import run_stages

    cfg = load_config(SPRITEWORLD, "tiny", [*ONE_TASK, "obs=pixels"])
    run_dir = tmp_path_factory.mktemp("pixels") / "run"
    run_stages(cfg, run_dir, "encode", progress=False)
    return run_dir, cfg


# ------------------------------------------------------------------------------ tracks
def _tracker(kind: str = "sa", K: int = 4, A: int = 2) -> Tracker:
    t = Tracker.__new__(Tracker)
    t.kind, t.readout = kind, ReadOut(kind, np.zeros(A + 2), np.eye(A, A + 2), np.ones(A + 2), _identity(A), 0.04)
    t.agent_class, t.background, t.hold = 2, 0, 0
    t.module = type("M", (), {"hparams": type("H", (), {"class_names": ["background", "sprite", "agent"]})()})()
    t.backend = SimpleNamespace(reset=lambda seeds: None)  # the bookkeeping alone, fed Steps by hand
    t._tracks = lambda: K
    return t


def _identity(A: int) -> np.ndarray:
    """Ridge weights that read position straight off the centre: the (vector, centre, 1) design's centre."""
    W = np.zeros((A + 2 + 3, 2))
    W[A + 2, 0] = W[A + 3, 1] = 1.0
    return W


def _step(centres, present, classes, area=None) -> Step:
    centres = np.asarray(centres, np.float32)[None]
    K = centres.shape[1]
    probs = np.eye(3)[np.asarray(classes)][None] * 0.9 + 0.1 / 3
    vec = np.concatenate([np.tile(np.arange(2.0), (1, K, 1)), centres], -1)
    area = np.full((1, K), 0.01) if area is None else np.asarray(area, float)[None]
    return Step(vec=vec, centre=centres, area=area, present=np.asarray(present)[None], probs=probs)


def test_tracks_hand_out_rows_once_and_keep_them():
    """A track gets the next free row the first time it is a sprite and keeps it; the agent is the present
    track with the most agent votes; SA's background slot is no row; velocity is the row's displacement."""
    t = _tracker()
    t.reset([0], rows=3)
    # slot 0 background, slot 1 agent, slots 2 and 3 sprites
    o = t.objects(
        _step([[0.5, 0.5], [0.1, 0.1], [0.3, 0.3], [0.7, 0.7]], [1, 1, 1, 1], [0, 2, 1, 1], [0.8, 0.01, 0.01, 0.01])
    )
    assert o["present"][0].tolist() == [True, True, False]
    assert o["track"][0].tolist() == [2, 3, -1]
    np.testing.assert_allclose(o["agent"][0], [0.1, 0.1])
    np.testing.assert_allclose(o["objects"][0, 0, -4:-2], [0.3, 0.3])
    np.testing.assert_allclose(o["objects"][0, 0, -2:], [0.0, 0.0])
    # slot 3 vanishes for a frame and slot 2 moves: rows stay with their tracks
    o = t.objects(_step([[0.5, 0.5], [0.15, 0.1], [0.35, 0.3], [0.7, 0.7]], [1, 1, 1, 0], [0, 2, 1, 1]))
    assert o["present"][0].tolist() == [True, False, False] and o["track"][0, 0] == 2
    np.testing.assert_allclose(o["objects"][0, 0, -2:], [0.05, 0.0], atol=1e-6)
    o = t.objects(_step([[0.5, 0.5], [0.2, 0.1], [0.35, 0.3], [0.7, 0.7]], [1, 1, 1, 1], [0, 2, 1, 1]))
    assert o["track"][0].tolist() == [2, 3, -1]


def test_a_hidden_sprite_keeps_its_row_for_hold_steps():
    """A row whose track vanishes (the agent over its sprite) stays where it was, at rest, for ``hold`` steps."""
    t = _tracker()
    t.hold = 2
    t.reset([0], rows=2)
    frames = [[[0.5, 0.5], [0.1, 0.1], [0.3, 0.3], [0.7, 0.7]], [[0.5, 0.5], [0.1, 0.1], [0.32, 0.3], [0.7, 0.7]]]
    for c in frames:
        o = t.objects(_step(c, [1, 1, 1, 1], [0, 2, 1, 1]))
    for step in range(3):  # slot 2 hidden: held twice, then gone
        o = t.objects(_step(frames[-1], [1, 1, 0, 1], [0, 2, 1, 1]))
        assert o["present"][0].tolist() == ([True, True] if step < 2 else [False, True]), step
        if step < 2:
            np.testing.assert_allclose(o["objects"][0, 0, -4:], [0.32, 0.3, 0.0, 0.0], atol=1e-6)
            assert o["track"][0, 0] == -1


def test_a_sprite_split_over_two_slots_counts_once():
    """Two sprite tracks read out within merge_radius are one sprite: the larger is kept."""
    t = _tracker()
    t.reset([0], rows=3)
    o = t.objects(
        _step([[0.5, 0.5], [0.1, 0.1], [0.3, 0.3], [0.31, 0.3]], [1, 1, 1, 1], [0, 2, 1, 1], [0.8, 0.01, 0.004, 0.01])
    )
    assert o["present"][0].sum() == 1 and o["track"][0, 0] == 3


def test_air_tracks_need_no_sprite_vote():
    """AIR's z_pres is its presence: a present step the class head is unsure of is still a sprite, and of
    two steps called agent only the stronger is the agent (AIR reads some unseen sprites as agents)."""
    t = _tracker("air", K=3)
    t.reset([0], rows=3)
    o = t.objects(_step([[0.1, 0.1], [0.3, 0.3], [0.7, 0.7]], [1, 1, 1], [2, 2, 0]))
    assert o["present"][0].sum() == 2
    np.testing.assert_allclose(o["agent"][0], [0.1, 0.1])


# ------------------------------------------------------------------------------ the encode stage
def test_encoded_files_read_like_collected_ones(encoded_run):
    """Every encoded dataset opens as a collected one, with the learned spec, the source's episodes, actions
    and outcomes, rows within the env's capacity, and zeroed rows where nothing is present."""
    run_dir, cfg = encoded_run
    sub = encoded_config(for_task(cfg, "ObjectGoal"), "sa", run_dir / "models")
    for name in sub.collect.datasets:
        src = dataset_path(run_dir / "ObjectGoal" / "pixels-sa", name)
        out = dataset_path(run_dir / "ObjectGoal" / "sa", name)
        with open_dataset(out) as f, h5py.File(src, "r") as g:
            readout = ReadOut.load(run_dir / "models" / "readout-sa.pt")
            spec = encoded_spec(EnvSpec.from_json(g.attrs["spec"]), readout, g["attrs"].shape[2])
            assert f.attrs["spec"] == spec.to_json()
            assert [a.name for a in spec.classes[0].attributes] == ["appearance", "position", "velocity"]
            assert f["attrs"].shape[:3] == g["attrs"].shape[:3]
            for k in ("actions", "successes", "failures", "length"):
                np.testing.assert_array_equal(f[k][:], g[k][:])
            present_t, attrs = f["present_t"][:], f["attrs"][:]
            assert not attrs[~present_t].any()
            assert (f["present"][:] == present_t.any(1)).all()


def test_the_online_env_gives_the_offline_rows(encoded_run):
    """An episode replayed live through EncodedEnv (same seed, same actions) gives the rows the offline
    encode wrote for it, frame by frame."""
    run_dir, cfg = encoded_run
    sub = encoded_config(for_task(cfg, "ObjectGoal"), "sa", run_dir / "models")
    name = "multi_expert"
    with open_dataset(dataset_path(run_dir / "ObjectGoal" / "sa", name)) as f:
        attrs, agent, actions, length = f["attrs"][0], f["agent"][0], f["actions"][0], int(f["length"][0])
        seed = int(f.attrs["seed"])
    d = sub.collect.datasets[name]
    kwargs = {k: v for k, v in env_kwargs(d).items() if k not in ("obs_mode", "image_size")}
    env = encode_stage.make_env(sub, d.env, **kwargs)
    assert isinstance(env, EncodedEnv)
    obs, _ = env.reset(seed=seed)
    for t in range(length + 1):
        np.testing.assert_allclose(obs["objects"], attrs[t], atol=1e-4, err_msg=f"step {t}")
        np.testing.assert_allclose(obs["agent"], agent[t], atol=1e-4, err_msg=f"step {t}")
        if t < length:
            obs, *_ = env.step(actions[t])
    env.close()


def test_an_interrupted_encode_resumes_after_its_last_batch(encoded_run, tmp_path, monkeypatch):
    """Cut off after its first batch, encode keeps that batch and, run again, encodes only the rest."""
    run_dir, cfg = encoded_run
    sub = encoded_config(for_task(cfg, "ObjectGoal"), "sa", run_dir / "models")
    tracker = encode_stage.load_tracker(sub, "sa", run_dir / "models")
    src = dataset_path(run_dir / "ObjectGoal" / "pixels-sa", "single")
    out = tmp_path / "single.h5"
    real, calls = encode_stage._encode_batch, []

    def cut(tracker, g, f, rows, *a):
        calls.append(rows)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(tracker, g, f, rows, *a)

    monkeypatch.setattr(encode_stage, "_encode_batch", cut)
    with pytest.raises(KeyboardInterrupt):
        encode_stage.encode_file(tracker, src, out, batch=1, progress=False)
    assert not out.exists() and out.with_name(out.name + ".partial").exists()
    calls.clear()
    monkeypatch.setattr(encode_stage, "_encode_batch", real)
    monkeypatch.setattr(encode_stage, "_encode_batch", lambda *a: (calls.append(a[3]), real(*a))[1])
    encode_stage.encode_file(tracker, src, out, batch=1, progress=False)
    E = h5py.File(src, "r")["attrs"].shape[0]
    assert calls == [[e] for e in range(1, E)]
    with open_dataset(out) as f, open_dataset(dataset_path(run_dir / "ObjectGoal" / "sa", "single")) as g:
        np.testing.assert_allclose(f["attrs"][:], g["attrs"][:], atol=1e-5)


def test_a_wrong_checkpoint_is_a_clear_error(encoded_run, tmp_path):
    """An AIR checkpoint given as SA's, or frames of another resolution, fail naming what is wrong."""
    run_dir, cfg = encoded_run
    air = run_dir / "models" / "air.pt"
    bad = load_config(SPRITEWORLD, "tiny", [*ONE_TASK, "obs=pixels", f"encode.checkpoints.sa={air}"])
    with pytest.raises(CheckpointError, match="air"):
        encode_stage.ensure_readout(bad, tmp_path, "sa", progress=False)
    sub = encoded_config(for_task(cfg, "ObjectGoal"), "sa", run_dir / "models")
    tracker = encode_stage.load_tracker(sub, "sa", run_dir / "models")
    other = tmp_path / "frames24.h5"
    kwargs = {"obs_mode": "pixels", "image_size": tracker.resolution + 8, "max_steps": 3}
    collect("daft/Spriteworld-ObjectGoal-Train-v0", episodes=1, out=other, progress=False, env_kwargs=kwargs)
    with pytest.raises(DatasetError, match="takes"):
        encode_stage.encode_file(tracker, other, tmp_path / "x.h5", progress=False)
    with pytest.raises(CheckpointError, match="read-out"):
        ReadOut.load(tmp_path / "missing.pt")
    # an encoded file made through another read-out (a refit one) is refused, not silently reused
    refit = Tracker(tracker.module, ReadOut(**{**tracker.readout.__dict__, "weights": tracker.readout.weights * 2}))
    with pytest.raises(DatasetError, match="another encoder or read-out"):
        encode_stage.encode_file(
            refit,
            dataset_path(run_dir / "ObjectGoal" / "pixels-sa", "single"),
            dataset_path(run_dir / "ObjectGoal" / "sa", "single"),
            progress=False,
        )


# ------------------------------------------------------------------------------ end to end
@pytest.mark.slow
def test_the_tiny_pixel_run_writes_every_table(encoded_run):
    """From the encoded data on: world models, policies and evaluation through each encoder, and a report
    with each method once per encoder (``daft (sa)``, ``daft (air)``)."""
    from pipelines.run import run_all

    run_dir, cfg = encoded_run
    run_all(cfg, run_dir, progress=False)
    report = (run_dir / "report.md").read_text()
    for heading in ("Table A4", "Table A5", "Table A6", "Real env steps"):
        assert heading in report, heading
    with open(run_dir / "report.csv", newline="") as f:
        methods = {r["method"] for r in csv.DictReader(f)}
    assert methods == {f"{m} ({e})" for m in ("daft", "gnn", "random") for e in ("sa", "air")}
    for enc in ("sa", "air"):
        assert (run_dir / "ObjectGoal" / enc / "metrics" / "evaluate.json").exists()
        assert (run_dir / "metrics" / f"encode-{enc}.json").exists()


def test_encoded_env_refuses_a_symbolic_env(encoded_run):
    run_dir, cfg = encoded_run
    sub = encoded_config(for_task(cfg, "ObjectGoal"), "sa", run_dir / "models")
    tracker = encode_stage.load_tracker(sub, "sa", run_dir / "models")
    env = make("daft/Spriteworld-ObjectGoal-Train-v0")
    with pytest.raises(ValueError, match="pixels"):
        EncodedEnv(env, tracker, encoded_spec(env.unwrapped.object_spec, tracker.readout, 7))


def test_pixels_on_a_benchmark_of_two_classes_is_one_clear_line(tmp_path):
    """Push & Switch has boxes and switches; the tracks have one class: refused before any work."""
    import subprocess
    import sys

    config = ROOT / "configs" / "push_switch.yaml"
    cmd = [sys.executable, "-m", "pipelines.cli", "run", "--config", str(config), "--profile", "tiny"]
    cmd += ["--obs", "pixels", "--run-dir", str(tmp_path / "run"), "--set", "pretrain={steps: 3, batch_size: 2}"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stderr
    assert "object classes" in res.stderr and "Traceback" not in res.stderr
    assert not (tmp_path / "run" / "data").exists()


# ------------------------------------------------------------------------------ Stacking: 3-D rows with goals
def _stacking_readout(A: int = 2) -> ReadOut:
    """A read-out of 3-D positions (x, y from the centre, height 0) for frames without the agent."""
    W = np.zeros((A + 2 + 3, 3))
    W[A + 2, 0] = W[A + 3, 1] = 1.0
    return ReadOut("sa", np.zeros(A + 2), np.eye(A, A + 2), np.ones(A + 2), W, 0.04, agent=False)


def test_stacking_rows_take_the_goal_of_their_colour():
    """Each row's goal is the goal image's track of the nearest colour (not the nearest place), taken once;
    the agent is the proprioception handed in; rows are appearance, 3-D position, velocity and goal."""
    t = _tracker()
    t.readout = _stacking_readout()
    t.reset([0], rows=3)
    red, blue = [0.9, 0.1, 0.1], [0.1, 0.1, 0.9]
    t.goal_pos = [np.array([[0.2, 0.2, 0.0], [0.8, 0.8, 0.05]], np.float32)]
    t.goal_colour = [np.array([blue, red], np.float32)]
    t.goal = np.zeros((1, 3, 3), np.float32)
    s = _step([[0.5, 0.5], [0.75, 0.75], [0.25, 0.25], [0.6, 0.6]], [1, 0, 1, 1], [0, 1, 1, 1])
    s.colour = np.array([[[0.5, 0.5, 0.5], blue, red, red]], np.float32)  # the red block split over two tracks
    o = t.objects(s, agent=np.array([[0.1, -0.1]]))
    np.testing.assert_allclose(o["agent"][0], [0.1, -0.1])
    assert o["objects"].shape == (1, 3, 2 + 3 + 3 + 3)
    assert o["present"][0].tolist() == [True, True, False]
    np.testing.assert_allclose(o["objects"][0, 0, 2:5], [0.25, 0.25, 0.0])  # track 2 (red) at its own place
    np.testing.assert_allclose(o["objects"][0, 0, -3:], [0.8, 0.8, 0.05])  # … its goal the red one, far off
    np.testing.assert_allclose(o["objects"][0, 1, -3:], [0.2, 0.2, 0.0])  # track 3: red taken, blue left
    with pytest.raises(ValueError, match="proprioception"):
        t.objects(s)


def test_stacking_learned_spec_keeps_mass_goal_and_the_pattern():
    """The learned spec of Stacking: 3-D position and velocity, the goal, θ = mass on position, the reward
    on position and goal, and the block → block pattern grouped; a 2-D read-out is refused."""
    from envs.stacking.task import SPEC

    spec = encoded_spec(SPEC, _stacking_readout(), 8)
    c = spec.classes[0]
    assert [(a.name, a.size) for a in c.attributes] == [
        ("appearance", 2),
        ("position", 3),
        ("velocity", 3),
        ("goal", 3),
    ]
    assert c.latents == ("mass",) and spec.agent_size == 2 and spec.action_points == 2
    t = c.template
    assert t.G_θs[c.index("position"), 0] and not t.G_θs[c.index("goal"), 0]
    assert t.G_sr[c.index("position")] and t.G_sr[c.index("goal")] and not t.G_sr[c.index("velocity")]
    assert len(spec.interactions) == 1 and spec.interactions[0].G[c.index("position"), c.index("position")]
    with pytest.raises(CheckpointError, match="3-D positions"):
        encoded_spec(SPEC, _tracker().readout, 8)


def test_stacking_pixel_run_plans_through_the_encoders_rows(tmp_path):
    """The tiny Stacking pixel run: encoded datasets carry each row's goal (read off the goal image) and its
    block's θ; the planner acts through the encoded env; the report is written."""
    from pipelines.run import run_stages

    cfg = load_config(ROOT / "configs" / "stacking.yaml", "tiny", ["obs=pixels"])
    run_dir = tmp_path / "run"
    out = run_stages(cfg, run_dir, "report", progress=False)
    assert "daft (sa)" in out["report"]["table"] and (run_dir / "report.md").exists()
    with (
        open_dataset(run_dir / "sa" / "data" / "multi.h5") as f,
        h5py.File(run_dir / "pixels-sa" / "data" / "multi.h5") as g,
    ):
        spec = EnvSpec.from_json(f.attrs["spec"])
        assert "goal" in spec.classes[0].attribute_names()
        assert g["goal_frames"].shape == (*g["frames"].shape[:1], *g["frames"].shape[2:])
        idx, lat = f["true_index"][:], f["latents"][:]
        e, r = np.nonzero((idx >= 0).any(1))
        covered = [np.bincount(idx[i, :, j][idx[i, :, j] >= 0]).argmax() for i, j in zip(e, r)]
        np.testing.assert_allclose(lat[e, r, 0], g["latents"][:][e, covered, 0])
    env = encode_stage.make_env(encoded_config(cfg, "sa", run_dir / "models"), "daft/Stacking-2B-v0")
    obs, _ = env.reset(seed=0)
    assert obs["objects"].shape == (2, spec.D) and obs["agent"].shape == (2,)
