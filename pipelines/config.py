"""Typed run configs: one YAML per benchmark, a ``defaults`` block and named ``profiles`` that overlay it.

    defaults: {benchmark: push_switch, collect: {datasets: {single: {env: …, episodes: 400}}}}
    profiles: {tiny: {collect: {datasets: {single: {episodes: 4}}}}, cpu: {}, paper: {}}

``load_config(path, profile, overrides)`` merges defaults ← profile ← ``key.path=value`` overrides
and checks the result against the dataclasses below *before any work starts*: an unknown key, a
missing field or a value of the wrong type is a :class:`ConfigError` naming the dotted key.

Why not jsonargparse: its ``parse_object`` (4.54) accepted an unknown top-level key silently and
reported errors inside a dict of dataclasses without naming the entry; both matter here.
"""

from __future__ import annotations

import copy
import dataclasses
import re
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

from envs.errors import DaftError
from policy.config import CEMSettings, HERSettings, PPOSettings
from worldmodel.config import DAFTConfig

#: what `daft-rl model --stage` accepts: one DAFT step, all of them (+ baselines), end to end, baselines
MODEL_STAGES = ("1", "2.1", "2.2", "all", "e2e", "baselines")
#: ablations of Fig. A3 by name → the DAFTConfig switch they flip
VARIANTS: dict[str, dict[str, bool]] = {
    "no_latents": {"latents": False},  # I
    "unfactored_template": {"factored_template": False},  # II
    "no_interaction_graph": {"dynamic_interactions": False},  # III
    "unfactored_interactions": {"factored_interactions": False},  # IV
    "single_class": {"single_class": True},  # V
    "no_binding": {"action_binding": False},  # VI
    "hard_binding": {"hard_binding": True},  # VII
}


class ConfigError(DaftError, ValueError):
    """A config file, profile or override is wrong; the message names the key."""


@dataclass
class DatasetConfig:
    """One dataset of a run, collected into ``RUN_DIR/data/NAME.h5``."""

    env: str
    """gymnasium id; ``daft-rl envs`` lists them"""
    episodes: int
    """number of episodes (trajectories)"""
    policy: Literal["random", "scripted", "noisy", "decoy", "sweep", "rearrange", "probe"] = "noisy"
    """behaviour policy; noisy = the scripted expert with random actions and noise mixed in"""
    seed: int = 0
    """episode e is reset with seed + e"""
    obs_mode: Literal["symbolic", "pixels"] = "symbolic"
    """pixels also stores frames and instance masks"""
    image_size: int = 64
    """frame size for pixels"""
    max_steps: int | None = None
    """episode length; None keeps the env's own"""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """further env arguments (n_boxes, n_switches, latents, …)"""


@dataclass
class CollectConfig:
    """The collect stage: named datasets (``single`` for Step 1, ``multi_*`` for Step 2, C.1.1)."""

    datasets: dict[str, DatasetConfig]


@dataclass
class StageConfig:
    """One training stage of a world model (C.1.1)."""

    steps: int
    """optimisation steps"""
    lr: float
    """Adam learning rate of the networks"""
    batch_size: int
    """windows per optimisation step"""
    window: int
    """steps per training window (T of A1–A8)"""
    graph_lr: float | None = None
    """learning rate of the graph logits (None: lr)"""
    gamma_sparse: float = 0.0
    """γ_sparse of A3 / A8: weight of the sparsity term (A2 in Steps 1 and 2.1, A7 from Step 2.2 on)"""
    gamma_kl: float = 0.0
    """γ_KL of A8: weight of the dNRI KL term (A6)"""
    gamma_uniform: float = 0.0
    """weight of KL(q ‖ uniform) on the edge posterior, annealed to 0 over the first 60 % of the stage"""
    gamma_edge: float = 0.0
    """weight of the mean posterior edge probability of G_inter^t (Step 2.2; not in A8), applied after
    the sparsity warm-up, so an edge is on only where a neighbour's state helps the prediction"""
    sparse_warmup: float = 0.0
    """fraction of the stage trained without the sparsity term, so predictors learn to use their inputs"""
    decay_every: int = 100
    """epochs between halvings of the learning rate (D.2.3)"""
    skip_success: bool = False
    """leave out the windows with a step that reaches the goal (D.2.3: Spriteworld's Step 1 learns the
    graphs between states and actions on every transition but those)"""


