"""
Plain envs, as an SB3 user has them: ADRQN and DDRQN on an env without the previous action, and ``predict`` /
``evaluate_policy`` on observations without it, where the state carries the previous action instead.
"""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from envs import TinyImageEnv
from gymnasium import spaces
from stable_baselines3.common.callbacks import CallbackList, EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

from sb3_adrqn import ADRQN, DDRQN, DRQN
from sb3_adrqn.common.env_state import get_vec_env_state
from sb3_adrqn.envs import make_flicker_env
from sb3_adrqn.wrappers import OBS_KEY, PREV_ACTION_KEY, FlickerObservation, PrevActionWrapper, VecPrevAction

SMALL = dict(lstm_hidden_size=16, action_embedding_dim=8)
FAST = dict(learning_starts=50, buffer_size=2000, target_update_interval=100, batch_size=8, gradient_steps=1, train_freq=2)


class CountEnv(gym.Env):
    """Box or Dict observations, ``Discrete(3, start)`` actions, episodes of 7 steps."""

    def __init__(self, dict_obs=False, start=0):
        self.action_space = spaces.Discrete(3, start=start)
        box = spaces.Box(-1, 1, (2,), np.float32)
        self.observation_space = spaces.Dict({"pos": box, "flag": spaces.Discrete(2)}) if dict_obs else box
        self.dict_obs = dict_obs

    def _obs(self):
        x = self.np_random.uniform(-1, 1, 2).astype(np.float32)
        return {"pos": x, "flag": int(self.t % 2)} if self.dict_obs else x

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        return self._obs(), float(action), False, self.t >= 7, {}


def trained(algo=ADRQN, env="FlickerCartPole-v1", steps=300, policy="MlpLstmPolicy", **kwargs):
    model = algo(policy, env, policy_kwargs=kwargs.pop("policy_kwargs", SMALL), seed=0, **FAST, **kwargs)
    return model.learn(steps)


def play_side_by_side(model, plain, wrapped, steps, deterministic=True, seed=3):
    """Step a plain env and the same env with PrevActionWrapper on the same seeds; both predicts must agree."""
    obs_plain, _ = plain.reset(seed=seed)
    obs_wrapped, _ = wrapped.reset(seed=seed)
    state_plain = state_wrapped = None
    start = np.ones(1, dtype=bool)
    episodes = 0
    for t in range(steps):
        np.random.seed(t)  # the same exploration coins on both sides
        action_plain, state_plain = model.predict(obs_plain, state_plain, start, deterministic=deterministic)
        np.random.seed(t)
        action_wrapped, state_wrapped = model.predict(obs_wrapped, state_wrapped, start, deterministic=deterministic)
        assert np.array_equal(action_plain, action_wrapped), t
        np.testing.assert_array_equal(state_plain[0], state_wrapped[0])
        np.testing.assert_array_equal(state_plain[1], state_wrapped[1])
        assert len(state_plain) == 3 and len(state_wrapped) == 2
        np.testing.assert_array_equal(state_plain[2], np.atleast_1d(action_plain))  # the action taken is carried
        obs_plain, _, terminated, truncated, _ = plain.step(action_plain)
        obs_wrapped, _, terminated_w, truncated_w, _ = wrapped.step(action_wrapped)
        assert (terminated, truncated) == (terminated_w, truncated_w)
        start = np.array([terminated or truncated])
        if start[0]:
            episodes += 1
            obs_plain, _ = plain.reset(seed=seed + episodes)
            obs_wrapped, _ = wrapped.reset(seed=seed + episodes)
    return episodes


@pytest.mark.parametrize("algo", [ADRQN, DDRQN])
@pytest.mark.parametrize("deterministic", [True, False])
def test_predict_on_plain_observations_matches_the_wrapped_env(algo, deterministic):
    model = trained(algo)
    model.exploration_rate = 0.5  # without deterministic, half the actions are random: they are carried too
    episodes = play_side_by_side(
        model, gym.make("FlickerCartPole-v1"), PrevActionWrapper(gym.make("FlickerCartPole-v1")), 200, deterministic
    )
    assert episodes >= 2  # episode starts (noop as the previous action) are crossed


