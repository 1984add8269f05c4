# Push & Switch (Appendix D.2.2). Profiles overlay `defaults`:
#   tiny  -- seconds, for the tests
#   cpu   -- the whole pipeline on this project's 2-core CPU machine (≤ 15 minutes)
#   cpu-long -- a longer CPU budget
#   paper -- the appendix's data sizes (D.2.3) and, in later stages, its hyperparameters
# Any field can be overridden on the command line: --set collect.datasets.single.episodes=40
defaults:
  benchmark: push_switch
  seed: 0
  collect:
    datasets:
      # D_single (C.1.1, D.2.3): 400 single-object trajectories of 100 steps, boxes and switches
      # (episodes run their full length: success does not end them)
      single: {env: daft/PushSwitch-Single-v2, episodes: 400, seed: 0, policy: sweep, env_kwargs: {terminate_on_success: false}}
      # D_multi: 500 trajectories of 50 steps, from the two training tasks 2-Push and 2-Switch
      multi_push: {env: daft/PushSwitch-2P-v2, episodes: 250, max_steps: 50, seed: 100000, policy: sweep,
                   env_kwargs: {terminate_on_success: false}}
      multi_switch: {env: daft/PushSwitch-2S-v2, episodes: 250, max_steps: 50, seed: 200000, policy: sweep,
                     env_kwargs: {terminate_on_success: false}}
  model:
    single: single
    multi: [multi_push, multi_switch]
    # D.2.3: batch 80 (Step 1) and 100 (Step 2), lr 2.5e-5 halved every 100 epochs, sparsity 0.015
    # (Step 1), KL 0.9 and sparsity 0.2 (Step 2.2). The sparsity terms here are sums of edge
    # probabilities against a per-attribute mean loss, so their weights are on another scale.
    # gamma_edge (not in A8) prices the dynamic interaction graph's edges: without it the decoder
    # took every pair on at every step (edge accuracy 0.12 against contacts, cpu profile).
    step1: {steps: 20000, lr: 2.5e-5, graph_lr: 1.0e-3, batch_size: 80, window: 10, gamma_sparse: 0.015, sparse_warmup: 0.3}
    step2_1: {steps: 10000, lr: 2.5e-5, batch_size: 100, window: 10}
    step2_2: {steps: 10000, lr: 2.5e-5, graph_lr: 1.0e-3, batch_size: 100, window: 10, gamma_kl: 0.9, gamma_sparse: 0.2, gamma_uniform: 1.0, gamma_edge: 0.1, sparse_warmup: 0.3}
    # Step 2.3 (not in the paper): the predictors alone refined on the one-step and the open-loop terms
    # (model.<stage>.open_loop), θ, the interaction graph and binding as Step 2.2 left them; 0 steps: off
    step2_3: {steps: 0, lr: 2.5e-5, batch_size: 100, window: 20, open_loop: 1.0}
    e2e: {steps: 20000, lr: 2.5e-5, graph_lr: 1.0e-3, batch_size: 100, window: 10, gamma_kl: 0.9, gamma_sparse: 0.015, gamma_uniform: 1.0, gamma_edge: 0.1, sparse_warmup: 0.3}
    baseline: {steps: 20000, lr: 2.5e-5, batch_size: 100, window: 10}
    # action reach (not in the paper; worldmodel/daft.py): the action reaches an object only within a
    # learned radius of the agent, one per class. Without it CEM through DAFT planned lever turns
    # 5-25 cm from any switch and never solved 2-Switch (v0; README, Policies)
    # relative_scale (not in the paper; worldmodel/base.py): DAFT reads the agent's position relative to
    # each object per 2 cm, not per its 17 cm spread. Per the spread it predicted a lever to follow a
    # gripper moving away from its arm (bench/lever_map.py: 16 false turns of 52 cells, 3 per 2 cm)
    # and CEM through it solved 0.43 of the 2-Switch episodes (0.77 per 2 cm; 3 seeds × 10 episodes).
    # The baselines keep the spread (model.baseline_relative_scale: 0): per 2 cm their one-step errors
    # rose (GNN 0.74 -> 0.95, self-attention 0.58 -> 0.76; deep sets 1.04 -> 0.99)
    daft: {action_reach: true, relative_scale: 0.02}
  # Policies (D.2.4): PPO on trajectories imagined by each learned world model from real D_multi
  # states, lr 0.005, entropy 0.05, MLP 256-128; one policy per method and seed.
  policy:
    methods: [daft, gnn, self_attention, deep_sets]
    seeds: [0, 1, 2]
    iterations: 300
    envs: 256
    horizon: 20
    # relative (not in the paper; policy/networks.py): each object's position relative to the gripper,
    # per 0.1 m, joins its row; normalised per attribute, a few millimetres were too small a difference
    # to act on (bench/ppo_probe.py, README: Policies)
    # minibatch 256 (not in the paper, which gives none): 80 gradient steps per iteration; on 2-S alone
    # the imagined reward at iteration 100 / 200 rose from -1.42 / -1.14 (512) to -1.21 / -0.96
    # (bench/ppo_probe.py; 128: -1.33 / -1.09) at a fifth more time per iteration
    ppo: {lr: 0.005, entropy: 0.05, hidden: [256, 128], relative: 0.1, minibatch: 256}
    # reach shaping (not in the paper; policy/shaping.py), the same for every method. CEM sums its
    # potential form over the plan: with it CEM through the true simulator solves 2-Switch in 17 of 20
    # episodes (v1; v0: 10 of 10, and 5 of 10 without). PPO is paid it dense (policy.ppo_reach): with
    # the potential form its gripper moved away from the objects.
    reach: 2.0
  # Step 4 and the tables of D.3: every split of Table A3 (training latents) and Table A8
  evaluate:
    episodes: 20
    adapt_episodes: 2
    adapt_steps: 40
  # The appendix collects with a uniform random policy. Here a uniform random gripper touches an
  # object in ~1 % of steps, too rarely for action binding and interactions to be learned, so the
  # profiles build on the scripted expert. `noisy` (Step 4's contexts) is the expert with 5 % random
  # actions and noise, pushing one box into another object instead of to its goal in half the
  # episodes. The datasets use `decoy`: `noisy` pursuing goals it drew itself, not the recorded ones. With the recorded goals, Step 1 learned
  # goal → velocity (box) and goal angle → angle (switch), the expert's habit rather than physics;
  # `decoy` keeps the contacts and makes the goals exogenous, as a random policy would. (So the
  # logged actions are no demonstrations: `policy.bc_steps` needs `noisy` data.)
  # The datasets use `sweep`: `decoy` pushing levers where and as fast as it draws for itself (behind
  # the post, past the tip, at up to 5 cm a step) and swiping near them. The expert alone pushes slowly
  # at one point of the arm, and DAFT learned from its data predicted turns for pushes away from the
  # arm (bench/lever_map.py: 38 false turns of 52 cells for the main job's model, cpu profile).
  # `explore` (decoy with bursts of random steps) is there too; MPC through DAFT did no better with it.

