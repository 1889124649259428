"""The acting step's cached input projections: bit for bit the plain step with one env, and never stale."""

import copy

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.utils import polyak_update

from sb3_adrqn import ADRQN
from sb3_adrqn.adrqn.acting_cache import first_layer_step, input_projection, step_from_projection
from sb3_adrqn.adrqn.policies import RecurrentDQNPolicy, RecurrentQNetwork
from sb3_adrqn.common.torch_layers import PaperCNN
from sb3_adrqn.wrappers import OBS_KEY, PREV_ACTION_KEY, PrevActionWrapper

N_ACTIONS = 3


@pytest.fixture(autouse=True)
def cache_small_networks(monkeypatch):
    """These tests' networks are small; the cache, which the class keeps for large input projections, is tested on them."""
    monkeypatch.setattr(RecurrentQNetwork, "acting_cache_min_weights", 0)


def make_policy(action_input: str, image: bool, n_lstm_layers: int = 1, seed: int = 0) -> RecurrentDQNPolicy:
    th.manual_seed(seed)
    if image:
        obs_space: spaces.Space = spaces.Box(0, 255, shape=(1, 10, 10), dtype=np.uint8)
        extractor = dict(features_extractor_class=PaperCNN, features_extractor_kwargs=dict(conv_layers=[(8, 3, 1)]))
    else:
        obs_space = spaces.Box(-5, 5, shape=(4,), dtype=np.float32)
        extractor = {}
    space = spaces.Dict({OBS_KEY: obs_space, PREV_ACTION_KEY: spaces.Discrete(N_ACTIONS)})
    if action_input == "none":
        space = obs_space
    return RecurrentDQNPolicy(
        space,
        spaces.Discrete(N_ACTIONS),
        lambda _: 1e-3,
        lstm_hidden_size=16,
        action_embedding_dim=8,
        action_input=action_input,
        n_lstm_layers=n_lstm_layers,
        **extractor,
    )


def flickering_steps(obs_space: spaces.Space, n_steps: int, n_envs: int, seed: int = 1) -> list:
    """Observation tensors of a flickering episode stream: each row blank with probability 0.5."""
    rng = np.random.default_rng(seed)
    inner = obs_space[OBS_KEY] if isinstance(obs_space, spaces.Dict) else obs_space
    steps = []
    for _ in range(n_steps):
        if inner.dtype == np.uint8:
            frame = rng.integers(0, 256, size=(n_envs, *inner.shape), dtype=np.uint8)
        else:
            frame = rng.normal(size=(n_envs, *inner.shape)).astype(np.float32)
        frame[rng.random(n_envs) < 0.5] = 0
        obs = th.as_tensor(frame)
        if isinstance(obs_space, spaces.Dict):
            obs = {OBS_KEY: obs, PREV_ACTION_KEY: th.as_tensor(rng.integers(0, N_ACTIONS, size=n_envs))}
        starts = th.as_tensor((rng.random(n_envs) < 0.05).astype(np.float32))
        steps.append((obs, starts))
    return steps


def unroll(q_net: RecurrentQNetwork, steps: list, n_envs: int) -> list[tuple[th.Tensor, th.Tensor, th.Tensor]]:
    state = q_net.initial_state(n_envs)
    out = []
    with th.no_grad():
        for obs, starts in steps:
            q_values, state = q_net(obs, state, starts)
            out.append((q_values, state[0], state[1]))
    return out


def plain_copy(q_net: RecurrentQNetwork) -> RecurrentQNetwork:
    plain = copy.deepcopy(q_net)
    plain.use_acting_cache = False
    return plain


def assert_same(cached: list, plain: list) -> None:
    for step, (a, b) in enumerate(zip(cached, plain, strict=True)):
        for x, y in zip(a, b, strict=True):
            assert th.equal(x, y), f"step {step}: max difference {(x - y).abs().max().item()}"


