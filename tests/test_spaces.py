"""Observation and action spaces (every observation space SB3's DQN takes, Discrete start), argument validation,
the checks of ``predict`` and SB3's conventions for policy and buffer arguments."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, CombinedExtractor, FlattenExtractor, NatureCNN
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_adrqn import ADRQN, DDRQN, DRQN
from sb3_adrqn.adrqn.policies import MlpLstmPolicy, MultiInputLstmPolicy
from sb3_adrqn.common.buffers import RecurrentSequenceReplayBuffer
from sb3_adrqn.common.torch_layers import PaperCNN, has_previous_action, split_observation_space
from sb3_adrqn.wrappers import PrevActionWrapper

SMALL = dict(lstm_hidden_size=16, action_embedding_dim=8)
FAST = dict(
    learning_starts=50,
    buffer_size=1000,
    batch_size=8,
    gradient_steps=1,
    train_freq=4,
    target_update_interval=100,
    sequence_length=4,
)
BOX = spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)
SMALL_CONVS = [(8, 2, 1), (8, 2, 1)]  # fit MiniGrid's 7x7 frames


class SpaceEnv(gym.Env):
    """Random observations from ``observation_space``; reward 1 for the action ``action_space.start``; 20 steps.
    An action outside ``action_space`` is an error, as in a strict env."""

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Discrete | None = None) -> None:
        self.observation_space = observation_space
        self.action_space = spaces.Discrete(3) if action_space is None else action_space
        self._t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if seed is not None:
            self.observation_space.seed(seed)
        self._t = 0
        return self.observation_space.sample(), {}

    def step(self, action):
        if not self.action_space.contains(int(np.asarray(action).item())):
            raise ValueError(f"action {action} is not in {self.action_space}")
        self._t += 1
        reward = float(int(action) == int(self.action_space.start))
        return self.observation_space.sample(), reward, False, self._t >= 20, {}


def make_env(observation_space, prev_action=True, action_space=None):
    def factory():
        env = SpaceEnv(observation_space, action_space or spaces.Discrete(3))
        return PrevActionWrapper(env, noop_action=int(env.action_space.start)) if prev_action else env

    env = DummyVecEnv([factory])
    env.seed(0)
    return env


def check_predict_and_reload(model, tmp_path, n_steps=12):
    """predict with state gives actions of the env's action space; a saved and loaded model predicts the same."""
    model.save(tmp_path / "model.zip")
    loaded = type(model).load(tmp_path / "model.zip", env=model.get_env())
    env = model.get_env()
    obs = env.reset()
    states = [None, None]
    starts = np.ones(env.num_envs, dtype=bool)
    for _ in range(n_steps):
        actions, states[0] = model.predict(obs, state=states[0], episode_start=starts, deterministic=True)
        again, states[1] = loaded.predict(obs, state=states[1], episode_start=starts, deterministic=True)
        np.testing.assert_array_equal(actions, again)
        np.testing.assert_array_equal(states[0][0], states[1][0])
        assert states[0][0].shape == (model.policy.n_lstm_layers, env.num_envs, model.policy.lstm_state_shape[1])
        assert np.all(np.isfinite(states[0][0]))
        assert all(model.action_space.contains(int(a)) for a in actions)
        obs, _, starts, _ = env.step(actions)
    return loaded


def learn(algo, policy, env, **kwargs):
    model = algo(policy, env, policy_kwargs={**SMALL, **kwargs.pop("policy_kwargs", {})}, seed=0, **{**FAST, **kwargs})
    model.learn(300)
    assert model.num_timesteps == 300 and model._n_updates > 0
    return model


# -- every observation space of SB3's DQN ------------------------------------------------------------------------
DQN_SPACES = {
    "Box": BOX,
    "Discrete": spaces.Discrete(4),
    "MultiDiscrete": spaces.MultiDiscrete([2, 3]),
    "MultiBinary": spaces.MultiBinary(3),
    "Dict": spaces.Dict(
        {"box": BOX, "discrete": spaces.Discrete(4), "multi": spaces.MultiDiscrete([2, 3]), "bits": spaces.MultiBinary(3)}
    ),
}


