"""Frames → object tracks with a learned spec: the one path the encode stage and the online env share.

A :class:`Tracker` runs a trained SA or AIR over a batch of episodes in lockstep, one frame of each
per :meth:`Tracker.step`, carrying each episode's state (SA: its slots and where they attended; AIR:
each track's last position, to match its steps to), so track k is one object through an episode
whether the frames come from a dataset (``daft-rl encode``) or a live env (:class:`EncodedEnv`).

Each sprite track becomes an object row of the **learned spec** (:func:`encoded_spec`):

* ``appearance``: the leading principal components of the encoder's object vector (SA's slot, AIR's
  z_where and z_what), whitened — unsupervised, so an unseen colour is an unseen point of it;
* ``position``: a ridge read-out of the object vector and where the encoder looked (SA's attention
  centroid, AIR's glimpse centre), fitted on the true positions the pretraining frames carry, so the
  world model's position attribute means position; ``velocity``: its difference between frames.

For an env whose agent is not in the frames (Stacking's gripper), the agent state is the env's own
proprioception, and no track is the agent. For an env whose goal is an image (Stacking), each row also
carries ``goal``: the position read out of the goal image's track whose colour (the mean of the pixels
the track covers) is nearest the row's own, fixed when the row is first handed out.

Presence, per step: the track wins enough of the frame's pixels (SA) or AIR took the step (z_pres). The
present track the class head most calls agent is the agent (if it says so with P > 0.5, or none has
been yet; else the agent keeps its last position), and its position read-out is the agent state.
Every other present track is a sprite, but for SA one the class head calls background or agent (its
vote summed over the frames so far), and any sprite read out within ``merge_radius`` of a larger one
(SA splits a sprite over two slots now and then; counting both would invent an object). A row whose
track vanishes keeps its last attributes, at rest, for ``hold`` steps (the agent over a sprite hides
it from the encoder, not from the world).
Rows are handed out causally (a track gets the next free row the first time it is a sprite; with none
left, the row of a track that is no sprite now), so the online env, which cannot see the future,
gives the very rows the offline encode does.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from gymnasium import spaces

from envs.errors import CheckpointError
from envs.spec import Attribute, EnvSpec, ObjectClass, pattern, template
from perception import air
from perception.air import AIR
from perception.data import AGENT
from perception.metrics import match_slots
from perception.slot_attention import SlotAttentionAE

#: the learned spec's attribute groups, in layout order (appearance's width is the read-out's)
GROUPS = ("appearance", "position", "velocity", "goal")
#: which learned group stands for each named attribute of a symbolic spec (for the true graphs)
GROUP_OF = {"position": "position", "velocity": "velocity", "goal": "goal"}  # every other one: appearance
READOUT_VERSION = 1


@dataclass
class Step:
    """What an encoder saw of one frame of each episode of the batch, per track ``k`` (index = track)."""

    vec: np.ndarray  # [B, K, F] the object vector
    centre: np.ndarray  # [B, K, 2] where the encoder looked, in [0, 1] of the frame
    area: np.ndarray  # [B, K] the share of the frame the track's soft mask covers (SA) / its z_pres (AIR)
    present: np.ndarray  # [B, K] bool, the encoder's own presence
    probs: np.ndarray  # [B, K, C] class-head probabilities
    colour: np.ndarray | None = None  # [B, K, 3] the mean colour of the pixels the track covers, in [0, 1]
    masks: np.ndarray | None = None  # [B, K, H, W] bool, when asked for (fitting, metrics): SA's argmax
    # masks, AIR's glimpse boxes


class _SA:
    """Slot Attention with slots carried from frame to frame (SAVi's propagation without its predictor)."""

    def __init__(self, module: SlotAttentionAE, threshold: float):
        self.m, self.threshold = module, threshold
        self.slots: torch.Tensor | None = None
        self.centres: torch.Tensor | None = None

    def reset(self, seeds: list[int]) -> None:
        sa = self.m.slot_attention
        # each episode's first slots from its own seed, so a row's tracks do not depend on the batch
        self.slots = torch.cat([sa.initial_slots(1, torch.Generator().manual_seed(int(s))) for s in seeds])
        self.centres = None

    @torch.no_grad()
    def step(self, frames: np.ndarray, masks: bool) -> Step:
        o = self.m(torch.from_numpy(np.ascontiguousarray(frames)), slots=self.slots, centres=self.centres)
        self.slots, self.centres = o["slots"], o["centres"]
        m = o["masks"]  # [B, K, H, W] soft
        B, K, H, W = m.shape
        hard = F.one_hot(m.argmax(1), K).permute(0, 3, 1, 2).float()  # [B, K, H, W]: each pixel's slot
        n = hard.sum((2, 3))
        # where the slot's pixels are: the attention centroid drifts toward the frame's centre, since every
        # slot keeps a little attention everywhere; the centroid of the pixels it wins does not
        ys, xs = (torch.arange(H) + 0.5) / H, (torch.arange(W) + 0.5) / W
        centre = torch.stack([(hard.sum(2) * xs).sum(-1), (hard.sum(3) * ys).sum(-1)], -1) / n.clamp(min=1)[..., None]
        centre = torch.where(n[..., None] > 0, centre, o["centres"])
        area = m.reshape(B, K, -1).mean(-1).numpy()
        won = (n / (H * W)).numpy()
        return Step(
            vec=o["slots"].numpy(),
            centre=centre.numpy(),
            area=area,
            present=won > self.threshold,  # the soft masks' mean misses the agent's thin cross at times
            probs=o["class_logits"].softmax(-1).numpy(),
            colour=_colours(frames, hard.numpy()),
            masks=hard.bool().numpy() if masks else None,
        )


class _AIR:
    """AIR's steps, matched per episode to the tracks of the frame before (Hungarian on z_where)."""

    def __init__(self, module: AIR):
        self.m = module
        self.pos = self.alive = None

    def reset(self, seeds: list[int]) -> None:
        N = self.m.max_objects
        self.pos, self.alive = np.zeros((len(seeds), N, 2)), np.zeros((len(seeds), N), bool)

    @torch.no_grad()
    def step(self, frames: np.ndarray, masks: bool) -> Step:
        o = self.m(torch.from_numpy(np.ascontiguousarray(frames)))
        pres = o["z_pres"].numpy() > 0.5
        where, what = o["z_where"].numpy(), o["z_what"].numpy()
        probs = o["class_logits"].softmax(-1).numpy()
        B, N = pres.shape
        order = np.zeros((B, N), np.int64)
        for b in range(B):
            order[b] = air.match_tracks(self.pos[b], self.alive[b], where[b, :, 1:], pres[b], self.m.hparams.track_gate)
            on = pres[b, order[b]]
            self.pos[b][on] = where[b, order[b], 1:][on]
            self.alive[b] |= on

        def take(x: np.ndarray) -> np.ndarray:
            return np.take_along_axis(x, order.reshape(B, N, *[1] * (x.ndim - 2)), 1)

        where, pres = take(where), take(pres)
        # each taken step's glimpse box: what it attends, even before its decoder draws anything
        H = frames.shape[1]
        grid = (np.arange(H) + 0.5) / H * 2 - 1  # pixel centres in grid_sample's [-1, 1]
        s, x, y = (where[..., i, None, None] for i in range(3))
        hard = (np.abs(grid[None, None, None, :] - x) <= s) & (np.abs(grid[None, None, :, None] - y) <= s)
        hard &= pres[..., None, None]
        return Step(
            vec=np.concatenate([where, take(what)], -1),
            centre=np.clip((where[..., 1:] + 1) / 2, 0, 1),
            area=take(o["pres_prob"].numpy()),
            present=pres,
            probs=take(probs),
            colour=_colours(frames, hard),
            masks=hard if masks else None,
        )


def _colours(frames: np.ndarray, masks: np.ndarray) -> np.ndarray:
    """``[B, K, 3]``: the mean colour of each track's pixels (``masks [B, K, H, W]``), 0 for none."""
    m = np.asarray(masks, np.float32)
    rgb = np.einsum("bkhw,bhwc->bkc", m, np.asarray(frames, np.float32) / 255.0)
    return rgb / np.maximum(m.sum((2, 3)), 1.0)[..., None]


@dataclass
class ReadOut:
    """The learned spec's attributes from an encoder's tracks: whitened principal components (appearance)
    and a ridge read-out of position, fitted once per encoder (:func:`fit_readout`)."""

    encoder: str
    mean: np.ndarray  # [F] of the sprite tracks' object vectors
    components: np.ndarray  # [A, F], each divided by its component's standard deviation
    scale: np.ndarray  # [F] the object vectors' standard deviations (the ridge's inputs are standardised)
    weights: np.ndarray  # [F + 3, P] ridge weights on (standardised vector, centre, 1)
    merge_radius: float = 0.04
    meta: dict[str, Any] = field(default_factory=dict)
    agent: bool = True
    """whether the agent is in the frames (a track of its own); else its state is the env's proprioception"""

    @property
    def appearance_size(self) -> int:
        return len(self.components)

    @property
    def position_size(self) -> int:
        return int(self.weights.shape[1])

    @property
    def fingerprint(self) -> str:
        """What an encoded file records of the read-out it was made with (a refit one differs)."""
        import hashlib

        h = hashlib.sha1(self.encoder.encode())
        for a in (self.mean, self.components, self.scale, self.weights):
            h.update(np.ascontiguousarray(a, np.float64).tobytes())
        h.update(str(self.merge_radius).encode())
        if not self.agent:
            h.update(b"no agent in the frames")
        return h.hexdigest()[:16]

    def appearance(self, vec: np.ndarray) -> np.ndarray:
        return ((vec - self.mean) @ self.components.T).astype(np.float32)

    def position(self, vec: np.ndarray, centre: np.ndarray) -> np.ndarray:
        return (_design(vec, centre, self.mean, self.scale) @ self.weights).astype(np.float32)

    def save(self, path: Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        keys = ("encoder", "mean", "components", "scale", "weights", "merge_radius", "agent")
        blob = {k: getattr(self, k) for k in keys}
        torch.save({"version": READOUT_VERSION, **blob, "meta": self.meta}, tmp)
        tmp.replace(path)
        return path

    @classmethod
    def load(cls, path: Path, encoder: str | None = None) -> ReadOut:
        path = Path(path)
        if not path.exists():
            raise CheckpointError(f"no read-out at {path}; run `daft-rl encode` first")
        try:
            blob = torch.load(path, map_location="cpu", weights_only=False)
            version = blob.get("version")
        except Exception as e:
            raise CheckpointError(f"{path} is not a readable read-out: {e}") from e
        if version != READOUT_VERSION:
            raise CheckpointError(f"{path} is read-out version {version}, this daft-rl reads {READOUT_VERSION}")
        if encoder is not None and blob["encoder"] != encoder:
            raise CheckpointError(f"{path} reads out the {blob['encoder']!r} encoder, not {encoder!r}")
        return cls(**{k: v for k, v in blob.items() if k != "version"})


def _design(vec: np.ndarray, centre: np.ndarray, mean: np.ndarray, scale: np.ndarray) -> np.ndarray:
    z = (vec - mean) / scale
    return np.concatenate([z, centre, np.ones((*vec.shape[:-1], 1), vec.dtype)], -1)


class Tracker:
    """A trained encoder and (once fitted) its read-out, over ``B`` episodes at once.

    ``reset(seeds)`` starts a batch; ``step(frames [B, H, W, 3])`` returns the encoder's
    :class:`Step`; with a read-out, :meth:`objects` turns it into object rows (see the module doc).
    """

    def __init__(
        self, module: SlotAttentionAE | AIR, readout: ReadOut | None = None, threshold: float = 0.002, hold: int = 0
    ):
        self.module = module.eval()
        self.kind = "air" if isinstance(module, AIR) else "sa"
        self.backend = _AIR(module) if self.kind == "air" else _SA(module, threshold)
        self.readout, self.hold, self.threshold = readout, hold, threshold
        self.resolution = int(module.hparams.resolution)
        names = list(module.hparams.class_names or [])
        if "agent" not in names or "background" not in names:
            raise CheckpointError(f"the encoder's class head has classes {names}: it needs background and agent")
        self.agent_class, self.background = names.index("agent"), names.index("background")

    def reset(self, seeds: list[int], rows: int) -> None:
        """A new batch of ``len(seeds)`` episodes, each with ``rows`` object rows (the env's capacity)."""
        B, K = len(seeds), self._tracks()
        self.backend.reset(seeds)
        self.M = rows
        self.votes = np.zeros((B, K, len(self.module.hparams.class_names)))
        self.row_of = np.full((B, K), -1, np.int64)
        self.free = np.zeros(B, np.int64)
        P = self.readout.position_size if self.readout is not None else 2
        self.last = np.zeros((B, rows, P), np.float32)  # each row's position at its last present step
        self.seen = np.zeros((B, rows), bool)
        self.row_attrs: np.ndarray | None = None  # each row's attributes at its last present step
        self.missing = np.zeros((B, rows), np.int64)  # steps since then
        self.agent = np.zeros((B, 2), np.float32)
        self.agent_seen = np.zeros(B, bool)
        self.goal_pos: list[np.ndarray] | None = None  # per episode, the goal image's tracks [n, P]
        self.goal_colour: list[np.ndarray] = []  # … and their colours [n, 3]
        self.goal = np.zeros((B, rows, 0), np.float32)  # each row's goal (once it has one)
        self.goal_of = np.full((B, rows), -1, np.int64)  # each row's goal track, −1 none yet

    def set_goals(self, frames: np.ndarray, seeds: list[int]) -> None:
        """Read the goal images ``[B, H, W, 3]`` of this batch's episodes: each of their object tracks'
        position and colour, which the rows' goals are matched from (the module doc)."""
        assert self.readout is not None, "fit or load a read-out first"
        backend = _AIR(self.module) if self.kind == "air" else _SA(self.module, self.threshold)
        backend.reset(seeds)
        s = backend.step(frames, False)
        keep = self._sprites(s, s.probs.argmax(-1), np.zeros(len(frames), bool), np.zeros(len(frames), int))
        pos = self.readout.position(s.vec, s.centre)
        keep = self._merge(keep, pos, s.area)
        self.goal_pos = [pos[b, keep[b]] for b in range(len(frames))]
        self.goal_colour = [s.colour[b, keep[b]] for b in range(len(frames))]
        self.goal = np.zeros((len(frames), self.M, self.readout.position_size), np.float32)

    def _tracks(self) -> int:
        return self.module.max_objects if self.kind == "air" else self.module.num_slots

    def step(self, frames: np.ndarray, masks: bool = False) -> Step:
        if frames.shape[1:3] != (self.resolution, self.resolution):
            raise ValueError(f"frames are {frames.shape[1:3]}, the {self.kind} encoder takes {self.resolution}²")
        return self.backend.step(frames, masks)

    def _sprites(self, s: Step, cls: np.ndarray, has_agent: np.ndarray, agent_k: np.ndarray) -> np.ndarray:
        """Which present tracks are objects: not the agent's, and for SA not the background slot or a
        second slot on the agent (the class head's running vote ``cls``)."""
        B = len(s.present)
        sprite = s.present.copy()
        sprite[np.arange(B)[has_agent], agent_k[has_agent]] = False
        if self.kind == "sa":
            p_agent = s.probs[..., self.agent_class]
            sprite &= (cls != self.background) & (cls != self.agent_class) & (p_agent <= 0.5)
        return sprite

    def _merge(self, sprite: np.ndarray, pos: np.ndarray, area: np.ndarray) -> np.ndarray:
        """Drop a sprite read out within ``merge_radius`` of a larger one (that one's second slot)."""
        assert self.readout is not None
        sprite = sprite.copy()
        for b in range(len(sprite)):
            idx = np.flatnonzero(sprite[b])
            for i in idx[np.argsort(-area[b, idx])]:
                if not sprite[b, i]:
                    continue
                near = np.linalg.norm(pos[b, idx] - pos[b, i], axis=-1) < self.readout.merge_radius
                for j in idx[near]:
                    if j != i and area[b, j] <= area[b, i]:
                        sprite[b, j] = False
        return sprite

    def objects(self, s: Step, agent: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Object rows of one step: ``objects [B, M, D]``, ``present [B, M]``, ``agent [B, 2]``, and
        ``track [B, M]`` (the track behind each row, −1 none). ``agent [B, G]``: the agent's state when
        the agent is not in the frames (the env's proprioception)."""
        ro = self.readout
        assert ro is not None, "fit or load a read-out first"
        self.votes += s.probs
        cls = self.votes.argmax(-1)  # the running vote: a track keeps its class through a flicker
        pos = ro.position(s.vec, s.centre)  # [B, K, P]
        B = len(pos)
        # one agent: the present track the class head is surest of, if it is more sure than not (else the
        # agent holds its last position: SA's background slot swallows the agent now and then); every other
        # present track is a sprite, but for SA those the class head calls background or agent (the
        # background slot; a second slot on the agent's cross)
        p_agent = np.where(s.present, s.probs[..., self.agent_class], 0.0)
        agent_k = p_agent.argmax(1)
        if ro.agent:
            has_agent = (p_agent.max(1) > 0.5) | (~self.agent_seen & (p_agent.max(1) > 0))
        else:
            if agent is None:
                raise ValueError("the agent is not in the frames: pass its state (the env's proprioception)")
            has_agent = np.zeros(B, bool)
            self.agent = np.asarray(agent, np.float32).reshape(B, -1).copy()
        self.agent_seen |= has_agent
        sprite = self._merge(self._sprites(s, cls, has_agent, agent_k), pos, s.area)
        A, P = ro.appearance_size, ro.position_size
        goals = self.goal_pos is not None
        out = np.zeros((B, self.M, A + 2 * P + (P if goals else 0)), np.float32)
        present = np.zeros((B, self.M), bool)
        track = np.full((B, self.M), -1, np.int64)
        app = ro.appearance(s.vec)
        for b in range(B):
            held = {int(self.row_of[b, k]) for k in np.flatnonzero(sprite[b]) if self.row_of[b, k] >= 0}
            for k in np.flatnonzero(sprite[b]):
                if self.row_of[b, k] < 0:
                    if self.free[b] < self.M:
                        self.row_of[b, k], self.free[b] = self.free[b], self.free[b] + 1
                    else:  # every row handed out: take one whose track is no sprite now (a spurious one's)
                        idle = [r for r in range(self.M) if r not in held]
                        if idle:
                            r = idle[0]
                            self.row_of[b][self.row_of[b] == r] = -1
                            self.row_of[b, k], self.seen[b, r] = r, False
                            held.add(r)
                r = self.row_of[b, k]
                if r < 0 or present[b, r]:
                    continue
                vel = pos[b, k] - self.last[b, r] if self.seen[b, r] else np.zeros(P, np.float32)
                if goals and self.goal_of[b, r] < 0:
                    assert s.colour is not None, "rows with goals need the tracks' colours"
                    self._match_goal(b, r, s.colour[b, k])
                out[b, r, : A + 2 * P] = np.concatenate([app[b, k], pos[b, k], vel])
                if goals:
                    out[b, r, A + 2 * P :] = self.goal[b, r]
                present[b, r], track[b, r] = True, k
                self.last[b, r], self.seen[b, r] = pos[b, k], True
            if has_agent[b]:
                self.agent[b] = pos[b, agent_k[b], :2]
        if self.hold:  # a row hidden for a few steps (the agent over its sprite) stays where it was, still
            if self.row_attrs is None:
                self.row_attrs = np.zeros_like(out)
            self.missing = np.where(present, 0, self.missing + 1)
            keep = ~present & self.seen & (self.missing <= self.hold)
            out[keep] = self.row_attrs[keep]
            out[keep, A + P : A + 2 * P] = 0.0  # at rest
            present |= keep
            self.row_attrs = np.where(present[..., None], out, self.row_attrs)
        return {"objects": out, "present": present, "agent": self.agent.copy(), "track": track}

    def _match_goal(self, b: int, r: int, colour: np.ndarray) -> None:
        """Row ``r``'s goal: the goal track of the nearest colour that no other row has taken (of all of
        them once every one is taken; none, the goal left at 0, when the goal image showed no object)."""
        assert self.goal_pos is not None
        pos, col = self.goal_pos[b], self.goal_colour[b]
        if not len(pos):
            return
        taken = np.zeros(len(pos), bool)
        taken[self.goal_of[b][self.goal_of[b] >= 0]] = True
        d = np.linalg.norm(col - colour, axis=-1) + np.where(taken & ~taken.all(), 1e3, 0.0)
        self.goal_of[b, r] = g = int(d.argmin())
        self.goal[b, r] = pos[g]


def encoded_spec(source: EnvSpec, readout: ReadOut, rows: int) -> EnvSpec:
    """The learned spec: one object class (the class head's object) with appearance, position, velocity
    and, where the source has a goal (an image's), goal; the source's latent names, action and agent;
    and true graphs grouped from the source's (an edge between groups where any of their named
    attributes has one)."""
    if len(source.classes) != 1:
        raise CheckpointError(f"encoding needs a spec of one object class; {source.name!r} has {len(source.classes)}")
    c = source.classes[0]
    names = c.attribute_names()
    if "position" in names and c.attributes[c.index("position")].size != readout.position_size:
        raise CheckpointError(
            f"{source.name!r} has {c.attributes[c.index('position')].size}-D positions, the read-out reads out "
            f"{readout.position_size}-D ones"
        )
    group = {n: GROUP_OF.get(n, "appearance") for n in names}
    groups = [g for g in GROUPS if g != "goal" or "goal" in names]
    t = c.template

    def parents(row: np.ndarray) -> list[str]:
        return sorted({group[names[j]] for j in np.flatnonzero(row)})

    ss: dict[str, list[str]] = {g: [] for g in groups}
    latent: dict[str, list[str]] = {}
    for i, n in enumerate(names):
        ss[group[n]] = sorted(set(ss[group[n]]) | set(parents(t.G_ss[i])))
        hit = [c.latents[k] for k in np.flatnonzero(t.G_θs[i])]
        if hit:
            latent[group[n]] = sorted(set(latent.get(group[n], [])) | set(hit))
    graph = template(
        groups,
        c.latents,
        ss=ss,
        action=sorted({group[names[i]] for i in np.flatnonzero(t.G_as)}),
        latent=latent,
        reward=parents(t.G_sr),
        action_reward=bool(t.G_ar),
    )
    P = readout.position_size
    sizes = {"appearance": readout.appearance_size, "position": P, "velocity": P, "goal": P}
    sprite = ObjectClass(c.name, tuple(Attribute(g, sizes[g]) for g in groups), c.latents, graph)
    interactions = []
    for p in source.interactions:  # the same source → target pattern, grouped
        edges: dict[str, set[str]] = {}
        for i, n in enumerate(names):
            edges.setdefault(group[n], set()).update(parents(p.G[i]))
        interactions.append(pattern(sprite, sprite, {k: sorted(v) for k, v in edges.items() if v}))
    return EnvSpec(
        f"{source.name}-{readout.encoder}",
        (sprite,),
        action_size=source.action_size,
        agent_size=source.agent_size,
        max_objects=rows,
        interactions=tuple(interactions),
        continuous_actions=source.continuous_actions,
        action_points=source.action_points,
        action_scale=source.action_scale,
    )


def fit_readout(
    tracker: Tracker,
    frames: np.ndarray,
    masks: np.ndarray,
    positions: np.ndarray,
    agent: np.ndarray,
    appearance: int,
    merge_radius: float,
    ridge: float = 1e-3,
    batch: int = 32,
    min_iou: float = 0.5,
) -> ReadOut:
    """Fit appearance (PCA) and the position read-out on episodes ``frames [E, T, H, W, 3]`` with their
    instance masks ``[E, T, H, W]``, sprite positions ``[E, T, M, 2]`` and agent positions ``[E, T, 2]``.

    Tracks are Hungarian-matched to the true objects by mask IoU; each pair with IoU above ``min_iou`` is
    one example of the read-out and each such sprite one of the appearance's components (a slot that
    holds two sprites, or half of one, would teach the read-out a place between them); with too few of
    those, every matched pair. Positions may be 2-D or 3-D (``P``); frames without the agent in their
    masks make a read-out that leaves the agent to the env (:attr:`ReadOut.agent`).
    """
    agent_in_frames = bool((masks == AGENT).any())
    if agent_in_frames and agent.shape[-1] != positions.shape[-1]:
        raise CheckpointError(
            f"the agent is in the frames but its state has {agent.shape[-1]} dims, positions {positions.shape[-1]}"
        )
    X: list[np.ndarray] = []
    C: list[np.ndarray] = []
    Y: list[np.ndarray] = []
    iou: list[float] = []
    is_sprite: list[bool] = []
    E, T = frames.shape[:2]
    for e0 in range(0, E, batch):
        rows = list(range(e0, min(E, e0 + batch)))
        tracker.reset(rows, 1)
        for t in range(T):
            s = tracker.step(frames[rows, t], masks=True)
            assert s.masks is not None
            for i, e in enumerate(rows):
                for obj, k in match_slots(s.masks[i], masks[e, t]).items():
                    m, g = s.masks[i, k], masks[e, t] == obj
                    iou.append((m & g).sum() / max((m | g).sum(), 1))
                    X.append(s.vec[i, k])
                    C.append(s.centre[i, k])
                    Y.append(agent[e, t] if obj < 0 else positions[e, t, obj])
                    is_sprite.append(obj >= 0)
    good, is_sprite = np.asarray(iou, float) > min_iou, np.asarray(is_sprite, bool)
    if (good & is_sprite).sum() < max(appearance, 2) or good.sum() < 10:
        good[:] = True  # an encoder that segments poorly (the tiny profile's): every matched pair
    sel = np.flatnonzero(good)
    if is_sprite[sel].sum() < max(appearance, 2) or len(sel) < 10:
        n = int(np.sum(is_sprite))
        raise CheckpointError(f"the encoder matched {n} sprites in {E} episodes: too few to read out")
    Xv, Cv, Yv = np.asarray(X)[sel], np.asarray(C)[sel], np.asarray(Y)[sel]
    S = Xv[is_sprite[sel]]
    mean, scale = S.mean(0), S.std(0) + 1e-6
    # principal components of the sprite vectors, each scaled to unit variance (whitened)
    _, sv, vt = np.linalg.svd(S - mean, full_matrices=False)
    A = min(appearance, len(sv))
    comps = vt[:A] / (sv[:A, None] / np.sqrt(len(S)) + 1e-6)
    Z = _design(Xv, Cv, mean, scale)
    reg = ridge * len(Z) * np.eye(Z.shape[1])
    reg[-1, -1] = 0  # no penalty on the intercept
    W = np.linalg.solve(Z.T @ Z + reg, Z.T @ Yv)
    err = np.linalg.norm(Z @ W - Yv, axis=-1)
    meta = {
        "pairs": len(Z),
        "sprites": len(S),
        "min_iou": min_iou if len(sel) < len(iou) else 0.0,
        "fit_error_mean": float(err.mean()),
        "episodes": E,
    }
    return ReadOut(tracker.kind, mean, comps.astype(np.float64), scale, W, merge_radius, meta, agent_in_frames)


class EncodedEnv(gym.Wrapper):
    """A pixel env seen through a tracker: observations are the learned spec's object batch, as a symbolic
    env's (``objects [M, D]``, ``cls``, ``present``, ``agent``), success still the env's own ground truth."""

    def __init__(self, env: gym.Env, tracker: Tracker, spec: EnvSpec):
        super().__init__(env)
        if getattr(env.unwrapped, "obs_mode", None) != "pixels":
            raise ValueError("EncodedEnv wraps an env with obs_mode='pixels'")
        self.tracker, self.encoded = tracker, spec
        M, D = spec.max_objects, spec.D
        self.observation_space = spaces.Dict(
            {
                "objects": spaces.Box(-np.inf, np.inf, (M, D), np.float32),
                "cls": spaces.Box(0, len(spec.classes), (M,), np.int64),
                "present": spaces.Box(0, 1, (M,), np.int8),
                "agent": spaces.Box(-np.inf, np.inf, (2,), np.float32),
            }
        )

    def _obs(self, frame: np.ndarray, info: dict[str, Any]) -> dict[str, np.ndarray]:
        agent = None if self.tracker.readout.agent else info["objects"]["agent"][None]  # proprioception
        o = self.tracker.objects(self.tracker.step(frame[None]), agent)
        M = self.encoded.max_objects
        return {
            "objects": o["objects"][0],
            "cls": np.zeros(M, np.int64),
            "present": o["present"][0].astype(np.int8),
            "agent": o["agent"][0],
        }

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        frame, info = self.env.reset(seed=seed, options=options)
        seeds = [0 if seed is None else int(seed)]
        self.tracker.reset(seeds, self.encoded.max_objects)
        if "goal" in self.encoded.classes[0].attribute_names():
            self.tracker.set_goals(info["goal_image"][None], seeds)
        return self._obs(frame, info), info

    def step(self, action):
        frame, r, te, tr, info = self.env.step(action)
        return self._obs(frame, info), r, te, tr, info