def test_first_layer_step_is_lstm_cell_bit_for_bit():
    th.manual_seed(0)
    for inputs, hidden, batch, layers in [(3648, 512, 1, 1), (20, 64, 1, 2), (20, 64, 8, 2)]:
        lstm = th.nn.LSTM(inputs, hidden, num_layers=layers, batch_first=True)
        x, h, c = th.randn(batch, inputs), th.randn(layers, batch, hidden), th.randn(layers, batch, hidden)
        with th.no_grad():
            weights = lstm.weight_ih_l0, lstm.weight_hh_l0, lstm.bias_ih_l0, lstm.bias_hh_l0
            h_ref, c_ref = th.lstm_cell(x, (h[0], c[0]), *weights)
            h_new, c_new = first_layer_step(lstm, input_projection(lstm, x), (h[0], c[0]))
            assert th.equal(h_new, h_ref) and th.equal(c_new, c_ref)
            out, (hs, cs) = step_from_projection(lstm, input_projection(lstm, x), (h, c))
            ref_out, (ref_h, ref_c) = lstm(x[:, None], (h, c))
            assert th.allclose(out, ref_out[:, 0], atol=1e-6) and th.allclose(hs, ref_h, atol=1e-6)


@pytest.mark.parametrize("action_input", ["coupled", "decoupled", "none"])
@pytest.mark.parametrize("image", [False, True])
def test_cached_step_is_the_plain_step_bit_for_bit_with_one_env(action_input, image):
    q_net = make_policy(action_input, image).q_net
    q_net.set_training_mode(False)
    steps = flickering_steps(q_net.observation_space, 80, n_envs=1)
    plain = unroll(plain_copy(q_net), steps, 1)
    cached = unroll(q_net, steps, 1)
    assert_same(cached, plain)
    assert q_net.acting_cache.hits > 10  # blank frames repeat (per previous action): the cache was used
    assert len(q_net.acting_cache) <= 2 * N_ACTIONS


def test_cached_step_with_stacked_layers_is_bit_for_bit():
    q_net = make_policy("coupled", image=False, n_lstm_layers=2).q_net
    q_net.set_training_mode(False)
    steps = flickering_steps(q_net.observation_space, 60, n_envs=1)
    assert_same(unroll(q_net, steps, 1), unroll(plain_copy(q_net), steps, 1))
    assert q_net.acting_cache.hits > 0


@pytest.mark.parametrize("action_input", ["coupled", "decoupled", "none"])
def test_cached_step_with_several_envs_agrees_to_rounding(action_input):
    # With several envs the non-blank rows are projected as a smaller batch, whose rounding BLAS may choose otherwise.
    q_net = make_policy(action_input, image=True).q_net
    q_net.set_training_mode(False)
    steps = flickering_steps(q_net.observation_space, 60, n_envs=5)
    for a, b in zip(unroll(q_net, steps, 5), unroll(plain_copy(q_net), steps, 5), strict=True):
        for x, y in zip(a, b, strict=True):
            assert th.allclose(x, y, rtol=1e-5, atol=1e-6)
    assert q_net.acting_cache.hits > 0


def test_cache_follows_every_parameter_write():
    """Optimizer steps, load_state_dict, in-place writes: the next step sees the new weights, bit for bit."""
    policy = make_policy("coupled", image=True)
    q_net = policy.q_net
    steps = flickering_steps(q_net.observation_space, 30, n_envs=1)

    def check():
        q_net.set_training_mode(False)
        assert_same(unroll(q_net, steps, 1), unroll(plain_copy(q_net), steps, 1))

    check()
    filled = len(q_net.acting_cache)
    assert filled > 0
    # 1. an optimizer step (as train() takes): Adam writes every parameter in place
    q_net.set_training_mode(True)
    obs = {k: v.unsqueeze(1).repeat(1, 4, *([1] * (v.dim() - 1))) for k, v in steps[0][0].items()}
    loss = q_net.q_values_sequence(obs).square().mean()
    policy.optimizer.zero_grad()
    loss.backward()
    policy.optimizer.step()
    check()
    # 2. load_state_dict from another network (SB3's set_parameters, resume)
    q_net.load_state_dict(make_policy("coupled", image=True, seed=7).q_net.state_dict())
    check()
    # 3. an in-place write under no_grad, to the CNN only (the blank-frame features change)
    with th.no_grad():
        q_net.features_extractor.obs_extractor.cnn[0].bias.add_(0.5)
    check()
    # 4. SB3's load_from_vector (ARS, evolution strategies) replaces each parameter's data
    policy.load_from_vector(policy.parameters_to_vector() * 0.9)
    check()
    # 5. a write through .data bypasses version counters: clear() is the documented remedy
    q_net.lstm.weight_ih_l0.data.mul_(0.5)
    q_net.acting_cache.clear()
    check()


