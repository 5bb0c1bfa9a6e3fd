# The paper's DDPG baseline (Table I, column 2): MLP actor and critic on the observation-action history.
# Deviations from the paper, measured in docs/training.md ("The other recipes"):
# - 256 updates per 1,024 frames (one per 4 frames, where the first version did 16 and oscillated between 95 % and
#   0 % validation success), on 200k frames; the final policy is the best of 4 finalists;
# - env.extra_features: [detection_offset]: the observation also holds the vehicle's dead-reckoned position from its
#   last detection point (from its start before the first). Without it the searches that never meet the plume fail
#   (89.5 / 92.1 / 95.5 % on 150k frames; with it 98.5 / 99.5 / 98.9 % on 200k).
name: ddpg
algorithm: ddpg
description: "DDPG, MLP actor/critic on the last 8 (o, a) pairs (paper baseline)"
scenario: paper
seed: 0
env:
  num_envs: 16
  history: 8
  extra_features: [detection_offset]   # beyond the paper's observation: see the header
model:
  hidden: [256, 256]
optim:
  lr_actor: 1.0e-4
  lr_critic: 1.0e-3
  gamma: 0.95
  tau: 0.005
  batch_size: 256            # transitions
  updates_per_batch: 256     # one update per 4 frames; with 16 it oscillated (docs/training.md)
collector:
  frames_per_batch: 1024
  total_frames: 200704       # 196 batches
  init_random_frames: 4096
replay:
  capacity: 300000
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
  workers: 2                 # processes that run the evaluations' waves: the same episodes, 1.7-1.8x faster
