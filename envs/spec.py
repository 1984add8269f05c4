"""The one data contract: object classes, their attributes and latents, the true graphs, object batches.

Every part of daft-rl talks in *object-factored states*. An env publishes an :class:`EnvSpec`;
its observations (and perception's output) are :class:`ObjectBatch` es laid out by that spec:
each object's attributes sit in a row of width ``D`` (the widest class), in the order its class
declares them, zero-padded to ``D``.

Graph conventions (Appendix C.1), all binary and at the level of attributes, rows are children:

* ``G_ss[l, j]``   -- attribute ``s_j`` at t is a parent of ``s_l`` at t+1 (class template graph)
* ``G_as[l]``      -- the action (when bound to the object) is a parent of ``s_l``
* ``G_θs[l, k]``   -- latent ``θ_k`` is a parent of ``s_l``
* ``G_sr[j]``      -- ``s_j`` is a parent of the object's reward, ``G_ar`` -- the action is
* ``InteractionPattern.G[l, j]`` for a pair (C_i → C_j): ``C_i.s_j`` at t is a parent of ``C_j.s_l``.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from envs.errors import SpecError


@dataclass(frozen=True)
class Attribute:
    """One named attribute of an object class: ``size`` numbers, continuous or a one-hot category."""

    name: str
    size: int
    categorical: bool = False

    def __post_init__(self) -> None:
        if self.size <= 0:
            raise SpecError(f"attribute {self.name!r}: size must be positive, got {self.size}")


@dataclass(frozen=True)
class ClassTemplateGraph:
    """The attribute-level graph shared by every object of one class (Fig. A1.A)."""

    G_ss: np.ndarray  # [n_attr, n_attr]   child × parent
    G_as: np.ndarray  # [n_attr]
    G_θs: np.ndarray  # [n_attr, n_latent]
    G_sr: np.ndarray  # [n_attr]
    G_ar: bool

    def to_dict(self) -> dict[str, Any]:
        return {
            "G_ss": self.G_ss.astype(int).tolist(),
            "G_as": self.G_as.astype(int).tolist(),
            "G_θs": self.G_θs.astype(int).tolist(),
            "G_sr": self.G_sr.astype(int).tolist(),
            "G_ar": bool(self.G_ar),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ClassTemplateGraph:
        return cls(
            G_ss=np.asarray(d["G_ss"], dtype=bool),
            G_as=np.asarray(d["G_as"], dtype=bool),
            G_θs=np.asarray(d["G_θs"], dtype=bool).reshape(len(d["G_as"]), -1),
            G_sr=np.asarray(d["G_sr"], dtype=bool),
            G_ar=bool(d["G_ar"]),
        )


@dataclass(frozen=True)
class ObjectClass:
    """An object class: its attributes (in layout order), latent parameter names, true template graph."""

    name: str
    attributes: tuple[Attribute, ...]
    latents: tuple[str, ...]
    template: ClassTemplateGraph

    @property
    def width(self) -> int:
        """Number of state dimensions this class uses (≤ the spec's ``D``)."""
        return sum(a.size for a in self.attributes)

    def attribute_names(self) -> list[str]:
        return [a.name for a in self.attributes]

    def index(self, name: str) -> int:
        for i, a in enumerate(self.attributes):
            if a.name == name:
                return i
        raise SpecError(f"class {self.name!r} has no attribute {name!r}; it has {self.attribute_names()}")

    def slices(self) -> dict[str, slice]:
        """Where each attribute lives in the padded row: name → slice into ``D``."""
        out, start = {}, 0
        for a in self.attributes:
            out[a.name] = slice(start, start + a.size)
            start += a.size
        return out


@dataclass(frozen=True)
class InteractionPattern:
    """Which attributes of a ``source``-class object drive which of a ``target``-class one (Fig. A1.B)."""

    source: str
    target: str
    G: np.ndarray  # [n_attr(target), n_attr(source)]  child × parent


@dataclass(frozen=True)
class EnvSpec:
    """Classes, action and agent sizes, object capacity and the true graphs of one family of envs."""

    name: str
    classes: tuple[ObjectClass, ...]
    action_size: int
    agent_size: int
    max_objects: int
    interactions: tuple[InteractionPattern, ...] = field(default=())
    continuous_actions: bool = True
    #: the action's first ``2 · action_points`` numbers are points (x, y) on the table, in units of
    #: ``action_scale`` env units (Stacking: pick and place, 2 points × 0.2 m); 0: the action moves an agent
    action_points: int = 0
    action_scale: float = 1.0

    def __post_init__(self) -> None:
        if self.action_points < 0 or 2 * self.action_points > self.action_size:
            raise SpecError(f"spec {self.name!r}: {self.action_points} action points do not fit in {self.action_size}")
        names = [c.name for c in self.classes]
        if len(set(names)) != len(names):
            raise SpecError(f"spec {self.name!r}: duplicate class names {names}")
        for c in self.classes:
            n, k = len(c.attributes), len(c.latents)
            t = c.template
            shapes = {
                "G_ss": (t.G_ss.shape, (n, n)),
                "G_as": (t.G_as.shape, (n,)),
                "G_θs": (t.G_θs.shape, (n, k)),
                "G_sr": (t.G_sr.shape, (n,)),
            }
            for key, (got, want) in shapes.items():
                if got != want:
                    raise SpecError(f"class {c.name!r}: {key} has shape {got}, expected {want}")
        for p in self.interactions:
            want = (len(self.cls(p.target).attributes), len(self.cls(p.source).attributes))
            if p.G.shape != want:
                raise SpecError(f"interaction {p.source}→{p.target}: shape {p.G.shape}, expected {want}")

    # ----------------------------------------------------------------- layout
    @property
    def D(self) -> int:
        """Width of an object row: the widest class."""
        return max(c.width for c in self.classes)

    @property
    def n_classes(self) -> int:
        return len(self.classes)

    @property
    def latent_names(self) -> tuple[str, ...]:
        """Union of latent names over classes, in first-seen order (columns of a latents array)."""
        seen: list[str] = []
        for c in self.classes:
            seen += [n for n in c.latents if n not in seen]
        return tuple(seen)

    def class_id(self, name: str) -> int:
        for i, c in enumerate(self.classes):
            if c.name == name:
                return i
        raise SpecError(f"spec {self.name!r} has no class {name!r}; it has {[c.name for c in self.classes]}")

    def cls(self, name: str) -> ObjectClass:
        return self.classes[self.class_id(name)]

    def layout(self) -> dict[str, dict[str, slice]]:
        """class name → attribute name → slice into the padded row ``D``."""
        return {c.name: c.slices() for c in self.classes}

    def interaction(self, source: str, target: str) -> np.ndarray:
        """The true interaction pattern C_source → C_target (all-zero when none is declared)."""
        for p in self.interactions:
            if p.source == source and p.target == target:
                return p.G
        return np.zeros((len(self.cls(target).attributes), len(self.cls(source).attributes)), dtype=bool)

    def with_max_objects(self, max_objects: int) -> EnvSpec:
        return EnvSpec(
            self.name,
            self.classes,
            self.action_size,
            self.agent_size,
            max_objects,
            self.interactions,
            self.continuous_actions,
            self.action_points,
            self.action_scale,
        )

    def compatible(self, other: EnvSpec) -> bool:
        """Same data layout: classes, attributes, latents, action and agent sizes.

        Object capacity may differ, and so may the true graphs: they describe the env, not the data.
        """

        def layout(s: EnvSpec) -> list:
            return [
                s.name,
                s.action_size,
                s.agent_size,
                s.continuous_actions,
                [(c.name, c.attributes, c.latents) for c in s.classes],
            ]

        return layout(self) == layout(other)

    # ----------------------------------------------------------- validation
    def validate(self, batch: ObjectBatch) -> None:
        """Check an object batch against this spec; raise :class:`SpecError` naming what is wrong."""
        a = np.asarray(batch.attrs)
        if a.ndim != 4:
            raise SpecError(f"attrs must be [B, T, M, D], got shape {a.shape}")
        B, T, M, D = a.shape
        if D != self.D:
            raise SpecError(f"attrs has D={D}, spec {self.name!r} lays objects out in D={self.D}")
        if M > self.max_objects:
            raise SpecError(f"attrs has M={M} objects, spec {self.name!r} allows at most {self.max_objects}")
        expect = {
            "cls": (B, M),
            "present": (B, M),
            "actions": (B, T, self.action_size),
            "rewards": (B, T, M),
            "agent": (B, T, self.agent_size),
        }
        for key, shape in expect.items():
            got = np.asarray(getattr(batch, key)).shape
            if got != shape:
                raise SpecError(f"{key} has shape {got}, expected {shape} for attrs of shape {a.shape}")
        if not np.isfinite(a).all():
            raise SpecError("attrs contains NaN or inf")
        cls = np.asarray(batch.cls)
        present = np.asarray(batch.present).astype(bool)
        bad = present & ((cls < 0) | (cls >= self.n_classes))
        if bad.any():
            b, m = np.argwhere(bad)[0]
            raise SpecError(
                f"object {m} of batch item {b} has class id {cls[b, m]}, "
                f"spec {self.name!r} has {self.n_classes} classes"
            )
        per_object = np.moveaxis(a, 2, 1)  # [B, M, T, D], so a [B, M] mask picks objects
        for k, c in enumerate(self.classes):
            rows = per_object[present & (cls == k)]  # [n, T, D]
            if rows.size == 0:
                continue
            if c.width < D and np.any(rows[..., c.width :] != 0):
                raise SpecError(f"class {c.name!r} objects must be zero beyond column {c.width} (padding)")
            for attr, sl in c.slices().items():
                if c.attributes[c.index(attr)].categorical:
                    v = rows[..., sl]
                    if not (np.isin(v, (0.0, 1.0)).all() and np.all(v.sum(-1) == 1)):
                        raise SpecError(f"class {c.name!r} attribute {attr!r} must be one-hot")
        if np.any(per_object[~present] != 0):
            raise SpecError("absent objects (present == 0) must be all-zero rows")

    # -------------------------------------------------------- serialisation
    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "action_size": self.action_size,
            "agent_size": self.agent_size,
            "max_objects": self.max_objects,
            "continuous_actions": self.continuous_actions,
            "action_points": self.action_points,
            "action_scale": self.action_scale,
            "classes": [
                {
                    "name": c.name,
                    "attributes": [[a.name, a.size, a.categorical] for a in c.attributes],
                    "latents": list(c.latents),
                    "template": c.template.to_dict(),
                }
                for c in self.classes
            ],
            "interactions": [
                {"source": p.source, "target": p.target, "G": p.G.astype(int).tolist()} for p in self.interactions
            ],
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), ensure_ascii=False, sort_keys=True)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> EnvSpec:
        try:
            classes = tuple(
                ObjectClass(
                    name=c["name"],
                    attributes=tuple(Attribute(n, int(s), bool(k)) for n, s, k in c["attributes"]),
                    latents=tuple(c["latents"]),
                    template=ClassTemplateGraph.from_dict(c["template"]),
                )
                for c in d["classes"]
            )
            inter = tuple(
                InteractionPattern(p["source"], p["target"], np.asarray(p["G"], dtype=bool))
                for p in d.get("interactions", [])
            )
            return cls(
                d["name"],
                classes,
                int(d["action_size"]),
                int(d["agent_size"]),
                int(d["max_objects"]),
                inter,
                bool(d.get("continuous_actions", True)),
                int(d.get("action_points", 0)),
                float(d.get("action_scale", 1.0)),
            )
        except (KeyError, TypeError, ValueError) as e:
            raise SpecError(f"not a valid spec description: {e!r}") from e

    @classmethod
    def from_json(cls, s: str) -> EnvSpec:
        try:
            return cls.from_dict(json.loads(s))
        except json.JSONDecodeError as e:
            raise SpecError(f"spec is not valid JSON: {e}") from e