@dataclass
class TrainerConfig:
    """Lightning Trainer settings: the scale-out knobs (DDP across GPUs and nodes comes from here)."""

    accelerator: str = "cpu"
    devices: int = 1
    strategy: str = "auto"
    num_nodes: int = 1
    precision: str = "32-true"
    threads: int = 1
    """torch CPU threads per process; 1 is fastest for these small models on a shared 2-core machine"""


@dataclass
class OutcomeConfig:
    """The learned reward and termination head of a sparse task (worldmodel/outcome.py)."""

    steps: int = 3000
    """optimisation steps"""
    lr: float = 1.0e-3
    batch_size: int = 256
    """transitions per step, half of them success or failure steps"""
    hidden: int = 128
    data: list[str] = field(default_factory=list)
    """datasets it learns from (keys of collect.datasets; empty: model.multi)"""


#: DAFT's training steps, in order (C.1.1)
DAFT_STEPS = ("1", "2.1", "2.2")


@dataclass
class ModelConfig:
    """The world-model stage: DAFT's three steps, the end-to-end variant, the baselines."""

    step1: StageConfig
    """Step 1: class template graphs on D_single (A1–A3)"""
    baseline: StageConfig
    """each baseline world model, on D_single and D_multi together"""
    step2_1: StageConfig | None = None
    """Step 2.1: action binding on D_multi (A4)"""
    step2_2: StageConfig | None = None
    """Step 2.2: θ, interaction patterns and the dynamic interaction graph on D_multi (A5–A8)"""
    e2e: StageConfig | None = None
    """DAFT end to end: every part at once on D_multi (Table A8)"""
    daft: DAFTConfig = field(default_factory=DAFTConfig)
    """DAFT's sizes and switches (worldmodel/config.py)"""
    daft_steps: list[str] = field(default_factory=lambda: list(DAFT_STEPS))
    """DAFT's steps the stage trains, a prefix of 1, 2.1, 2.2 (Spriteworld: Step 1 alone, D.2.3)"""
    outcome: OutcomeConfig | None = None
    """a learned reward and termination head for imagination (sparse tasks); None: the models' own rewards"""
    single: str = "single"
    """dataset of D_single (a key of collect.datasets)"""
    multi: list[str] = field(default_factory=lambda: ["multi_push", "multi_switch"])
    """datasets of D_multi"""
    baselines: list[str] = field(default_factory=lambda: ["gnn", "self_attention", "deep_sets"])
    """baseline world models the stage trains and measures beside DAFT (worldmodel/baselines.py)"""
    baseline_hidden: int = 128
    """width of the baselines' encoders, messages and heads"""
    baseline_latents: Literal["daft"] | None = None
    """"daft": every baseline also reads DAFT's θ̂ of each object, which DAFT (trained first) infers from the
    same real steps, in training and in adaptation alike (Table A11's "DAFT's θ given to the baselines")"""
    relative_action: bool = True
    """every world model (DAFT and the baselines alike) also reads the agent's position relative to each
    object (``WorldModel.relative_agent``); false: the agent's absolute state only, as before"""
    val_fraction: float = 0.1
    """share of each dataset's episodes held out (the metrics' windows come from them)"""
    data_fraction: float = 1.0
    """share of each dataset's other episodes the world models train on (Fig. A4: ``daft-rl datasize``);
    the held-out episodes do not change with it"""
    eval_batches: int = 8
    """held-out batches for the metrics"""
    trainer: TrainerConfig = field(default_factory=TrainerConfig)
    """Lightning Trainer settings of every world-model stage"""

    def __post_init__(self) -> None:
        if not self.daft_steps or self.daft_steps != list(DAFT_STEPS[: len(self.daft_steps)]):
            raise ConfigError(f"model.daft_steps: a prefix of {list(DAFT_STEPS)}, got {self.daft_steps}")
        if self.baseline_latents not in (None, "daft"):
            raise ConfigError(f"model.baseline_latents: 'daft' or null, got {self.baseline_latents!r}")
        if (scale := self.daft.relative_scale) < 0:
            raise ConfigError(f"model.daft.relative_scale: a length must be ≥ 0 (0: the agent's spread), got {scale}")
        if not 0.0 < self.data_fraction <= 1.0:
            raise ConfigError(f"model.data_fraction: a share in (0, 1], got {self.data_fraction}")
        if not 0.0 <= self.daft.history_dropout < 1.0:
            raise ConfigError(f"model.daft.history_dropout: a probability in [0, 1), got {self.daft.history_dropout}")
        if self.daft.messages not in ("pair", "sum"):
            raise ConfigError(f"model.daft.messages: 'pair' or 'sum', got {self.daft.messages!r}")


