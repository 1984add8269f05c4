# Spriteworld (the OCRL benchmark, Appendix D.2.1–D.2.4), its four tasks on three splits, Tables A4–A7:
#   daft-rl run --config configs/spriteworld.yaml --obs symbolic --profile cpu   (the world models on object batches)
#   daft-rl pretrain --config configs/spriteworld.yaml --profile cpu --encoder sa|air   (the encoders, on frames)
# Each task is a sub-run in RUN_DIR/TASK/ with `{task}` in the env ids below replaced by its name.
# `defaults` holds D.2.3's data and settings; profiles overlay it and stack; departures are listed in
# docs/deviations.md. Any field can be overridden: --set pretrain.steps=2000
defaults:
  benchmark: spriteworld
  seed: 0
  tasks: [ObjectGoal, ObjectInteraction, ObjectComparison, PropertyComparison]
  task_settings:
    # a random agent touches the lone sprite in 1.3 % of steps, too few for Step 1 to keep the action's and
    # the shape's edges to a push (5 of 36 edges wrong); the scripted pusher, with 5 % random moves, pushes it
    ObjectInteraction:
      collect:
        datasets:
          single: {policy: noisy}
          # pushes have no decoy walk: the scripted pusher's short episodes, more scenes for the head
          events: {policy: noisy}
  collect:
    datasets:
      # D_single (D.2.3): 300 single-sprite trajectories × 50 steps, random moves, for Step 1
      single: {env: "daft/Spriteworld-{task}-Single-v0", episodes: 300, max_steps: 50, policy: random, seed: 0,
               env_kwargs: {terminate_on_success: false, terminate_on_failure: false}}
      # the training split's multi-sprite data (3, 5, 7 sprites; green, red, yellow; circles, boxes): the
      # scripted expert (with 5 % random moves) and random moves, for the reward and termination head
      multi_expert: {env: "daft/Spriteworld-{task}-Train-v0", episodes: 150, max_steps: 50, policy: noisy,
                     seed: 100000, env_kwargs: {terminate_on_success: false, terminate_on_failure: false}}
      multi_random: {env: "daft/Spriteworld-{task}-Train-v0", episodes: 150, max_steps: 50, policy: random,
                     seed: 200000, env_kwargs: {terminate_on_success: false, terminate_on_failure: false}}
      # for the reward and termination head: short episodes in many scenes, the agent walking to sprites drawn
      # at random (the answer among them) until the first touch ends it; with the 300 scenes of D_multi alone
      # the head learned the scenes (docs/experiments.md, 2026-12-25)
      events: {env: "daft/Spriteworld-{task}-Train-v0", episodes: 4000, max_steps: 20, policy: decoy, seed: 400000}
      # where imagined episodes start: the training split's first states
      starts: {env: "daft/Spriteworld-{task}-Train-v0", episodes: 1000, max_steps: 2, policy: random, seed: 300000,
               env_kwargs: {terminate_on_success: false, terminate_on_failure: false}}
      # D.2.3: 200 trajectories × 50 steps of the training split (green/red/yellow circles and boxes, 3/5/7 sprites)
      frames: {env: daft/Spriteworld-ObjectGoal-Train-v0, episodes: 200, max_steps: 50, policy: random,
               obs_mode: pixels, image_size: 64, seed: 0,
               env_kwargs: {terminate_on_success: false, terminate_on_failure: false}}
      # held-out metrics on unseen colours and shapes (blue, triangles)
      test_frames: {env: daft/Spriteworld-ObjectGoal-UnseenColourShape-v0, episodes: 20, max_steps: 50,
                    policy: random, obs_mode: pixels, image_size: 64, seed: 500000,
                    env_kwargs: {terminate_on_success: false, terminate_on_failure: false}}
  pretrain:
    frames: [frames]
    test: test_frames
    # Locatello et al. 2020: Adam 4e-4, 10k warm-up steps, ×0.5 every 100k steps, batch 64, 500k steps
    steps: 500000
    batch_size: 64
    lr: 4.0e-4
    warmup_steps: 10000
    decay_rate: 0.5
    decay_steps: 100000
    # Slot Attention (Locatello et al. 2020); K = 10: up to 7 sprites + the agent + background
    sa: {resolution: 64, slots: 10, slot_dim: 64, iterations: 3, mlp_hidden: 128,
         encoder_channels: 64, encoder_layers: 4, encoder_kernel: 5,
         decoder: cnn, decoder_channels: 64, decoder_kernel: 5, decoder_layers: 1, broadcast: 8}
    # AIR (Eslami et al. 2016): N = 9 steps (7 sprites + the agent + one to stop), LSTM 256, Adam 1e-4
    air: {resolution: 64, max_objects: 9, z_what: 32, glimpse: 16, lstm_hidden: 256, encoder_channels: 32,
          mlp_hidden: 256, pres_prior: 0.01, pres_prior_start: 0.5, prior_anneal_steps: 10000,
          scale_prior: 0.2, scale_prior_std: 0.5, scale_min: 0.1, scale_max: 0.4, likelihood_std: 0.15,
          temperature: 0.5, steps: 200000, batch_size: 64, lr: 1.0e-4, warmup_steps: 1000}
    attribute_groups: {}
    presence_threshold: 0.002
    eval_episodes: 8
  model:
    single: single
    multi: [multi_expert, multi_random]
    # D.2.3: Step 1 (sparsity 0.3, batch 64, lr 0.002) on every transition but those that reach the goal, and
    # no Step 2.2 (no object-object interaction); Step 2.1 binds the action among many sprites (D_multi, the
    # same settings), which D_single's lone sprite cannot teach; the same data and exclusion for the baselines
    daft_steps: ["1", "2.1"]
    step1: {steps: 20000, lr: 0.002, batch_size: 64, window: 10, gamma_sparse: 0.3, skip_success: true}
    step2_1: {steps: 10000, lr: 0.002, batch_size: 64, window: 10, skip_success: true}
    baseline: {steps: 20000, lr: 0.002, batch_size: 64, window: 10, skip_success: true}
    # the learned reward and termination imagination reads (worldmodel/outcome.py), one per task
    outcome: {steps: 4000, lr: 1.0e-3, batch_size: 256, hidden: 128, data: [multi_expert, multi_random, events]}
  # D.2.4: PPO (lr 0.003, entropy 0.05, MLP 256-128) on episodes imagined from the training split's first
  # states; a categorical policy over the four moves. model_free: the same PPO on real env steps; random: the floor
  policy:
    methods: [daft@options, daft-unfactored_template@options, gnn@options, self_attention@options, deep_sets@options,
              simulator@options, daft, daft-unfactored_template, gnn, self_attention, deep_sets, model_free, random]
    seeds: [0, 1, 2]
    iterations: 200
    envs: 256
    horizon: 40
    start_stride: 1
    starts: [starts]
    real_envs: ["daft/Spriteworld-{task}-Train-v0"]
    curve_episodes: 10
    # relative: each sprite's offset from the agent per 0.05 (one move)
    ppo: {lr: 0.003, entropy: 0.05, hidden: [256, 128], relative: 0.05, gamma: 0.97}
    model_free: {iterations: 200, envs: 16, horizon: 64}
  # pixels (`daft-rl run --obs pixels`): each task's datasets collected as frames at the encoder's resolution and
  # encoded by SA and by AIR into object tracks (perception/tracks.py): appearance (8 principal components of
  # the encoder's object vector), position (a read-out fitted on the pretraining frames' true positions), velocity
  encode: {encoders: [sa, air], appearance: 8, merge_radius: 0.04, hold: 50}
  # every task on its three splits: training, unseen counts (2, 4, 6, 8; the comparisons 4, 6, 8) and
  # unseen colours and shapes (blue, triangles)
  evaluate:
    splits: ["daft/Spriteworld-{task}-Train-v0", "daft/Spriteworld-{task}-UnseenCount-v0",
             "daft/Spriteworld-{task}-UnseenColourShape-v0"]
    episodes: 50

