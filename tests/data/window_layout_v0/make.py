"""
Writes the files of this folder with the code of commit 62d297c, whose replay buffers counted the burn-in in
``sequence_length`` and called the stored state ``store_lstm_states`` (run from a checkout of that commit:
``PYTHONPATH=<checkout> python tests/data/window_layout_v0/make.py``). tests/test_buffer_layout.py loads them.
"""

from pathlib import Path

import numpy as np
import torch as th
from stable_baselines3.common.logger import configure
from stable_baselines3.common.save_util import save_to_pkl

from sb3_adrqn import ADRQN
from sb3_adrqn.envs import make_flicker_env

HERE = Path(__file__).parent
KWARGS = dict(
    policy_kwargs=dict(lstm_hidden_size=8, action_embedding_dim=4, action_input="decoupled"),
    burn_in=2,
    sequence_length=3,
    stored_state=True,
    prioritized=True,
    buffer_size=60,
    learning_starts=30,
    batch_size=4,
    train_freq=2,
    seed=0,
)


def main() -> None:
    th.set_num_threads(1)
    model = ADRQN("MlpLstmPolicy", make_flicker_env("CartPole-v1", seed=0), **KWARGS)
    model.learn(80)  # the buffer wraps around: 60 slots, 80 steps
    model.save(HERE / "model.zip")
    model.save_replay_buffer(HERE / "buffer.pkl")
    save_to_pkl(HERE / "pickled.pkl", model.replay_buffer)
    np.random.seed(0)
    samples = model.replay_buffer.sample(6, beta=0.5)
    expected = {f"observations_{k}": v.numpy() for k, v in samples.observations.items()}
    expected.update(
        actions=samples.actions.numpy(),
        rewards=samples.rewards.numpy(),
        dones=samples.dones.numpy(),
        mask=samples.mask.numpy(),
        hidden=samples.lstm_states[0].numpy(),
        cell=samples.lstm_states[1].numpy(),
        weights=samples.weights.numpy(),
        indices=samples.indices,
        burn_in_lengths=samples.burn_in_lengths.numpy(),
    )
    # One update of the saved model on its saved buffer, from seeded draws: the weights it gives.
    model = ADRQN.load(HERE / "model.zip")
    model.load_replay_buffer(HERE / "buffer.pkl")
    model.set_logger(configure(None, []))
    np.random.seed(1)
    model.train(gradient_steps=2, batch_size=4)
    expected.update({f"weights_{k}": v.numpy() for k, v in model.policy.state_dict().items()})
    expected["priorities"] = model.replay_buffer.priorities[np.arange(model.replay_buffer.priorities.capacity)]
    np.savez(HERE / "expected.npz", **expected)


if __name__ == "__main__":
    main()