@pytest.mark.parametrize("algo", [ADRQN, DDRQN, DRQN])
@pytest.mark.parametrize("name", list(DQN_SPACES))
def test_every_dqn_observation_space(name, algo, tmp_path):
    # ADRQN and DDRQN see the previous action (PrevActionWrapper); DRQN the env's own space.
    space = DQN_SPACES[name]
    policy = "MultiInputLstmPolicy" if name == "Dict" else "MlpLstmPolicy"
    model = learn(algo, policy, make_env(space, prev_action=algo is not DRQN))
    check_predict_and_reload(model, tmp_path)
    assert isinstance(model.policy.q_net.lstm.input_size, int)


def test_multi_discrete_sizes_are_python_ints():
    # SB3's flattened size of a MultiDiscrete space is a numpy integer; nn.LSTM refused it.
    space = PrevActionWrapper(SpaceEnv(spaces.MultiDiscrete([2, 3]))).observation_space
    policy = MlpLstmPolicy(space, spaces.Discrete(3), lambda _: 1e-3, **SMALL, action_input="decoupled")
    extractor = policy.q_net.features_extractor
    assert type(extractor.features_dim) is int and type(extractor.obs_features_dim) is int
    assert extractor.obs_features_dim == 5 and policy.q_net.lstm.input_size == 5 and policy.q_net.action_lstm.input_size == 8


# -- MultiInputLstmPolicy on a single observation -----------------------------------------------------------------
@pytest.mark.parametrize("algo", [ADRQN, DDRQN, DRQN])
@pytest.mark.parametrize("space", [BOX, spaces.Dict({"pos": BOX})], ids=["Box", "one-key Dict"])
def test_multi_input_policy_on_prev_action_envs(space, algo, tmp_path):
    model = learn(algo, "MultiInputLstmPolicy", make_env(space))
    obs_extractor = model.policy.q_net.features_extractor.obs_extractor
    assert isinstance(obs_extractor, CombinedExtractor)
    assert list(obs_extractor.extractors) == (["obs"] if isinstance(space, spaces.Box) else ["pos"])
    check_predict_and_reload(model, tmp_path)


def test_multi_input_policy_without_prev_action():
    # DRQN on the plain Box env: the extractor gets the Dict view too.
    model = learn(DRQN, "MultiInputLstmPolicy", make_env(BOX, prev_action=False))
    assert list(model.policy.q_net.features_extractor.obs_extractor.extractors) == ["obs"]


def test_observation_part_in_the_form_the_extractor_takes():
    def policy(space, cls=MlpLstmPolicy, **kwargs):
        return cls(space, spaces.Discrete(3), lambda _: 1e-3, **SMALL, **kwargs)

    one_key = PrevActionWrapper(SpaceEnv(spaces.Dict({"pos": BOX}))).observation_space
    flat = policy(one_key).q_net.features_extractor.obs_extractor
    assert isinstance(flat, FlattenExtractor) and flat.features_dim == 3  # the key's space, not a Dict
    two_keys = PrevActionWrapper(SpaceEnv(spaces.Dict({"pos": BOX, "d": spaces.Discrete(2)}))).observation_space
    with pytest.raises(ValueError, match="several keys: use MultiInputLstmPolicy"):
        policy(two_keys)
    assert policy(two_keys, MultiInputLstmPolicy).q_net.features_extractor.obs_features_dim == 5

    class DictOnly(BaseFeaturesExtractor):  # a custom extractor that reads observation_space.spaces
        def __init__(self, observation_space):
            super().__init__(observation_space, sum(int(np.prod(s.shape)) for s in observation_space.spaces.values()))
            self.keys = list(observation_space.spaces)

        def forward(self, observations):
            return th.cat([v.flatten(1) for v in observations.values()], dim=1)

    box = PrevActionWrapper(SpaceEnv(BOX)).observation_space
    custom = policy(box, features_extractor_class=DictOnly)
    assert custom.q_net.features_extractor.obs_extractor.keys == ["obs"]
    actions, _ = custom.predict({"obs": np.zeros((1, 3), np.float32), "prev_action": np.array([0])})
    assert actions.shape == (1,)


