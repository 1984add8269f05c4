"""The encode stage: pixel datasets → object tracks of a learned spec, read as symbolic data downstream.

    RUN_DIR/models/readout-ENC.pt           the encoder's read-out (appearance components, position)
    RUN_DIR/metrics/encode-ENC.json         counts, position error and track consistency on the test frames
    RUN_DIR/TASK/pixels-ENC/data/NAME.h5    the task's datasets, collected as frames at ENC's resolution
    RUN_DIR/TASK/ENC/data/NAME.h5           the same episodes as object tracks (perception/tracks.py)

An encoded file has the arrays and attributes of a collected one (its spec is the learned one), so
``model``, ``outcome`` and ``policy`` in ``RUN_DIR/TASK/ENC/`` read it as they read symbolic data; it
adds ``present_t [E, S, M]`` (per-step presence) and ``true_index [E, S, M]`` (the env object each
row covers, by mask IoU; −1 none), and per-object rewards and contacts follow the rows. Episodes are
encoded in batches written as they finish: an interrupted encode resumes after the last whole batch.
"""

from __future__ import annotations

import json
import os
import time
from functools import lru_cache
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from envs.datasets import FORMAT_VERSION, create_arrays, open_dataset, open_partial
from envs.errors import CheckpointError, DatasetError
from envs.registry import make
from envs.spec import EnvSpec
from perception.data import load_episodes
from perception.metrics import match_slots
from perception.tracks import EncodedEnv, ReadOut, Tracker, encoded_spec, fit_readout
from pipelines.config import Config, ConfigError

#: pretraining episodes the read-out is fitted on, and episodes encoded side by side (batch)
READOUT_EPISODES, BATCH = 40, 64


def encoder_path(models: Path, enc: str, cfg: Config | None = None) -> Path:
    """The encoder checkpoint: the config's own (``encode.checkpoints``) or the pretrain stage's."""
    if cfg is not None and enc in cfg.encode.checkpoints:
        return Path(cfg.encode.checkpoints[enc])
    from perception import air
    from perception.slot_attention import KIND

    return Path(models) / f"{air.KIND if enc == 'air' else KIND}.pt"


def readout_path(models: Path, enc: str) -> Path:
    return Path(models) / f"readout-{enc}.pt"


def resolution(cfg: Config, enc: str) -> int:
    assert cfg.pretrain is not None
    return cfg.pretrain.air.resolution if enc == "air" else cfg.pretrain.sa.resolution


def load_module(path: Path, enc: str, res: int | None):
    """The trained encoder at ``path``; another encoder or resolution is a CheckpointError naming it."""
    if enc == "air":
        from perception.air import load_encoder
    else:
        from perception.slot_attention import load_encoder
    module, _ = load_encoder(Path(path), res)
    return module


@lru_cache(maxsize=4)
def _tracker(encoder: str, readout: str, enc: str, threshold: float, hold: int, mtime: float) -> Tracker:
    module = load_module(Path(encoder), enc, None)
    return Tracker(module, ReadOut.load(Path(readout), enc), threshold, hold)


def load_tracker(cfg: Config, enc: str, models: Path) -> Tracker:
    """The encoder and its fitted read-out (cached per process: online envs share it)."""
    assert cfg.pretrain is not None
    enc_path, ro = encoder_path(models, enc, cfg), readout_path(models, enc)
    if not ro.exists():
        raise CheckpointError(f"no read-out at {ro}; run `daft-rl encode` first")
    return _tracker(str(enc_path), str(ro), enc, cfg.pretrain.presence_threshold, cfg.encode.hold, ro.stat().st_mtime)