profiles:
  # tiny: seconds, for the tests
  tiny:
    collect:
      datasets:
        frames: {episodes: 2, max_steps: 6, image_size: 16}
        test_frames: {episodes: 1, max_steps: 4, image_size: 16}
        single: {episodes: 3, max_steps: 8}
        multi_expert: {episodes: 3, max_steps: 8}
        multi_random: {episodes: 3, max_steps: 8}
        starts: {episodes: 4}
        events: {episodes: 4, max_steps: 6}
    pretrain:
      steps: 3
      batch_size: 4
      warmup_steps: 2
      # the cpu profile's SA, small
      sa: {resolution: 16, slots: 4, slot_dim: 16, mlp_hidden: 16, encoder_channels: 8, encoder_layers: 2,
           encoder_kernel: 3, encoder_stride: 2, decoder: attention, locality: 0.1, colour_augment: true,
           mask_posterior_std: 0.05}
      attribute_groups: {a: 8, b: 8}
      air: {resolution: 16, max_objects: 3, z_what: 4, glimpse: 4, lstm_hidden: 16, encoder_channels: 8,
            mlp_hidden: 16, prior_anneal_steps: 2, steps: 40, batch_size: 4, warmup_steps: 2}
      eval_episodes: 1
    encode: {appearance: 4}
    model:
      step1: {steps: 4, batch_size: 8, window: 6}
      step2_1: {steps: 3, batch_size: 8, window: 6}
      baseline: {steps: 3, batch_size: 8, window: 6}
      baseline_hidden: 32
      eval_batches: 2
      daft: {mlp: 16, gru: 16, binding_hidden: 16, latent_hidden: 16, interaction_hidden: 16}
      outcome: {steps: 3, batch_size: 16, hidden: 16}
    policy:
      methods: [daft@options, daft-unfactored_template@options, simulator@options, daft, daft-unfactored_template,
                model_free, random]
      seeds: [0]
      iterations: 2
      envs: 8
      horizon: 4
      checkpoint_every: 1
      ppo: {hidden: [16, 16], embed: 16, minibatch: 16, epochs: 2}
      model_free: {iterations: 2, envs: 2, horizon: 4}
    evaluate: {episodes: 1}
  # cpu: a 2-core CPU. The world models and policies: shorter training, one policy seed; the encoders (pretrain):
  # SA with attention-map masks, a locality prior and colour augmentation, ~20 minutes
  cpu:
    workers: 2
    model:
      step1: {steps: 1500}
      step2_1: {steps: 300}
      baseline: {steps: 800}
      outcome: {steps: 1500}
    policy:
      seeds: [0]
      iterations: 60
      envs: 128
      model_free: {iterations: 60, envs: 16, horizon: 64}
    # pixels: DAFT and its ablation (A7) and model-free PPO on SA's tracks; DAFT and the baselines on AIR's (C.1.2)
    encode:
      methods: {sa: [daft, daft-unfactored_template, model_free, random], air: [daft, gnn, self_attention, deep_sets, random]}
    collect:
      datasets:
        frames: {episodes: 100, max_steps: 50, image_size: 64}
        test_frames: {episodes: 6, max_steps: 50, image_size: 64}
        # AIR's frames: the same episodes rendered at 32×32
        air_frames: {env: daft/Spriteworld-ObjectGoal-Train-v0, episodes: 60, max_steps: 50, policy: random,
                     obs_mode: pixels, image_size: 32, seed: 0,
                     env_kwargs: {terminate_on_success: false, terminate_on_failure: false}}
        air_test_frames: {env: daft/Spriteworld-ObjectGoal-UnseenColourShape-v0, episodes: 6, max_steps: 50,
                          policy: random, obs_mode: pixels, image_size: 32, seed: 500000,
                          env_kwargs: {terminate_on_success: false, terminate_on_failure: false}}
    pretrain:
      steps: 8000
      batch_size: 16
      lr: 4.0e-4
      warmup_steps: 500
      decay_steps: 10000
      sa: {resolution: 64, slots: 10, slot_dim: 64, mlp_hidden: 128, encoder_channels: 32, encoder_layers: 3,
           encoder_kernel: 3, encoder_stride: 2, decoder: attention, locality: 0.04, colour_augment: true,
           mask_posterior_std: 0.05}
      eval_episodes: 6
      trainer: {threads: 1}
      # AIR on its own 32×32 frames, one thread, ~30 minutes
      air: {resolution: 32, max_objects: 9, z_what: 16, glimpse: 8, lstm_hidden: 256, encoder_channels: 16,
            mlp_hidden: 256, prior_anneal_steps: 2000, steps: 8000, batch_size: 32, lr: 4.0e-4,
            warmup_steps: 500, decay_steps: 8000, trainer: {threads: 1},
            frames: [air_frames], test: air_test_frames}
  # paper: the defaults are D.2.3's data and settings and the encoders' published ones but AIR's σ (the appendix
  # gives no further perception hyperparameters: "the same pre-trained procedures" as OCRL); this reverts
  # Step 2.1 (D.2.3: no Step 2) and the policy's offsets (D.2.4: an MLP over the objects' states)
  paper:
    model: {daft_steps: ["1"]}
    policy:
      ppo: {relative: 0.0}
