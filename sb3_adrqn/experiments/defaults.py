"""The hyperparameters ``sb3-adrqn train`` starts from, by kind of env (vector, MinAtar, Atari)."""

from typing import Any

from sb3_adrqn.envs import env_kind

#: Defaults for vector observations (the embedded flickering-CartPole job), chosen on a 2-core CPU: the class
#: defaults, spelled out (docs/adrqn.md, "Parameters").
VECTOR_DEFAULTS: dict[str, Any] = dict(
    learning_rate=1e-3,
    buffer_size=50_000,
    learning_starts=1_000,
    batch_size=64,
    train_freq=256,
    gradient_steps=128,
    target_update_interval=256,
    exploration_fraction=0.2,
    exploration_final_eps=0.02,
    average_tau=0.0005,
    stored_state=True,
    n_steps=3,
    prioritized=True,
    policy_kwargs=dict(lstm_hidden_size=64, action_embedding_dim=16),
)
#: Defaults for MinAtar (10×10 frames): one 3×3 convolution, a 128-unit LSTM.
MINATAR_DEFAULTS: dict[str, Any] = dict(
    learning_rate=3e-4,
    buffer_size=100_000,
    learning_starts=5_000,
    batch_size=32,
    train_freq=4,
    gradient_steps=1,
    target_update_interval=1_000,
    exploration_fraction=0.2,
    exploration_final_eps=0.02,
    average_tau=0.0,  # greedy actions from the online network, as these defaults were measured (before 0.3.0)
    stored_state=False,  # zero-state windows, as measured
    n_steps=1,  # one-step targets, as measured
    prioritized=False,  # uniform windows, as measured
    policy_kwargs=dict(
        features_extractor_kwargs=dict(conv_layers=[(16, 3, 1)]), lstm_hidden_size=128, action_embedding_dim=32
    ),
)
#: Defaults for Atari: the paper's network; SB3-DQN-Atari-like schedule (see paper_hyperparameters for the paper's).
ATARI_DEFAULTS: dict[str, Any] = dict(
    learning_rate=1e-4,
    buffer_size=400_000,
    learning_starts=50_000,
    batch_size=32,
    train_freq=4,
    gradient_steps=1,
    target_update_interval=10_000,
    exploration_fraction=0.1,
    exploration_final_eps=0.1,
    average_tau=0.0,  # greedy actions from the online network, as these defaults were measured (before 0.3.0)
    stored_state=False,  # zero-state windows, as measured
    n_steps=1,  # one-step targets, as measured
    prioritized=False,  # uniform windows, as measured
    policy_kwargs=dict(lstm_hidden_size=512, action_embedding_dim=512),
)


def default_hyperparams(env_id: str) -> tuple[str, dict[str, Any]]:
    """The policy alias and the hyperparameters ``train`` uses for ``env_id`` before any override."""
    kind = env_kind(env_id)
    if kind == "atari":
        return "CnnLstmPolicy", dict(ATARI_DEFAULTS)
    if kind == "minatar":
        return "CnnLstmPolicy", dict(MINATAR_DEFAULTS)
    return "MlpLstmPolicy", dict(VECTOR_DEFAULTS)