def make_env(cfg: Config, env_id: str, **kwargs: Any):
    """The env a policy acts in: the registered one, or (an encoded sub-run) its pixel version seen through
    the sub-run's encoder (:class:`~perception.tracks.EncodedEnv`); success stays the env's ground truth.
    ``evaluate.env_kwargs`` come first, ``kwargs`` over them."""
    kwargs = {**cfg.evaluate.env_kwargs, **kwargs}
    if cfg.obs != "pixels" or cfg.encode.encoder is None:
        return make(env_id, **kwargs)
    enc = cfg.encode.encoder
    tracker = load_tracker(cfg, enc, Path(cfg.encode.models or "."))
    env = make(env_id, obs_mode="pixels", image_size=tracker.resolution, **kwargs)
    rows = env.unwrapped.task.n_objects
    return EncodedEnv(env, _fresh(tracker), encoded_spec(env.unwrapped.object_spec, tracker.readout, rows))


def _fresh(t: Tracker) -> Tracker:
    """A tracker of its own per env (the module and read-out shared, the per-episode state not)."""
    return Tracker(t.module, t.readout, t.threshold, t.hold)


# --------------------------------------------------------------------------- the read-out
def ensure_readout(cfg: Config, run_dir: Path, enc: str, progress: bool = True) -> dict[str, Any]:
    """Fit the encoder's read-out on its pretraining frames (once), measure it on the test frames."""
    from pipelines.collect import dataset_path
    from pipelines.pretrain import datasets

    pc, ec = cfg.pretrain, cfg.encode
    if pc is None:
        raise ConfigError("encoding needs the config's 'pretrain' section (the frames the read-out is fitted on)")
    run_dir = Path(run_dir)
    models = run_dir / "models"
    ro_path, metrics_path = readout_path(models, enc), run_dir / "metrics" / f"encode-{enc}.json"
    enc_path = encoder_path(models, enc, cfg)
    res = resolution(cfg, enc)
    module = load_module(enc_path, enc, res)
    stamp = _stamp(enc_path)
    if ro_path.exists() and metrics_path.exists():
        ro = ReadOut.load(ro_path, enc)
        if ro.appearance_size != ec.appearance or ro.meta.get("encoder") != stamp:
            raise CheckpointError(
                f"{ro_path} was fitted for another encoder or appearance size ({ro.meta.get('encoder')}, "
                f"{ro.appearance_size}; now {stamp}, {ec.appearance}); delete it to refit"
            )
        return json.loads(metrics_path.read_text())
    train, test = datasets(pc, enc)
    t0 = time.perf_counter()
    d = _episodes(dataset_path(run_dir, train[0]), res, READOUT_EPISODES)
    tracker = Tracker(module, None, pc.presence_threshold, ec.hold)
    ro = fit_readout(tracker, d["frames"], d["masks"], d["positions"], d["agent"], ec.appearance, ec.merge_radius)
    ro.meta.update(encoder=stamp, frames=train[0])
    ro.save(ro_path)
    tracker.readout = ro
    t = _episodes(dataset_path(run_dir, test), res, pc.eval_episodes)
    metrics = {
        "encoder": enc,
        "fit": ro.meta,
        "test": track_metrics(tracker, t, BATCH),
        "seconds": time.perf_counter() - t0,
        "figure": tracks_figure(tracker, t, run_dir / "figures" / f"encode-{enc}-tracks.png"),
    }
    metrics_path.parent.mkdir(parents=True, exist_ok=True)
    metrics_path.write_text(json.dumps(metrics, indent=2, default=float))
    return metrics


def _stamp(path: Path) -> str:
    """Which encoder file a read-out was fitted on: its path, size and modification time."""
    st = Path(path).stat()
    return f"{Path(path).resolve()} ({st.st_size} B, {st.st_mtime:.0f})"


def _episodes(path: Path, res: int, episodes: int | None) -> dict[str, np.ndarray]:
    """Frames, masks, true sprite and agent positions of a pixel dataset's first episodes."""
    from envs.datasets import file_spec

    d = load_episodes(path, res, episodes)
    spec = file_spec(path)
    sl = spec.classes[0].slices()["position"]
    with open_dataset(path) as f:
        E = len(d["frames"])
        d["positions"] = f["attrs"][:E, :, :, sl]
        d["agent"] = f["agent"][:E]
    return d


