# Push & Switch (Appendix D.2.2): DAFT-RL and three baseline world models, PPO in imagination, Tables A3 and A8.
# `defaults` holds the appendix's settings (D.2.3, D.2.4) plus this project's departures, each listed with
# its reason and measured effect in docs/deviations.md. Profiles overlay `defaults` and stack left to right
# (`--profile paper,tiny`); `daft-rl config --config configs/push_switch.yaml --profile cpu --diff paper`
# shows what a profile changes. Any field can be overridden: --set collect.datasets.single.episodes=40
defaults:
  benchmark: push_switch
  seed: 0
  collect:
    datasets:
      # D_single (C.1.1): 400 single-object trajectories of 100 steps, boxes and switches
      single: {env: daft/PushSwitch-Single-v3, episodes: 400, seed: 0, policy: sweep, env_kwargs: {terminate_on_success: false}}
      # D_multi: 500 trajectories of 50 steps from the two training tasks, 2-Push and 2-Switch
      multi_push: {env: daft/PushSwitch-2P-v3, episodes: 250, max_steps: 50, seed: 100000, policy: sweep,
                   env_kwargs: {terminate_on_success: false}}
      multi_switch: {env: daft/PushSwitch-2S-v3, episodes: 250, max_steps: 50, seed: 200000, policy: sweep,
                     env_kwargs: {terminate_on_success: false}}
  model:
    single: single  # the dataset of Step 1
    multi: [multi_push, multi_switch]  # the datasets of Step 2, the baselines and the end-to-end variant
    # Step 1 (A3): class template graphs and predictors on D_single
    step1: {steps: 20000, lr: 2.5e-5, graph_lr: 1.0e-3, batch_size: 80, window: 10, gamma_sparse: 0.015, sparse_warmup: 0.3}
    # Step 2.1 (A4): action binding on D_multi
    step2_1: {steps: 10000, lr: 2.5e-5, batch_size: 100, window: 10}
    # Step 2.2 (A8): interaction patterns, the dynamic interaction graph and θ on D_multi
    step2_2: {steps: 10000, lr: 2.5e-5, graph_lr: 1.0e-3, batch_size: 100, window: 10, gamma_kl: 0.9, gamma_sparse: 0.2, gamma_uniform: 1.0, gamma_edge: 0.1, sparse_warmup: 0.3}
    # Table A8: every part at once on D_multi
    e2e: {steps: 20000, lr: 2.5e-5, graph_lr: 1.0e-3, batch_size: 100, window: 10, gamma_kl: 0.9, gamma_sparse: 0.015, gamma_uniform: 1.0, gamma_edge: 0.1, sparse_warmup: 0.3}
    # GNN, self-attention and deep sets on D_multi
    baseline: {steps: 20000, lr: 2.5e-5, batch_size: 100, window: 10}
    daft: {action_reach: true, relative_scale: 0.02}
  # METHOD@options: object-indexed options planned through each world model, and through the true simulator
  # (the ceiling), at evaluation time (policy/options.py). D.2.4: PPO on trajectories imagined by each world
  # model from real D_multi states; one policy per method and seed
  policy:
    methods: [daft@options, gnn@options, self_attention@options, deep_sets@options, simulator@options,
              daft, gnn, self_attention, deep_sets, random, daft@her, gnn@her, self_attention@her, deep_sets@her,
              model_free@her]
    seeds: [0, 1, 2]
    iterations: 300
    envs: 256
    horizon: 20
    ppo: {lr: 0.005, entropy: 0.05, hidden: [256, 128], relative: 0.1, minibatch: 256}
    reach: 2.0  # weight of the reach shaping (policy/shaping.py), the same for every method
    # METHOD@her: the goal-conditioned learner (policy/her.py; TD3 + HER over entity networks), the same
    # for every world model, on imagined branches from the datasets' states and on their real steps;
    # model_free@her: the same learner on the real simulator (docs/deviations.md)
    her: {iterations: 300, envs: 256, horizon: 10, updates: 50, data: 0.5, bc: 1.0}
  # Step 4 and the evaluation: every split of Table A3 (training latents) and Table A8
  evaluate:
    episodes: 20
    adapt_episodes: 2
    adapt_steps: 40
    adapt_policy: probe  # every object pushed once with one θ-blind command, then left to coast

profiles:
  # tiny: seconds, for the tests (stacks on any other profile: --profile paper,tiny)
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
      # the goal-conditioned learner through one world model and on the real simulator: both of its sources
      methods: [daft@options, daft, gnn, self_attention, deep_sets, daft@her, model_free@her]
      ppo: {hidden: [16, 16], embed: 16, minibatch: 16, epochs: 2}
      her: {iterations: 2, envs: 8, horizon: 4, updates: 2, batch: 16, buffer: 50, hidden: [16], embed: 16, heads: 2, real_envs: 2}
    evaluate: {episodes: 1, adapt_episodes: 1, adapt_steps: 6}
  # cpu: the whole pipeline on a 2-core CPU in about 18 minutes: larger learning rates, fewer steps, one seed
  cpu:
    workers: 2
    model:
      step1: {steps: 1500, lr: 1.0e-3, graph_lr: 1.0e-2, gamma_sparse: 0.003}
      step2_1: {steps: 300, lr: 1.0e-3}
      step2_2: {steps: 150, lr: 1.0e-3, graph_lr: 1.0e-2, window: 20, gamma_kl: 0.1, gamma_sparse: 0.003, gamma_edge: 0.1}
      e2e: {steps: 600, lr: 1.0e-3, graph_lr: 1.0e-2, gamma_kl: 0.1, gamma_sparse: 0.003, gamma_edge: 0.1}
      baseline: {steps: 500, lr: 1.0e-3}
    policy:
      # the goal-conditioned learner through DAFT and on the real simulator only, to leave time for the
      # options rows (docs/experiments.md, 2026-12-25)
      methods: [daft@options, gnn@options, self_attention@options, deep_sets@options, simulator@options,
                daft, gnn, self_attention, deep_sets, random, daft@her, model_free@her]
      seeds: [0]
      iterations: 150
      ppo: {lr: 1.0e-3, entropy: 0.0}
      her: {iterations: 20}
    evaluate: {episodes: 10}
  # cpu-long: twice the cpu profile's world-model budget and the paper's three policy seeds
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
      her: {iterations: 100}
    evaluate: {episodes: 20}
  # paper: the appendix's settings wherever it gives them — every departure of `defaults` that the appendix
  # decides reverted (docs/deviations.md); where it is silent (windows, minibatch, γ) the defaults stay
  paper:
    collect:
      datasets:
        # D.2.3: "the actions are generated using a random policy"
        single: {policy: random}
        multi_push: {policy: random}
        multi_switch: {policy: random}
    model:
      # A3 and A8 as printed: one learning rate, no warm-up, no terms beyond prediction, KL and sparsity
      step1: {graph_lr: null, sparse_warmup: 0.0}
      step2_2: {graph_lr: null, gamma_uniform: 0.0, gamma_edge: 0.0, sparse_warmup: 0.0}
      e2e: {graph_lr: null, gamma_uniform: 0.0, gamma_edge: 0.0, sparse_warmup: 0.0}
      # the action input is the action and the agent's state; Step 2.1 has no messages between objects
      relative_action: false
      daft: {action_reach: false, relative_scale: 0.0, binding_interactions: false, messages: sum, history_dropout: 0.0}
    policy:
      # PPO alone (D.2.4), on the task's reward alone, the objects' own attributes as input
      methods: [daft, gnn, self_attention, deep_sets]
      ppo: {relative: 0.0}
      reach: 0.0