# -- MiniGrid: 7x7x3 uint8 images ------------------------------------------------------------------------------
def minigrid_env(prev_action=True):
    pytest.importorskip("minigrid")
    from minigrid.wrappers import ImgObsWrapper

    def factory():
        env = ImgObsWrapper(gym.make("MiniGrid-Empty-5x5-v0"))
        return PrevActionWrapper(env) if prev_action else env

    env = DummyVecEnv([factory])
    env.seed(0)
    return env


def test_minigrid_images_too_small_for_the_default_cnns_give_clear_errors():
    with pytest.raises(ValueError, match="needs images of at least 36x36.*PaperCNN"):
        ADRQN("MultiInputLstmPolicy", minigrid_env(), policy_kwargs=SMALL, **FAST)
    with pytest.raises(ValueError, match="needs images of at least 36x36"):
        ADRQN("CnnLstmPolicy", minigrid_env(), policy_kwargs=dict(features_extractor_class=NatureCNN, **SMALL), **FAST)
    with pytest.raises(ValueError, match="do not fit frames of shape \\(3, 7, 7\\).*conv_layers"):
        ADRQN("CnnLstmPolicy", minigrid_env(), policy_kwargs=SMALL, **FAST)


@pytest.mark.parametrize(
    "algo,policy,prev_action",
    [(ADRQN, "MultiInputLstmPolicy", True), (DDRQN, "CnnLstmPolicy", True), (DRQN, "CnnLstmPolicy", False)],
)
def test_minigrid_trains_with_small_kernels(algo, policy, prev_action, tmp_path):
    kwargs = dict(features_extractor_kwargs=dict(conv_layers=SMALL_CONVS, features_dim=32))
    if policy == "MultiInputLstmPolicy":
        kwargs["features_extractor_class"] = PaperCNN
    model = learn(algo, policy, minigrid_env(prev_action), policy_kwargs=kwargs)
    extractor = model.policy.q_net.features_extractor.obs_extractor
    assert isinstance(extractor, PaperCNN) and extractor.features_dim == 32
    buffer_obs = model.replay_buffer.observations
    frames = buffer_obs["obs"] if prev_action else buffer_obs
    assert frames.dtype == np.uint8 and frames.shape[-3:] == (3, 7, 7)  # channel-first, stored as uint8
    check_predict_and_reload(model, tmp_path)


# -- Discrete actions with a start --------------------------------------------------------------------------------
@pytest.mark.parametrize("algo,prev_action", [(ADRQN, True), (DRQN, False)])
def test_discrete_actions_with_a_start(algo, prev_action, tmp_path):
    actions = spaces.Discrete(3, start=1)
    model = learn(algo, "MlpLstmPolicy", make_env(BOX, prev_action, actions))  # SpaceEnv refuses actions outside
    stored = model.replay_buffer.actions[: model.replay_buffer.size()]
    assert set(np.unique(stored)) == {0, 1, 2}  # indices action - start, the Q head's outputs
    check_predict_and_reload(model, tmp_path)
    model.exploration_rate = 1.0
    explored = np.concatenate([model.predict(model.get_env().reset())[0] for _ in range(60)])
    assert set(np.unique(explored)) == {1, 2, 3}
    # The buffer turns env actions into indices and refuses actions outside the space.
    buffer = RecurrentSequenceReplayBuffer(100, BOX, actions, sequence_length=4)
    obs = np.zeros((1, 3), np.float32)
    buffer.add(obs, obs, np.array([3]), np.array([0.0]), np.array([False]), [{}])
    assert buffer.actions[0, 0] == 2
    with pytest.raises(ValueError, match="not all in the action space"):
        buffer.add(obs, obs, np.array([0]), np.array([0.0]), np.array([False]), [{}])


