# Spriteworld (the OCRL benchmark, Appendix D.2.2–D.2.3): the perception stage for now —
# `daft-rl pretrain --config configs/spriteworld.yaml [--profile tiny|cpu|paper] [--encoder sa|air]`.
# `defaults` holds D.2.3's data and the encoders' published sizes (AIR's σ aside); profiles overlay it and stack;
# departures are listed in docs/deviations.md. Any field can be overridden: --set pretrain.steps=2000
defaults:
  benchmark: spriteworld
  seed: 0
  collect:
    datasets:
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

profiles:
  # tiny: seconds, for the tests
  tiny:
    collect:
      datasets:
        frames: {episodes: 2, max_steps: 6, image_size: 16}
        test_frames: {episodes: 1, max_steps: 4, image_size: 16}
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
            mlp_hidden: 16, prior_anneal_steps: 2, steps: 3, batch_size: 4, warmup_steps: 2}
      eval_episodes: 1
  # cpu: a 2-core CPU; SA with attention-map masks, a locality prior and colour augmentation, ~20 minutes
  cpu:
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
  # paper: the defaults are D.2.3's data and the encoders' published settings but AIR's σ; the appendix gives
  # no further perception hyperparameters ("the same pre-trained procedures" as OCRL)
  paper: {}
