import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_adrqn.envs import make_flicker_env, pomdp_wrapper
from sb3_adrqn.wrappers import FlickerObservation, PrevActionWrapper


def _blank_count(env, n_steps, seed):
    obs, info = env.reset(seed=seed)
    flags = [info["obscured"]]
    for _ in range(n_steps):
        obs, _, terminated, truncated, info = env.step(env.action_space.sample())
        flags.append(info["obscured"])
        assert info["obscured"] == (not np.any(obs)) or not np.any(obs)
        if info["obscured"]:
            assert not np.any(obs) and obs.dtype == env.observation_space.dtype
        if terminated or truncated:
            obs, info = env.reset()
            flags.append(info["obscured"])
    return np.array(flags)


@pytest.mark.parametrize("prob", [0.2, 0.5, 0.8])
def test_blank_rate_within_binomial_bounds(prob):
    env = FlickerObservation(gym.make("CartPole-v1"), flicker_prob=prob)
    env.action_space.seed(0)
    flags = _blank_count(env, 4000, seed=0)
    n = len(flags)
    # 5 standard deviations: fails with probability < 1e-6 for a correct wrapper.
    assert abs(flags.mean() - prob) < 5 * np.sqrt(prob * (1 - prob) / n)


def test_unblanked_frames_are_untouched():
    base = gym.make("CartPole-v1")
    env = FlickerObservation(gym.make("CartPole-v1"), flicker_prob=0.5)
    obs_b, _ = base.reset(seed=3)
    obs_f, info = env.reset(seed=3)
    for _ in range(50):
        if not info["obscured"]:
            np.testing.assert_array_equal(obs_b, obs_f)
        obs_b, _, term, trunc, _ = base.step(1)
        obs_f, _, term_f, _, info = env.step(1)
        assert term == term_f  # the wrapper does not change the dynamics or the env's random stream
        if term or trunc:
            break


def test_seeding_is_reproducible():
    a = FlickerObservation(gym.make("CartPole-v1"), 0.5)
    b = FlickerObservation(gym.make("CartPole-v1"), 0.5)
    a.action_space.seed(1)
    b.action_space.seed(1)
    np.testing.assert_array_equal(_blank_count(a, 300, seed=7), _blank_count(b, 300, seed=7))
    c = FlickerObservation(gym.make("CartPole-v1"), 0.5)
    c.action_space.seed(1)
    assert not np.array_equal(_blank_count(a, 300, seed=7), _blank_count(c, 300, seed=8))


def test_p0_and_p1():
    never = FlickerObservation(gym.make("CartPole-v1"), 0.0)
    always = FlickerObservation(gym.make("CartPole-v1"), 1.0)
    assert not _blank_count(never, 200, seed=0).any()
    assert _blank_count(always, 200, seed=0).all()


@pytest.mark.parametrize("prob", [-0.1, 1.5, float("nan"), "abc", None])
def test_bad_probability(prob):
    with pytest.raises(ValueError, match="flicker_prob"):
        FlickerObservation(gym.make("CartPole-v1"), prob)
    with pytest.raises(ValueError, match="flicker_prob"):
        pomdp_wrapper(prob)


def test_unblankable_space():
    with pytest.raises(ValueError, match="Box"):
        FlickerObservation(gym.make("FrozenLake-v1"), 0.5)

    class Positive(gym.Env):
        observation_space = spaces.Box(1.0, 2.0, shape=(2,))
        action_space = spaces.Discrete(2)

    with pytest.raises(ValueError, match="zero"):
        FlickerObservation(Positive(), 0.5)


def test_prev_action_space_and_values():
    env = PrevActionWrapper(gym.make("CartPole-v1"))
    assert isinstance(env.observation_space, spaces.Dict)
    assert env.observation_space["prev_action"] == spaces.Discrete(2)
    assert env.observation_space["obs"] == gym.make("CartPole-v1").observation_space
    obs, _ = env.reset(seed=0)
    assert obs["prev_action"] == 0
    assert env.observation_space.contains(obs)
    for action in [1, 1, 0, 1]:
        obs, *_ = env.step(action)
        assert obs["prev_action"] == action
        assert env.observation_space.contains(obs)


