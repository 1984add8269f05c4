"""Settings of the policy learners, torch-free so configs can be read and checked without torch."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class PPOSettings:
    """PPO hyperparameters (D.2.4: lr 0.005, entropy 0.05, MLP 256-128 for Push & Switch)."""

    lr: float = 0.005
    entropy: float = 0.05
    hidden: list[int] = field(default_factory=lambda: [256, 128])
    """actor and critic MLP widths"""
    embed: int = 64
    """width of the per-object encoder"""
    gamma: float = 0.97
    gae_lambda: float = 0.95
    clip: float = 0.2
    epochs: int = 4
    minibatch: int = 512
    value_coef: float = 0.5
    max_grad_norm: float = 0.5
    init_log_std: float = -0.5
    separate_critic: bool = True
    """the critic reads the objects through a set readout of its own (false: one readout shared with the
    actor, which the value loss's gradients then dominate)"""
    relative: float = 0.0
    """each object's position relative to the agent's as an extra input, divided by this length (env
    units; not in the paper; 0: off)"""
    goal_offset: float = 0.0
    """each object's goal offset (goal − position for a box, goal angle − angle for a switch) as an
    extra input, divided by this scale (env units; not in the paper; 0: off)"""
    value_norm: bool = False
    """the critic predicts returns standardised by their running mean and std, so its loss and the
    policy's are of one scale whatever the reward's (not in the paper)"""
    actor_init: float = 1.0
    """scale of the actor's last layer at initialisation: 0.01 starts every action mean near 0, so
    early exploration does not depend on the input (not in the paper; 1: torch's default)"""


@dataclass
class CEMSettings:
    """CEM-MPC settings (OP3-style: 5 iterations, 200 samples, top 10 %)."""

    horizon: int = 10
    iterations: int = 5
    samples: int = 200
    elite_fraction: float = 0.1
    init_std: float = 0.6
    min_std: float = 0.05
    memory: int = 9
    """real steps the model's recurrent state is warmed up on before each search (teacher-forced, as
    in training windows); 0 starts every imagined rollout from a blank state"""
    disagreement: float = 0.0
    """with an ensemble of world models: a candidate scores the members' mean return minus this
    times their spread (std), so plans that only some members believe in lose"""