def test_evaluate_policy_on_a_plain_env_scores_as_on_the_wrapped_one():
    model = trained(steps=600)
    plain = DummyVecEnv([lambda: gym.make("FlickerCartPole-v1")])
    wrapped = DummyVecEnv([lambda: PrevActionWrapper(gym.make("FlickerCartPole-v1"))])
    plain.seed(5)
    wrapped.seed(5)
    scores_plain, _ = evaluate_policy(model, plain, n_eval_episodes=4, return_episode_rewards=True, warn=False)
    scores_wrapped, _ = evaluate_policy(model, wrapped, n_eval_episodes=4, return_episode_rewards=True, warn=False)
    assert scores_plain == scores_wrapped


@pytest.mark.parametrize("deterministic", [True, False])
def test_several_plain_envs_each_carry_their_own_previous_action(deterministic):
    model = trained()
    model.exploration_rate = 0.5
    plain = make_flicker_env("CartPole-v1", n_envs=3, seed=1, prev_action=False)
    wrapped = make_flicker_env("CartPole-v1", n_envs=3, seed=1)
    obs_plain, obs_wrapped = plain.reset(), wrapped.reset()
    state_plain = state_wrapped = None
    starts = np.ones(3, dtype=bool)
    for t in range(60):
        np.random.seed(t)
        actions, state_plain = model.predict(obs_plain, state_plain, starts, deterministic=deterministic)
        np.random.seed(t)
        actions_w, state_wrapped = model.predict(obs_wrapped, state_wrapped, starts, deterministic=deterministic)
        np.testing.assert_array_equal(actions, actions_w)
        np.testing.assert_array_equal(state_plain[0], state_wrapped[0])
        np.testing.assert_array_equal(state_plain[2], actions)
        obs_plain, _, starts, _ = plain.step(actions)
        obs_wrapped, _, _, _ = wrapped.step(actions)
    assert starts is not None


@pytest.mark.parametrize("dict_obs", [False, True])
def test_dict_observations_and_actions_from_a_start(dict_obs):
    # Discrete(3, start=1): the noop is the space's start (0 is not an action); Dict observations get the extra key.
    policy = "MultiInputLstmPolicy" if dict_obs else "MlpLstmPolicy"
    model = trained(env=CountEnv(dict_obs, start=1), policy=policy, steps=200)
    assert model.policy.noop_action == 1 and model.get_env().get_attr("noop_action") == [1]
    episodes = play_side_by_side(model, CountEnv(dict_obs, start=1), PrevActionWrapper(CountEnv(dict_obs, start=1)), 40)
    assert episodes >= 5
    if dict_obs:
        obs, _ = CountEnv(True).reset(seed=0)
        with pytest.raises(ValueError, match="a key 'extra' that the space has not"):
            model.predict({**obs, "extra": 1}, None, np.ones(1, dtype=bool))


def test_an_env_instance_without_the_previous_action_is_wrapped_and_its_copy_still_evaluates():
    # As with SB3's DQN("MlpPolicy", env): the user's env object, passed in and used again afterwards.
    for algo in (ADRQN, DDRQN):
        env = gym.make("FlickerCartPole-v1")
        model = trained(algo, env=env)
        assert set(model.observation_space.spaces) == {OBS_KEY, PREV_ACTION_KEY}
        mean, _ = evaluate_policy(model, env, n_eval_episodes=2, warn=False)  # the plain instance itself
        assert mean > 0


def test_a_vec_env_without_the_previous_action_gets_vec_prev_action():
    venv = make_vec_env("CartPole-v1", n_envs=2, seed=0)
    model = ADRQN("MlpLstmPolicy", venv, policy_kwargs=SMALL, seed=0, **FAST)
    assert isinstance(model.get_env(), VecPrevAction)
    model.learn(400)
    buffer = model.replay_buffer
    within = buffer.dones[:199] == 0  # step t + 1 continues the episode of step t: its previous action is t's action
    np.testing.assert_array_equal(buffer.observations["prev_action"][1:200][within], buffer.actions[:199][within])
    restarted = buffer.dones[:199] == 1
    assert restarted.any() and (buffer.observations["prev_action"][1:200][restarted] == 0).all()  # the noop
    mean, _ = evaluate_policy(model, venv, n_eval_episodes=2, warn=False)  # the user's plain VecEnv
    assert mean > 0
    get_vec_env_state(model.get_env())  # no state of its own: an exact-resume snapshot reads through it