def test_prev_action_custom_noop_and_errors():
    env = PrevActionWrapper(gym.make("CartPole-v1"), noop_action=1)
    assert env.reset(seed=0)[0]["prev_action"] == 1
    with pytest.raises(ValueError, match="Discrete"):
        PrevActionWrapper(gym.make("Pendulum-v1"))
    with pytest.raises(ValueError, match="noop_action"):
        PrevActionWrapper(gym.make("CartPole-v1"), noop_action=5)


def test_prev_action_merges_dict_spaces():
    class DictEnv(gym.Env):
        observation_space = spaces.Dict({"a": spaces.Box(-1, 1, (2,)), "b": spaces.Discrete(3)})
        action_space = spaces.Discrete(4)

        def reset(self, *, seed=None, options=None):
            return self.observation_space.sample(), {}

        def step(self, action):
            return self.observation_space.sample(), 0.0, False, False, {}

    env = PrevActionWrapper(DictEnv())
    assert set(env.observation_space.spaces) == {"a", "b", "prev_action"}
    obs, *_ = env.step(3)
    assert obs["prev_action"] == 3


def test_prev_action_under_vecenv_auto_reset():
    venv = DummyVecEnv([lambda: PrevActionWrapper(gym.make("CartPole-v1"))])
    venv.seed(0)
    obs = venv.reset()
    assert obs["prev_action"][0] == 0
    episodes = 0
    while episodes < 3:
        obs, _, dones, infos = venv.step(np.array([1]))
        if dones[0]:
            episodes += 1
            assert obs["prev_action"][0] == 0  # first observation of the new episode carries the no-op
            assert infos[0]["terminal_observation"]["prev_action"] == 1
        else:
            assert obs["prev_action"][0] == 1


def test_make_flicker_env_order_and_seed():
    venv = make_flicker_env("CartPole-v1", n_envs=2, flicker_prob=1.0, seed=0)
    obs = venv.reset()
    assert not obs["obs"].any()  # flicker inside: observations blanked...
    obs, *_ = venv.step(np.array([1, 0]))
    np.testing.assert_array_equal(obs["prev_action"], [1, 0])  # ...actions never obscured
    drqn_env = make_flicker_env("CartPole-v1", n_envs=1, flicker_prob=0.5, prev_action=False)
    assert isinstance(drqn_env.observation_space, spaces.Box)


def test_prev_reward_option():
    env = PrevActionWrapper(gym.make("CartPole-v1"), prev_reward=True)
    assert env.observation_space["prev_reward"].shape == (1,)
    obs, _ = env.reset(seed=0)
    assert obs["prev_reward"][0] == 0.0 and env.observation_space.contains(obs)
    obs, reward, *_ = env.step(1)
    assert obs["prev_reward"][0] == reward == 1.0 and obs["prev_action"] == 1


def test_registered_pomdp_ids():
    import sb3_adrqn  # noqa: F401  (registers the ids)

    env = gym.make("FlickerCartPole-v1", flicker_prob=1.0)
    obs, info = env.reset(seed=0)
    assert info["obscured"] and not obs.any()
    novel = gym.make("CartPoleNoVel-v1")
    obs, _ = novel.reset(seed=0)
    for _ in range(3):
        assert obs[1] == 0 and obs[3] == 0 and obs[0] != 0  # velocities masked, positions kept
        obs, *_ = novel.step(1)
    pytest.importorskip("minatar")
    minatar = gym.make("FlickerMinAtar/Breakout-v1", flicker_prob=0.0)
    frame, _ = minatar.reset(seed=0)
    assert frame.dtype == np.uint8 and set(np.unique(frame)) <= {0, 255} and frame.any()
