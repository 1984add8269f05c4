# Stacking (OP3's block stacking, Appendix D.2.1–D.2.3, D.5–D.7): DAFT-RL and three baseline world models, each
# planned through by CEM-MPC one pick-and-place at a time, beside CEM through the true simulator (the ceiling):
#   daft-rl run --config configs/stacking.yaml --profile cpu
# `defaults` holds D.2.3's data and settings; profiles overlay it and stack; departures are listed in
# docs/deviations.md. Any field can be overridden: --set evaluate.episodes=20
defaults:
  benchmark: stacking
  seed: 0
  collect:
    datasets:
      # D.2.3: Step 1 on 200 single-block trajectories × 30 steps; each step moves the block somewhere (rearrange:
      # uniform random pick-and-places would grasp it in about 1 % of steps)
      single: {env: daft/Stacking-Single-v0, episodes: 200, max_steps: 30, seed: 0, policy: rearrange,
               env_kwargs: {terminate_on_success: false}}
      # D.2.3: Step 2 on 300 multi-block trajectories × 30 steps; half the places land on another block
      multi: {env: daft/Stacking-8B-v0, episodes: 300, max_steps: 30, seed: 100000, policy: rearrange,
              env_kwargs: {terminate_on_success: false}}
      # D.2.3: the encoders on 200 trajectories × 30 steps of 8-block scenes (rearranged, so stacks are in them)
      frames: {env: daft/Stacking-8B-v0, episodes: 200, max_steps: 30, seed: 200000, policy: rearrange,
               obs_mode: pixels, image_size: 64, env_kwargs: {terminate_on_success: false}}
      test_frames: {env: daft/Stacking-8B-UnseenMass-v0, episodes: 20, max_steps: 30, seed: 500000,
                    policy: rearrange, obs_mode: pixels, image_size: 64, env_kwargs: {terminate_on_success: false}}
  model:
    single: single
    multi: [multi]
    # D.2.3: Step 1 sparsity 0.05; Step 2.2 KL 0.2 and sparsity 0.1; lr 2.5e-5 (halved every 100 epochs)
    step1: {steps: 20000, lr: 2.5e-5, graph_lr: 1.0e-3, batch_size: 64, window: 10, gamma_sparse: 0.05, sparse_warmup: 0.3}
    step2_1: {steps: 10000, lr: 2.5e-5, batch_size: 100, window: 10}
    step2_2: {steps: 10000, lr: 2.5e-5, graph_lr: 1.0e-3, batch_size: 100, window: 10, gamma_kl: 0.2, gamma_sparse: 0.1,
              gamma_uniform: 1.0, gamma_edge: 0.1, sparse_warmup: 0.3}
    baseline: {steps: 20000, lr: 2.5e-5, batch_size: 100, window: 10}
    # every world model also reads the pick and place points as seen from each block (per 2 cm for DAFT, per 5 cm
    # for the baselines; worldmodel/base.py: relative_points)
    daft: {relative_scale: 0.02}
  # pixels (`daft-rl run --obs pixels`): SA and AIR pretrained on the frames (D.2.3 defers to OCRL's procedures:
  # the Spriteworld settings), the datasets encoded into object tracks (perception/tracks.py) with each block's
  # goal read off the goal image, the learned models planned through with the env seen through the encoder
  pretrain:
    frames: [frames]
    test: test_frames
    steps: 500000
    batch_size: 64
    lr: 4.0e-4
    warmup_steps: 10000
    decay_rate: 0.5
    decay_steps: 100000
    # K = 10: up to 8 blocks + the table and the sky
    sa: {resolution: 64, slots: 10, slot_dim: 64, iterations: 3, mlp_hidden: 128,
         encoder_channels: 64, encoder_layers: 4, encoder_kernel: 5,
         decoder: cnn, decoder_channels: 64, decoder_kernel: 5, decoder_layers: 1, broadcast: 8}
    # N = 9 steps: 8 blocks + one to stop
    air: {resolution: 64, max_objects: 9, z_what: 32, glimpse: 16, lstm_hidden: 256, encoder_channels: 32,
          mlp_hidden: 256, pres_prior: 0.01, pres_prior_start: 0.5, prior_anneal_steps: 10000,
          scale_prior: 0.2, scale_prior_std: 0.5, scale_min: 0.1, scale_max: 0.4, likelihood_std: 0.15,
          temperature: 0.5, steps: 200000, batch_size: 64, lr: 1.0e-4, warmup_steps: 1000}
    presence_threshold: 0.002
    eval_episodes: 8
  # the simulator plans through the env itself, which no encoder stands between
  encode: {encoders: [sa, air], appearance: 8, merge_radius: 0.02, hold: 0,
           methods: {sa: [daft, gnn, random], air: [daft, gnn, random]}}
  # D.2.4: "we follow all the MPC hyper-parameter settings in [17]" (OP3): CEM, 5 iterations × 200 samples, top
  # 10 %, one pick-and-place planned at a time, scored by the model's predicted reward (minus each block's goal
  # distance after the step, plus 1 for each block in place)
  # METHOD@options first: one pick-and-place at a time, the pick a block that can move, the place its goal
  # (± 6 mm) or a free cell, every candidate imagined one step ahead through the model (policy/options.py);
  # simulator@options plans through the true simulator (the ceiling)
  policy:
    methods: [daft@options, gnn@options, self_attention@options, deep_sets@options, simulator@options,
              daft, gnn, self_attention, deep_sets, simulator, random]
    learner: mpc
    seeds: [0, 1, 2]
    cem: {horizon: 1, iterations: 5, samples: 200, elite_fraction: 0.1, init_std: 0.6, min_std: 0.05, memory: 4, pick_scale: 0.2}
    # the true simulator plays out every candidate for real (10-30 ms each): fewer of them
    simulator_cem: {horizon: 1, iterations: 3, samples: 64, elite_fraction: 0.1, init_std: 0.6, min_std: 0.05, memory: 0,
                    pick_scale: 0.2}
    starts: [multi]
    real_envs: [daft/Stacking-2B-v0]
    curve_episodes: 0
  # Step 4 in every new env (θ from two exploration trajectories), then success on 2, 4 and 8 blocks with
  # training masses {1, 1.5, 2, 2.5} and unseen ones {0.5, 1.25, 2.25, 3} (D.2.2)
  evaluate:
    splits: [daft/Stacking-2B-v0, daft/Stacking-2B-UnseenMass-v0, daft/Stacking-4B-v0, daft/Stacking-4B-UnseenMass-v0,
             daft/Stacking-8B-v0, daft/Stacking-8B-UnseenMass-v0]
    episodes: 20
    adapt_episodes: 2
    adapt_steps: 10
    adapt_policy: rearrange
    # Table A9 (D.5): the world models also planned two pick-and-places ahead, on 8 blocks with unseen masses
    horizons: [2]
    horizon_splits: [daft/Stacking-8B-UnseenMass-v0]

