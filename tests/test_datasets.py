"""HDF5 datasets: what collect writes, windows as object batches, and clear errors on bad files."""

from __future__ import annotations

import pickle
import shutil

import h5py
import numpy as np
import pytest

from envs.datamodule import TrajectoryDataModule
from envs.datasets import TrajectoryWindows, collate, collect, open_dataset, summarize
from envs.errors import DatasetError, LayoutError
from envs.push_switch import SPEC
from envs.spec import EnvSpec


def test_file_carries_spec_and_counts(multi_dataset):
    with open_dataset(multi_dataset, SPEC) as f:
        a = f.attrs
        assert a["env_id"] == "daft/PushSwitch-2P2S-v2" and a["split"] == "2-P+2-S (S)"
        assert a["seed"] == 3 and a["n_episodes"] == 4 and a["policy"] == "random"
        assert EnvSpec.from_json(a["spec"]).compatible(SPEC)
        assert f["attrs"].shape == (4, 141, 4, SPEC.D)
        assert f["attrs"].compression == "gzip" and f["attrs"].chunks[0] == 1
        assert a["n_steps"] == int(f["length"][:].sum())
        assert f["latents"].shape == (4, 4, 2)


def test_stored_steps_replay_in_the_env(multi_dataset):
    """The file is the env's trajectory: resetting with the stored seed and replaying its actions gives it back."""
    from envs.registry import make

    env = make("daft/PushSwitch-2P2S-v2").unwrapped
    with open_dataset(multi_dataset) as f:
        obs, info = env.reset(seed=3 + 1)
        np.testing.assert_array_equal(obs["objects"], f["attrs"][1, 0])
        np.testing.assert_array_equal(info["latents"], f["latents"][1])
        for t in range(20):
            obs, _, _, _, info = env.step(f["actions"][1, t])
            np.testing.assert_array_equal(obs["objects"], f["attrs"][1, t + 1])
            np.testing.assert_array_equal(info["rewards"], f["rewards"][1, t])


def test_windows_are_valid_object_batches(multi_dataset):
    ds = TrajectoryWindows(multi_dataset, window=8)
    assert len(ds) == 4 * (140 - 8 + 1)
    batch = collate([ds[0], ds[len(ds) - 1]])
    assert tuple(batch.attrs.shape) == (2, 8, 4, SPEC.D)
    assert tuple(batch.actions.shape) == (2, 8, 4) and tuple(batch.extras["contacts_objects"].shape) == (2, 8, 4, 4)
    SPEC.with_max_objects(4).validate(batch)


def test_windows_hold_the_files_steps_and_survive_edits_and_pickling(multi_dataset):
    """Windows are read from an in-memory copy of the file: the same numbers, and edits stay local."""
    ds = TrajectoryWindows(multi_dataset, window=5)
    e, t = ds.index[7]
    item = ds[7]
    with h5py.File(multi_dataset, "r") as f:
        for name in ("attrs", "agent", "actions", "rewards", "contacts_gripper", "contacts_objects"):
            np.testing.assert_array_equal(item[name], f[name][e, t : t + 5])
        for name in ("cls", "present", "latents"):
            np.testing.assert_array_equal(item[name], f[name][e])
    item["attrs"][:] = 99.0
    assert not (ds[7]["attrs"] == 99.0).any()
    clone = pickle.loads(pickle.dumps(ds))  # what a DataLoader worker receives: no handle, no cache
    assert clone._f is None and clone._cache is None
    np.testing.assert_array_equal(clone[7]["attrs"], ds[7]["attrs"])


def test_datamodule_mixes_object_counts_and_splits_by_episode(multi_dataset, tmp_path):
    small = tmp_path / "2p.h5"
    collect("daft/PushSwitch-2P-v2", episodes=3, out=small, seed=0, progress=False)
    dm = TrajectoryDataModule([multi_dataset, small], window=5, batch_size=16, val_fraction=0.34, seed=1)
    dm.setup()
    train_eps = {e for d in dm.train_set.datasets for e, _ in d.index}
    assert dm.val_set is not None
    for tr, va in zip(dm.train_set.datasets, dm.val_set.datasets):
        assert not {e for e, _ in tr.index} & {e for e, _ in va.index}
    assert train_eps
    batches = list(dm.train_dataloader())
    b = batches[0]
    assert b.attrs.shape[2] == 4 and b.present.dtype.is_floating_point is False
    for b in batches:
        SPEC.with_max_objects(4).validate(b)
    # padded objects of the 2-box file are absent
    padded = [b for b in batches if not b.present.all()]
    assert padded and (padded[0].attrs[~padded[0].present.unsqueeze(1).expand(-1, 5, -1)] == 0).all()


