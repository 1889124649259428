"""
Files of the window layout before the buffer owned the window (``sequence_length`` = burn-in + trained steps,
``store_lstm_states``): a model, its buffer file (format version 1) and its pickle, written by the code of commit
62d297c (tests/data/window_layout_v0/make.py), load, sample the same windows and train to the same weights.
"""

from pathlib import Path

import numpy as np
import pytest
from stable_baselines3.common.logger import configure

from sb3_adrqn import ADRQN
from sb3_adrqn.common import buffer_file

DATA = Path(__file__).parent / "data" / "window_layout_v0"
BURN_IN = 2


@pytest.fixture(scope="module")
def expected():
    with np.load(DATA / "expected.npz") as archive:
        return {key: archive[key] for key in archive.files}


def test_model_of_the_previous_layout_loads():
    model = ADRQN.load(DATA / "model.zip", device="cpu")
    assert (model.sequence_length, model.burn_in, model.stored_state, model.prioritized) == (3, BURN_IN, True, True)
    kwargs = model.replay_buffer_kwargs  # saved as (sequence_length=5, store_lstm_states=True, burn_in=2)
    assert (kwargs["sequence_length"], kwargs["burn_in"], kwargs["stored_state"]) == (3, BURN_IN, True)
    assert "store_lstm_states" not in kwargs
    buffer = model.replay_buffer
    assert (buffer.sequence_length, buffer.burn_in, buffer.stored_state, buffer.window_length) == (3, BURN_IN, True, 5)


@pytest.mark.parametrize("name", ["buffer.pkl", "pickled.pkl"])
def test_buffers_of_the_previous_layout_sample_and_train_as_before(name, expected):
    model = ADRQN.load(DATA / "model.zip", device="cpu")
    if name == "pickled.pkl":
        with pytest.warns(UserWarning, match="pickled replay buffer"):
            model.load_replay_buffer(DATA / name)
    else:
        model.load_replay_buffer(DATA / name)
    buffer = model.replay_buffer
    assert (buffer.sequence_length, buffer.burn_in, buffer.stored_state) == (3, BURN_IN, True)
    assert "store_lstm_states" not in vars(buffer)
    np.random.seed(0)
    batch = buffer.sample(6, beta=0.5)
    # The earlier batch held the whole window; this one its parts.
    for key in ("obs", "prev_action"):
        window = expected[f"observations_{key}"]
        np.testing.assert_array_equal(batch.burn_in_observations[key].numpy(), window[:, :BURN_IN])
        np.testing.assert_array_equal(batch.observations[key].numpy(), window[:, BURN_IN:])
    for field in ("actions", "rewards", "dones", "mask"):
        np.testing.assert_array_equal(getattr(batch, field).numpy(), expected[field][:, BURN_IN:])
    np.testing.assert_array_equal(batch.burn_in_lengths.numpy(), expected["burn_in_lengths"])
    np.testing.assert_array_equal(batch.burn_in_lengths.numpy(), expected["mask"][:, :BURN_IN].sum(axis=1))
    np.testing.assert_array_equal(batch.start_states[0].numpy(), expected["hidden"])
    np.testing.assert_array_equal(batch.start_states[1].numpy(), expected["cell"])
    np.testing.assert_array_equal(batch.weights.numpy(), expected["weights"])
    np.testing.assert_array_equal(batch.indices, expected["indices"])
    # Two updates from seeded draws give the weights and priorities that the earlier code gave.
    model.set_logger(configure(None, []))
    np.random.seed(1)
    model.train(gradient_steps=2, batch_size=4)
    for key, value in model.policy.state_dict().items():
        np.testing.assert_allclose(value.numpy(), expected[f"weights_{key}"], rtol=1e-5, atol=1e-6, err_msg=key)
    priorities = buffer.priorities[np.arange(buffer.priorities.capacity)]
    np.testing.assert_allclose(priorities, expected["priorities"], rtol=1e-5)


def test_buffer_files_are_written_in_this_layout(tmp_path):
    model = ADRQN.load(DATA / "model.zip", device="cpu")
    model.load_replay_buffer(DATA / "buffer.pkl")
    model.save_replay_buffer(tmp_path / "again.pkl")
    with open(tmp_path / "again.pkl", "rb") as file:
        meta, _ = buffer_file.read_meta(file, "again.pkl")
    attributes = dict(meta["attributes"]["dict"])
    assert meta["version"] == buffer_file.VERSION == 2
    assert (attributes["sequence_length"], attributes["burn_in"], attributes["stored_state"]) == (3, BURN_IN, True)
    assert "store_lstm_states" not in attributes
    other = ADRQN.load(DATA / "model.zip", device="cpu")
    other.load_replay_buffer(tmp_path / "again.pkl")
    assert vars(other.replay_buffer).keys() == vars(model.replay_buffer).keys()