def test_vec_prev_action_gives_what_prev_action_wrapper_gives():
    plain = make_vec_env("CartPole-v1", n_envs=2, seed=4)
    wrapped = make_vec_env("CartPole-v1", n_envs=2, seed=4, wrapper_class=PrevActionWrapper)
    vec = VecPrevAction(plain)
    assert vec.observation_space == wrapped.observation_space
    obs, obs_w = vec.reset(), wrapped.reset()
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(120):
        for key in obs:
            np.testing.assert_array_equal(obs[key], obs_w[key])
        actions = rng.integers(0, 2, size=2)
        obs, _, dones, infos = vec.step(actions)
        obs_w, _, dones_w, infos_w = wrapped.step(actions)
        np.testing.assert_array_equal(dones, dones_w)
        for i in np.flatnonzero(dones):
            ends += 1
            for key in obs:
                np.testing.assert_array_equal(infos[i]["terminal_observation"][key], infos_w[i]["terminal_observation"][key])
    assert ends >= 2


def test_vec_prev_action_on_dict_observations_and_images():
    venv = make_vec_env(lambda: FlickerObservation(TinyImageEnv(), 0.5), n_envs=1, seed=0)
    model = ADRQN("CnnLstmPolicy", venv, policy_kwargs=dict(lstm_hidden_size=16), seed=0, **FAST)
    model.learn(120)
    plain_obs = venv.reset()
    actions, state = model.predict(plain_obs, None, np.ones(1, dtype=bool), deterministic=True)
    assert actions.shape == (1,) and len(state) == 3


def test_the_envs_noop_action_is_what_plain_observations_start_with(tmp_path):
    def wrapped_env():
        return PrevActionWrapper(gym.make("FlickerCartPole-v1"), noop_action=1)

    model = trained(env=make_vec_env(wrapped_env, n_envs=1, seed=0))
    assert model.policy.noop_action == 1 and model.policy_kwargs["noop_action"] == 1
    in_processes = ADRQN("MlpLstmPolicy", make_vec_env(wrapped_env, n_envs=2, vec_env_cls=SubprocVecEnv), **FAST)
    assert in_processes.policy.noop_action == 1
    in_processes.env.close()
    vec = ADRQN("MlpLstmPolicy", VecPrevAction(make_vec_env("FlickerCartPole-v1", n_envs=1), noop_action=1), **FAST)
    assert vec.policy.noop_action == 1  # a VecEnv wrapper, which SB3's get_attr does not see
    given = ADRQN("MlpLstmPolicy", gym.make("FlickerCartPole-v1"), policy_kwargs=dict(noop_action=1), **FAST)
    assert given.get_env().get_attr("noop_action") == [1]  # the wrapper it adds starts episodes as the policy does
    with pytest.raises(ValueError, match="contradicts the env"):
        ADRQN("MlpLstmPolicy", make_vec_env(wrapped_env, n_envs=1), policy_kwargs=dict(noop_action=0), **FAST)
    mixed = [wrapped_env, lambda: PrevActionWrapper(gym.make("FlickerCartPole-v1"))]
    with pytest.raises(ValueError, match="different previous actions"):
        ADRQN("MlpLstmPolicy", DummyVecEnv(mixed), **FAST)
    model.save(tmp_path / "model.zip")
    loaded = ADRQN.load(tmp_path / "model.zip")
    assert loaded.policy.noop_action == 1
    play_side_by_side(loaded, gym.make("FlickerCartPole-v1"), wrapped_env(), 60)
    assert trained().policy.noop_action == 0  # the wrapper's default: nothing added to policy_kwargs
    assert "noop_action" not in trained().policy_kwargs