def test_a_share_of_the_data_trains_on_fewer_episodes_and_holds_out_the_same(multi_dataset):
    """model.data_fraction (Fig. A4): fewer training episodes, the held-out ones unchanged."""
    episodes = {}
    for f in (1.0, 0.5):
        dm = TrajectoryDataModule(multi_dataset, window=5, batch_size=4, val_fraction=0.25, seed=0, train_fraction=f)
        dm.setup()
        train = {e for e, _ in dm.train_set.datasets[0].index}
        val = {e for e, _ in dm.val_set.datasets[0].index}
        episodes[f] = (train, val)
    assert episodes[0.5][1] == episodes[1.0][1]
    assert episodes[0.5][0] < episodes[1.0][0]
    with pytest.raises(DatasetError, match="train_fraction"):
        TrajectoryDataModule(multi_dataset, window=5, batch_size=4, train_fraction=0.0)


def test_no_held_out_episode_is_in_any_models_training_windows(multi_dataset, tmp_path):
    """One split per file: a model that reads another file first (a baseline: D_single, then D_multi)
    holds out the same episodes of each file as a model that reads it alone, and the record says which."""
    from envs.datamodule import write_splits
    from worldmodel.outcome import transitions

    other = tmp_path / "single.h5"
    collect("daft/PushSwitch-Single-v2", episodes=6, out=other, seed=0, progress=False)
    alone = TrajectoryDataModule(multi_dataset, window=5, batch_size=4, val_fraction=0.5, seed=2)
    both = TrajectoryDataModule([other, multi_dataset], window=5, batch_size=4, val_fraction=0.5, seed=2)
    alone.setup(), both.setup()
    held = {e for e, _ in alone.val_set.datasets[0].index}
    assert held and held == {e for e, _ in both.val_set.datasets[1].index}
    for dm in (alone, both):
        for d in dm.train_set.datasets:
            if d.path == multi_dataset:
                assert not {e for e, _ in d.index} & held
    record = write_splits([other, multi_dataset], 0.5, 2, tmp_path / "splits.json")
    assert set(record["held_out"][multi_dataset.stem]) == held
    # the reward head's held-out steps are the same episodes' (4 episodes of equal length: 2 held out)
    spec = alone.spec
    val, _ = transitions([multi_dataset], spec, "val", 0.5, 2)
    train, _ = transitions([multi_dataset], spec, "train", 0.5, 2)
    assert val.attrs.shape[0] == train.attrs.shape[0]


def test_pixel_files_hold_frames_and_masks(pixel_dataset):
    ds = TrajectoryWindows(pixel_dataset, window=4)
    item = ds[0]
    assert item["frames"].shape == (4, 32, 32, 3) and item["frames"].dtype == np.uint8
    assert item["masks"].shape == (4, 32, 32)
    assert set(np.unique(item["masks"])) <= {-2, -1, 0, 1} and (item["masks"] >= 0).any()
    s = summarize(pixel_dataset)
    assert s.obs_mode == "pixels" and s.episodes == 2


def test_missing_file_names_it(tmp_path):
    with pytest.raises(DatasetError, match=r"no dataset at .*nothing\.h5"):
        open_dataset(tmp_path / "nothing.h5")


def test_truncated_file_is_a_clear_error(multi_dataset, tmp_path):
    cut = tmp_path / "cut.h5"
    data = multi_dataset.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetError, match=r"cut\.h5"):
        open_dataset(cut)


def test_file_of_another_spec_is_refused(multi_dataset, tmp_path):
    other = tmp_path / "other.h5"
    shutil.copy(multi_dataset, other)
    d = SPEC.to_dict()
    d["classes"][0]["attributes"][0][1] = 7  # a colour vocabulary of another size
    with h5py.File(other, "a") as f:
        f.attrs["spec"] = EnvSpec.from_dict(d).to_json()
    with pytest.raises(DatasetError, match="other classes or attributes"):
        open_dataset(other, SPEC)


def test_incomplete_file_is_refused(multi_dataset, tmp_path):
    other = tmp_path / "incomplete.h5"
    shutil.copy(multi_dataset, other)
    with h5py.File(other, "a") as f:
        f.attrs["complete"] = False
    with pytest.raises(DatasetError, match="incomplete"):
        open_dataset(other)


