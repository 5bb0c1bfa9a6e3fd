# Algorithm 2: the LSTM-based deterministic policy gradient with the paper's shapes and hyper-parameters (Section
# VI-A), as the paper gives them: 9.3 / 4.2 / 0.0 % on seeds 0-2 (docs/training.md). The `lstm_ddpg` recipe is the one
# that learns.
name: lstm_ddpg_paper
algorithm: lstm_ddpg
description: "LSTM-based DPG (Algorithm 2), paper hyper-parameters"
scenario: paper
seed: 0
env:
  num_envs: 16
model:
  lstm_hidden: 64
  actor_layers: 2            # paper: two hidden layers and a nonlinear output layer
  critic_layers: 3           # paper: three hidden layers and a nonlinear layer
  hidden: [64]
optim:
  lr_actor: 1.0e-5           # paper
  lr_critic: 1.0e-4          # paper
  gamma: 0.95                # paper
  tau: 0.005
  batch_size: 32             # paper: 32 episodes (here: 32 slices of replay.slice_len steps)
  updates_per_batch: 8
collector:
  frames_per_batch: 1024
  total_frames: 300000
replay:
  capacity: 300000
  slice_len: 32
exploration:
  kind: plume_epsilon
eval:
  episodes: 1000
  every_frames: 50000
  workers: 2                 # processes that run the evaluations' waves: the same episodes, 1.7-1.8x faster
