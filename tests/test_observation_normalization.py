"""policy_kwargs normalize_observations: VecNormalize's running statistics inside the policy, saved with it."""

import copy

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from callbacks import InterruptAt
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_adrqn import ADRQN, DRQN
from sb3_adrqn.common.normalization import RunningObservationNormalizer
from sb3_adrqn.wrappers import PrevActionWrapper

NORMALIZED = dict(normalize_observations=True)


def make_env(env_id: str = "CartPoleNoVel-v1", n_envs: int = 1):
    return make_vec_env(env_id, n_envs=n_envs, seed=0, wrapper_class=PrevActionWrapper)


def model(n_envs: int = 1, cls=ADRQN, env=None, **kwargs):
    settings = dict(learning_starts=100, train_freq=4, gradient_steps=1, batch_size=16, average_tau=0.01, seed=0)
    policy_kwargs = kwargs.pop("policy_kwargs", NORMALIZED)
    env = make_env(n_envs=n_envs) if env is None else env
    return cls("MlpLstmPolicy", env, policy_kwargs=policy_kwargs, **{**settings, **kwargs})


def test_statistics_and_normalisation_are_vecnormalize_s():
    rng = np.random.default_rng(0)
    ours, sb3 = RunningObservationNormalizer((3,)), RunningMeanStd(shape=(3,))
    for n in (1, 5, 2, 17):
        batch = rng.normal(2.0, 3.0, size=(n, 3))
        ours.update(batch)
        sb3.update(batch)
    np.testing.assert_allclose(ours.mean.numpy(), sb3.mean, rtol=1e-12)
    np.testing.assert_allclose(ours.var.numpy(), sb3.var, rtol=1e-12)
    assert ours.count.item() == pytest.approx(sb3.count)
    x = rng.normal(0.0, 40.0, size=(4, 3)).astype(np.float32)
    expected = np.clip((x - sb3.mean) / np.sqrt(sb3.var + 1e-8), -10.0, 10.0)  # VecNormalize._normalize_obs
    np.testing.assert_allclose(ours(th.as_tensor(x)).numpy(), expected, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("n_envs", [1, 2])
def test_every_stored_step_updates_the_statistics_once_and_predict_none(n_envs):
    agent = model(n_envs)
    agent.learn(200)
    normalizer = agent.policy.observation_normalizer
    assert normalizer is not None
    steps = agent.num_timesteps
    assert normalizer.count.item() == pytest.approx(steps + 1e-4)
    # The statistics are those of the observations the envs returned (the previous action left out): every stored
    # row but the first reset's, and the observations the next step starts from.
    rows = agent.replay_buffer.observations["obs"][1 : steps // n_envs].reshape(-1, 4)
    returned = np.concatenate([rows, agent._last_obs["obs"].reshape(-1, 4)]).astype(np.float64)
    assert returned.shape[0] == steps
    np.testing.assert_allclose(normalizer.mean.numpy(), returned.sum(axis=0) / (steps + 1e-4), rtol=1e-6)
    before = normalizer.mean.clone(), normalizer.count.clone()
    obs = agent.get_env().reset()
    agent.predict(obs, deterministic=True)
    agent.predict(obs, deterministic=False)
    assert th.equal(before[0], normalizer.mean) and th.equal(before[1], normalizer.count)


def test_every_network_of_the_policy_normalises_with_one_set_of_statistics():
    agent = model()
    policy = agent.policy
    normalizer = policy.observation_normalizer
    assert policy.q_net.observation_normalizer is normalizer
    assert policy.q_net_target.observation_normalizer is normalizer
    assert policy.q_net_average is not None and policy.q_net_average.observation_normalizer is normalizer
    keys = [k for k in policy.state_dict() if "normalizer" in k]
    assert keys == ["observation_normalizer.mean", "observation_normalizer.var", "observation_normalizer.count"]


def test_the_networks_see_the_normalised_observations():
    agent = model()
    agent.learn(200)
    q_net, normalizer = agent.q_net, agent.policy.observation_normalizer
    obs = {"obs": th.randn(3, 5, 4) * 0.05, "prev_action": th.randint(0, 2, (3, 5)).float()}
    with th.no_grad():
        normalised = q_net.q_values_sequence(obs)
        q_net.share_observation_normalizer(None)
        raw = q_net.q_values_sequence(obs)
        by_hand = q_net.q_values_sequence({**obs, "obs": normalizer(obs["obs"])})
        q_net.share_observation_normalizer(normalizer)
    assert th.allclose(normalised, by_hand) and not th.allclose(normalised, raw)


def test_save_load_keeps_the_statistics_and_the_predictions(tmp_path):
    agent = model()
    agent.learn(300)
    agent.save(tmp_path / "model.zip")
    loaded = ADRQN.load(tmp_path / "model.zip", env=make_env())
    assert loaded.policy_kwargs["normalize_observations"] is True
    for name in ("mean", "var", "count"):
        assert th.equal(
            getattr(agent.policy.observation_normalizer, name), getattr(loaded.policy.observation_normalizer, name)
        )
    obs, state, starts = agent.get_env().reset(), None, np.ones(1, dtype=bool)
    loaded_state = None
    for _ in range(20):
        action, state = agent.predict(obs, state, starts, deterministic=True)
        loaded_action, loaded_state = loaded.predict(obs, loaded_state, starts, deterministic=True)
        assert np.array_equal(action, loaded_action) and np.array_equal(state[0], loaded_state[0])
        obs, _, dones, _ = agent.get_env().step(action)
        starts = dones


def test_a_checkpoint_continues_exactly(tmp_path):
    """A save at 300 steps (model and replay buffer), loaded and trained to 600, gives one learn(600)'s statistics and
    weights (ε and β constant: SB3's schedules follow each learn call's total)."""
    constant = dict(exploration_initial_eps=0.1, exploration_final_eps=0.1, priority_beta=1.0)
    whole = model(env=make_env("FlickerCartPole-v1"), **constant)  # its env state is saved (NoVel's mask's is not)
    whole.learn(600)
    first = model(env=make_env("FlickerCartPole-v1"), **constant)
    first.learn(300)
    first.save(tmp_path / "model.zip")
    first.save_replay_buffer(tmp_path / "buffer.pkl")
    resumed = ADRQN.load(tmp_path / "model.zip", env=make_env("FlickerCartPole-v1"))
    resumed.load_replay_buffer(tmp_path / "buffer.pkl")
    resumed.learn(300, reset_num_timesteps=False)
    whole_state, resumed_state = whole.policy.state_dict(), resumed.policy.state_dict()
    assert list(whole_state) == list(resumed_state)
    assert all(th.equal(whole_state[k], resumed_state[k]) for k in whole_state)
    assert resumed.policy.observation_normalizer.count.item() == pytest.approx(600 + 1e-4)


def test_a_save_in_the_middle_of_a_step_and_an_interrupt_count_each_step_once(tmp_path):
    class SaveAt(BaseCallback):  # SB3 runs the callbacks before it stores the step: the save stores it first
        def _on_step(self) -> bool:
            if self.n_calls == 150:
                self.model.save(tmp_path / "mid.zip")
            return True

    agent = model()
    agent.learn(200, callback=SaveAt())
    assert agent.policy.observation_normalizer.count.item() == pytest.approx(agent.num_timesteps + 1e-4)
    saved = ADRQN.load(tmp_path / "mid.zip")
    assert saved.num_timesteps == 150
    assert saved.policy.observation_normalizer.count.item() == pytest.approx(150 + 1e-4)
    interrupted = model()
    with pytest.raises(KeyboardInterrupt):
        interrupted.learn(200, callback=InterruptAt(123))  # after env.step: the step is finished
    assert interrupted.num_timesteps == 123
    assert interrupted.policy.observation_normalizer.count.item() == pytest.approx(123 + 1e-4)
    interrupted.learn(100, reset_num_timesteps=False)
    assert interrupted.policy.observation_normalizer.count.item() == pytest.approx(interrupted.num_timesteps + 1e-4)


def test_ddrqn_with_vecnormalize_and_a_deep_copy():
    from stable_baselines3.common.vec_env import VecNormalize

    from sb3_adrqn import DDRQN

    env = VecNormalize(make_env(n_envs=2), norm_obs_keys=["obs"], norm_reward=False)
    agent = model(cls=DDRQN, env=env)
    agent.learn(200)
    normalizer = agent.policy.observation_normalizer
    assert normalizer.count.item() == pytest.approx(agent.num_timesteps + 1e-4)
    # The policy's statistics are of the observations it sees: VecNormalize's output, of about unit variance (the raw
    # cart positions of these episodes vary by a few hundredths).
    stored = agent.replay_buffer.observations["obs"][:100, :, 0]  # the buffer keeps the original observations (SB3)
    assert 0.2 < float(normalizer.var[0]) < 5.0 and float(np.var(stored)) < 0.05
    copied = copy.deepcopy(agent.q_net)  # a copy alone takes the statistics as they are ...
    assert copied.observation_normalizer is not normalizer and th.equal(copied.observation_normalizer.mean, normalizer.mean)
    copied.share_observation_normalizer(normalizer)  # ... and follows the policy's once given them back
    assert copied.observation_normalizer is normalizer


def test_drqn_on_a_box_without_the_previous_action():
    agent = model(cls=DRQN, env=make_vec_env("CartPoleNoVel-v1", n_envs=1, seed=0))
    agent.learn(150)
    assert agent.policy.observation_normalizer.mean.shape == (4,)
    assert agent.policy.observation_normalizer.count.item() == pytest.approx(agent.num_timesteps + 1e-4)


def test_off_by_default_and_unsaved_when_off():
    agent = model(policy_kwargs={})
    assert agent.policy.observation_normalizer is None
    assert not any("normalizer" in k for k in agent.policy.state_dict())


class ImageEnv(gym.Env):
    observation_space = spaces.Box(0, 255, (36, 36, 1), dtype=np.uint8)
    action_space = spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, False, {}


class DictEnv(ImageEnv):
    observation_space = spaces.Dict({"position": spaces.Box(-1, 1, (2,)), "goal": spaces.Discrete(3)})


@pytest.mark.parametrize("env_class", [ImageEnv, DictEnv])
def test_an_observation_it_cannot_normalise_is_named(env_class):
    env = DummyVecEnv([lambda: PrevActionWrapper(env_class())])
    policy = "CnnLstmPolicy" if env_class is ImageEnv else "MultiInputLstmPolicy"
    with pytest.raises(ValueError, match="normalize_observations=True normalises a Box of vector observations"):
        ADRQN(policy, env, policy_kwargs=NORMALIZED)