def test_existing_file_is_not_overwritten_unless_asked(multi_dataset, tmp_path):
    path = tmp_path / "keep.h5"
    shutil.copy(multi_dataset, path)
    before = path.read_bytes()
    with pytest.raises(DatasetError, match="already exists"):
        collect("daft/PushSwitch-2P-v2", episodes=1, out=path, progress=False)
    assert path.read_bytes() == before
    collect("daft/PushSwitch-2P-v2", episodes=1, out=path, progress=False, overwrite=True)
    assert summarize(path).env_id == "daft/PushSwitch-2P-v2"


def _interrupt_after(monkeypatch, episodes: int) -> dict:
    """Make collection raise KeyboardInterrupt when it starts episode number ``episodes`` + 1."""
    import envs.datasets as datasets

    real, calls = datasets._write_episode, {"n": 0}

    def interrupt(*args):
        calls["n"] += 1
        if calls["n"] > episodes:
            raise KeyboardInterrupt
        real(*args)

    monkeypatch.setattr(datasets, "_write_episode", interrupt)
    return calls


def test_interrupted_overwrite_keeps_the_old_file(multi_dataset, tmp_path, monkeypatch):
    path = tmp_path / "keep.h5"
    shutil.copy(multi_dataset, path)
    before = path.read_bytes()
    _interrupt_after(monkeypatch, 1)
    with pytest.raises(KeyboardInterrupt):
        collect("daft/PushSwitch-2P-v2", episodes=3, out=path, progress=False, overwrite=True)
    assert path.read_bytes() == before


def test_interrupted_collection_resumes_to_the_same_file(tmp_path, monkeypatch):
    kwargs = dict(episodes=4, policy="noisy", seed=5, progress=False)
    path = tmp_path / "new.h5"
    calls = _interrupt_after(monkeypatch, 2)
    with pytest.raises(KeyboardInterrupt):
        collect("daft/PushSwitch-2P-v2", out=path, **kwargs)
    with h5py.File(tmp_path / "new.h5.partial") as f:
        assert f.attrs["episodes_done"] == 2
    with pytest.raises(DatasetError, match="run the same collect again to resume"):
        open_dataset(path)
    monkeypatch.undo()
    resumed = collect("daft/PushSwitch-2P-v2", out=path, **kwargs)
    assert calls["n"] == 3 and not (tmp_path / "new.h5.partial").exists()
    whole = collect("daft/PushSwitch-2P-v2", out=tmp_path / "whole.h5", **kwargs)
    with h5py.File(path) as a, h5py.File(whole.path) as b:
        for name in ("attrs", "actions", "rewards", "length", "latents", "contacts_gripper"):
            np.testing.assert_array_equal(a[name][:], b[name][:])
    assert resumed.episodes == 4 and resumed.steps == whole.steps


def test_decoy_policy_pushes_as_often_but_toward_goals_of_its_own(tmp_path):
    """decoy keeps the expert's contacts but not its pull toward the recorded goals."""
    kw = dict(episodes=8, seed=3, progress=False, env_kwargs={"terminate_on_success": False})
    noisy = collect("daft/PushSwitch-Single-v2", out=tmp_path / "n.h5", policy="noisy", **kw)
    decoy = collect("daft/PushSwitch-Single-v2", out=tmp_path / "d.h5", policy="decoy", **kw)
    assert decoy.contact_rate > 0.5 * noisy.contact_rate
    with h5py.File(tmp_path / "n.h5") as a, h5py.File(tmp_path / "d.h5") as b:
        np.testing.assert_array_equal(a["attrs"][:, 0], b["attrs"][:, 0])  # the same scenes

    def final_goal_distance(path):  # the reward is minus the distance to the recorded goal
        with h5py.File(path) as f:
            return -float(f["rewards"][:, -1].mean())

    assert final_goal_distance(tmp_path / "d.h5") > 3 * final_goal_distance(tmp_path / "n.h5")


def test_sweep_is_refused_where_the_env_has_its_own_expert(tmp_path):
    with pytest.raises(LayoutError, match="sweep"):
        collect("daft/Spriteworld-Single-v0", episodes=1, out=tmp_path / "s.h5", policy="sweep", progress=False)
    with pytest.raises(LayoutError, match="decoy"):  # pushes have no decoy walk
        collect(
            "daft/Spriteworld-ObjectInteraction-Train-v0",
            episodes=1,
            out=tmp_path / "i.h5",
            policy="decoy",
            progress=False,
        )