@dataclass
class SlotAttentionSettings:
    """Sizes of the Slot Attention auto-encoder (Locatello et al. 2020; the paper's are the defaults)."""

    resolution: int = 64
    """frames are resized to this (scikit-image) when the dataset's differ"""
    slots: int = 10
    """K; Spriteworld shows up to 7 sprites + the agent"""
    slot_dim: int = 64
    iterations: int = 3
    mlp_hidden: int = 128
    encoder_channels: int = 64
    encoder_layers: int = 4
    encoder_kernel: int = 5
    encoder_stride: Literal[1, 2] = 1
    """2: the first convolution halves the grid Slot Attention attends over (a quarter of the cost)"""
    decoder: Literal["cnn", "attention"] = "cnn"
    """cnn: broadcast on a small grid + transposed convs (SA's); attention: each slot's mask is its last
    attention map and its colour is flat (flat-colour sprites)"""
    decoder_channels: int = 64
    decoder_kernel: int = 5
    decoder_layers: int = 1
    """stride-1 layers after the upsampling ones"""
    broadcast: int = 8
    """grid the cnn decoder broadcasts each slot on (resolution / a power of 2)"""
    locality: float = 0.0
    """σ (in image widths) of a Gaussian prior keeping each slot but the first near its attention centroid; 0: none"""
    colour_augment: bool = False
    """train on frames with a random channel order, so unseen colours look like seen ones to the encoder"""
    mask_posterior_std: float = 0.0
    """attention decoder on a coarser grid: masks as each pixel's posterior over slots given its colour
    (this std, in [0, 1] colour units); 0: the upsampled attention. Read-out only: no retraining"""


@dataclass
class AIRSettings:
    """Sizes, priors and schedule of AIR (Eslami et al. 2016); unset steps, batch_size, lr… take the shared ones."""

    resolution: int = 64
    """frames are resized to this (scikit-image) when the dataset's differ; 8 × a power of 2"""
    max_objects: int = 9
    """N inference steps; Spriteworld shows up to 7 sprites + the agent"""
    z_what: int = 32
    """appearance code per object"""
    glimpse: int = 16
    """side in pixels of the glimpse read (and of the decoded glimpse written back)"""
    lstm_hidden: int = 256
    encoder_channels: int = 32
    """channels of the CoordConv CNN the LSTM sees the frame (and the DAIR residual) through"""
    mlp_hidden: int = 256
    pres_prior: float = 0.01
    """the geometric count prior's per-step success probability, at the end of its anneal"""
    pres_prior_start: float = 0.5
    """… and at step 0 (a small prior from the start switches every step off before the decoder draws)"""
    prior_anneal_steps: int = 5000
    scale_prior: float = 0.2
    """prior mean of a glimpse's side over the image's (an object's size, with a margin)"""
    scale_prior_std: float = 0.5
    """prior std of the scale, in logit space"""
    scale_min: float = 0.0
    scale_max: float = 1.0
    """the range a glimpse's side (over the image's) is squashed into: objects of a known size"""
    shift_prior_std: float = 1.0
    likelihood_std: float = 0.3
    """σ of the Gaussian pixel likelihood (images in [0, 1])"""
    temperature: float = 0.5
    """of the Concrete relaxation behind the straight-through z_pres"""
    absent_kl: bool = True
    """count the KL of z_what and z_where for steps not taken too (their latents drawn from the prior), so
    switching a step off saves only its z_pres KL; false: AIR's KL, weighted by z_pres"""
    alpha_bias: float = -3.0
    """initial bias of the decoded glimpse's α logit: glimpses start transparent (an empty canvas)"""
    track_gate: float = 0.5
    """cost (in [−1, 1] image units) of starting or pausing a track, for the Hungarian matching across frames"""
    steps: int | None = None
    batch_size: int | None = None
    lr: float | None = None
    warmup_steps: int | None = None
    decay_rate: float | None = None
    decay_steps: int | None = None
    trainer: TrainerConfig | None = None
    """Lightning Trainer settings of AIR's training (None: pretrain.trainer)"""
    frames: list[str] | None = None
    """AIR's own training datasets (None: pretrain.frames), e.g. frames rendered at its resolution"""
    test: str | None = None
    """AIR's own test dataset (None: pretrain.test)"""