def test_drqn_predicts_as_before_on_plain_observations():
    model = trained(DRQN, env="CartPole-v1")
    obs, _ = gym.make("CartPole-v1").reset(seed=0)
    _, state = model.predict(obs, None, np.ones(1, dtype=bool))
    assert len(state) == 2  # it is not fed the previous action: nothing to carry


def test_what_a_plain_observation_cannot_be_completed_with():
    model = trained()
    obs, _ = gym.make("FlickerCartPole-v1").reset(seed=0)
    start, middle = np.ones(1, dtype=bool), np.zeros(1, dtype=bool)
    _, state = model.predict(obs, None, start)
    with pytest.raises(ValueError, match="state has no previous action"):
        model.predict(obs, state[:2], middle)  # an (h, c) state in the middle of an episode
    with pytest.raises(ValueError, match="previous action of each of the 1 env"):
        model.predict(obs, (state[0], state[1], np.array([0, 1])), middle)
    with pytest.raises(ValueError, match="not actions of"):
        model.predict(obs, (state[0], state[1], np.array([5])), middle)
    model.predict(obs, state[:2], start)  # at an episode start the previous action is the noop: no state needed
    with pytest.raises(ValueError, match="expected an array"):
        model.predict({"obs": obs}, state, middle)
    rewarded = ADRQN("MlpLstmPolicy", make_flicker_env("CartPole-v1", prev_reward=True), policy_kwargs=SMALL, **FAST)
    with pytest.raises(ValueError, match="previous reward"):
        rewarded.predict(obs, None, start)


def test_vec_prev_action_refuses_what_it_cannot_do():
    with pytest.raises(ValueError, match="VecNormalize inside"):
        VecPrevAction(VecNormalize(make_vec_env("CartPole-v1", n_envs=1)))
    with pytest.raises(ValueError, match="VecNormalize inside"):
        ADRQN("MlpLstmPolicy", VecNormalize(make_vec_env("CartPole-v1", n_envs=1)))
    remedy = VecNormalize(make_vec_env("CartPole-v1", n_envs=1, wrapper_class=PrevActionWrapper), norm_obs_keys=["obs"])
    ADRQN("MlpLstmPolicy", remedy, **FAST).learn(60)  # what the message proposes works
    with pytest.raises(ValueError, match="Discrete action space"):
        VecPrevAction(make_vec_env("Pendulum-v1", n_envs=1))
    with pytest.raises(ValueError, match="noop_action=2"):
        VecPrevAction(make_vec_env("CartPole-v1", n_envs=1), noop_action=2)
    with pytest.raises(ValueError, match="already has a 'prev_action' key"):
        VecPrevAction(make_vec_env("CartPole-v1", n_envs=1, wrapper_class=PrevActionWrapper))


def test_load_into_a_plain_env_adds_the_previous_action(tmp_path):
    model = trained()
    model.save(tmp_path / "model.zip")
    for env in (gym.make("FlickerCartPole-v1"), make_vec_env("FlickerCartPole-v1", n_envs=2, seed=0)):
        loaded = ADRQN.load(tmp_path / "model.zip", env=env)  # SB3 would refuse the spaces as they differ
        assert loaded.get_env().observation_space == model.observation_space
        loaded.learn(100, reset_num_timesteps=False)
    positional = ADRQN.load(tmp_path / "model.zip", gym.make("FlickerCartPole-v1"))
    assert positional.get_env().observation_space == model.observation_space

    def wrapped_env():
        return PrevActionWrapper(gym.make("FlickerCartPole-v1"), noop_action=1)

    trained(env=make_vec_env(wrapped_env, n_envs=1, seed=0)).save(tmp_path / "noop1.zip")
    loaded = ADRQN.load(tmp_path / "noop1.zip", env=make_vec_env("FlickerCartPole-v1", n_envs=1, seed=0))
    assert loaded.get_env().noop_action == 1  # the saved policy's noop, so that training goes on as it began
    drqn = trained(DRQN, env="CartPole-v1")
    drqn.save(tmp_path / "drqn.zip")
    assert DRQN.load(tmp_path / "drqn.zip", env=gym.make("CartPole-v1")).observation_space == drqn.observation_space


