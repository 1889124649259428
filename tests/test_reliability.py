import os
import signal
import time

import numpy as np
import pytest
from callbacks import InterruptAt
from stable_baselines3.common.callbacks import BaseCallback

from sb3_adrqn import ADRQN
from sb3_adrqn.envs import make_flicker_env

SMALL = dict(lstm_hidden_size=16, action_embedding_dim=8)
FAST = dict(learning_starts=50, buffer_size=2000, target_update_interval=100, batch_size=8, gradient_steps=1, train_freq=2)


class Recorder(BaseCallback):
    def __init__(self):
        super().__init__()
        self.actions, self.rewards = [], []

    def _on_step(self):
        self.actions.append(np.array(self.locals["actions"]))
        self.rewards.append(np.array(self.locals["rewards"]))
        return True


@pytest.mark.parametrize("n_envs", [1, 3])
def test_same_seed_same_actions_and_rewards(n_envs):
    runs = []
    for _ in range(2):
        env = make_flicker_env("CartPole-v1", n_envs=n_envs, flicker_prob=0.5, seed=7)
        model = ADRQN("MlpLstmPolicy", env, policy_kwargs=SMALL, seed=7, device="cpu", **FAST)
        recorder = Recorder()
        model.learn(300, callback=recorder)
        runs.append((np.array(recorder.actions), np.array(recorder.rewards), model))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    for p, q in zip(runs[0][2].policy.parameters(), runs[1][2].policy.parameters(), strict=True):
        assert (p == q).all()


def test_keyboard_interrupt_keeps_a_usable_model(tmp_path):
    env = make_flicker_env("CartPole-v1", flicker_prob=0.5, seed=0)
    model = ADRQN("MlpLstmPolicy", env, policy_kwargs=SMALL, **FAST)
    with pytest.raises(KeyboardInterrupt):
        model.learn(1000, callback=InterruptAt(at=250))
    # The step in flight when the interrupt came (from a callback) was finished: stored, counted, nothing half-done.
    assert model.replay_buffer.size() == 250 and model.num_timesteps == 250 and model._n_calls == 250
    stored = model.replay_buffer.observations["obs"][:250].copy()
    model.save(tmp_path / "model.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    model.learn(100, reset_num_timesteps=False)
    np.testing.assert_array_equal(model.replay_buffer.observations["obs"][:250], stored)
    loaded = ADRQN.load(tmp_path / "model.zip", env=env)
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    loaded.learn(100, reset_num_timesteps=False)
    assert loaded.replay_buffer.size() == loaded.num_timesteps == 350


def test_sigint_during_add_is_deferred_until_the_step_is_written():
    env = make_flicker_env("CartPole-v1", seed=0)
    model = ADRQN("MlpLstmPolicy", env, policy_kwargs=SMALL, stored_state=False, **FAST)  # add() without acting states
    buffer = model.replay_buffer
    obs = env.reset()
    original = buffer._write

    def write_and_interrupt(*args):
        os.kill(os.getpid(), signal.SIGINT)  # arrives in the middle of the write
        original(*args)

    buffer._write = write_and_interrupt
    # Python's own Ctrl-C handler, whatever an earlier test of the session left (an ignored SIGINT is never deferred:
    # the deferral only wraps a callable handler).
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            buffer.add(obs, obs, np.array([1]), np.array([1.0]), np.array([False]), [{}])
            # With other threads in the process the signal may reach Python's handler a few bytecodes after the
            # write: give it the time to, still inside this block.
            for _ in range(200):
                time.sleep(0.005)
    finally:
        signal.signal(signal.SIGINT, previous)
    assert buffer.size() == 1 and buffer.actions[0, 0] == 1  # the whole step landed, then the interrupt


def test_replay_buffer_from_another_configuration(tmp_path):
    env = make_flicker_env("CartPole-v1", seed=0)
    model = ADRQN("MlpLstmPolicy", env, policy_kwargs=SMALL, **FAST)
    model.learn(100)
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    other = ADRQN("MlpLstmPolicy", env, policy_kwargs=SMALL, sequence_length=5, **FAST)
    kept = other.replay_buffer
    with pytest.raises(ValueError, match="sequence_length is 10 in the file but 5"):
        other.load_replay_buffer(tmp_path / "buffer.pkl")
    assert other.replay_buffer is kept
    acrobot = ADRQN("MlpLstmPolicy", make_flicker_env("Acrobot-v1", seed=0), policy_kwargs=SMALL, **FAST)
    with pytest.raises(ValueError, match="observation_space"):
        acrobot.load_replay_buffer(tmp_path / "buffer.pkl")


def test_truncated_or_corrupted_zip(tmp_path):
    model = ADRQN("MlpLstmPolicy", make_flicker_env("CartPole-v1"), policy_kwargs=SMALL)
    model.save(tmp_path / "good.zip")
    data = (tmp_path / "good.zip").read_bytes()
    (tmp_path / "truncated.zip").write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="truncated.zip"):
        ADRQN.load(tmp_path / "truncated.zip")
    (tmp_path / "garbage.zip").write_bytes(b"not a model at all")
    with pytest.raises(ValueError, match="garbage.zip"):
        ADRQN.load(tmp_path / "garbage.zip")


def test_batch_larger_than_the_stored_windows_warns_and_trains():
    env = make_flicker_env("CartPole-v1", seed=0)
    model = ADRQN("MlpLstmPolicy", env, policy_kwargs=SMALL, learning_starts=5, batch_size=64, train_freq=1, gradient_steps=1)
    with pytest.warns(UserWarning, match="sampled with replacement"):
        model.learn(20)
    assert model._n_updates > 0


def test_nan_reward_is_named():
    import gymnasium as gym

    class NanReward(gym.Wrapper):
        def step(self, action):
            obs, _, terminated, truncated, info = self.env.step(action)
            return obs, float("nan"), terminated, truncated, info

    from stable_baselines3.common.env_util import make_vec_env

    from sb3_adrqn.wrappers import PrevActionWrapper

    env = make_vec_env("CartPole-v1", wrapper_class=lambda e: PrevActionWrapper(NanReward(e)))
    model = ADRQN("MlpLstmPolicy", env, policy_kwargs=SMALL, **FAST)
    with pytest.raises(ValueError, match="Non-finite reward"):
        model.learn(10)
