# Algorithm 2 with DP-supervised pretraining (Section VI-D): the DP expert's demonstrations seed the replay buffer,
# the actor is pretrained by behaviour cloning and the critic by TD on the expert data, and expert slices keep a
# share of each batch during the first frames. The default recipe of `plume-rl train`; it stops after 20 minutes.
#
# Deviations from the paper, each measured in docs/training.md ("Tuning"):
# - model.frame: upflow: the actor's output is the heading relative to the measured upflow direction;
# - learning rates 10x the paper's (1e-4 / 1e-3);
# - the final policy is the best of the intermediate evaluations, run on validation episodes (eval.keep_best).
name: lstm_ddpg_supervised
algorithm: lstm_ddpg
description: "LSTM-based DPG with DP-expert supervision (the paper's best column), 20-minute budget"
scenario: paper
seed: 0
env:
  num_envs: 16
model:
  lstm_hidden: 64
  actor_layers: 2            # paper: two hidden layers and a nonlinear output layer
  critic_layers: 3           # paper: three hidden layers and a nonlinear layer
  hidden: [64]
  frame: upflow
optim:
  lr_actor: 1.0e-4           # paper: 1e-5
  lr_critic: 1.0e-3          # paper: 1e-4
  gamma: 0.95                # paper
  tau: 0.005
  batch_size: 32             # paper: 32 episodes (here: 32 slices of replay.slice_len steps)
  updates_per_batch: 8
collector:
  frames_per_batch: 1024
  total_frames: 2000000      # the time budget ends the run first
  time_budget_min: 20
replay:
  capacity: 500000
  slice_len: 32
exploration:
  kind: plume_epsilon
pretrain:
  expert: dp
  episodes: 200              # collected on the fly unless pretrain.demos names a folder from `plume-rl demos`
  only_successful: true
  num_envs: 100
  bc_steps: 1000
  critic_steps: 600
  expert_fraction: 0.5
  expert_frames: 50000
eval:
  episodes: 1000
  every_frames: 50000
  interim_episodes: 100
  keep_best: true
