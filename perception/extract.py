"""Frames → object batch with a trained SA or AIR encoder, so object index k is one track through an episode.

The world model needs tracks, not bags (DESIGN.md). SA: frame 0's slots start from SA's learned
Gaussian, and every later frame's slots start from the previous frame's, so SA's few iterations
refine each slot on the object it held (the propagation of SAVi, Kipf et al. 2022, without its
learned predictor). AIR: its steps take objects in an order of their own each frame, so they are
matched to the tracks of the frame before (Hungarian on z_where, :func:`perception.air.match_tracks`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from envs.spec import ObjectBatch
from perception import air
from perception.air import AIR
from perception.data import resize_frames
from perception.slot_attention import SlotAttentionAE


@torch.no_grad()
def encode_episode(
    module: SlotAttentionAE, frames: np.ndarray, carry: bool = True, seed: int = 0, chunk: int = 64
) -> dict[str, np.ndarray]:
    """Run SA over ``frames [T, H, W, 3]`` uint8; with ``carry`` the slots of frame t initialise frame t+1.

    Returns slots ``[T, K, D]``, the decoder's masks ``[T, K, H, W]``, SA's last attention ``[T, K, H, W]``
    (the encoder keeps the resolution), recon ``[T, H, W, 3]`` and each slot's RGB ``[T, K, H, W, 3]``
    in [0, 1], and class logits ``[T, K, C]``.
    ``seed`` fixes the initial slots' noise, so the same frames give the same tracks.
    """
    module.eval()
    frames, _ = resize_frames(np.asarray(frames), None, module.resolution)
    x = torch.from_numpy(frames).to(module.device)
    g = torch.Generator(device=module.device).manual_seed(seed)
    outs: list[dict[str, torch.Tensor]] = []
    if carry:
        slots = centres = None
        for t in range(len(x)):
            o = module(x[t : t + 1], slots=slots, generator=g, centres=centres)
            slots, centres = o["slots"], o["centres"]
            outs.append(o)
    else:  # every frame from fresh noise: a bag of slots per frame (for comparison)
        for s in range(0, len(x), chunk):
            outs.append(module(x[s : s + chunk], generator=g))
    cat = {k: torch.cat([o[k] for o in outs]) for k in ("slots", "masks", "rgb", "recon", "class_logits", "attn")}
    side = math.isqrt(cat["attn"].shape[-1])  # SA attends over the encoder's grid (the image's, or half of it)
    return {
        "attn": cat["attn"].reshape(len(x), -1, side, side).cpu().numpy(),
        "slots": cat["slots"].cpu().numpy(),
        "masks": cat["masks"].cpu().numpy(),
        "recon": ((cat["recon"].permute(0, 2, 3, 1) + 1) / 2).clamp(0, 1).cpu().numpy(),
        "rgb": ((cat["rgb"].permute(0, 1, 3, 4, 2) + 1) / 2).clamp(0, 1).cpu().numpy(),
        "class_logits": cat["class_logits"].cpu().numpy(),
    }


def attribute_slices(groups: dict[str, int] | None, dim: int) -> dict[str, slice]:
    """Split a slot vector into named attribute groups of the given sizes (all of it as ``slot`` when none)."""
    if not groups:
        return {"slot": slice(0, dim)}
    if sum(groups.values()) != dim:
        raise ValueError(f"attribute groups {groups} sum to {sum(groups.values())}, the slots have {dim} dimensions")
    out, start = {}, 0
    for name, size in groups.items():
        out[name] = slice(start, start + size)
        start += size
    return out


def _episode_batch(
    attrs: np.ndarray,
    groups: dict[str, slice],
    present_t: np.ndarray,
    cls_t: np.ndarray,
    votes: np.ndarray,
    enc: dict[str, np.ndarray],
    class_names: list[str],
) -> ObjectBatch:
    """One episode's :class:`ObjectBatch` from per-frame presence ``[T, K]``, classes ``[T, K]`` and class votes
    ``[K, C]``: present if present in any frame, the class of most votes, no actions, agent or rewards."""
    T, K = present_t.shape
    extras: dict[str, Any] = {
        "groups": groups,
        "present_t": present_t[None],
        "cls_t": cls_t[None],
        "masks": enc["masks"][None],
        "recon": enc["recon"][None],
        "class_names": list(class_names),
    }
    return ObjectBatch(
        attrs=attrs,
        cls=votes.argmax(-1)[None].astype(np.int64),
        present=present_t.any(0)[None].astype(np.int8),
        actions=np.zeros((1, T, 0), np.float32),
        rewards=np.zeros((1, T, K), np.float32),
        agent=np.zeros((1, T, 0), np.float32),
        extras=extras,
    )


def extract(
    module: SlotAttentionAE | AIR,
    frames: np.ndarray,
    groups: dict[str, int] | None = None,
    presence_threshold: float = 0.002,
    carry: bool = True,
    seed: int = 0,
) -> ObjectBatch:
    """One episode's frames ``[T, H, W, 3]`` → an :class:`ObjectBatch` with ``B = 1`` and ``M = K`` slots.

    * ``attrs [1, T, K, D]``: the slot vectors; ``extras["groups"]`` says which dimensions form which
      learned attribute group (SA has no named attributes, unlike a symbolic env).
    * ``present [1, K]``: the slot's mask covers more than ``presence_threshold`` of the image in
      any frame (per frame in ``extras["present_t"]``).
    * ``cls [1, K]``: the class head's vote over the episode (per frame in ``extras["cls_t"]``); ids
      index ``module.class_names`` (0 background/empty, the spec's classes, the agent last). For
      Spriteworld every sprite is one class, so the head tells sprite from agent and empty slots.
    * ``actions`` / ``agent`` are empty (frames alone carry no actions), ``rewards`` zero.

    An :class:`~perception.air.AIR` module gives ``M = N`` tracks instead (see :func:`extract_air`).
    """
    if isinstance(module, AIR):
        if groups:
            raise ValueError("AIR's attribute groups are fixed (position, scale, appearance); pass no groups")
        return extract_air(module, frames)
    enc = encode_episode(module, frames, carry=carry, seed=seed)
    T, K, D = enc["slots"].shape
    area = enc["masks"].reshape(T, K, -1).mean(-1)
    present_t = area > presence_threshold
    cls_t = enc["class_logits"].argmax(-1)
    n_cls = enc["class_logits"].shape[-1]
    votes = np.stack([(cls_t == c).sum(0) for c in range(n_cls)], -1)  # [K, C]
    return _episode_batch(
        enc["slots"][None].astype(np.float32),
        attribute_slices(groups, D),
        present_t,
        cls_t,
        votes,
        enc,
        module.class_names,
    )


def extract_air(module: AIR, frames: np.ndarray) -> ObjectBatch:
    """One episode's frames ``[T, H, W, 3]`` → an :class:`ObjectBatch` of AIR's ``N`` tracks (``B = 1``).

    * ``attrs [1, T, N, 3 + Z]``: position (z_where's x, y, in [0, 1] of the frame), scale (z_where's
      glimpse side over the frame's) and appearance (z_what); ``extras["groups"]`` names the slices.
    * ``present [1, N]``: the track's z_pres is 1 in any frame (per frame in ``extras["present_t"]``).
    * ``cls [1, N]``: the class head's vote over the frames the track is present in (all frames if none).
    """
    enc = air.encode_episode(module, frames, track=True)
    attrs, groups = air.features(enc)
    present_t = enc["z_pres"] > 0.5
    cls_t = enc["class_logits"].argmax(-1)
    n_cls = enc["class_logits"].shape[-1]
    weight = np.where(present_t.any(0, keepdims=True), present_t, True)  # [T, N]
    votes = np.stack([((cls_t == c) & weight).sum(0) for c in range(n_cls)], -1)  # [N, C]
    return _episode_batch(attrs[None], groups, present_t, cls_t, votes, enc, module.class_names)
