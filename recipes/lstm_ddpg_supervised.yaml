# Algorithm 2 with expert-supervised pretraining (Section VI-D), made to keep what it is given: expert
# demonstrations seed the replay buffer, the actor is pretrained by behaviour cloning on whole episodes and the critic
# by TD on the expert data; then TD3+BC on mixed batches, the BC term and the expert share annealing to a floor. The
# default recipe of `plume-rl train`; it stops on its frame budget (10–21 minutes alone on this 2-core host, whose
# speed varies).
#
# Deviations from the paper, each measured in docs/training.md ("Tuning"):
# - the expert is surge/cast (pretrain.expert=dp for the paper's DP expert: its clone scores far lower);
# - DAgger rounds after cloning: surge/cast labels the clone's own states, and keeps labelling the online data, which
#   the BC term then reads on every row (its first zigzag leg takes the side the vehicle set off to, so the labels
#   never tell a clone to turn round: since the twentieth session, +0.25 points over eight seeds);
# - the learner is TD3 (twin Q heads, target-policy smoothing, delayed actor) with an annealed TD3+BC term;
# - the critic is an LSTM trunk over the observation with LayerNorm Q heads on (embedding, action), and its
#   state, like the actor's, is stored with the data (R2D2);
# - the actor waits optim.actor_delay_frames while the critic learns the clone's own values;
# - model.frame: upflow: the actor's output is the heading relative to the measured upflow direction;
# - model.heading_output: vector: that heading is atan2 of two outputs, not pi*tanh of one, whose end at straight
#   downflow stopped the clone's turns in long casts (since the twenty-sixth session: 99.82 +- 0.08 % over seeds 0-4,
#   against 99.40 +- 0.27 % with tanh on the same host);
# - learning rates 10x the paper's (1e-4 / 1e-3);
# - exploration noise on lost vehicles of 0.3 rad and a 5 % chance of a random heading at first (the ddpg recipes:
#   0.6 rad and 20 %), annealed to 0.1 rad and 2 %: the clone's search, less disturbed;
# - the final policy is the best of the intermediate evaluations, run on validation episodes (eval.keep_best), and
#   of its 4 best candidates the one that scores best again on 1,000 other validation episodes (eval.finalists); of
#   those within one standard error of the best success there, the one with the fewest mean steps
#   (eval.finalist_rule: one_se, since the twenty-first session: the same success in fewer steps on 2 seeds of 8).
name: lstm_ddpg_supervised
algorithm: lstm_ddpg
description: "LSTM-based DPG with expert supervision (the paper's best column), TD3+BC learner, frame budget"
scenario: paper
seed: 0
env:
  num_envs: 32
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
  heading_output: vector     # atan2 of a 2-vector: the whole circle (the paper: pi * tanh, which ends at downflow)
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
  sigma_init: 0.3            # rad; TD3's 0.1 of the action range (the other recipes: 0.6)
  eps_init: 0.05             # a uniform random heading (the other recipes: 0.2; the paper gives no value)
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
  finalists: 4               # the 4 best candidates by validation are scored again on 1,000 episodes of seed 2 ...
  finalist_rule: one_se      # ... and of those within one standard error of the best success, the fewest steps win
  finalist_episodes: 1000
  workers: 2                 # processes that run the evaluations' waves: the same episodes, 1.7-1.8x faster
