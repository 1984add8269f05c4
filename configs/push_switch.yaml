# Push & Switch (Appendix D.2.2). Profiles overlay `defaults`:
#   tiny  -- seconds, for the tests
#   cpu   -- this project's 2-core CPU machine
#   paper -- the appendix's data sizes (D.2.3) and, in later stages, its hyperparameters
# Any field can be overridden on the command line: --set collect.datasets.single.episodes=40
defaults:
  benchmark: push_switch
  seed: 0
  collect:
    datasets:
      # D_single (C.1.1, D.2.3): 400 single-object trajectories of 100 steps, boxes and switches
      single: {env: daft/PushSwitch-Single-v0, episodes: 400, seed: 0}
      # D_multi: 500 trajectories of 50 steps, from the two training tasks 2-Push and 2-Switch
      multi_push: {env: daft/PushSwitch-2P-v0, episodes: 250, max_steps: 50, seed: 100000}
      multi_switch: {env: daft/PushSwitch-2S-v0, episodes: 250, max_steps: 50, seed: 200000}
  # The appendix collects with a uniform random policy. Here a uniform random gripper touches an
  # object in ~1 % of steps, too rarely for action binding and interactions to be learned, so every
  # profile uses `noisy` (the scripted expert with 30 % random actions and noise) instead.

profiles:
  tiny:
    collect:
      datasets:
        single: {episodes: 6, max_steps: 30}
        multi_push: {episodes: 3, max_steps: 30}
        multi_switch: {episodes: 3, max_steps: 30}
  cpu: {}
  paper: {}
