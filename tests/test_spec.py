"""The data contract: layout, validation errors that name the problem, serialisation."""

from __future__ import annotations

import numpy as np
import pytest

from envs.errors import SpecError
from envs.push_switch import SPEC
from envs.spec import EnvSpec, ObjectBatch


def batch(B=2, T=3, M=3, spec=SPEC) -> ObjectBatch:
    attrs = np.zeros((B, T, M, spec.D), np.float32)
    cls = np.zeros((B, M), np.int64)
    cls[:, -1] = 1
    for b in range(B):
        for m in range(M):
            c = spec.classes[cls[b, m]]
            sl = c.slices()
            attrs[b, :, m, sl["colour"].start] = 1
            attrs[b, :, m, sl["shape"].start + cls[b, m]] = 1
    return ObjectBatch(
        attrs,
        cls,
        np.ones((B, M), np.int8),
        np.zeros((B, T, spec.action_size)),
        np.zeros((B, T, M)),
        np.zeros((B, T, spec.agent_size)),
    )


def test_layout_offsets_follow_declared_order():
    box = SPEC.layout()["box"]
    assert box["colour"] == slice(0, 6) and box["shape"] == slice(6, 8)
    assert box["position"] == slice(8, 11) and box["velocity"] == slice(11, 14) and box["goal"] == slice(14, 17)
    assert SPEC.layout()["switch"]["angle"] == slice(11, 12)
    assert SPEC.D == 17 and SPEC.cls("switch").width == 13
    assert SPEC.latent_names == ("mass", "friction")


def test_valid_batch_passes():
    SPEC.validate(batch())


@pytest.mark.parametrize(
    "corrupt, message",
    [
        (lambda b: setattr(b, "attrs", b.attrs[..., :-1]), "D=16"),
        (lambda b: b.cls.__setitem__((0, 0), 7), "class id 7"),
        (lambda b: b.attrs.__setitem__((0, 0, 2, 15), 1.0), "zero beyond column 13"),
        (lambda b: b.attrs.__setitem__((0, 0, 0, 1), 1.0), "'colour' must be one-hot"),
        (lambda b: b.attrs.__setitem__((1, 2, 0, 9), np.nan), "NaN"),
        (lambda b: setattr(b, "actions", np.zeros((2, 3, 5))), "actions has shape"),
    ],
)
def test_invalid_batches_name_the_problem(corrupt, message):
    b = batch()
    corrupt(b)
    with pytest.raises(SpecError, match=message):
        SPEC.validate(b)


def test_absent_objects_must_be_zero():
    b = batch()
    b.present[0, 1] = 0
    with pytest.raises(SpecError, match="absent objects"):
        SPEC.validate(b)
    b.attrs[0, :, 1] = 0
    SPEC.validate(b)


def test_json_round_trip_keeps_graphs():
    again = EnvSpec.from_json(SPEC.to_json())
    assert again.to_dict() == SPEC.to_dict()
    assert again.compatible(SPEC.with_max_objects(2))
    for a, b in zip(again.classes, SPEC.classes):
        np.testing.assert_array_equal(a.template.G_ss, b.template.G_ss)
        np.testing.assert_array_equal(a.template.G_θs, b.template.G_θs)


def test_bad_spec_description_is_a_spec_error():
    with pytest.raises(SpecError, match="not valid JSON"):
        EnvSpec.from_json("{nope")
    with pytest.raises(SpecError, match="not a valid spec"):
        EnvSpec.from_dict({"name": "x"})


def test_true_graphs_say_what_the_physics_does():
    box, switch = SPEC.cls("box"), SPEC.cls("switch")
    t = box.template
    # velocity moves position, goals never move; colour and shape only persist
    assert t.G_ss[box.index("position"), box.index("velocity")]
    assert t.G_ss[box.index("goal")].nonzero()[0].tolist() == [box.index("goal")]
    assert t.G_ss[box.index("colour")].sum() == 1 and t.G_ss[box.index("shape")].sum() == 1
    # the action reaches a switch only through its angle; θ too
    assert switch.template.G_as.nonzero()[0].tolist() == [switch.index("angle")]
    assert switch.template.G_θs.any(1).nonzero()[0].tolist() == [switch.index("angle")]
    # boxes collide with boxes; switches never touch switches
    assert SPEC.interaction("box", "box")[box.index("velocity"), box.index("velocity")]
    assert not SPEC.interaction("switch", "switch").any()
