# Recurrent PPO: LSTM Gaussian actor and LSTM value network.
name: lstm_ppo
algorithm: lstm_ppo
description: "Recurrent PPO, LSTM actor/value"
scenario: paper
seed: 0
env:
  num_envs: 32
model:
  lstm_hidden: 64
  actor_layers: 2
  critic_layers: 2
  hidden: [64]
optim:
  lr_actor: 3.0e-4
  lr_critic: 1.0e-3
  gamma: 0.99
  batch_size: 16             # sequences
  clip_epsilon: 0.2
  gae_lambda: 0.95
  ppo_epochs: 4
collector:
  frames_per_batch: 4096
  total_frames: 500000
eval:
  episodes: 1000
  every_frames: 100000
