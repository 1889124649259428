"""
The SB3 (and gymnasium) internals that :mod:`sb3_adrqn.adrqn.resume` relies on, as the installed versions have them:
a release that moves one fails the named test here rather than a user's resume.
"""

import inspect
import re

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import DummyVecEnv
from stable_baselines3.dqn import DQN

from sb3_adrqn.adrqn import resume


def _code_lines(function):
    return [line.strip() for line in inspect.getsource(function).splitlines()]


def test_collect_rollouts_has_the_local_variables_read_from_callbacks():
    names = OffPolicyAlgorithm.collect_rollouts.__code__.co_varnames
    for name in resume.ROLLOUT_LOCALS:
        assert name in names, name
    assert "callback.update_locals(locals())" in _code_lines(OffPolicyAlgorithm.collect_rollouts)


def test_collect_rollouts_runs_one_step_in_the_expected_order():
    source = inspect.getsource(OffPolicyAlgorithm.collect_rollouts)
    order = [
        "self._sample_action(",
        "env.step(",
        "self.num_timesteps += env.num_envs",
        "callback.on_step()",
        "self._update_info_buffer(infos, dones)",
        "self._store_transition(",
        "self._update_current_progress_remaining(self.num_timesteps, self._total_timesteps)",
        "self._on_step()",
        "self._episode_num += 1",
    ]
    positions = [source.find(piece) for piece in order]
    assert -1 not in positions, [piece for piece, at in zip(order, positions, strict=True) if at < 0]
    assert positions == sorted(positions)


def test_store_transition_sets_last_obs_after_adding_to_the_buffer():
    source = inspect.getsource(OffPolicyAlgorithm._store_transition)
    assert 0 <= source.find("replay_buffer.add(") < source.find("self._last_obs = new_obs")
    assert "self._last_original_obs" in source and "self._vec_normalize_env" in source


def test_collection_state_and_counters_are_attributes_of_the_algorithm():
    model = DQN("MlpPolicy", gym.make("CartPole-v1"), learning_starts=10, buffer_size=100, device="cpu")
    model.learn(20)
    for name in (
        "_last_obs",
        "_last_episode_starts",
        "_last_original_obs",
        "_vec_normalize_env",
        "_episode_num",
        "_total_timesteps",
        "_n_calls",
    ):
        assert hasattr(model, name), name
    assert model._n_calls == 20
    parameters = list(inspect.signature(BaseAlgorithm._update_current_progress_remaining).parameters)
    assert parameters == ["self", "num_timesteps", "total_timesteps"]


def test_dqn_on_step_counts_calls_updates_the_target_and_exploration():
    source = inspect.getsource(DQN._on_step)
    assert "self._n_calls += 1" in source and "self.exploration_rate" in source
    assert re.search(r"self\._n_calls % .*target_update_interval", source)


def test_callbacks_pass_locals_to_children():
    callback = resume.TrackStepLocals(resume.TrackStepLocals(None))  # any concrete BaseCallback
    assert "locals" in vars(callback) and callable(BaseCallback.update_child_locals)
    assert "self.update_child_locals(locals_)" in _code_lines(BaseCallback.update_locals)


def test_dummy_vec_env_keeps_the_seeds_and_options_of_the_next_reset():
    venv = DummyVecEnv([lambda: gym.make("CartPole-v1")] * 2)
    venv.seed(3)
    assert venv._seeds == [3, 4] and isinstance(venv._options, list) and len(venv._options) == 2


def test_monitor_keeps_episode_lists_and_the_running_episode():
    monitor = Monitor(gym.make("CartPole-v1"))
    for name in (*resume.MONITOR_EPISODE_LISTS, "rewards"):
        assert getattr(monitor, name) == [], name
    assert monitor.get_episode_rewards() is monitor.episode_returns
    assert monitor.get_episode_lengths() is monitor.episode_lengths
    assert monitor.get_episode_times() is monitor.episode_times


def test_discrete_space_keeps_its_generator_in_np_random():
    space = spaces.Discrete(3)
    assert space._np_random is None  # seeded lazily by the np_random property
    assert isinstance(space.np_random, np.random.Generator) and space._np_random is space.np_random
