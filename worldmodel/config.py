"""Sizes and switches of the DAFT world model, kept free of torch so configs load fast."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class DAFTConfig:
    """Sizes and switches of the DAFT world model."""

    mlp: int = 64
    """width of the MLPs before and after each predictor's GRU (D.2.3)"""
    gru: int = 128
    """hidden size of each predictor's GRU (D.2.3)"""
    binding_hidden: int = 128
    """hidden width of the key, query and value networks (D.2.3)"""
    latent_hidden: int = 64
    """width of the amortised θ encoder"""
    latent_pool: str = "mean"
    """how the θ encoder pools its per-step features: "mean" over the context's steps, or "attention"
    (learned weights, so the few steps in which a push reveals θ are not averaged away)"""
    interaction_hidden: int = 64
    """width of the dNRI encoder"""
    history_dropout: float = 0.5
    """Step 2.2 and e2e, in training: each object's predictor history (its GRU state) is cleared with this
    probability at every step, so what θ or a neighbour does cannot be read off the object's own past
    instead (0: the paper's predictors; then the edges are priced off and θ goes unused)"""
    messages: str = "pair"
    """what an interaction edge j → i carries: "pair", a learned function of both objects (and where
    j is from i), added to i's prediction, as NRI's decoder; or "sum", A5 as printed, o_j itself
    summed into i's predictor input, which cannot express an effect that depends on the pair"""
    tau: float = 1.0
    """temperature of the graphs' Gumbel-sigmoid samples"""
    edge_tau: float = 0.5
    """temperature of the dynamic interaction graph's Gumbel-softmax (Step 2.2)"""
    binding_interactions: bool = True
    """Step 2.1 lets every pair of objects interact (all interaction pattern edges on), so an object
    hit by another is not explained by binding the action to it; the paper's Step 2.1 has no messages"""
    latents: bool = True
    """ablation I off: no latent parameters θ"""
    factored_template: bool = True
    """ablation II off: every class template edge on"""
    dynamic_interactions: bool = True
    """ablation III off: every pair of objects interacts at every step"""
    factored_interactions: bool = True
    """ablation IV off: every interaction pattern edge on"""
    single_class: bool = False
    """ablation V on: one class (one set of predictors and graphs) for all objects"""
    action_binding: bool = True
    """ablation VI off: the action reaches every object"""
    hard_binding: bool = False
    """ablation VII on: one-hot (straight-through) attention instead of soft"""
    relative_action: bool = False
    """the action input of object i also carries the agent's position relative to i (set by the model
    stage's ``model.relative_action``, the same for every world model; off in checkpoints from before)"""
    relative_scale: float = 0.0
    """with ``relative_action``, the length (env units) the agent's position relative to each object is
    measured in (not in the paper); 0: the agent's position spread (17 cm on Push & Switch, which left
    the side of a lever arm the gripper is on a few hundredths of a unit), as before"""
    action_reach: bool = False
    """the action reaches an object only within a learned distance of the agent (one radius per class,
    learned with the class template graphs); off in checkpoints from before"""
    reach_price: float = 0.05
    """weight of the mean share of objects within reach (with ``action_reach``; worldmodel/losses.py: reach_price)"""