profiles:
  # tiny: seconds, for the tests
  tiny:
    collect:
      datasets:
        single: {episodes: 4, max_steps: 8}
        multi: {env: daft/Stacking-3B-v0, episodes: 3, max_steps: 8}
        # a block is a pixel or two at 16×16: 32×32
        frames: {episodes: 2, max_steps: 6, image_size: 32}
        test_frames: {episodes: 1, max_steps: 4, image_size: 32}
    pretrain:
      steps: 3
      batch_size: 4
      warmup_steps: 2
      sa: {resolution: 32, slots: 4, slot_dim: 16, mlp_hidden: 16, encoder_channels: 8, encoder_layers: 2,
           encoder_kernel: 3, encoder_stride: 2, decoder: attention, locality: 0.1, colour_augment: true,
           mask_posterior_std: 0.05}
      air: {resolution: 32, max_objects: 3, z_what: 4, glimpse: 4, lstm_hidden: 16, encoder_channels: 8,
            mlp_hidden: 16, prior_anneal_steps: 2, steps: 40, batch_size: 4, warmup_steps: 2}
      eval_episodes: 1
    # SA alone: AIR after 40 steps takes no step on a 32×32 scene of blocks (tests/test_air.py tests AIR)
    encode: {appearance: 4, encoders: [sa]}
    model:
      step1: {steps: 4, batch_size: 8, window: 6}
      step2_1: {steps: 3, batch_size: 8, window: 6}
      step2_2: {steps: 3, batch_size: 8, window: 6}
      baseline: {steps: 3, batch_size: 8, window: 6}
      baseline_hidden: 32
      eval_batches: 2
      daft: {mlp: 16, gru: 16, binding_hidden: 16, latent_hidden: 16, interaction_hidden: 16}
    policy:
      methods: [daft@options, daft, gnn, simulator, random]
      seeds: [0]
      cem: {iterations: 2, samples: 16}
      simulator_cem: {iterations: 1, samples: 4}
    evaluate:
      splits: [daft/Stacking-2B-v0, daft/Stacking-2B-UnseenMass-v0]
      horizon_splits: [daft/Stacking-2B-UnseenMass-v0]
      episodes: 1
      adapt_episodes: 1
      adapt_steps: 4
  # cpu: a 2-core CPU: half the data, shorter training at larger learning rates, one seed, 10 episodes a split
  cpu:
    workers: 2
    collect:
      datasets:
        single: {episodes: 100}
        multi: {episodes: 150}
        frames: {episodes: 100}
        test_frames: {episodes: 6}
        # AIR's frames: the same episodes rendered at 32×32
        air_frames: {env: daft/Stacking-8B-v0, episodes: 60, max_steps: 30, seed: 200000, policy: rearrange,
                     obs_mode: pixels, image_size: 32, env_kwargs: {terminate_on_success: false}}
        air_test_frames: {env: daft/Stacking-8B-UnseenMass-v0, episodes: 6, max_steps: 30, seed: 500000,
                          policy: rearrange, obs_mode: pixels, image_size: 32, env_kwargs: {terminate_on_success: false}}
    # the encoders: Spriteworld's cpu settings (SA ~25 minutes, AIR on 32×32 frames ~30, one thread each)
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
      air: {resolution: 32, max_objects: 9, z_what: 16, glimpse: 8, lstm_hidden: 256, encoder_channels: 16,
            mlp_hidden: 256, prior_anneal_steps: 2000, steps: 8000, batch_size: 32, lr: 4.0e-4,
            warmup_steps: 500, decay_steps: 8000, trainer: {threads: 1},
            frames: [air_frames], test: air_test_frames}
    model:
      step1: {steps: 1500, lr: 1.0e-3, graph_lr: 1.0e-2, gamma_sparse: 0.01}
      step2_1: {steps: 400, lr: 1.0e-3}
      step2_2: {steps: 300, lr: 1.0e-3, graph_lr: 1.0e-2}
      baseline: {steps: 500, lr: 1.0e-3}
    policy:
      # CEM through the true simulator (the `simulator` row, the costliest of the evaluation: docs/results-stacking.md)
      # is left to `--set`: simulator@options is the ceiling here
      methods: [daft@options, gnn@options, self_attention@options, deep_sets@options, simulator@options,
                daft, gnn, self_attention, deep_sets, random]
      seeds: [0]
      simulator_cem: {iterations: 3, samples: 48}
    # Table A9 where the cpu models stack at all (docs/deviations.md, row 46)
    evaluate: {episodes: 10, horizon_splits: [daft/Stacking-2B-UnseenMass-v0, daft/Stacking-4B-UnseenMass-v0]}
  # paper: the appendix's settings wherever it gives them (docs/deviations.md, rows 38–43): random data, the
  # action as the models' input, uniform CEM over (pick, place); the placed bonus (40) and the grasp's
  # physics (38) belong to the env
  paper:
    collect:
      datasets:
        single: {policy: random}
        multi: {policy: random}
    model:
      step1: {graph_lr: null, sparse_warmup: 0.0}
      step2_2: {graph_lr: null, gamma_uniform: 0.0, gamma_edge: 0.0, sparse_warmup: 0.0}
      relative_action: false
      daft: {relative_scale: 0.0, binding_interactions: false, messages: sum, history_dropout: 0.0}
    policy:
      cem: {pick_scale: 0.0}
      simulator_cem: {pick_scale: 0.0}
  # true_mass (Table A11's "true latent parameter"), stacked on another: `--profile cpu,true_mass`. Every block's
  # true mass is part of its state, in the data and in the envs the planner acts in; 8 blocks, unseen masses
  true_mass:
    collect:
      datasets:
        single: {env_kwargs: {observe_mass: true}}
        multi: {env_kwargs: {observe_mass: true}}
    policy:
      methods: [daft, gnn, self_attention, deep_sets, random]
    evaluate:
      env_kwargs: {observe_mass: true}
      splits: [daft/Stacking-8B-UnseenMass-v0]
      horizons: []
  # learned_mass (Table A11's "DAFT's θ given to the baselines"), stacked on another: `--profile cpu,learned_mass`.
  # DAFT is trained first; every baseline then reads its θ̂ of each block, in training and in adaptation
  learned_mass:
    model: {baseline_latents: daft}
    policy:
      methods: [daft, gnn, self_attention, deep_sets, random]
    evaluate:
      splits: [daft/Stacking-8B-UnseenMass-v0]
      horizons: []
