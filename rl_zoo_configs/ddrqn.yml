# DDRQN: previous actions and observations in decoupled recurrent streams.
# Hyperparameters in the RL Zoo's conventions. Use with:
#   python -m sb3_adrqn.zoo train --algo ddrqn --env <ENV_ID> -conf rl_zoo_configs/ddrqn.yml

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
  policy_kwargs: "dict(lstm_hidden_size=64, action_embedding_dim=16, layer_norm=True)"  # DDRQN's default for vector observations

# CartPole-v1 with each observation blanked with probability 0.5 (registered by sb3_adrqn).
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
  policy_kwargs: "dict(lstm_hidden_size=64, action_embedding_dim=16, layer_norm=True)"  # DDRQN's default for vector observations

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