def test_discrete_start_greedy_action_follows_the_q_values():
    space = PrevActionWrapper(SpaceEnv(BOX, spaces.Discrete(3, start=-1)), noop_action=-1).observation_space
    policy = MlpLstmPolicy(space, spaces.Discrete(3, start=-1), lambda _: 1e-3, **SMALL)
    obs = {"obs": np.zeros((4, 3), np.float32), "prev_action": np.array([0, 1, 2, 0])}
    obs_t, _ = policy.obs_to_tensor(obs)
    with th.no_grad():
        q, _ = policy.q_net(obs_t, policy.q_net.initial_state(4), th.zeros(4))
    actions, _ = policy.predict(obs)
    np.testing.assert_array_equal(actions, q.argmax(dim=1).numpy() - 1)


# -- argument validation ----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def box_env():
    return make_env(BOX)


@pytest.mark.parametrize(
    "name,value",
    [
        ("gamma", 1.5),
        ("gamma", -0.5),
        ("gamma", float("nan")),
        ("batch_size", 0),
        ("batch_size", -1),
        ("batch_size", 2.5),
        ("sequence_length", 2.5),
        ("sequence_length", 0),
        ("sequence_length", "10"),
        ("burn_in", 1.5),
        ("burn_in", -1),
        ("n_steps", 0),
        ("n_steps", 2.5),
        ("buffer_size", 0),
        ("buffer_size", 1000.5),
        ("learning_starts", -1),
        ("learning_starts", 10.5),
        ("target_update_interval", 0),
        ("target_update_interval", 100.5),
        ("gradient_steps", 1.5),
        ("exploration_fraction", 1.5),
        ("exploration_initial_eps", -0.1),
        ("exploration_final_eps", float("nan")),
        ("tau", 1.01),
        ("tau", -0.1),
        ("learning_rate", -1e-3),
        ("learning_rate", "1e-3"),
        ("learning_rate", float("nan")),
        ("learning_rate", float("inf")),
        ("optimize_memory_usage", "yes"),
    ],
)
def test_invalid_arguments_are_named(box_env, name, value):
    with pytest.raises(ValueError, match=f"^{name} must be .*got {repr(value).replace('(', '.').replace(')', '.')}$"):
        ADRQN("MlpLstmPolicy", box_env, **{**FAST, name: value})


def test_valid_arguments_are_normalized(box_env):
    model = ADRQN(
        "MlpLstmPolicy",
        box_env,
        sequence_length=np.int64(5),
        burn_in=2.0,
        buffer_size=1e3,
        learning_starts=np.int32(0),
        batch_size=8.0,
        target_update_interval=1,
        gamma=1,
        tau=0,
        exploration_fraction=0.0,
        exploration_initial_eps=1,
        exploration_final_eps=0,
        learning_rate=np.float32(1e-3),
        gradient_steps=-1,
        optimize_memory_usage=True,
    )
    assert (model.sequence_length, model.burn_in, model.buffer_size, model.batch_size) == (5, 2, 1000, 8)
    assert all(type(v) is int for v in (model.sequence_length, model.burn_in, model.buffer_size, model.learning_starts))
    assert model.gamma == 1.0 and model.tau == 0.0 and model.replay_buffer.window_length == 7
    assert model.replay_buffer.sequence_length == 5  # the trained steps, as the model's
    assert model.optimize_memory_usage is False  # a no-op: the buffer stores each observation once anyway
    assert not hasattr(model.replay_buffer, "next_observations")
    assert ADRQN("MlpLstmPolicy", box_env, learning_rate=0, **FAST).learning_rate == 0.0  # frozen weights are allowed


def test_buffer_smaller_than_the_window_names_the_window(box_env):
    with pytest.raises(ValueError, match=r"burn_in \+ sequence_length = 5 \+ 10 = 15 steps.*buffer_size >= 16"):
        ADRQN("MlpLstmPolicy", box_env, buffer_size=15, sequence_length=10, burn_in=5)
    two_envs = DummyVecEnv([lambda: PrevActionWrapper(SpaceEnv(BOX))] * 2)
    with pytest.raises(ValueError, match=r"buffer_size // n_envs = 20 // 2 = 10; use buffer_size >= 22"):
        ADRQN("MlpLstmPolicy", two_envs, buffer_size=20, sequence_length=10)
    ADRQN("MlpLstmPolicy", two_envs, buffer_size=22, sequence_length=10)