def track_metrics(tracker: Tracker, d: dict[str, np.ndarray], batch: int = 64) -> dict[str, float]:
    """Count accuracy (sprite rows + the agent against the frame's objects), the position read-out's error
    (rows against the objects they cover) and track consistency (a row keeps one object) over episodes."""
    E, T = d["frames"].shape[:2]
    counts, errors, agent_err, consistent = [], [], [], []
    M = d["positions"].shape[2]
    ro = tracker.readout
    assert ro is not None
    at = slice(ro.appearance_size, ro.appearance_size + ro.position_size)  # a row's position
    for e0 in range(0, E, batch):
        rows = list(range(e0, min(E, e0 + batch)))
        tracker.reset(rows, M)
        idx = np.full((len(rows), T, M), -1)
        for t in range(T):
            s = tracker.step(d["frames"][rows, t], masks=True)
            o = tracker.objects(s, None if ro.agent else d["agent"][rows, t])
            for i, e in enumerate(rows):
                if t > d["length"][e]:
                    continue
                gt = d["masks"][e, t]
                n_true = len([v for v in np.unique(gt) if v >= 0])
                counts.append(int(o["present"][i].sum()) == n_true)
                of_track = {k: obj for obj, k in match_slots(s.masks[i], gt).items()}
                for r in np.flatnonzero(o["present"][i]):
                    obj = of_track.get(int(o["track"][i, r]), -1)
                    idx[i, t, r] = obj
                    if obj >= 0:
                        errors.append(np.linalg.norm(o["objects"][i, r, at] - d["positions"][e, t, obj]))
                if ro.agent:
                    agent_err.append(np.linalg.norm(o["agent"][i] - d["agent"][e, t]))
        for i in range(len(rows)):
            for r in range(M):
                seen = idx[i, :, r][idx[i, :, r] >= 0]
                if len(seen):
                    consistent.append(np.mean(seen == np.bincount(seen).argmax()))
    return {
        "count_accuracy": float(np.mean(counts)),
        "position_error": float(np.mean(errors)) if errors else float("nan"),
        "agent_error": float(np.mean(agent_err)) if agent_err else float("nan"),
        "row_consistency": float(np.mean(consistent)) if consistent else float("nan"),
        "frames": len(counts),
        "episodes": E,
    }


