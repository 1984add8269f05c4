"""Settings of the policy learners, torch-free so configs can be read and checked without torch."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class PPOSettings:
    """PPO hyperparameters (D.2.4: lr 0.005, entropy 0.05, MLP 256-128 for Push & Switch)."""

    lr: float = 0.005
    """Adam learning rate of actor and critic"""
    entropy: float = 0.05
    """weight of the entropy bonus"""
    hidden: list[int] = field(default_factory=lambda: [256, 128])
    """actor and critic MLP widths"""
    embed: int = 64
    """width of the per-object encoder"""
    gamma: float = 0.97
    """discount of the returns (and of the advantages' bootstrap)"""
    gae_lambda: float = 0.95
    """λ of GAE: 0 one-step TD, 1 Monte Carlo returns"""
    clip: float = 0.2
    """ε of the clipped surrogate: how far one update may move the probability ratio"""
    epochs: int = 4
    """passes over one iteration's experience"""
    minibatch: int = 512
    """transitions per gradient step"""
    value_coef: float = 0.5
    """weight of the value loss beside the policy loss"""
    max_grad_norm: float = 0.5
    """gradients are clipped to this global norm"""
    init_log_std: float = -0.5
    """log std of the Gaussian policy at the start (learned, clamped to [-3, 0])"""
    separate_critic: bool = True
    """the critic reads the objects through a set readout of its own (false: one readout shared with the
    actor, which the value loss's gradients then dominate)"""
    relative: float = 0.0
    """each object's position relative to the agent's as an extra input, divided by this length (env
    units; not in the paper; 0: off)"""


@dataclass
class CEMSettings:
    """CEM-MPC settings (OP3-style: 5 iterations, 200 samples, top 10 %)."""

    horizon: int = 10
    """planned steps per search"""
    iterations: int = 5
    """refits of the sampling distribution per search"""
    samples: int = 200
    """candidate action sequences per iteration"""
    elite_fraction: float = 0.1
    """share of the best candidates the distribution is refitted to"""
    init_std: float = 0.6
    """std of the first iteration's samples (actions lie in [-1, 1])"""
    min_std: float = 0.05
    """floor of the refitted std, so a search never collapses onto one sequence"""
    pick_scale: float = 0.0
    """> 0: plan ``horizon`` pick-and-places, each picking one of the objects, at its position divided by
    this (env units per action unit; Stacking: 0.2; policy/mpc.py: cem_pick_place); 0: free CEM"""
    memory: int = 9
    """real steps the model's recurrent state is warmed up on before each search (teacher-forced, as
    in training windows); 0 starts every imagined rollout from a blank state"""


@dataclass
class HERSettings:
    """The goal-conditioned learner's settings (policy/her.py): TD3 + HER over entity networks.

    The TD3 values are Fujimoto et al.'s (noise 0.2, clip 0.5, delay 2); γ, τ, the relabelled share,
    the random-action share and the action penalty are HER's on the Fetch tasks (0.98, 0.05, 0.8,
    0.3, 1.0).
    """

    iterations: int = 100
    """collect-and-update rounds (each: ``envs`` segments of ``horizon`` steps, then ``updates`` steps)"""
    envs: int = 512
    """imagined branches per iteration, each from a new real start"""
    horizon: int = 10
    """steps of one imagined branch (of one segment of a real episode)"""
    updates: int = 100
    """gradient steps per iteration"""
    batch: int = 256
    """transitions per gradient step"""
    buffer: int = 20000
    """segments the replay keeps (the oldest go first)"""
    lr: float = 1.0e-3
    """Adam learning rate of actor and critics"""
    gamma: float = 0.98
    tau: float = 0.05
    """Polyak step of the target networks"""
    relabel: float = 0.8
    """share of sampled transitions whose goals are replaced by later achieved ones"""
    data: float = 0.0
    """share of every batch drawn from real trajectories (the world models' datasets: ``policy.starts``)"""
    factored: bool = True
    """one value per object for its own reward (the task's is their sum, A1) rather than one of the set"""
    bc: float = 0.0
    """weight of Q-filtered behaviour cloning on those trajectories' relabelled steps (Nair et al. 2018)"""
    noise: float = 0.2
    """std of the exploration noise (actions in [-1, 1])"""
    random_eps: float = 0.3
    """share of exploring actions drawn uniformly"""
    target_noise: float = 0.2
    noise_clip: float = 0.5
    policy_delay: int = 2
    """critic steps per actor step"""
    action_l2: float = 1.0
    """weight of the actor's action penalty"""
    hidden: list[int] = field(default_factory=lambda: [256, 256])
    """MLP widths of the actor's and critics' heads"""
    embed: int = 64
    """token width of the entity encoders"""
    heads: int = 4
    """attention heads"""
    scale: float = 0.1
    """env units of the relative positions and goal offsets in each object's row"""
    real_envs: int = 16
    """real envs stepped in turn when the learner runs on the real simulator (``model_free@her``)"""
