# Algorithm 2: the LSTM-based deterministic policy gradient (Section V-C), from scratch (no demonstrations).
# Deviations from the paper, measured in docs/training.md ("The other recipes"); with the paper's values it scored
# 9.3 / 4.2 / 0.0 % on seeds 0-2:
# - env.history: 8: the LSTMs read the last 8 (o, a) pairs beside the observation at every step (the MLP DDPG's
#   window); without it every from-scratch LSTM run so far rode the plume downflow out of the region;
# - model.shortcut: the actor's head and the critic's Q heads also read the current input beside the LSTM's output
#   (Ni et al. 2022's recurrent TD3), one LSTM layer each, heads of [256, 256];
# - env.extra_features: [detection_offset], as in the ddpg recipe;
# - slices of 8 steps (32 per batch), 256 updates per 1,024 frames, learning rates 10x the paper's (1e-4 / 1e-3),
#   4,096 random frames first, 200k frames; the final policy is the best of 4 finalists;
# - eval.average_decay: the actor's weight average is a candidate beside it (chosen in the two-thread run: 98.9 %,
#   where the same training chose among actors only for 97.8 %; chosen in none of the one-thread runs).
name: lstm_ddpg
algorithm: lstm_ddpg
description: "LSTM-based DPG (Algorithm 2) from scratch, on the observation and an 8-step window"
scenario: paper
seed: 0
env:
  num_envs: 16
  history: 8                 # beyond the paper: see the header
  extra_features: [detection_offset]
model:
  lstm_hidden: 64
  actor_layers: 1            # paper: two hidden layers and a nonlinear output layer
  critic_layers: 1           # paper: three hidden layers and a nonlinear layer
  hidden: [256, 256]
  shortcut: true
optim:
  lr_actor: 1.0e-4           # paper: 1e-5
  lr_critic: 1.0e-3          # paper: 1e-4
  gamma: 0.95                # paper
  tau: 0.005
  batch_size: 32             # slices of replay.slice_len steps (paper: 32 episodes)
  updates_per_batch: 256
collector:
  frames_per_batch: 1024
  total_frames: 200704       # 196 batches
  init_random_frames: 4096
  checkpoint_every: 50       # batches; each checkpoint also saves the replay buffer (0.9 GB: the 8-step windows)
replay:
  capacity: 300000
  slice_len: 8
exploration:
  kind: plume_epsilon
  sigma_init: 0.6
  sigma_end: 0.1
  annealing_frames: 100000
eval:
  episodes: 1000
  every_frames: 25000
  interim_episodes: 200
  keep_best: true            # keep the best actor by validation ...
  finalists: 4               # ... of the 4 best, the one that scores best again on 1,000 episodes of seed 2
  average_decay: 0.9995      # the actor's weight average (over ~2,000 updates) is a candidate too
  workers: 2                 # processes that run the evaluations' waves: the same episodes, 1.7-1.8x faster