# -- predict's checks -------------------------------------------------------------------------------------------
def test_predict_rejects_nan_observations(box_env):
    model = ADRQN("MlpLstmPolicy", box_env, policy_kwargs=SMALL, **FAST)
    obs = {"obs": np.array([[0.0, np.nan, 0.0]], np.float32), "prev_action": np.array([0])}
    for predict in (model.predict, model.policy.predict):
        with pytest.raises(ValueError, match="observation contains NaN \\(key 'obs'\\)"):
            predict(obs)
    drqn = DRQN("MlpLstmPolicy", make_env(BOX, prev_action=False), policy_kwargs=SMALL, **FAST)
    with pytest.raises(ValueError, match="observation contains NaN"):
        drqn.predict(np.full((1, 3), np.nan, np.float32))
    actions, state = drqn.predict(np.zeros((1, 3), np.float32))  # finite observations (and integer ones) pass
    assert np.all(np.isfinite(state[0]))


def test_predict_rejects_a_gymnasium_reset_tuple():
    env = PrevActionWrapper(SpaceEnv(BOX))
    model = ADRQN("MlpLstmPolicy", env, policy_kwargs=SMALL, **FAST)
    with pytest.raises(ValueError, match="You have passed a tuple to the predict\\(\\) function instead of a Numpy array"):
        model.predict(env.reset(seed=0))
    actions, _ = model.predict(env.reset(seed=0)[0])
    assert actions.shape == ()


# -- SB3 conventions: extractors, lstm_kwargs, buffer arguments ------------------------------------------------
def test_paper_cnn_features_dim():
    frames = spaces.Box(0, 255, (1, 36, 36), dtype=np.uint8)
    plain, dense = PaperCNN(frames), PaperCNN(frames, features_dim=32)
    assert plain.features_dim == 64 and plain.linear is None
    assert dense.features_dim == 32 and isinstance(dense.linear[0], th.nn.Linear) and dense.linear[0].in_features == 64
    batch = th.zeros(3, 1, 36, 36)
    batch[0] = 0.5  # one frame through the convolutions, two blank ones through the shortcut
    out = dense(batch)
    assert out.shape == (3, 32) and bool((out >= 0).all())
    th.testing.assert_close(out[1], dense.linear(dense.cnn(batch[1:2]))[0])
    with pytest.raises(ValueError, match="features_dim"):
        PaperCNN(frames, features_dim=0)


@pytest.mark.parametrize("policy", ["MlpLstmPolicy", "CnnLstmPolicy", "MultiInputLstmPolicy"])
def test_nature_cnn_in_every_policy(policy, tmp_path):
    from envs import TinyImageEnv

    env = DummyVecEnv([lambda: PrevActionWrapper(TinyImageEnv())])
    kwargs = dict(features_extractor_class=NatureCNN, features_extractor_kwargs=dict(features_dim=32))
    model = ADRQN(policy, env, policy_kwargs={**SMALL, **kwargs}, seed=0, **{**FAST, "learning_starts": 20})
    model.learn(60)
    assert isinstance(model.policy.q_net.features_extractor.obs_extractor, NatureCNN)
    assert model.policy.q_net.features_extractor.obs_features_dim == 32 and model._n_updates > 0
    check_predict_and_reload(model, tmp_path, n_steps=3)