def test_spriteworlds_decoy_walk_touches_the_answer_and_the_others(tmp_path):
    """The reward head's data: the walk goes to sprites drawn at random, so episodes end on the answer
    (success) and on the others (failure) alike, where the expert's data holds few wrong touches."""
    out = tmp_path / "d.h5"
    collect("daft/Spriteworld-ObjectComparison-Train-v0", episodes=30, out=out, policy="decoy", progress=False)
    with h5py.File(out) as f:
        success, failure = f["successes"][:].any(1), f["failures"][:].any(1)
    assert success.sum() >= 3 and failure.sum() >= 10, (success.sum(), failure.sum())


def _lever_steps(path) -> dict[str, int]:
    """Steps with the fingers low within 7 cm of a pivot: on the arm's side, behind it, and fast."""
    from envs.push_switch.scripted import K

    with h5py.File(path) as f:
        attrs, agent = f["attrs"][:], f["agent"][:]
    angle = attrs[..., K + 3]
    rel = agent[:, :, None, :2] - attrs[..., K : K + 2]
    along = rel[..., 0] * np.cos(angle) + rel[..., 1] * np.sin(angle)
    near = (np.linalg.norm(rel, axis=-1) < 0.07) & (agent[:, :, None, 2] < 0.06)
    fast = np.linalg.norm(agent[:, :, 3:5], axis=-1)[..., None] > 0.3  # m/s: 1.25 cm a step
    return {
        "arm": int((near & (along > 0.015)).sum()),
        "behind": int((near & (along < 0.015)).sum()),
        "fast": int((near & fast).sum()),
    }


def test_sweep_policy_pushes_levers_where_and_as_fast_as_the_expert_never_does(tmp_path):
    """sweep: decoy, but the fingers also push behind the pivot and past the tip, and swipe fast."""
    kw = dict(episodes=10, seed=200000, progress=False, env_kwargs={"max_steps": 50, "terminate_on_success": False})
    decoy = collect("daft/PushSwitch-2S-v2", out=tmp_path / "d.h5", policy="decoy", **kw)
    sweep = collect("daft/PushSwitch-2S-v2", out=tmp_path / "s.h5", policy="sweep", **kw)
    d, s = _lever_steps(tmp_path / "d.h5"), _lever_steps(tmp_path / "s.h5")
    assert s["behind"] > 5 * max(d["behind"], 1), (s, d)
    assert s["fast"] > 1.5 * d["fast"], (s, d)
    assert s["arm"] > 0.5 * d["arm"] and sweep.contact_rate > decoy.contact_rate, (s, d)


def test_noisy_policy_touches_objects_more_than_random(tmp_path):
    rand = collect("daft/PushSwitch-2P-v2", episodes=3, out=tmp_path / "r.h5", policy="random", progress=False)
    noisy = collect("daft/PushSwitch-2P-v2", episodes=3, out=tmp_path / "n.h5", policy="noisy", progress=False)
    assert noisy.contact_rate > 5 * max(rand.contact_rate, 0.01)
    # half the noisy episodes push one box into another: objects touch each other too
    bumps = collect(
        "daft/PushSwitch-2P-v2",
        episodes=6,
        out=tmp_path / "b.h5",
        policy="noisy",
        progress=False,
        env_kwargs={"max_steps": 50, "terminate_on_success": False},
    )
    assert bumps.object_contact_rate > 0.02 and bumps.steps == 300


def test_a_callers_actor_collects_under_a_name_of_its_own(tmp_path):
    """A planner (here a fixed push) can write a dataset; it may not pose as a built-in policy."""
    made = []

    def actor():
        made.append(1)
        return lambda state: np.array([0.5, -0.5, 0.0, -1.0], np.float32)

    kw = dict(episodes=2, seed=4, progress=False, env_kwargs={"max_steps": 5})
    s = collect("daft/PushSwitch-2S-v2", out=tmp_path / "a.h5", policy="mpc", actor=actor, **kw)
    assert len(made) == 2 and s.steps == 10
    with h5py.File(tmp_path / "a.h5") as f:
        assert f.attrs["policy"] == "mpc"
        np.testing.assert_allclose(f["actions"][:], np.broadcast_to([0.5, -0.5, 0.0, -1.0], (2, 5, 4)))
    with pytest.raises(LayoutError, match="decoy"):
        collect("daft/PushSwitch-2S-v2", out=tmp_path / "b.h5", policy="decoy", actor=actor, **kw)


