# ADRQN: coupled (previous action, observation) pairs into one LSTM.
# Hyperparameters in the RL Zoo's conventions. Use with:
#   python -m sb3_adrqn.zoo train --algo adrqn --env <ENV_ID> -conf rl_zoo_configs/adrqn.yml

# The paper's flickering-Atari settings (Zhu et al. 2017, Sec. 4.1; ../shared/paper/NOTES.md):
# one 84x84 frame (no frame stack), flicker 0.5, 400k replay, learning once the replay is full,
# epsilon 1 -> 0.1 over 1M steps (= 0.1 of 1e7), target cloned every 10k steps, gamma 0.99, windows of 10,
# AdaDelta (lr 0.1, rho 0.95), squared TD error, gradient clipping 10, one update per step.
atari:
  env_wrapper:
    - stable_baselines3.common.atari_wrappers.AtariWrapper:
        terminal_on_life_loss: False
    - sb3_adrqn.wrappers.FlickerObservation:
        flicker_prob: 0.5
    - sb3_adrqn.wrappers.PrevActionWrapper
  policy: 'CnnLstmPolicy'
  n_timesteps: !!float 1e7
  buffer_size: 400000
  learning_starts: 400000
  batch_size: 32
  gamma: 0.99
  train_freq: 1
  gradient_steps: 1
  target_update_interval: 10000
  exploration_initial_eps: 1.0
  exploration_final_eps: 0.1
  exploration_fraction: 0.1
  learning_rate: 0.1
  max_grad_norm: 10
  sequence_length: 10
  loss: 'mse'
  value_rescaling: False  # the paper learns Q itself (the class default rescales)
  average_tau: 0.0  # greedy actions from the online network (the class default averages)
  stored_state: False  # zero-state windows, the paper's (the class default starts from the stored state)
  n_steps: 1  # one-step targets, the paper's (the class default uses 3-step returns)
  prioritized: False  # uniform windows, the paper's (the class default prioritises them)
  policy_kwargs: "dict(optimizer_class=th.optim.Adadelta, optimizer_kwargs=dict(rho=0.95))"

# CartPole without the velocity entries (the Zoo's CartPoleNoVel-v1): needs memory to balance.
# The class defaults (0.3.0), spelled out: windows drawn by prioritised replay and started from the stored
# acting-time LSTM state (stored_state), 3-step returns inside each window, the update in phases (128 updates of 64
# windows every 256 steps, the target copied once per phase, like the Zoo's tuned DQN CartPole entries) and greedy
# actions from a Polyak average of the weights: final 474 +- 51 over 10 seeds at 50k steps (459 +- 93 with uniform
# windows; 442 +- 70 with one-step targets as well on 5 seeds, 446 +- 78 with zero-state windows as well, 116 +- 44
# with the 0.2.0 defaults; docs/results.md, "Prioritised replay becomes the default", "3-step returns", "Stored
# state" and "POMDP suite").
CartPoleNoVel-v1:
  env_wrapper:
    - sb3_adrqn.wrappers.PrevActionWrapper
  n_timesteps: !!float 5e4
  policy: 'MlpLstmPolicy'
  learning_rate: !!float 1e-3
  buffer_size: 50000
  learning_starts: 1000
  batch_size: 64
  gamma: 0.99
  train_freq: 256
  gradient_steps: 128
  target_update_interval: 256
  exploration_fraction: 0.2
  exploration_final_eps: 0.02
  sequence_length: 10
  average_tau: 0.0005
  stored_state: True
  n_steps: 3
  prioritized: True
  policy_kwargs: "dict(lstm_hidden_size=64, action_embedding_dim=16)"