@dataclass
class PretrainConfig:
    """The pretrain stage: an object-centric encoder learned on the frames of pixel datasets."""

    steps: int
    batch_size: int
    frames: list[str] = field(default_factory=lambda: ["frames"])
    """training datasets (keys of collect.datasets, collected with obs_mode: pixels)"""
    test: str = "test_frames"
    """dataset of the held-out metrics (FG-ARI, class accuracy, track consistency, MSE)"""
    sa: SlotAttentionSettings = field(default_factory=SlotAttentionSettings)
    air: AIRSettings = field(default_factory=AIRSettings)
    lr: float = 4.0e-4
    warmup_steps: int = 10000
    decay_rate: float = 0.5
    decay_steps: int = 100000
    """the learning rate is lr · decay_rate^(step / decay_steps) after the linear warm-up"""
    class_weight: float = 1.0
    """weight of the class head's cross-entropy (the head sees detached slots)"""
    attribute_groups: dict[str, int] = field(default_factory=dict)
    """names and sizes splitting a slot into learned attribute groups (sum = slot_dim; empty: one group)"""
    presence_threshold: float = 0.002
    """a slot is present when its mask covers more than this fraction of the image"""
    eval_episodes: int = 8
    """test episodes the metrics are measured on"""
    workers: int = 0
    """data-loader worker processes"""
    trainer: TrainerConfig = field(default_factory=TrainerConfig)


@dataclass
class ModelFreeConfig:
    """The ``model_free`` reference: the same PPO and network on real env steps (the OCRL setting)."""

    iterations: int = 100
    envs: int = 16
    """real envs stepped in turn"""
    horizon: int = 64
    """steps per env per iteration; a budget of iterations × envs × horizon real env steps"""