profiles:
  tiny:
    collect:
      datasets:
        single: {episodes: 6, max_steps: 30}
        multi_push: {episodes: 3, max_steps: 30}
        multi_switch: {episodes: 3, max_steps: 30}
    model:
      step1: {steps: 4, batch_size: 8, window: 6}
      step2_1: {steps: 3, batch_size: 8, window: 6}
      step2_2: {steps: 3, batch_size: 8, window: 6}
      step2_3: {steps: 2, batch_size: 8, window: 6}
      e2e: {steps: 3, batch_size: 8, window: 6}
      baseline: {steps: 3, batch_size: 8, window: 6}
      baseline_hidden: 32
      eval_batches: 2
      daft: {mlp: 16, gru: 16, binding_hidden: 16, latent_hidden: 16, interaction_hidden: 16}
    policy:
      seeds: [0]
      iterations: 2
      envs: 8
      horizon: 4
      start_stride: 5
      checkpoint_every: 1
      curve_episodes: 1
      ppo: {hidden: [16, 16], embed: 16, minibatch: 16, epochs: 2}
    evaluate: {episodes: 1, adapt_episodes: 1, adapt_steps: 6}
  # cpu: the whole pipeline on this project's 2-core CPU machine in under 15 minutes. Two workers
  # train the baselines' models, then DAFT's steps beside the baselines' policies, then the rest.
  # At 200 PPO iterations (150 here) the main job took 14 min 46 s, and its DAFT policy solved 1 of
  # 10 2-S episodes (2 at 150). A larger learning rate
  # than the paper's 2.5e-5 (1e-3 for the networks, 1e-2 for the graph logits), so each step
  # converges in minutes; PPO at lr 1e-3 without the entropy bonus (at 0.05 the action noise grew
  # to the whole action range within 30 iterations of this short budget).
  cpu:
    workers: 2
    model:
      step1: {steps: 1500, lr: 1.0e-3, graph_lr: 1.0e-2, gamma_sparse: 0.003}
      step2_1: {steps: 300, lr: 1.0e-3}
      # 20-step windows: θ is read off the first half, which then holds a few pushes. The open-loop term
      # (model.<stage>.open_loop, not in the paper) stays off: at 1 in Step 2.2 and the baselines the
      # scripted expert solved 2-P in DAFT's imagination (0.9, against 0.0) but 2-S less (0.1 against
      # 0.4), and the main job took 15 min 7 s and solved nothing (README: The world model)
      step2_2: {steps: 150, lr: 1.0e-3, graph_lr: 1.0e-2, window: 20, gamma_kl: 0.1, gamma_sparse: 0.003, gamma_edge: 0.1}
      # Step 2.3 off: at 150 steps (147 s) the expert solved 2-P in DAFT's imagination (1.0, against 0.0)
      # but 2-S less (0.1 against 0.4), and PPO's 2-S success in the main job fell from 0.2 to 0
      # (README: The world model)
      step2_3: {steps: 0, lr: 1.0e-3}
      e2e: {steps: 600, lr: 1.0e-3, graph_lr: 1.0e-2, gamma_kl: 0.1, gamma_sparse: 0.003, gamma_edge: 0.1}
      baseline: {steps: 500, lr: 1.0e-3}
    policy:
      seeds: [0]
      iterations: 150
      ppo: {lr: 1.0e-3, entropy: 0.0}
    evaluate: {episodes: 10}
  # cpu-long: a longer world-model budget (the README's cpu-long column was measured on v0 with Step 1
  # at 1,200 steps, about 19 minutes for the model stage alone), and three policy seeds
  cpu-long:
    workers: 2
    model:
      step1: {steps: 3000, lr: 1.0e-3, graph_lr: 1.0e-2, gamma_sparse: 0.003}
      step2_1: {steps: 800, lr: 1.0e-3}
      step2_2: {steps: 500, lr: 1.0e-3, graph_lr: 1.0e-2, window: 20, gamma_kl: 0.1, gamma_sparse: 0.003, gamma_edge: 0.1}
      e2e: {steps: 1200, lr: 1.0e-3, graph_lr: 1.0e-2, gamma_kl: 0.1, gamma_sparse: 0.003, gamma_edge: 0.1}
      baseline: {steps: 500, lr: 1.0e-3}
    policy:
      seeds: [0, 1, 2]
      iterations: 300
      ppo: {lr: 1.0e-3, entropy: 0.0}
    evaluate: {episodes: 20}
  paper: {}