def tracks_figure(tracker: Tracker, d: dict[str, np.ndarray], path: Path, n: int = 8) -> str:
    """The first test episode at ``n`` times: each row's mask outlined in the row's colour and numbered,
    so a swap of identities or a sprite without a row shows at a glance."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from skimage.segmentation import find_boundaries

    T = int(d["length"][0]) + 1
    M = d["positions"].shape[2]
    tracker.reset([0], M)
    shown = set(np.linspace(0, T - 1, min(n, T)).round().astype(int).tolist())
    colours = plt.get_cmap("tab10")
    fig, axes = plt.subplots(1, len(shown), figsize=(2.2 * len(shown), 2.5))
    k = 0
    for t in range(T):
        s = tracker.step(d["frames"][0:1, t], masks=True)
        o = tracker.objects(s, None if tracker.readout.agent else d["agent"][0:1, t])
        if t not in shown:
            continue
        img = d["frames"][0, t].astype(np.float32) / 255
        ax = np.atleast_1d(axes)[k]
        k += 1
        for r in np.flatnonzero(o["present"][0]):
            m = s.masks[0, o["track"][0, r]]
            img[find_boundaries(m, mode="inner")] = colours(r % 10)[:3]
            ys, xs = np.nonzero(m)
            if len(xs):
                ax.text(xs.mean(), ys.mean(), str(r), color="white", fontsize=7, ha="center", va="center")
        ax.imshow(img)
        ax.set_title(f"t={t}: {int(o['present'][0].sum())} rows", fontsize=8)
        ax.axis("off")
    fig.suptitle(f"{tracker.kind.upper()} tracks: each row's mask outlined and numbered", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return str(path)


# --------------------------------------------------------------------------- datasets
def encode_file(tracker: Tracker, src: Path, out: Path, batch: int = 64, progress: bool = True) -> dict[str, Any]:
    """Encode every episode of the pixel dataset ``src`` into ``out`` (see the module doc); resumable."""
    from rich.progress import Progress

    src, out = Path(src), Path(out)
    if out.exists():
        with open_dataset(out) as f:
            made_with = f.attrs.get("readout")
            if made_with != tracker.readout.fingerprint:
                raise DatasetError(
                    f"{out} was encoded through another encoder or read-out ({made_with}, this one is "
                    f"{tracker.readout.fingerprint}); delete it (and its TASK/ENC/ sub-run) to encode afresh"
                )
            return json.loads(f.attrs["encode_metrics"])
    with open_dataset(src) as f:
        a = dict(f.attrs)
        if "frames" not in f:
            raise DatasetError(f"{src} has no frames to encode: collect it with obs_mode: pixels")
        if f["frames"].shape[2] != tracker.resolution:
            raise DatasetError(
                f"{src} holds {f['frames'].shape[2]}×{f['frames'].shape[2]} frames, the {tracker.kind} encoder "
                f"takes {tracker.resolution}×{tracker.resolution}"
            )
        E, S, M = f["attrs"].shape[:3]
        length = f["length"][:]
    spec = encoded_spec(EnvSpec.from_json(a["spec"]), tracker.readout, M)
    request = json.dumps({"source": str(src.resolve()), "readout": tracker.readout.fingerprint, "spec": spec.to_json()})
    tmp = out.with_name(out.name + ".partial")
    out.parent.mkdir(parents=True, exist_ok=True)
    f = _open(tmp, request, E, S, M, spec)
    t0 = time.perf_counter()
    with f, h5py.File(src, "r") as g, Progress(disable=not progress, transient=True) as bar:
        done = int(f.attrs["episodes_done"])
        job = bar.add_task(f"encode {src.name} ({tracker.kind})", total=E, completed=done)
        for e0 in range(done, E, batch):
            rows = list(range(e0, min(E, e0 + batch)))
            _encode_batch(tracker, g, f, rows, S, M, length)
            f.attrs["episodes_done"] = rows[-1] + 1
            f.flush()
            bar.update(job, completed=rows[-1] + 1)
        for k in ("actions", "successes", "failures", "length", "success", "returns"):
            if k in g:
                f[k][:] = g[k][:]
        ok = f["count_ok"][:]
        valid = np.arange(S)[None] <= length[:, None]
        metrics = {"count_accuracy": float(ok[valid].mean()), "episodes": E, "seconds": time.perf_counter() - t0}
        if "goal" in spec.classes[0].attribute_names():
            metrics["goal_error"] = _goal_error(f, g, spec, EnvSpec.from_json(a["spec"]))
        f.attrs.update(
            {
                **{k: a[k] for k in ("env_id", "env_kwargs", "split", "seed", "policy", "n_episodes", "max_steps")},
                "format_version": FORMAT_VERSION,
                "spec": spec.to_json(),
                "n_steps": int(length.sum()),
                "obs_mode": f"encoded-{tracker.kind}",
                "source": str(src),
                "readout": tracker.readout.fingerprint,
                "encode_metrics": json.dumps(metrics),
                "complete": True,
            }
        )
    os.replace(tmp, out)
    return metrics


def _goal_error(f: h5py.File, g: h5py.File, spec: EnvSpec, source: EnvSpec) -> float:
    """Mean distance between each row's goal (read off the goal image) and the true goal of the object
    the row covers, at each episode's first step."""
    mine, true = spec.classes[0].slices()["goal"], source.classes[0].slices()["goal"]
    goal, idx, src = f["attrs"][:, 0, :, mine], f["true_index"][:, 0], g["attrs"][:, 0, :, true]
    e, r = np.nonzero(idx >= 0)
    if not len(e):
        return float("nan")
    return float(np.linalg.norm(goal[e, r] - src[e, idx[e, r]], axis=-1).mean())