@dataclass
class PolicyConfig:
    """The policy stage: one policy per method and seed, learned in imagination (or on real steps)."""

    methods: list[str] = field(default_factory=lambda: ["daft", "gnn", "self_attention", "deep_sets"])
    """world models to learn with: daft, daft-VARIANT (an ablation of Fig. A3), or a baseline name"""
    learner: Literal["ppo", "mpc"] = "ppo"
    """ppo: a policy learned in imagination; mpc: CEM planning through the model at every step"""
    imagination: bool = True
    """false: PPO on real env steps only (Table A9's "no imagination")"""
    seeds: list[int] = field(default_factory=lambda: [0])
    """policy seeds; the evaluation reports mean ± std over them"""
    iterations: int = 100
    """PPO iterations (each: collect ``envs`` × ``horizon`` steps, then update)"""
    envs: int = 256
    """parallel episodes per iteration (imagined, or real envs without imagination)"""
    horizon: int = 20
    """imagined steps per rollout (steps per env per iteration without imagination)"""
    start_stride: int = 3
    """imagined rollouts start every this many steps of the real episodes (θ from the whole episode)"""
    starts: list[str] = field(default_factory=lambda: ["multi_push", "multi_switch"])
    """datasets whose states start the imagined rollouts"""
    real_envs: list[str] = field(default_factory=lambda: ["daft/PushSwitch-2P-v3", "daft/PushSwitch-2S-v3"])
    """training envs of the no-imagination option, used in turn"""
    reach: float = 0.0
    """weight of the reach shaping (policy/shaping.py; not in the paper; 0: off): PPO is paid w·Φ(s′)
    every step, CEM w(Φ(s_H) − Φ(s_0)) over its plan"""
    reach_threshold: float = 0.05
    """an object counts as off its goal, for the reach shaping, while its reward is below minus this"""
    checkpoint_every: int = 10
    """iterations between checkpoints of the learner (and points of the learning curve in the real env)"""
    curve_episodes: int = 4
    """real-env episodes per learning-curve point (0: none)"""
    ppo: PPOSettings = field(default_factory=PPOSettings)
    """PPO's settings (learner: ppo)"""
    her: HERSettings = field(default_factory=HERSettings)
    """the goal-conditioned learner's settings (methods ``METHOD@her``: policy/her.py)"""
    model_free: ModelFreeConfig = field(default_factory=ModelFreeConfig)
    """the budget of the ``model_free`` method (PPO on real env steps)"""
    cem: CEMSettings = field(default_factory=CEMSettings)
    """CEM-MPC's settings (learner: mpc)"""
    simulator_cem: CEMSettings | None = None
    """the ``simulator`` method's CEM settings (absent: ``cem``): each of its candidates is a real
    simulation, hundreds of times dearer than an imagined one"""

    def __post_init__(self) -> None:
        if self.reach < 0:
            raise ConfigError(f"policy.reach: a shaping weight must be ≥ 0 (0: off), got {self.reach}")
        if self.reach_threshold <= 0:
            raise ConfigError(f"policy.reach_threshold: must be > 0, got {self.reach_threshold}")
        if self.ppo.relative < 0:
            raise ConfigError(f"policy.ppo.relative: a length scale must be ≥ 0 (0: off), got {self.ppo.relative}")


@dataclass
class EvaluateConfig:
    """Adaptation (Step 4) and evaluation: success over episodes per split, method and seed."""

    splits: list[str] = field(
        default_factory=lambda: [
            "daft/PushSwitch-2P-v3",
            "daft/PushSwitch-2S-v3",
            "daft/PushSwitch-3P-v3",
            "daft/PushSwitch-3S-v3",
            "daft/PushSwitch-2P2S-v3",
            "daft/PushSwitch-3P3S-v3",
            "daft/PushSwitch-2P-L-v3",
            "daft/PushSwitch-2S-L-v3",
            "daft/PushSwitch-3P-L-v3",
            "daft/PushSwitch-3S-L-v3",
            "daft/PushSwitch-2P2S-L-v3",
            "daft/PushSwitch-3P3S-L-v3",
        ]
    )
    """env ids; each is one column of the report"""
    episodes: int = 10
    """evaluation episodes per split, method and seed"""
    adapt_episodes: int = 2
    """context trajectories collected in the new env"""
    adapt_steps: int = 40
    """steps of each context trajectory"""
    adapt_policy: Literal["random", "scripted", "noisy", "decoy", "sweep", "rearrange", "probe"] = "noisy"
    """behaviour policy of the context trajectories (envs/datasets.py)"""
    horizons: list[int] = field(default_factory=list)
    """Table A9 (learner mpc): further CEM horizons, in steps imagined ahead, that every world-model method
    is also planned with on ``horizon_splits`` (the main table's is ``policy.cem.horizon``)"""
    horizon_splits: list[str] = field(default_factory=list)
    """the splits of ``horizons``, each one of ``splits`` (absent: the last of them)"""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """arguments of every env a policy acts in (Step 4, evaluation, real-env learning): e.g. Stacking's
    ``observe_mass: true``, with the datasets' own, for Table A11's true latent in the state"""


