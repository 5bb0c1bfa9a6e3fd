# Recurrent PPO: LSTM Gaussian actor and LSTM value network, set up like the ppo recipe.
# Deviations from the first version (2-layer LSTMs on the observation alone, the paper's frame, 32 vehicles, 16
# sequences per minibatch, 500k frames: 22.4 %), measured in docs/training.md ("The other recipes"):
# - env.history: 8: the LSTMs read the last 8 (o, a) pairs beside the observation at every step, and
#   model.shortcut: the Gaussian and value heads read them too beside the LSTM's output (as lstm_ddpg);
# - the upflow frame, 128 vehicles on 32 plumes and 8,192 frames per batch, as ppo;
# - 8 sequences (of 64 steps) per minibatch: 64 updates per batch, as ppo's 512-transition minibatches;
# - 2.5M frames (97.5 +- 1.9 % over seeds 0-2, 17 min 49 s alone; 2M: 95.6 +- 2.8 %, 1M: 89.8 +- 8.0 %); the final
#   policy is the best of 4 finalists.
name: lstm_ppo
algorithm: lstm_ppo
description: "Recurrent PPO, LSTM actor/value on the observation and an 8-step window"
scenario: paper
seed: 0
env:
  num_envs: 128
  vehicles_per_plume: 4      # training env only: 32 plumes x 4 vehicles
  history: 8
model:
  lstm_hidden: 64
  actor_layers: 1
  critic_layers: 1
  hidden: [128, 128]
  shortcut: true
  frame: upflow
optim:
  lr_actor: 3.0e-4
  lr_critic: 1.0e-3
  gamma: 0.99
  batch_size: 8              # sequences of frames_per_batch / num_envs = 64 steps
  clip_epsilon: 0.2
  gae_lambda: 0.95
  entropy_coef: 1.0e-3
  ppo_epochs: 4
collector:
  frames_per_batch: 8192
  total_frames: 2500000      # 306 batches
eval:
  episodes: 1000
  every_frames: 100000
  interim_episodes: 200
  keep_best: true
  finalists: 4
  workers: 2                 # processes that run the evaluations' waves: the same episodes, 1.7-1.8x faster
