# PPO baseline: MLP Gaussian actor and value network on the observation-action history.
name: ppo
algorithm: ppo
description: "PPO (clipped), MLP actor/value on the last 8 (o, a) pairs"
scenario: paper
seed: 0
env:
  num_envs: 128
  vehicles_per_plume: 4      # training env only: 32 plumes x 4 vehicles, the batched env's speed (~3.5k frames/s)
  history: 8
model:
  hidden: [128, 128]
  frame: upflow              # the Gaussian's mean is upflow + pi*tanh(.): no saturation where upflow is at +-pi
optim:
  lr_actor: 3.0e-4
  lr_critic: 1.0e-3
  gamma: 0.99
  batch_size: 512
  clip_epsilon: 0.2
  gae_lambda: 0.95
  entropy_coef: 1.0e-3
  ppo_epochs: 4
collector:
  frames_per_batch: 8192
  total_frames: 3000000      # 13.7 minutes alone on the 2-core machine (2M, no finalists: 96.7 / 94.9 / 99.2 %; 3M: 96.9 / 96.4 / 99.2 %)
eval:
  episodes: 1000
  every_frames: 100000
  interim_episodes: 200
  keep_best: true
  finalists: 4               # of the 4 best by validation, the one that scores best again on 1,000 episodes of seed 2
  workers: 2                 # processes that run the evaluations' waves: the same episodes, 1.7-1.8x faster