def test_set_env_with_a_plain_env_adds_the_previous_action():
    model = trained()
    model.set_env(gym.make("FlickerCartPole-v1"))  # SB3's space check alone would refuse it
    assert model.get_env().observation_space == model.observation_space  # PrevActionWrapper inside SB3's DummyVecEnv
    model.learn(100, reset_num_timesteps=False)
    model.set_env(make_vec_env("FlickerCartPole-v1", n_envs=1, seed=2))
    assert isinstance(model.get_env(), VecPrevAction)
    model.learn(100, reset_num_timesteps=False)


def test_eval_callback_on_a_plain_eval_env(tmp_path):
    # The model added VecPrevAction to its env; the eval env gets it too, with the same no-op action, so that SB3's
    # EvalCallback finds envs of one type (it warned "not of the same type" before) and evaluates as training acts.
    model = ADRQN(
        "MlpLstmPolicy", make_vec_env("FlickerCartPole-v1", n_envs=2, seed=0), policy_kwargs=dict(SMALL, noop_action=1), **FAST
    )
    evaluation = EvalCallback(gym.make("FlickerCartPole-v1"), eval_freq=50, n_eval_episodes=2, log_path=str(tmp_path))
    with warnings.catch_warnings():
        warnings.filterwarnings("error", message="Training and eval env are not of the same type")
        model.learn(300, callback=evaluation)
    assert isinstance(evaluation.eval_env, VecPrevAction) and evaluation.eval_env.noop_action == 1
    scores = np.load(tmp_path / "evaluations.npz")["results"]
    assert scores.shape == (3, 2) and (scores > 0).all()


def test_eval_callbacks_in_lists_and_events_get_the_previous_action_once():
    model = ADRQN("MlpLstmPolicy", make_vec_env("FlickerCartPole-v1", n_envs=1, seed=0), policy_kwargs=SMALL, **FAST)
    inner = EvalCallback(make_vec_env("FlickerCartPole-v1", n_envs=1), eval_freq=100, n_eval_episodes=1)
    outer = EvalCallback(make_vec_env("FlickerCartPole-v1", n_envs=1), eval_freq=100, callback_after_eval=inner)
    ready = VecPrevAction(make_vec_env("FlickerCartPole-v1", n_envs=1))  # already has it: left as it is
    kept = EvalCallback(ready, eval_freq=100, n_eval_episodes=1)
    with warnings.catch_warnings():
        warnings.filterwarnings("error", message="Training and eval env are not of the same type")
        model.learn(200, callback=[CallbackList([outer]), kept])
    assert isinstance(inner.eval_env, VecPrevAction) and isinstance(outer.eval_env, VecPrevAction)
    assert kept.eval_env is ready
    model.learn(200, callback=outer, reset_num_timesteps=False)  # a second learn() does not wrap it twice
    assert not isinstance(outer.eval_env.venv, VecPrevAction)


def test_eval_envs_are_left_alone_where_the_model_added_no_wrapper():
    # DRQN feeds no previous action; an ADRQN given an env that has it already added nothing.
    drqn = DRQN("MlpLstmPolicy", make_vec_env("FlickerCartPole-v1", n_envs=1, seed=0), policy_kwargs=SMALL, **FAST)
    plain = make_vec_env("FlickerCartPole-v1", n_envs=1)
    evaluation = EvalCallback(plain, eval_freq=100, n_eval_episodes=1)
    drqn.learn(150, callback=evaluation)
    assert evaluation.eval_env is plain
    wrapped = make_vec_env("FlickerCartPole-v1", n_envs=1, seed=0, wrapper_class=PrevActionWrapper)
    adrqn = ADRQN("MlpLstmPolicy", wrapped, policy_kwargs=SMALL, **FAST)
    evaluation = EvalCallback(make_vec_env("FlickerCartPole-v1", n_envs=1), eval_freq=100, n_eval_episodes=1)
    adrqn.learn(150, callback=evaluation)
    assert not isinstance(evaluation.eval_env, VecPrevAction)