@dataclass
class EncodeConfig:
    """The encode stage (pixels): each task's pixel datasets → object tracks of a learned spec
    (perception/tracks.py), which the model and policy stages read as they read symbolic data."""

    encoders: list[Literal["sa", "air"]] = field(default_factory=lambda: ["sa", "air"])
    """one pixel sub-run per encoder, RUN_DIR/TASK/ENC/ (``--encoder`` picks one)"""
    checkpoints: dict[str, str] = field(default_factory=dict)
    """encoder → a pretrained checkpoint to use in place of the pretrain stage's (``--set encode.checkpoints.sa=F``)"""
    methods: dict[str, list[str]] = field(default_factory=dict)
    """encoder → the policy methods of its sub-run (absent: ``policy.methods``)"""
    appearance: int = 8
    """principal components of the encoder's object vector kept as the appearance attribute"""
    merge_radius: float = 0.04
    """a sprite track read out this close to a larger one is taken for that one's second slot"""
    hold: int = 50
    """steps a row whose track vanished keeps its last attributes (velocity 0): the agent over a sprite hides
    it from the encoder, not from the world"""
    encoder: Literal["sa", "air"] | None = None
    """set by the runner in an encoded sub-run: the encoder its data and envs go through"""
    models: str | None = None
    """set by the runner in an encoded sub-run: the directory of that encoder and its read-out"""


@dataclass
class Config:
    """A whole run; each stage reads its own section."""

    benchmark: str
    """name of the benchmark, used for the default run directory"""
    collect: CollectConfig
    seed: int = 0
    """global seed of the run"""
    workers: int = 1
    """processes that run a stage's independent jobs (datasets, models, policies) side by side"""
    tasks: list[str] = field(default_factory=list)
    """one sub-run per task in RUN_DIR/TASK/, each with ``{task}`` in its env ids replaced by the task's
    name (Spriteworld: ObjectGoal, …); empty: one run of the config as written"""
    task_settings: dict[str, dict[str, Any]] = field(default_factory=dict)
    """per task, overrides of its sub-run's config (the same keys as the config, nested), applied after
    ``{task}`` is filled in: e.g. ``{ObjectInteraction: {collect: {datasets: {single: {policy: noisy}}}}}``;
    those of tasks not in ``tasks`` are unused (so ``--set 'tasks=[A]'`` runs one task of a config)"""
    model: ModelConfig | None = None
    policy: PolicyConfig | None = None
    evaluate: EvaluateConfig | None = None
    pretrain: PretrainConfig | None = None
    obs: Literal["symbolic", "pixels"] = "symbolic"
    """what the world models and policies read: the envs' object batches, or tracks encoded from frames
    (``encode``; ``daft-rl run --obs pixels``)"""
    encode: EncodeConfig = field(default_factory=EncodeConfig)


# ------------------------------------------------------------------------------ loading
def profile_names(profile: str | None) -> list[str]:
    """``"paper,tiny"`` → ``["paper", "tiny"]``: profiles stack left to right, each overlaying the last."""
    if profile is None:
        return []
    names = [n.strip() for n in profile.split(",")]
    if not all(names):
        raise ConfigError(f"profile {profile!r}: expected NAME or NAME,NAME,… (overlaid left to right)")
    return names


def load_config(path: str | Path, profile: str | None = None, overrides: list[str] | None = None) -> Config:
    """Read, overlay and validate a config; the resolved mapping is ``to_dict(result)``.

    ``profile`` names one profile or several separated by commas, overlaid on ``defaults`` in order.
    """
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"no config file at {path}")
    try:
        raw = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        raise ConfigError(f"{path} is not valid YAML: {e}") from e
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: expected a mapping with 'defaults' and 'profiles'")
    unknown = set(raw) - {"defaults", "profiles"}
    if unknown:
        raise ConfigError(f"{path}: unknown top-level key(s) {sorted(unknown)}; expected 'defaults' and 'profiles'")
    merged = copy.deepcopy(raw.get("defaults") or {})
    profiles = raw.get("profiles") or {}
    for name in profile_names(profile):
        if name not in profiles:
            raise ConfigError(f"{path} has no profile {name!r}; it has {sorted(profiles)}")
        merged = _overlay(merged, profiles[name] or {})
    for item in overrides or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"override {item!r} must look like key.path=value")
        try:
            parsed = yaml.safe_load(value)
        except yaml.YAMLError as e:
            raise ConfigError(f"override {item!r}: value is not valid YAML: {e}") from e
        merged = _overlay(merged, _nest(key.split("."), parsed))
    cfg = build(Config, merged, "")
    for task in cfg.tasks:  # each task's sub-run is checked now too, so a bad override fails before any work
        for_task(cfg, task)
    return cfg


