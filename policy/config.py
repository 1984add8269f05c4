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