def test_a_lockstep_actor_writes_the_episodes_a_per_episode_actor_writes(tmp_path):
    """Episodes decided in one batch are the same episodes, step for step, as those run one by one
    (the same seeds; a policy that depends on the state alone); ended episodes leave the batch."""

    def push(state: dict) -> np.ndarray:  # toward the first object, at a speed set by the gripper's height
        d = state["objects"][0, :2] - state["agent"][:2]
        return np.array([*np.clip(8 * d, -1, 1), -1.0, 1.0 - 2 * state["agent"][2]], np.float32)

    class Lockstep:
        def __init__(self):
            self.resets, self.kept = 0, []

        def reset(self):
            self.resets += 1

        def __call__(self, states):
            return np.stack([push(s) for s in states])

        def keep(self, rows):
            self.kept.append(list(rows))

    kw = dict(episodes=5, seed=11, progress=False, policy="push", env_kwargs={"max_steps": 12})
    collect("daft/PushSwitch-2S-v2", out=tmp_path / "one.h5", actor=lambda: push, **kw)
    lock = Lockstep()
    collect("daft/PushSwitch-2S-v2", out=tmp_path / "all.h5", lockstep=lock, together=3, **kw)
    assert lock.resets == 2  # batches of 3 and 2
    with h5py.File(tmp_path / "one.h5") as a, h5py.File(tmp_path / "all.h5") as b:
        for key in ("attrs", "agent", "actions", "rewards", "length", "success", "latents", "contacts_gripper"):
            np.testing.assert_array_equal(a[key][:], b[key][:], err_msg=key)
    assert lock.kept[-1] == [] and len(lock.kept) >= 2  # each batch ran until its last episode ended
    with pytest.raises(LayoutError, match="not both"):
        collect("daft/PushSwitch-2S-v2", out=tmp_path / "c.h5", actor=lambda: push, lockstep=lock, **kw)
    pixels = {**kw, "env_kwargs": {"max_steps": 12, "obs_mode": "pixels", "image_size": 32}}
    with pytest.raises(LayoutError, match="symbolic"):
        collect("daft/PushSwitch-2S-v2", out=tmp_path / "d.h5", lockstep=lock, **pixels)
    assert not list(tmp_path.glob("d.h5*"))  # refused before any work


def free_spec():
    """Balls that move on their own: no agent, no action, velocity → position (objects, not an env)."""
    from envs.spec import Attribute, ObjectClass, template

    t = template(
        ("p", "v"), (), ss={"p": ["p", "v"], "v": ["v"]}, action=[], latent={}, reward=["p"], action_reward=False
    )
    ball = ObjectClass("ball", (Attribute("p", 2), Attribute("v", 2)), (), t)
    return EnvSpec("balls", (ball,), action_size=0, agent_size=0, max_objects=3)


def ball_arrays(E: int = 12, S: int = 9, M: int = 3) -> np.ndarray:
    rng = np.random.default_rng(0)
    attrs = np.zeros((E, S, M, 4), np.float32)
    attrs[:, 0, :, :2] = rng.uniform(-1, 1, (E, M, 2))
    attrs[:, :, :, 2:] = rng.normal(0, 0.1, (E, 1, M, 2))  # constant velocity
    for t in range(1, S):
        attrs[:, t, :, :2] = attrs[:, t - 1, :, :2] + attrs[:, t - 1, :, 2:]
    return attrs