def _overlay(base: Any, top: Any) -> Any:
    """Deep-merge mappings; anything else in ``top`` replaces what ``base`` had."""
    if isinstance(base, dict) and isinstance(top, dict):
        out = dict(base)
        for k, v in top.items():
            out[k] = _overlay(base.get(k), v) if k in base else copy.deepcopy(v)
        return out
    return copy.deepcopy(top)


def _nest(keys: list[str], value: Any) -> Any:
    return {keys[0]: _nest(keys[1:], value)} if keys else value


def build(cls: type, data: Any, where: str) -> Any:
    """Build dataclass ``cls`` from ``data``, checking keys and types; ``where`` is the dotted key so far."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where or 'config'}: expected a mapping for {cls.__name__}, got {data!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = set(data) - set(fields)
    if unknown:
        key = _join(where, sorted(unknown)[0])
        raise ConfigError(f"unknown key {key!r}; {cls.__name__} has {sorted(fields)}")
    kwargs = {}
    for name, f in fields.items():
        key = _join(where, name)
        if name in data:
            kwargs[name] = _value(hints[name], data[name], key)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(f"missing key {key!r} ({_type_name(hints[name])})")
    return cls(**kwargs)


def _value(tp: Any, v: Any, key: str) -> Any:
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if dataclasses.is_dataclass(tp):
        return build(tp, v, key)
    if origin in (typing.Union, types.UnionType):
        if v is None and type(None) in args:
            return None
        options = [a for a in args if a is not type(None)]
        if len(options) == 1:  # X | None: X's own error names the key that is wrong
            return _value(options[0], v, key)
        for a in options:
            try:
                return _value(a, v, key)
            except ConfigError:
                continue
        raise ConfigError(f"{key}: expected {_type_name(tp)}, got {v!r}")
    if origin is Literal:
        if v not in args:
            raise ConfigError(f"{key}: expected one of {list(args)}, got {v!r}")
        return v
    if origin is dict:
        if not isinstance(v, dict):
            raise ConfigError(f"{key}: expected a mapping, got {v!r}")
        kt, vt = args or (str, Any)
        return {_value(kt, k, key): _value(vt, x, _join(key, str(k))) for k, x in v.items()}
    if origin is list:
        if not isinstance(v, list):
            raise ConfigError(f"{key}: expected a list, got {v!r}")
        return [_value(args[0], x, f"{key}[{i}]") for i, x in enumerate(v)]
    if tp is Any:
        return v
    if tp is float and isinstance(v, int) and not isinstance(v, bool):
        return float(v)
    if tp is float and isinstance(v, str) and _FLOAT.fullmatch(v.strip()):
        return float(v)  # YAML 1.1 reads 3e-3 (no dot) as a string
    if tp in (int, float, str, bool) and (not isinstance(v, tp) or (tp is int and isinstance(v, bool))):
        raise ConfigError(f"{key}: expected {tp.__name__}, got {v!r}")
    return v


_FLOAT = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+")


def _join(where: str, name: str) -> str:
    return f"{where}.{name}" if where else name


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def without_tasks(cfg: Config) -> Config:
    """A config of several tasks as its task-free part: the datasets whose env ids name no task (the
    frames ``pretrain`` reads), no tasks."""
    data = to_dict(cfg)
    data["tasks"] = []
    data["collect"]["datasets"] = {k: v for k, v in data["collect"]["datasets"].items() if "{task}" not in v["env"]}
    if not data["collect"]["datasets"]:
        raise ConfigError("every dataset of this config names a {task}: run it through its tasks")
    return build(Config, data, "")


def for_task(cfg: Config, task: str) -> Config:
    """The sub-run of one task: ``{task}`` in every env id replaced, no further tasks, and only the
    datasets its stages read (a config's pixel datasets belong to ``pretrain``)."""
    data = to_dict(cfg)
    data["tasks"] = []

    def fill(v: Any) -> Any:
        if isinstance(v, str):
            return v.replace("{task}", task)
        if isinstance(v, list):
            return [fill(x) for x in v]
        if isinstance(v, dict):
            return {k: fill(x) for k, x in v.items()}
        return v

    data = fill(data)
    data = _overlay(data, fill(copy.deepcopy(cfg.task_settings.get(task, {}))))
    data["task_settings"] = {}
    return used_only(build(Config, data, ""))


def used_only(cfg: Config) -> Config:
    """The config with only the datasets its model and policy stages read (the pixel datasets a config
    names for ``pretrain`` are no part of a symbolic run)."""
    used = set()
    if cfg.model is not None:
        used |= {cfg.model.single, *cfg.model.multi}
        if cfg.model.outcome is not None:
            used |= set(cfg.model.outcome.data)
    if cfg.policy is not None:
        used |= set(cfg.policy.starts)
    return _with_datasets(cfg, used) if used else cfg


def _with_datasets(cfg: Config, names: set[str]) -> Config:
    """The config with only the datasets ``names``."""
    data = to_dict(cfg)
    data["collect"]["datasets"] = {k: v for k, v in data["collect"]["datasets"].items() if k in names}
    return build(Config, data, "")


def pretrain_only(cfg: Config) -> Config:
    """The config with only the pixel datasets the encoders pretrain and are measured on."""
    if cfg.pretrain is None:
        raise ConfigError("a pixel run needs the config's 'pretrain' section (the encoders)")
    pc = cfg.pretrain
    return _with_datasets(cfg, {*pc.frames, pc.test, *(pc.air.frames or []), *([pc.air.test] if pc.air.test else [])})


def encoded_config(cfg: Config, encoder: str, models: Path) -> Config:
    """The sub-run of one encoder (pixels): its datasets collected as frames at the encoder's resolution,
    read through that encoder (``encode.encoder``, ``encode.models``) by every later stage."""
    if cfg.pretrain is None:
        raise ConfigError("a pixel run needs the config's 'pretrain' section (the encoders)")
    data = to_dict(cfg)
    res = cfg.pretrain.air.resolution if encoder == "air" else cfg.pretrain.sa.resolution
    for d in data["collect"]["datasets"].values():
        d.update(obs_mode="pixels", image_size=res)
    data["encode"].update(encoder=encoder, models=str(Path(models).resolve()))
    if encoder in cfg.encode.methods:
        data["policy"]["methods"] = list(cfg.encode.methods[encoder])
    return build(Config, data, "")


def to_dict(cfg: Any) -> Any:
    """The resolved config as plain data, for ``config.yaml`` in the run directory."""
    return dataclasses.asdict(cfg)


def save_config(cfg: Config, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(to_dict(cfg), sort_keys=False))


def flatten(data: Any, prefix: str = "") -> dict[str, Any]:
    """Nested mappings → ``{"model.step1.lr": 2.5e-05, …}``; lists stay values."""
    if not isinstance(data, dict) or not data:
        return {prefix: data}
    out: dict[str, Any] = {}
    for k, v in data.items():
        out.update(flatten(v, _join(prefix, str(k))))
    return out


def config_diff(a: Config, b: Config) -> list[tuple[str, Any, Any]]:
    """Every dotted key whose resolved value differs between ``a`` and ``b``: (key, a's, b's); absent: None."""
    fa, fb = flatten(to_dict(a)), flatten(to_dict(b))
    return [(k, fa.get(k), fb.get(k)) for k in sorted(set(fa) | set(fb)) if fa.get(k) != fb.get(k)]
