"""Resume equals uninterrupted: save → load (in a fresh process) → learn gives the run that never stopped."""

import json
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from resume_worker import ENV
from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack

from sb3_adrqn import DRQN
from sb3_adrqn.common import env_state
from sb3_adrqn.envs import make_flicker_env

WORKER = Path(__file__).with_name("resume_worker.py")


def run_worker(*args):
    """A run in a fresh process (as a resumed job would be), so that nothing in this process can leak into it."""
    subprocess.run([sys.executable, str(WORKER), *map(str, args)], check=True, capture_output=True, text=True)


def result(folder, name):
    data = json.loads((folder / f"{name}.json").read_text())
    data["params"] = dict(np.load(folder / f"{name}.npz"))
    return data


def assert_same_run(resumed, uninterrupted):
    for key in ("num_timesteps", "episodes", "n_updates", "n_calls", "exploration_rate", "buffer_size"):
        assert resumed[key] == uninterrupted[key], key
    # The Monitors played the same episodes: those the checkpoint counted, then the same ones since the resume.
    for start, since, full in zip(
        resumed["monitor_offset"], resumed["monitor_episodes"], uninterrupted["monitor_episodes"], strict=True
    ):
        assert start > 0 and start + len(since) == len(full) and since == full[start:]
    for name, value in uninterrupted["params"].items():
        np.testing.assert_allclose(resumed["params"][name], value, rtol=0, atol=1e-6, err_msg=name)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """One run of TOTAL transitions, checkpointing (model + replay buffer) every 50 VecEnv steps."""
    folder = tmp_path_factory.mktemp("checkpoints")
    run_worker("uninterrupted", folder)
    return folder


def test_save_load_in_a_fresh_process_continues_exactly(tmp_path):
    run_worker("constant", tmp_path)  # TOTAL transitions in one learn()
    run_worker("first", tmp_path)  # TOTAL / 2, save the model and the replay buffer
    run_worker("second", tmp_path)  # load both in a fresh process, learn the rest
    assert_same_run(result(tmp_path, "second"), result(tmp_path, "constant"))


@pytest.mark.parametrize("steps", [200, 300])  # the last step of a rollout (train_freq 4) and the middle of one
def test_checkpoint_callback_resume_continues_exactly(steps, uninterrupted):
    run_worker("checkpoint", uninterrupted, steps)
    # The checkpoint holds the step it was saved on: its transition is in the buffer.
    loaded = json.loads((uninterrupted / f"loaded_{steps}.json").read_text())
    assert loaded["num_timesteps"] == steps and loaded["buffer_size"] * 2 == steps
    assert_same_run(result(uninterrupted, f"checkpoint_{steps}"), result(uninterrupted, "full"))


def test_resuming_a_resumed_run_mid_rollout_continues_exactly(uninterrupted):
    run_worker("twice", uninterrupted)
    assert_same_run(result(uninterrupted, "twice"), result(uninterrupted, "full"))


def test_unsupported_env_falls_back_to_a_reset_with_a_warning(tmp_path):
    def stacked():
        return VecFrameStack(DummyVecEnv([lambda: gym.make("CartPole-v1")]), 2)  # its frame stack is not saved

    model = DRQN(
        "MlpLstmPolicy",
        stacked(),
        policy_kwargs=dict(lstm_hidden_size=16),
        learning_starts=50,
        buffer_size=1000,
        batch_size=8,
        seed=0,
    )
    model.learn(100)
    model.save(tmp_path / "model.zip")
    loaded = DRQN.load(tmp_path / "model.zip", env=stacked())
    with pytest.warns(UserWarning, match="VecFrameStack keeps state.*restarts its episodes"):
        loaded.learn(50, reset_num_timesteps=False)
    assert loaded.num_timesteps >= 150


def test_env_state_round_trip_and_mismatch():
    venv = make_flicker_env(seed=5, **ENV)
    venv.reset()
    for _ in range(7):
        venv.step(np.array([0, 1]))
    state = json.loads(json.dumps(env_state.get_vec_env_state(venv)))  # plain JSON
    other = make_flicker_env(seed=6, **ENV)
    env_state.set_vec_env_state(other, state)
    actions = np.array([1, 0])
    for _ in range(30):  # both continue identically (flicker, dynamics, time limit, Monitor)
        a, b = venv.step(actions), other.step(actions)
        for x, y in zip(a[:3], b[:3], strict=True):
            np.testing.assert_array_equal(x["obs"] if isinstance(x, dict) else x, y["obs"] if isinstance(y, dict) else y)
    with pytest.raises(env_state.EnvStateUnsupported, match="2 envs"):
        env_state.set_vec_env_state(make_flicker_env("CartPole-v1", n_envs=3), state)
    with pytest.raises(env_state.EnvStateUnsupported, match="built of"):
        env_state.set_vec_env_state(make_flicker_env("CartPole-v1", n_envs=2, flicker_prob=0.0), state)


