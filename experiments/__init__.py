"""Exploratory diagnostics of DAFT-RL: each asks one question of the envs, a run's world models or its
policies, and prints tables. None is part of the pipeline, and none writes to a run directory. Run
them from the repository root as modules::

    python -m experiments.NAME [--help]

``oracle_mpc``
    What is a planner's ceiling? CEM-MPC with the policy stage's settings, or the object-indexed
    options of ``METHOD@options``, every candidate played out in the true simulator (from a snapshot):
    what it cannot solve, no world model would let it. ``python -m experiments.oracle_mpc
    [--controller cem|options] [--envs ID ...] [--episodes 4] [--horizon 10] [--samples 200] [--reach W]``

``ppo_probe``
    What does PPO in imagination do in the real env as it trains? Every ``--every`` iterations: the
    gripper's distance to the objects, how often it touches and moves them, goal errors, real success,
    and success closed loop in the model's imagination (high there and low in the env: a model the
    policy exploits). ``python -m experiments.ppo_probe --run-dir DIR [--method daft] [--iterations 100]
    [--every 10] [--episodes 10] [--set KEY=VALUE ...]``

``imagined_expert``
    Can the task be solved inside a learned world model at all? The scripted expert plays each start
    in the real env and closed loop on the model's own predicted states.
    ``python -m experiments.imagined_expert --run-dir DIR [--method daft] [--episodes 10]``

``lever_map``
    Where does a world model believe a push turns a lever, and does it know a post stops the gripper?
    One-step predictions against pybullet over a grid of gripper placements: false and missed turns,
    pushes the model carries through a post. ``python -m experiments.lever_map --run-dir DIR [--method daft]``

``latents``
    How much can θ be learned from a trajectory? How far each latent (mass, friction) moves replayed
    episodes, and with ``--run-dir`` the θ R² of DAFT's θ-encoder architecture trained *supervised* on
    the true latents: an upper bound on the model stage's θ R².
    ``python -m experiments.latents [--episodes 20] [--run-dir DIR --steps 600 --set KEY=VALUE ...]``

``identifiability``
    Does the env carry θ where Step 4 reads it? DAFT's θ-encoder architecture trained *supervised* on
    the true θ of many new envs' adaptation contexts (the adapt stage's episodes), scored by R² on
    held-out training-latent and unseen-latent envs: the ceiling of θ learned without labels.
    ``python -m experiments.identifiability [--envs 200] [--steps 2000] [--version 3] [--set KEY=VALUE ...]``

``interactions``
    Can DAFT's dynamic interaction graph find interactions whose answer is known? Balls joined by
    springs at random (NRI's system), DAFT trained end to end; posterior edges on held-out episodes
    against the springs (accuracy, AUC), for pair and summed messages, with and without the
    predictors' history dropout. ``python -m experiments.interactions [--steps 2000] [--balls 3]``

``sparse_outcomes``
    Why does a policy learned in imagination fail a sparse task (Spriteworld)? How its real episodes
    end, the agent's one-step error, and the reward and termination head's calls on the world
    model's predictions against the env's. ``python -m experiments.sparse_outcomes --run-dir RUN/TASK
    --task TASK --config configs/spriteworld.yaml [--method daft] [--policy METHOD] [--episodes 20]``

Speed and memory benchmarks, and the reference tables quoted beside them, are in ``bench/``.
"""