# CartPole-v1 with each observation blanked with probability 0.5 (registered by sb3_adrqn). The class defaults as
# above: final 473 +- 15 over 5 seeds at 50k steps, every seed stable, against 456 +- 39 with uniform windows (3 of 5
# stable; 414 +- 82 with one-step targets as well, 188 +- 70 with zero-state windows as well).
# Likely why: the priorities draw the rare windows in which the pole nearly falls after many blank frames
# (docs/results.md, "Why the greedy pole falls on flickering CartPole", "3-step returns" and "Stored state").
FlickerCartPole-v1:
  env_wrapper:
    - sb3_adrqn.wrappers.PrevActionWrapper
  n_timesteps: !!float 5e4
  policy: 'MlpLstmPolicy'
  learning_rate: !!float 1e-3
  buffer_size: 50000
  learning_starts: 1000
  batch_size: 64
  gamma: 0.99
  train_freq: 256
  gradient_steps: 128
  target_update_interval: 256
  exploration_fraction: 0.2
  exploration_final_eps: 0.02
  sequence_length: 10
  average_tau: 0.0005
  stored_state: True
  n_steps: 3
  prioritized: True
  policy_kwargs: "dict(lstm_hidden_size=64, action_embedding_dim=16)"

# MinAtar Breakout (pip install minatar) with flicker 0.5: a pixel POMDP that trains on a CPU.
MinAtar/Breakout-v1:
  env_wrapper:
    - sb3_adrqn.wrappers.BinaryToImage
    - sb3_adrqn.wrappers.FlickerObservation:
        flicker_prob: 0.5
    - sb3_adrqn.wrappers.PrevActionWrapper
  n_timesteps: !!float 5e5
  policy: 'CnnLstmPolicy'
  learning_rate: !!float 3e-4
  buffer_size: 100000
  learning_starts: 5000
  batch_size: 32
  gamma: 0.99
  train_freq: 4
  gradient_steps: 1
  target_update_interval: 1000
  exploration_fraction: 0.2
  exploration_final_eps: 0.02
  sequence_length: 10
  average_tau: 0.0  # as measured (greedy actions from the online network)
  stored_state: False  # as measured (zero-state windows)
  n_steps: 1  # as measured (one-step targets)
  prioritized: False  # as measured (uniform windows)
  policy_kwargs: "dict(features_extractor_kwargs=dict(conv_layers=[(16, 3, 1)]), lstm_hidden_size=128, action_embedding_dim=32)"

# The R2D2-style options on flickering Acrobot: double Q, 3-step returns inside each window, 4 burn-in steps before
# the 10 trained ones started from the stored acting-time state, prioritised windows with R2D2's alpha 0.9 and beta
# annealed from 0.6, a dueling head, and the previous reward beside the previous action (3-step returns, the stored
# state and prioritised windows are class defaults since 0.3.0; the rest are off by default).
FlickerAcrobot-v1:
  env_wrapper:
    - sb3_adrqn.wrappers.PrevActionWrapper:
        prev_reward: True
  n_timesteps: !!float 1e5
  policy: 'MlpLstmPolicy'
  learning_rate: !!float 1e-3
  buffer_size: 50000
  learning_starts: 1000
  batch_size: 32
  gamma: 0.99
  train_freq: 4
  gradient_steps: 1
  target_update_interval: 500
  exploration_fraction: 0.2
  exploration_final_eps: 0.02
  sequence_length: 10
  burn_in: 4
  stored_state: True
  n_steps: 3
  double_q: True
  prioritized: True
  priority_alpha: 0.9
  priority_beta: 0.6
  policy_kwargs: "dict(lstm_hidden_size=64, action_embedding_dim=16, dueling=True)"

# The T-maze (registered by sb3_adrqn: the cue on the first step, the decision 21 steps later). The class defaults'
# 10-step windows end at chance (0.40 +- 0.37; 0.49 +- 0.45 with uniform windows); 32-step windows, half of each
# batch from episode starts, and Munchausen targets end at 1.00 success on 5 of 5 seeds at 50k steps, every seed at
# 1.00 from 30k steps on, at about 125 steps/s (windows as long as the time limit, 84, also end at 1.00, less
# steadily and at half the speed; docs/results.md, "The T-maze with two settings"); uniform windows as measured, the
# rest the class defaults.
TMaze-v0:
  env_wrapper:
    - sb3_adrqn.wrappers.PrevActionWrapper
  n_timesteps: !!float 5e4
  policy: 'MlpLstmPolicy'
  sequence_length: 32
  replay_buffer_kwargs: "dict(episode_start_fraction=0.5)"
  munchausen: True
  prioritized: False  # as measured (uniform windows)