def test_lstm_kwargs_reach_nn_lstm_and_survive_save_load(box_env, tmp_path):
    kwargs = dict(n_lstm_layers=2, lstm_kwargs=dict(dropout=0.25), action_input="decoupled")
    model = ADRQN("MlpLstmPolicy", box_env, policy_kwargs={**SMALL, **kwargs}, **FAST)
    assert model.policy.q_net.lstm.dropout == 0.25 and model.policy.q_net.action_lstm.dropout == 0.25
    assert model.policy.q_net_target.lstm.dropout == 0.25
    model.learn(100)
    loaded = check_predict_and_reload(model, tmp_path, n_steps=3)
    assert loaded.policy.lstm_kwargs == dict(dropout=0.25) and loaded.policy.q_net.lstm.dropout == 0.25
    with pytest.raises(ValueError, match=r"lstm_kwargs cannot set \['hidden_size'\]"):
        ADRQN("MlpLstmPolicy", box_env, policy_kwargs=dict(lstm_kwargs=dict(hidden_size=8)), **FAST)
    with pytest.raises(ValueError, match="dropout"):
        ADRQN("MlpLstmPolicy", box_env, policy_kwargs=dict(lstm_kwargs=dict(dropout=1.0)), **FAST)


def test_array_valued_time_limit_flags():
    buffer = RecurrentSequenceReplayBuffer(100, BOX, spaces.Discrete(3), n_envs=3, sequence_length=4)
    obs = np.zeros((3, 3), np.float32)
    infos = [{"TimeLimit.truncated": np.array([True])}, {"TimeLimit.truncated": np.bool_(False)}, {}]
    buffer.add(obs, obs, np.zeros(3), np.zeros(3), np.ones(3, dtype=bool), infos)
    np.testing.assert_array_equal(buffer.timeouts[0], [1.0, 0.0, 0.0])


def test_extend_with_dict_observations():
    space = PrevActionWrapper(SpaceEnv(BOX)).observation_space
    space.seed(0)
    buffer = RecurrentSequenceReplayBuffer(100, space, spaces.Discrete(3), n_envs=2, sequence_length=4)
    one_by_one = RecurrentSequenceReplayBuffer(100, space, spaces.Discrete(3), n_envs=2, sequence_length=4)
    steps = [{k: np.stack([space[k].sample() for _ in range(2)]) for k in space.spaces} for _ in range(6)]
    actions, rewards = np.arange(12).reshape(6, 2) % 3, np.ones((6, 2))
    dones = np.zeros((5, 2), dtype=bool)
    batch = {k: np.stack([s[k] for s in steps[:5]]) for k in space.spaces}
    nxt = {k: np.stack([s[k] for s in steps[1:]]) for k in space.spaces}
    buffer.extend(batch, nxt, actions[:5], rewards[:5], dones, [[{}, {}]] * 5)
    for t in range(5):
        one_by_one.add(steps[t], steps[t + 1], actions[t], rewards[t], dones[t], [{}, {}])
    assert buffer.size() == 5
    for key in space.spaces:
        np.testing.assert_array_equal(buffer.observations[key], one_by_one.observations[key])
    np.testing.assert_array_equal(buffer.actions, one_by_one.actions)


@pytest.mark.parametrize(
    "space, obs_part, has_prev",
    [
        (BOX, BOX, False),
        (spaces.Dict({"obs": BOX, "prev_action": spaces.Discrete(3)}), BOX, True),
        (spaces.Dict({"obs": BOX, "prev_action": spaces.Discrete(3), "prev_reward": BOX}), BOX, True),
        (spaces.Dict({"a": BOX, "b": BOX}), spaces.Dict({"a": BOX, "b": BOX}), False),
        (spaces.Dict({"a": BOX, "b": BOX, "prev_action": spaces.Discrete(2)}), spaces.Dict({"a": BOX, "b": BOX}), True),
    ],
)
def test_split_observation_space(space: spaces.Space, obs_part: spaces.Space, has_prev: bool) -> None:
    """The observation part is what the extractor sees; the previous action (and reward) is split off."""
    assert split_observation_space(space)[0] == obs_part
    assert has_previous_action(space) is has_prev


def test_split_observation_space_errors() -> None:
    with pytest.raises(ValueError, match="'prev_action' must be a Discrete space"):
        split_observation_space(spaces.Dict({"obs": BOX, "prev_action": BOX}))
    with pytest.raises(ValueError, match="no observation besides the previous action"):
        has_previous_action(spaces.Dict({"prev_action": spaces.Discrete(2)}))