@dataclass
class ObjectBatch:
    """Object-factored trajectories: the thing every stage passes on.

    ``attrs[b, t]`` is the state s^t; ``actions[b, t]`` is a^t, taken in s^t; ``rewards[b, t, i]``
    is object i's reward for that step. Arrays may be numpy or torch.
    """

    attrs: Any  # [B, T, M, D]
    cls: Any  # [B, M] class ids
    present: Any  # [B, M] 1 where an object exists
    actions: Any  # [B, T, A]
    rewards: Any  # [B, T, M]
    agent: Any  # [B, T, G]
    extras: dict[str, Any] = field(default_factory=dict)  # ground truth: latents, contacts, frames, masks


def template(
    attrs: Sequence[str],
    latents: Sequence[str],
    ss: Mapping[str, Sequence[str]],
    action: Sequence[str],
    latent: Mapping[str, Sequence[str]],
    reward: Sequence[str],
    action_reward: bool,
) -> ClassTemplateGraph:
    """Build a class template graph from named edges (child → its parents), so specs read like the paper."""
    idx = {n: i for i, n in enumerate(attrs)}
    lidx = {n: i for i, n in enumerate(latents)}

    def at(name: str) -> int:
        if name not in idx:
            raise SpecError(f"unknown attribute {name!r} in a template graph; attributes are {list(attrs)}")
        return idx[name]

    n = len(attrs)
    G_ss = np.zeros((n, n), bool)
    for child, parents in ss.items():
        for p in parents:
            G_ss[at(child), at(p)] = True
    G_as = np.zeros(n, bool)
    G_as[[at(c) for c in action]] = True
    G_θs = np.zeros((n, len(latents)), bool)
    for child, ps in latent.items():
        for p in ps:
            G_θs[at(child), lidx[p]] = True
    G_sr = np.zeros(n, bool)
    G_sr[[at(c) for c in reward]] = True
    return ClassTemplateGraph(G_ss, G_as, G_θs, G_sr, action_reward)


def pattern(source: ObjectClass, target: ObjectClass, edges: Mapping[str, Sequence[str]]) -> InteractionPattern:
    """Build an interaction pattern from named edges: target attribute → its source-class parents."""
    G = np.zeros((len(target.attributes), len(source.attributes)), bool)
    for child, parents in edges.items():
        for p in parents:
            G[target.index(child), source.index(p)] = True
    return InteractionPattern(source.name, target.name, G)
