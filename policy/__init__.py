"""Policies on top of a learned world model (DAFT-RL, Steps 3-4; D.2.4).

- ``config``: ``PPOSettings`` and ``CEMSettings``, torch-free, so configs are read and checked without torch.
- ``networks``: ``SetActorCritic``, one Gaussian actor-critic for any number of objects (a shared
  per-object encoder and a set readout; each object's row holds its attributes, class and θ), and
  ``Observation``, a state with each object's θ.
- ``imagination``: where PPO's experience comes from: ``ImaginedEnv`` steps a world model from real
  D_multi start states (``StartPool``), ``RealEnv`` steps real envs (Table A9's "no imagination").
- ``ppo``: the PPO learner (GAE, clipped surrogate, value loss, entropy bonus) over either source.
- ``mpc``: CEM model-predictive control through any world model, batched over episodes.
- ``shaping``: the reach shaping both learners can add (not in the paper; ``policy.reach``).
- ``deploy``: Step 4, adaptation (θ̂ read off a few real trajectories of a new env) and success
  rates over real episodes.

The pipeline stage that trains one policy per method and seed is ``pipelines/policy.py``.
"""
