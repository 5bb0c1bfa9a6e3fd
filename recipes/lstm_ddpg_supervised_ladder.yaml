# The default recipe (lstm_ddpg_supervised.yaml) with domain randomisation over the scenario ladder: its training env
# runs steady, paper, meander and turbulent side by side (env.scenarios: num_envs / 4 vehicles on each), so that
# every batch holds episodes of every rung. The demonstrations, the validation episodes and the final evaluation stay
# on `scenario` (paper); score the result on every rung with `plume-rl evaluate RUN --scenario S`
# (docs/scenarios.md, "The ladder"). Everything else is the default recipe's, but eval.finalists, the exploration
# noise and the heading output: its figures were measured before the default recipe chose among finalists, explored
# less (0.3 rad, 5 %) and wrote its heading as atan2 of two outputs, so it keeps the single best by validation, the
# other DDPG recipes' noise (0.6 rad, 20 % random headings) and the paper's pi * tanh output.
name: lstm_ddpg_supervised_ladder
algorithm: lstm_ddpg
description: "The default supervised LSTM-DPG, trained on the whole scenario ladder (domain randomisation)"
scenario: paper
seed: 0
env:
  num_envs: 32
  scenarios: [steady, paper, meander, turbulent]   # 8 vehicles (2 plumes) on each
  vehicles_per_plume: 4        # training env only: 8 plumes x 4 vehicles; evaluations keep one vehicle per plume
model:
  lstm_hidden: 64
  actor_layers: 2            # paper: two hidden layers and a nonlinear output layer
  critic_layers: 1
  hidden: [64]
  critic_hidden: [64, 64]
  num_q: 2
  layer_norm: true
  frame: upflow
  heading_output: tanh       # the paper's output layer, as its figures were measured (the default recipe: vector)
optim:
  lr_actor: 1.0e-4           # paper: 1e-5
  lr_critic: 1.0e-3          # paper: 1e-4
  gamma: 0.95                # paper
  tau: 0.005
  batch_size: 32             # paper: 32 episodes (here: 32 slices of replay.slice_len steps)
  updates_per_batch: 8
  actor_every: 2
  policy_noise: 0.2
  noise_clip: 0.5
  actor_delay_frames: 20000
collector:
  frames_per_batch: 1024
  total_frames: 300000
  time_budget_min: 90        # a safety cap only: the frame budget ends the run
  checkpoint_every: 50       # batches; each checkpoint also saves the replay buffer
replay:
  capacity: 500000
  slice_len: 32
exploration:
  kind: plume_epsilon
pretrain:
  expert: surge-cast
  episodes: 3000             # collected on the fly unless pretrain.demos names a folder from `plume-rl demos`
  only_successful: true
  num_envs: 100
  bc_steps: 1500
  critic_steps: 1000
  expert_fraction: 0.5
  expert_frames: 300000
  expert_floor: 0.3          # a BC anchor stays: without it RL drifts below the clone (docs/training.md)
  bc_weight: 3.0
  dagger_rounds: 6           # the clone drives, surge/cast labels its states, the clone learns the labels (DAgger)
  dagger_frames: 16384
  dagger_bc_steps: 1000
eval:
  episodes: 1000
  every_frames: 50000
  interim_episodes: 200
  keep_best: true
  workers: 2                 # processes that run the evaluations' waves: the same episodes, 1.7-1.8x faster
