# Algorithm 2 with DP-supervised pretraining (Section VI-D): the DP expert's demonstrations seed the replay buffer,
# the actor is pretrained by behaviour cloning and the critic by TD on the expert data, and expert slices keep a
# share of each batch during the first frames. The default recipe of `plume-rl train`.
name: lstm_ddpg_supervised
algorithm: lstm_ddpg
description: "LSTM-based DPG with DP-expert supervision (the paper's best column)"
scenario: paper
seed: 0
env:
  num_envs: 16
model:
  lstm_hidden: 64
  actor_layers: 2
  critic_layers: 3
  hidden: [64]
optim:
  lr_actor: 1.0e-5
  lr_critic: 1.0e-4
  gamma: 0.95
  tau: 0.005
  batch_size: 32
  updates_per_batch: 8
collector:
  frames_per_batch: 1024
  total_frames: 300000
replay:
  capacity: 300000
  slice_len: 32
exploration:
  kind: plume_epsilon
pretrain:
  expert: dp
  episodes: 200              # collected on the fly unless pretrain.demos names a folder from `plume-rl demos`
  bc_steps: 2000
  critic_steps: 2000
  expert_fraction: 0.5
  expert_frames: 50000
eval:
  episodes: 1000
  every_frames: 50000