def test_cache_is_exact_through_training_with_soft_target_updates():
    """ADRQN's own writes (optimizer steps; polyak_update on the target, which never acts) leave acting exact."""
    env = make_vec_env("FlickerCartPole-v1", n_envs=1, seed=0, wrapper_class=PrevActionWrapper)
    model = ADRQN(
        "MlpLstmPolicy", env, learning_starts=50, train_freq=1, gradient_steps=1, tau=0.5, target_update_interval=1, seed=0
    )  # an optimizer step and a soft target update after every step (not the default phases of 128 updates)
    model.learn(300)
    steps = []
    obs = env.reset()
    for _ in range(200):
        steps.append(obs)
        obs = env.step(np.array([env.action_space.sample()]))[0]
    plain = copy.deepcopy(model.policy)
    plain.q_net.use_acting_cache = False

    def play(policy):
        state, start, out = None, np.ones(1, dtype=bool), []
        for o in steps:
            action, state = policy.predict(o, state=state, episode_start=start)
            out.append((action.copy(), state[0].copy()))
            start = np.zeros(1, dtype=bool)
        return out

    def same(a, b):
        return all(np.array_equal(x, y) and np.array_equal(h, g) for (x, h), (y, g) in zip(a, b, strict=True))

    assert same(play(model.policy), play(plain))
    assert model.policy.q_net.acting_cache.hits > 20
    # polyak_update writes the target through .data: the online network's cache is untouched and still exact
    polyak_update(model.q_net.parameters(), model.q_net_target.parameters(), 0.5)
    assert same(play(model.policy), play(plain))


def test_no_cache_with_gradient_or_previous_reward():
    q_net = make_policy("coupled", image=False).q_net
    steps = flickering_steps(q_net.observation_space, 10, n_envs=1)
    state = q_net.initial_state(1)
    for obs, starts in steps:  # with gradient (e.g. a saliency map): the plain step
        q_net(obs, state, starts)
    assert q_net.acting_cache.misses == 0 and q_net.acting_cache.hits == 0
    # the previous reward varies continuously: an input with it never recurs, and the cache stays out of the way
    env = make_vec_env(
        "FlickerCartPole-v1", n_envs=1, seed=0, wrapper_class=PrevActionWrapper, wrapper_kwargs=dict(prev_reward=True)
    )
    model = ADRQN("MlpLstmPolicy", env, seed=0)
    obs, state = env.reset(), None
    for _ in range(20):
        action, state = model.predict(obs, state=state, deterministic=True)
        obs = env.step(action)[0]
    assert model.q_net.acting_cache.misses == 0


def test_cache_only_for_large_input_projections(monkeypatch):
    # Below acting_cache_min_weights first-layer input weights the plain step is faster and computes the same values.
    q_net = make_policy("decoupled", image=False).q_net
    q_net.set_training_mode(False)
    steps = flickering_steps(q_net.observation_space, 40, n_envs=1)
    weights = q_net.lstm.weight_ih_l0.numel() + q_net.action_lstm.weight_ih_l0.numel()  # both streams count
    monkeypatch.setattr(RecurrentQNetwork, "acting_cache_min_weights", weights + 1)
    plain = unroll(q_net, steps, 1)
    assert q_net.acting_cache.hits == 0 and q_net.acting_cache.misses == 0
    monkeypatch.setattr(RecurrentQNetwork, "acting_cache_min_weights", weights)
    assert_same(unroll(q_net, steps, 1), plain)
    assert q_net.acting_cache.hits > 10


def test_class_threshold_keeps_the_paper_network_cached_and_the_vector_default_plain(monkeypatch):
    monkeypatch.undo()  # the class's own threshold, not this module's fixture
    assert RecurrentQNetwork.acting_cache_min_weights == 2**21
    paper_inputs, vector_inputs = (3136 + 512) * 4 * 512, (4 + 16) * 4 * 64  # the paper's LSTM; the vector default's
    assert paper_inputs >= RecurrentQNetwork.acting_cache_min_weights > vector_inputs
    model = ADRQN("MlpLstmPolicy", "FlickerCartPole-v1", seed=0)
    assert model.q_net.lstm.weight_ih_l0.numel() == vector_inputs
    model.learn(64)  # acting only (before learning_starts): every step computed in full
    assert model.q_net.acting_cache.hits == 0 and model.q_net.acting_cache.misses == 0
