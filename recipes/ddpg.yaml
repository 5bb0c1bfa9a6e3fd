# The paper's DDPG baseline (Table I, column 2): MLP actor and critic on the observation-action history.
name: ddpg
algorithm: ddpg
description: "DDPG, MLP actor/critic on the last 8 (o, a) pairs (paper baseline)"
scenario: paper
seed: 0
env:
  num_envs: 16
  history: 8
model:
  hidden: [256, 256]
optim:
  lr_actor: 1.0e-4
  lr_critic: 1.0e-3
  gamma: 0.95
  tau: 0.005
  batch_size: 256            # transitions
  updates_per_batch: 16
collector:
  frames_per_batch: 1024
  total_frames: 300000
  init_random_frames: 4096
replay:
  capacity: 300000
exploration:
  kind: plume_epsilon
  sigma_init: 0.6
  sigma_end: 0.1
  annealing_frames: 200000
eval:
  episodes: 1000
  every_frames: 25000
  interim_episodes: 200
  keep_best: true            # DDPG oscillates (95 % -> 0 % -> 95 % validation success): keep the best actor