class PatchedTimeLimit(env_state.TimeLimit):
    """Stands for the class that rl_zoo3.gym_patches installs (same name, same state)."""


def test_env_state_treats_rl_zoo_patched_time_limit_as_time_limit():
    """rl_zoo3 swaps gymnasium's TimeLimit for its subclass on import: a snapshot taken with either one restores into
    the other (same state), but not into an env built of other layers."""

    def make(time_limit, seed):
        venv = DummyVecEnv([lambda: time_limit(gym.make("CartPole-v1").unwrapped, max_episode_steps=40)])
        venv.seed(seed)
        venv.reset()
        return venv

    for saved_with, restored_with in ((PatchedTimeLimit, env_state.TimeLimit), (env_state.TimeLimit, PatchedTimeLimit)):
        venv = make(saved_with, 1)
        for _ in range(25):
            venv.step(np.array([0]))
        state = json.loads(json.dumps(env_state.get_vec_env_state(venv)))
        assert state["envs"][0][0]["class"] == "TimeLimit"
        other = make(restored_with, 2)
        env_state.set_vec_env_state(other, state)
        assert other.envs[0]._elapsed_steps == venv.envs[0]._elapsed_steps > 0
        for _ in range(60):  # the same steps, episode ends and resets
            a, b = venv.step(np.array([1])), other.step(np.array([1]))
            for x, y in zip(a[:3], b[:3], strict=True):
                np.testing.assert_array_equal(x, y)
    plain = DummyVecEnv([lambda: gym.make("CartPole-v1").unwrapped])
    with pytest.raises(env_state.EnvStateUnsupported, match="built of"):
        env_state.set_vec_env_state(plain, state)


class OneStepEnv(gym.Env):
    """Episodes of one step, with its state as plain data (get_state/set_state)."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(2, dtype=np.float32), {}

    def step(self, action):
        return np.zeros(2, dtype=np.float32), 1.0, True, False, {}

    def get_state(self):
        return {}

    def set_state(self, state):
        pass


def test_checkpoint_size_stays_bounded_over_thousands_of_episodes(tmp_path):
    """The resume state keeps the Monitors' running episodes and episode counts, not a list of every episode."""
    from stable_baselines3.common.monitor import Monitor

    from sb3_adrqn.adrqn import resume

    def make():
        return DummyVecEnv([lambda: Monitor(OneStepEnv())])

    model = DRQN(
        "MlpLstmPolicy",
        make(),
        policy_kwargs=dict(lstm_hidden_size=8),
        learning_starts=10**6,
        buffer_size=100,
        train_freq=4,  # learn() stops at the asked episode counts (multiples of 4)
        seed=0,
        device="cpu",
    )
    sizes = {}
    for episodes in (200, 3000):
        model.learn(episodes - model.num_timesteps, reset_num_timesteps=False)
        state = resume.capture(model)
        assert state["monitor_episodes"] == [episodes] and "unsupported" not in state
        assert len(json.dumps(state["env"])) < 4000  # it held 3 floats per episode
        model.save(tmp_path / f"model_{episodes}.zip")
        sizes[episodes] = (len(json.dumps(state)), (tmp_path / f"model_{episodes}.zip").stat().st_size)
    assert abs(sizes[3000][0] - sizes[200][0]) < 200 and abs(sizes[3000][1] - sizes[200][1]) < 1000, sizes
    # The count goes on over resumes (the CLI keeps that many Monitor rows); the lists restart at the resume.
    loaded = DRQN.load(tmp_path / "model_3000.zip", env=make(), device="cpu")
    loaded.learn(5, reset_num_timesteps=False)
    monitor = loaded.get_env().envs[0]
    since = loaded.num_timesteps - 3000  # whole rollouts of train_freq steps
    assert monitor.get_episode_rewards() == [1.0] * since and monitor.get_total_steps() == loaded.num_timesteps
    assert resume.capture(loaded)["monitor_episodes"] == [loaded.num_timesteps]
