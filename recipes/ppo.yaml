# PPO baseline: MLP Gaussian actor and value network on the observation-action history.
name: ppo
algorithm: ppo
description: "PPO (clipped), MLP actor/value on the last 8 (o, a) pairs"
scenario: paper
seed: 0
env:
  num_envs: 32
  history: 8
model:
  hidden: [128, 128]
optim:
  lr_actor: 3.0e-4
  lr_critic: 1.0e-3
  gamma: 0.99
  batch_size: 256
  clip_epsilon: 0.2
  gae_lambda: 0.95
  entropy_coef: 1.0e-3
  ppo_epochs: 4
collector:
  frames_per_batch: 4096
  total_frames: 500000
eval:
  episodes: 1000
  every_frames: 100000