def _open(tmp: Path, request: str, E: int, S: int, M: int, spec: EnvSpec) -> h5py.File:
    """The partial file of this very request, to resume; else a new one with a collected file's arrays."""
    f = open_partial(tmp, request)
    if "attrs" not in f:
        extra = {"present_t": ((E, S, M), bool), "true_index": ((E, S, M), np.int64), "count_ok": ((E, S), bool)}
        create_arrays(f, E, S, M, spec.D, spec, 0, extra)
        f.attrs.update({"request": request, "episodes_done": 0})
    return f


def _encode_batch(
    tracker: Tracker, g: h5py.File, f: h5py.File, rows: list[int], S: int, M: int, length: np.ndarray
) -> None:
    """Encode episodes ``rows`` of source ``g`` into ``f``, with per frame whether the row count was right."""
    B, seed = len(rows), int(g.attrs["seed"])
    sl = slice(rows[0], rows[-1] + 1)
    frames, masks = g["frames"][sl], g["masks"][sl]
    seeds = [seed + e for e in rows]  # the seeds the env was reset with: the online env's too
    tracker.reset(seeds, M)
    if "goal_frames" in g:
        tracker.set_goals(g["goal_frames"][sl], seeds)
    true_agent = None if tracker.readout.agent else g["agent"][sl]  # the env's proprioception
    attrs = np.zeros((B, S, M, f["attrs"].shape[-1]), np.float32)
    agent = np.zeros((B, S, g["agent"].shape[-1]), np.float32)
    present = np.zeros((B, S, M), bool)
    index = np.full((B, S, M), -1, np.int64)
    counts = np.zeros((B, S), bool)
    for t in range(S):
        s = tracker.step(frames[:, t], masks=True)
        o = tracker.objects(s, None if true_agent is None else true_agent[:, t])
        attrs[:, t], agent[:, t], present[:, t] = o["objects"], o["agent"], o["present"]
        for i, e in enumerate(rows):
            if t > length[e]:
                continue
            of_track = {k: obj for obj, k in match_slots(s.masks[i], masks[i, t]).items()}
            for r in np.flatnonzero(o["present"][i]):
                index[i, t, r] = of_track.get(int(o["track"][i, r]), -1)
            counts[i, t] = int(o["present"][i].sum()) == len([v for v in np.unique(masks[i, t]) if v >= 0])
    f["attrs"][sl], f["agent"][sl], f["present_t"][sl], f["true_index"][sl] = attrs, agent, present, index
    f["count_ok"][sl] = counts
    f["present"][sl] = present.any(1).astype(np.int8)
    if f["latents"].shape[-1]:  # each row's true θ: that of the object it covers most often
        src, lat = g["latents"][sl], np.zeros(f["latents"].shape[1:], np.float32)[None].repeat(B, 0)
        for i in range(B):
            for r in range(M):
                seen = index[i, :, r][index[i, :, r] >= 0]
                if len(seen):
                    lat[i, r] = src[i, np.bincount(seen).argmax()]
        f["latents"][sl] = lat
    # rewards and contacts follow the rows: row r's at step t are those of the object it covers at t + 1
    src_r, src_cg, src_co = g["rewards"][sl], g["contacts_gripper"][sl], g["contacts_objects"][sl]
    nxt = index[:, 1:]
    ok, j = nxt >= 0, np.clip(nxt, 0, None)  # [B, S - 1, M]
    rew = np.take_along_axis(src_r, j, 2) * ok
    cg = np.take_along_axis(src_cg, j, 2) & ok
    co = np.take_along_axis(src_co, np.broadcast_to(j[..., None], (*j.shape, M)), 2)
    co = np.take_along_axis(co, np.broadcast_to(j[..., None, :], (*j.shape, M)), 3) & ok[..., None] & ok[..., None, :]
    f["rewards"][sl], f["contacts_gripper"][sl], f["contacts_objects"][sl] = rew, cg, co