def test_your_own_arrays_become_a_dataset_a_world_model_learns_from(tmp_path):
    """write_dataset: a spec with no agent and no actions, arrays in its layout → a file every reader
    takes, and DAFT (relative_action switched off by itself) and a baseline lower their loss on it."""
    import torch

    from envs.datasets import write_dataset
    from worldmodel.baselines import make_baseline
    from worldmodel.config import DAFTConfig
    from worldmodel.daft import DAFTWorldModel

    spec = free_spec()
    out = write_dataset(tmp_path / "balls.h5", spec, ball_arrays(), cls=np.zeros(3, int))
    assert (out.episodes, out.steps, out.objects) == (12, 96, 3)
    with open_dataset(tmp_path / "balls.h5", spec) as f:
        assert f["agent"].shape == (12, 9, 0) and f["actions"].shape == (12, 8, 0)
    ds = TrajectoryWindows(tmp_path / "balls.h5", window=5, spec=spec)
    batch = collate([ds[i] for i in range(0, len(ds), 3)])
    torch.manual_seed(0)
    daft = DAFTWorldModel(spec, DAFTConfig(mlp=32, gru=32, binding_hidden=16, latent_hidden=16, interaction_hidden=16))
    assert not daft.config.relative_action
    for model in (daft, make_baseline("gnn", spec, hidden=32, relative=True)):
        model.norm.fit([batch], model.tensors)
        opt = torch.optim.Adam(model.parameters(), lr=3e-3)
        first = None
        for _ in range(60):
            loss = model.loss_terms(batch)["pred"]
            first = float(loss.detach()) if first is None else first
            opt.zero_grad()
            loss.backward()
            opt.step()
        assert float(loss) < first - 0.3, (type(model).__name__, first, float(loss))


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"attrs": np.zeros((2, 5, 3, 3))}, "attrs: expected"),
        ({"cls": np.full(3, 4)}, "class ids"),
        ({"lengths": np.array([0] * 12)}, "lengths"),
        ({"rewards": np.full((12, 8, 3), np.nan)}, "NaN"),
    ],
)
def test_bad_arrays_are_refused_before_anything_is_written(tmp_path, change, message):
    from envs.datasets import write_dataset

    args = {"attrs": ball_arrays(), "cls": np.zeros(3, int), **change}
    with pytest.raises(DatasetError, match=message):
        write_dataset(tmp_path / "x.h5", free_spec(), **args)
    assert not list(tmp_path.iterdir())


def test_a_spec_with_an_agent_needs_its_arrays(tmp_path):
    from envs.datasets import write_dataset

    attrs = np.zeros((2, 4, 2, SPEC.D), np.float32)
    with pytest.raises(DatasetError, match="actions: spec 'push_switch' has 4"):
        write_dataset(tmp_path / "x.h5", SPEC, attrs, cls=np.zeros(2, int))


def test_the_dataset_command_writes_arrays_and_keeps_an_existing_file(tmp_path, capsys):
    from pipelines.cli import main

    np.savez(tmp_path / "balls.npz", attrs=ball_arrays(), cls=np.zeros(3, int))
    (tmp_path / "balls.json").write_text(free_spec().to_json())
    argv = ["dataset", "--arrays", str(tmp_path / "balls.npz"), "--spec", str(tmp_path / "balls.json")]
    assert main([*argv, "--out", str(tmp_path / "d.h5")]) == 0
    assert "12 episodes, 96 steps, 3 objects" in capsys.readouterr().out
    assert main([*argv, "--out", str(tmp_path / "d.h5")]) == 2
    assert "exists" in capsys.readouterr().err
    np.savez(tmp_path / "odd.npz", attrs=ball_arrays(), cls=np.zeros(3, int), colour=np.zeros(3))
    assert (
        main(
            [
                "dataset",
                "--arrays",
                str(tmp_path / "odd.npz"),
                "--spec",
                str(tmp_path / "balls.json"),
                "--out",
                str(tmp_path / "e.h5"),
            ]
        )
        == 2
    )
    assert "colour" in capsys.readouterr().err


@pytest.mark.slow
def test_the_model_stage_learns_from_a_dataset_written_from_arrays(tmp_path):
    """`daft-rl model` with `model.single` / `model.multi` naming a file that `daft-rl dataset` wrote:
    DAFT's three steps and a baseline train and are measured, with no agent and no actions."""
    import json
    from pathlib import Path

    from envs.datasets import write_dataset
    from pipelines.cli import main

    write_dataset(tmp_path / "run" / "data" / "balls.h5", free_spec(), ball_arrays(E=40), cls=np.zeros(3, int))
    config = str(Path(__file__).resolve().parents[1] / "configs" / "push_switch.yaml")
    sets = ["model.single=balls", "model.multi=[balls]", "model.baselines=[gnn]"]
    argv = ["model", "--config", config, "--profile", "tiny", "--run-dir", str(tmp_path / "run"), "--no-progress"]
    assert main([*argv, *(a for s in sets for a in ("--set", s))]) == 0
    metrics = json.loads((tmp_path / "run" / "metrics" / "model.json").read_text())
    assert set(metrics["one_step_error"]) == {"daft", "gnn"} and metrics["daft_stage"] == "2.2"
