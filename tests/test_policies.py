from contextlib import contextmanager

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from envs import TinyImageEnv
from gymnasium import spaces

from sb3_adrqn import ADRQN
from sb3_adrqn.adrqn.policies import (
    IMAGE_SIZES,
    VECTOR_SIZES,
    CnnLstmPolicy,
    MlpLstmPolicy,
    MultiInputLstmPolicy,
    _lstm_step,
    _run_lstm,
    optimizer_keywords,
    slice_time,
)
from sb3_adrqn.common.torch_layers import PaperCNN
from sb3_adrqn.wrappers import PrevActionWrapper

N_ACTIONS = 3


def constant_fn(value):
    return lambda _: value


VEC = spaces.Dict({"obs": spaces.Box(-1, 1, (5,), dtype=np.float32), "prev_action": spaces.Discrete(N_ACTIONS)})
ACTIONS = spaces.Discrete(N_ACTIONS)


def make_policy(action_input="coupled", space=VEC, cls=MlpLstmPolicy, **kwargs):
    th.manual_seed(0)
    return cls(
        space, ACTIONS, constant_fn(1e-3), lstm_hidden_size=16, action_embedding_dim=8, action_input=action_input, **kwargs
    )


def random_sequence(space, n_envs, steps, rng):
    return [{k: np.stack([space[k].sample() for _ in range(n_envs)]) for k in space.spaces} for _ in range(steps)]


@pytest.mark.parametrize("action_input", ["coupled", "decoupled", "none"])
def test_step_by_step_predict_equals_sequence_forward(action_input):
    policy = make_policy(action_input)
    space = VEC
    space.seed(0)
    steps = random_sequence(space, n_envs=3, steps=7, rng=None)
    state = None
    q_step = []
    for obs in steps:
        obs_t, _ = policy.obs_to_tensor(obs)
        if state is None:
            state = policy.q_net.initial_state(3)
        with th.no_grad():
            q, state = policy.q_net(obs_t, state, th.zeros(3))
        q_step.append(q)
    q_step = th.stack(q_step, dim=1)  # [n_envs, T, A]
    seq = {k: th.as_tensor(np.stack([o[k] for o in steps], axis=1)) for k in space.spaces}
    with th.no_grad():
        q_seq = policy.q_net.q_values_sequence(seq)
    th.testing.assert_close(q_step, q_seq, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("action_input", ["coupled", "decoupled"])
def test_state_resets_on_episode_start(action_input):
    policy = make_policy(action_input)
    VEC.seed(1)
    history = random_sequence(VEC, n_envs=2, steps=5, rng=None)
    state = None
    for obs in history:
        _, state = policy.predict(obs, state=state, episode_start=np.array([False, False]))
    assert np.abs(state[0]).sum() > 0
    probe = random_sequence(VEC, n_envs=2, steps=1, rng=None)[0]
    _, fresh = policy.predict(probe, state=None)
    _, reset_env0 = policy.predict(probe, state=state, episode_start=np.array([True, False]))
    np.testing.assert_allclose(reset_env0[0][:, 0], fresh[0][:, 0], rtol=1e-6)  # env 0 restarted from zero
    np.testing.assert_allclose(reset_env0[1][:, 0], fresh[1][:, 0], rtol=1e-6)
    assert not np.allclose(reset_env0[0][:, 1], fresh[0][:, 1])  # env 1 kept its memory
    assert state[0].shape == (1, 2, policy.lstm_state_shape[1])


def test_previous_action_changes_q_values_only_for_action_variants():
    obs = {"obs": np.zeros((1, 5), dtype=np.float32), "prev_action": np.array([0])}
    other = {"obs": obs["obs"], "prev_action": np.array([2])}
    for action_input, differs in [("coupled", True), ("decoupled", True), ("none", False)]:
        policy = make_policy(action_input)
        with th.no_grad():
            q0, _ = policy.q_net(policy.obs_to_tensor(obs)[0], policy.q_net.initial_state(1), th.zeros(1))
            q1, _ = policy.q_net(policy.obs_to_tensor(other)[0], policy.q_net.initial_state(1), th.zeros(1))
        assert (not th.allclose(q0, q1)) == differs


def test_variant_architectures():
    coupled, decoupled, none = make_policy("coupled"), make_policy("decoupled"), make_policy("none")
    assert coupled.q_net.lstm.input_size == 5 + 8 and coupled.q_net.action_lstm is None
    assert decoupled.q_net.lstm.input_size == 5 and decoupled.q_net.action_lstm.input_size == 8
    assert decoupled.lstm_state_shape == (1, 32)
    assert none.q_net.lstm.input_size == 5 and none.q_net.features_extractor.action_embedding is None
    # Separate target network with the same initial weights.
    for p, p_t in zip(coupled.q_net.parameters(), coupled.q_net_target.parameters(), strict=True):
        assert p is not p_t and th.equal(p, p_t)


def test_paper_cnn_sizes():
    frames = spaces.Dict({"obs": spaces.Box(0, 255, (1, 84, 84), dtype=np.uint8), "prev_action": spaces.Discrete(18)})
    policy = CnnLstmPolicy(frames, spaces.Discrete(18), constant_fn(1e-4))
    extractor = policy.q_net.features_extractor
    assert isinstance(extractor.obs_extractor, PaperCNN)
    assert extractor.obs_features_dim == 3136 and extractor.action_features_dim == 512
    assert policy.q_net.lstm.input_size == 3136 + 512 and policy.q_net.lstm.hidden_size == 512
    assert isinstance(policy.q_net.q_net[0], th.nn.Linear) and len(policy.q_net.q_net) == 1
    with pytest.raises(ValueError, match="do not fit"):
        CnnLstmPolicy(
            spaces.Dict({"obs": spaces.Box(0, 255, (1, 10, 10), dtype=np.uint8), "prev_action": spaces.Discrete(3)}),
            ACTIONS,
            constant_fn(1e-4),
        )


def test_network_sizes_default_by_observation_type(tmp_path):
    from sb3_adrqn import ADRQN
    from sb3_adrqn.envs import make_flicker_env

    frames = spaces.Dict({"obs": spaces.Box(0, 255, (1, 84, 84), dtype=np.uint8), "prev_action": spaces.Discrete(4)})
    small = spaces.Dict({"obs": spaces.Box(0, 255, (1, 10, 10), dtype=np.uint8), "prev_action": spaces.Discrete(4)})
    image_dict = spaces.Dict({"frame": frames["obs"], "pos": spaces.Box(-1, 1, (2,)), "prev_action": spaces.Discrete(4)})
    cases = [
        (MlpLstmPolicy, VEC, {}, (64, 16)),  # vector observations: small sizes
        (CnnLstmPolicy, frames, {}, (512, 512)),  # the paper's network
        # any image space is an image (a MinAtar frame with a small CNN too), and a PaperCNN extractor means one
        (CnnLstmPolicy, small, dict(features_extractor_kwargs=dict(conv_layers=[(4, 3, 1)])), (512, 512)),
        (MultiInputLstmPolicy, image_dict, {}, (512, 512)),  # CombinedExtractor convolves the image
        # images that MlpLstmPolicy flattens (MinAtar's frames) get the small sizes, large or small frames alike
        (MlpLstmPolicy, small, {}, (64, 16)),
        (MlpLstmPolicy, frames, {}, (64, 16)),
        (
            MlpLstmPolicy,
            small,
            dict(features_extractor_class=PaperCNN, features_extractor_kwargs=dict(conv_layers=[(4, 3, 1)])),
            (512, 512),
        ),
        (MlpLstmPolicy, VEC, dict(lstm_hidden_size=24), (24, 16)),  # explicit sizes win, each on its own
        (MlpLstmPolicy, VEC, dict(action_embedding_dim=4), (64, 4)),
    ]
    for cls, space, kwargs, (hidden, embed) in cases:
        policy = cls(space, spaces.Discrete(4), constant_fn(1e-3), **kwargs)
        assert (policy.lstm_hidden_size, policy.action_embedding_dim) == (hidden, embed), (cls, space, kwargs)
        assert policy.q_net.lstm.hidden_size == hidden and policy.q_net.features_extractor.action_features_dim == embed
    with pytest.raises(ValueError, match="action_embedding_dim"):
        MlpLstmPolicy(VEC, ACTIONS, constant_fn(1e-3), action_embedding_dim=0)
    # The resolved sizes are saved: a model loads with the same network.
    model = ADRQN("MlpLstmPolicy", make_flicker_env("CartPole-v1"), buffer_size=100)
    assert model.policy.lstm_hidden_size == 64
    model.save(tmp_path / "m.zip")
    loaded = ADRQN.load(tmp_path / "m.zip")
    assert (loaded.policy.lstm_hidden_size, loaded.policy.action_embedding_dim) == (64, 16)


@pytest.mark.parametrize("image", [False, True])
def test_the_model_writes_its_network_sizes_and_older_files_load_with_the_sizes_of_their_time(tmp_path, image):
    """
    A new model writes the resolved sizes into the ``policy_kwargs`` it saves. A file saved before (no sizes in its
    ``policy_kwargs``) loads with the rule it was trained under: 512/512 for flattened images then, 64/16 for
    vectors; its predictions are the saved model's.
    """
    from sb3_adrqn.envs import make_flicker_env

    env = TinyImageEnv() if image else make_flicker_env("CartPole-v1")
    model = ADRQN("MlpLstmPolicy", env, buffer_size=100, seed=0)
    assert {k: model.policy_kwargs[k] for k in ("lstm_hidden_size", "action_embedding_dim")} == dict(VECTOR_SIZES)
    assert model.policy.q_net.lstm.hidden_size == 64
    old_sizes = dict(IMAGE_SIZES if image else VECTOR_SIZES)
    older = ADRQN("MlpLstmPolicy", env, buffer_size=100, seed=0, policy_kwargs=old_sizes)
    for key in old_sizes:  # as a file of an earlier version holds them: left out
        del older.policy_kwargs[key]
    older.save(tmp_path / "older.zip")
    loaded = ADRQN.load(tmp_path / "older.zip")
    assert (loaded.policy.lstm_hidden_size, loaded.policy.action_embedding_dim) == tuple(old_sizes.values())
    loaded.observation_space.seed(0)
    obs = {key: np.stack([part.sample()]) for key, part in loaded.observation_space.spaces.items()}
    expected, _ = older.predict(obs, deterministic=True)
    got, _ = loaded.predict(obs, deterministic=True)
    assert np.array_equal(expected, got)
    for p, q in zip(older.policy.parameters(), loaded.policy.parameters(), strict=True):
        assert th.equal(p, q)


def test_multi_input_policy():
    space = spaces.Dict(
        {
            "a": spaces.Box(-1, 1, (3,), dtype=np.float32),
            "b": spaces.Box(-1, 1, (2,), dtype=np.float32),
            "prev_action": ACTIONS,
        }
    )
    policy = make_policy("coupled", space=space, cls=MultiInputLstmPolicy)
    space.seed(0)
    obs = {k: np.stack([space[k].sample()]) for k in space.spaces}
    actions, state = policy.predict(obs)
    assert actions.shape == (1,) and state[0].shape == (1, 1, 16)


def test_missing_prev_action_is_an_error():
    plain = gym.make("CartPole-v1").observation_space
    for action_input in ("coupled", "decoupled"):
        with pytest.raises(ValueError, match="PrevActionWrapper"):
            MlpLstmPolicy(plain, spaces.Discrete(2), constant_fn(1e-3), action_input=action_input)
    MlpLstmPolicy(plain, spaces.Discrete(2), constant_fn(1e-3), action_input="none")  # DRQN needs no action
    with pytest.raises(ValueError, match="action_input"):
        MlpLstmPolicy(VEC, ACTIONS, constant_fn(1e-3), action_input="both")
    wrapped = PrevActionWrapper(gym.make("CartPole-v1")).observation_space
    MlpLstmPolicy(wrapped, spaces.Discrete(2), constant_fn(1e-3))


def test_predict_rejects_a_state_of_the_wrong_shape():
    policy = make_policy()
    obs = {"obs": np.zeros((2, 5), dtype=np.float32), "prev_action": np.array([0, 1])}
    with pytest.raises(ValueError, match="n_layers, n_envs, hidden"):
        policy.predict(obs, state=(np.zeros((1, 3, 16)), np.zeros((1, 3, 16))))


def test_burn_in_steps_carry_no_gradient_and_keep_values():
    policy = make_policy("coupled")
    VEC.seed(2)
    steps = random_sequence(VEC, n_envs=4, steps=9, rng=None)
    obs = {k: th.as_tensor(np.stack([o[k] for o in steps], axis=1)) for k in VEC.spaces}
    obs["obs"] = obs["obs"].float().requires_grad_(True)
    q_burn = policy.q_net.q_values_sequence(slice_time(obs, 3, None), burn_in_observations=slice_time(obs, 0, 3))
    assert q_burn.shape == (4, 6, N_ACTIONS)
    with th.no_grad():
        th.testing.assert_close(q_burn, policy.q_net.q_values_sequence(obs)[:, 3:])
    q_burn.sum().backward()
    grad = obs["obs"].grad
    assert (grad[:, :3] == 0).all()  # the warm-up steps get no gradient
    assert (grad[:, 3:].abs().sum(dim=(0, 2)) > 0).all()


def test_prev_reward_feeds_the_action_embedding():
    space = spaces.Dict({**VEC.spaces, "prev_reward": spaces.Box(-np.inf, np.inf, (1,), dtype=np.float32)})
    policy = make_policy("coupled", space=space)
    assert policy.q_net.features_extractor.action_embedding[0].in_features == N_ACTIONS + 1
    assert policy.q_net.features_extractor.obs_features_dim == 5  # the reward is not an observation feature
    base = {"obs": np.zeros((1, 5), dtype=np.float32), "prev_action": np.array([1])}
    q = []
    for reward in (0.0, 1.0):
        obs, _ = policy.obs_to_tensor({**base, "prev_reward": np.array([[reward]], dtype=np.float32)})
        with th.no_grad():
            q.append(policy.q_net(obs, policy.q_net.initial_state(1), th.zeros(1))[0])
    assert not th.allclose(q[0], q[1])


@contextmanager
def native_lstm_kernel():
    """PyTorch's native LSTM kernel instead of oneDNN's, for this test only (a process-wide switch)."""
    previous = th.backends.mkldnn.enabled
    th.backends.mkldnn.enabled = False
    try:
        yield
    finally:
        th.backends.mkldnn.enabled = previous


@pytest.mark.parametrize("layers,bias", [(1, True), (2, True), (3, False)])
def test_acting_step_equals_nn_lstm_exactly(layers, bias):
    """The one-step path (th.lstm_cell per layer) gives nn.LSTM's outputs bit for bit, so acting is unchanged."""
    th.manual_seed(layers)
    lstm = th.nn.LSTM(37, 16, num_layers=layers, bias=bias, batch_first=True)
    x, h, c = th.randn(5, 1, 37), th.randn(layers, 5, 16), th.randn(layers, 5, 16)
    with native_lstm_kernel():
        out, (h_ref, c_ref) = lstm(x, (h, c))
    out_step, (h_step, c_step) = _lstm_step(lstm, x[:, 0], (h, c))
    assert th.equal(out, out_step) and th.equal(h_ref, h_step) and th.equal(c_ref, c_step)
    lstm.dropout = 0.5
    lstm.train()
    th.manual_seed(0)
    with native_lstm_kernel():
        expected = lstm(x, (h, c))[0]
    th.manual_seed(0)
    with native_lstm_kernel():
        assert th.equal(_run_lstm(lstm, x, (h, c))[0], expected)  # dropout between layers in training: nn.LSTM itself


@pytest.mark.parametrize("action_input", ["coupled", "decoupled", "none"])
def test_acting_forward_matches_the_nn_lstm_path(action_input, monkeypatch):
    policy = make_policy(action_input, n_lstm_layers=2)
    # The cell path against nn.LSTM; the cached input projections have their own tests (test_acting_cache.py), and
    # with several envs they agree with this path to rounding only.
    policy.q_net.use_acting_cache = False
    VEC.seed(3)
    steps = random_sequence(VEC, n_envs=3, steps=4, rng=None)

    def roll():
        state, qs = policy.q_net.initial_state(3), []
        for obs in steps:
            with th.no_grad():
                q, state = policy.q_net(policy.obs_to_tensor(obs)[0], state, th.tensor([0.0, 1.0, 0.0]))
            qs.append(q)
        return th.stack(qs), state

    fast = roll()
    monkeypatch.setattr("sb3_adrqn.adrqn.policies._steps_as_cells", lambda lstm: False)
    with native_lstm_kernel():
        slow = roll()
    assert th.equal(fast[0], slow[0]) and th.equal(fast[1][0], slow[1][0]) and th.equal(fast[1][1], slow[1][1])
    onednn = roll()  # the default CPU kernel: the same function, up to float rounding
    th.testing.assert_close(onednn[0], fast[0], rtol=1e-5, atol=1e-6)


def test_policy_device_and_training_mode():
    policy = make_policy()
    assert policy.device == next(policy.parameters()).device
    policy.set_training_mode(True)
    assert all(module.training for module in policy.q_net.modules())
    policy.set_training_mode(False)
    assert not any(module.training for module in policy.q_net.modules())
    policy.q_net.train()  # modes set on the network directly are noticed too
    policy.set_training_mode(False)
    assert not any(module.training for module in policy.q_net.modules())


@pytest.mark.parametrize("action_input", ["coupled", "decoupled", "none"])
def test_front_padded_burn_in_starts_at_the_first_real_step(action_input):
    """Window b with n real burn-in steps gets the Q-values of a window that starts at its first real step."""
    policy = make_policy(action_input, n_lstm_layers=2)
    VEC.seed(5)
    steps = random_sequence(VEC, n_envs=4, steps=9, rng=None)
    obs = {k: th.as_tensor(np.stack([o[k] for o in steps], axis=1)) for k in VEC.spaces}
    obs["obs"] = obs["obs"].float()
    lengths = th.tensor([4, 0, 2, 1])
    start = (th.randn(2, 4, policy.lstm_state_shape[1]), th.randn(2, 4, policy.lstm_state_shape[1]))
    burn, trained = slice_time(obs, 0, 4), slice_time(obs, 4, None)
    for state in (None, start):
        with th.no_grad():
            q = policy.q_net.q_values_sequence(trained, state, burn, burn_in_lengths=lengths)
            assert q.shape == (4, 5, N_ACTIONS)
            for b, n in enumerate(lengths.tolist()):
                row = {k: v[b : b + 1, 4 - n :] for k, v in obs.items()}
                row_state = None if state is None else (state[0][:, b : b + 1], state[1][:, b : b + 1])
                expected = policy.q_net.q_values_sequence(slice_time(row, n, None), row_state, slice_time(row, 0, n))
                th.testing.assert_close(q[b : b + 1], expected)
            # All real: the same as without lengths.
            th.testing.assert_close(
                policy.q_net.q_values_sequence(trained, state, burn, burn_in_lengths=th.full((4,), 4)),
                policy.q_net.q_values_sequence(trained, state, burn),
            )


@pytest.mark.parametrize("shape,conv_layers", [((1, 84, 84), None), ((4, 10, 10), [(16, 3, 1), (32, 3, 1)])])
def test_blank_frames_skip_the_convolutions_with_the_same_features_and_gradients(shape, conv_layers):
    th.manual_seed(0)
    kwargs = {} if conv_layers is None else {"conv_layers": conv_layers}
    cnn = PaperCNN(spaces.Box(0, 255, shape, dtype=np.uint8), **kwargs)
    frames = th.rand(7, *shape)
    frames[[0, 3, 4]] = 0  # flickered out (or window padding)
    calls = []
    cnn.cnn.register_forward_hook(lambda module, inputs, output: calls.append(inputs[0].shape[0]))
    features = cnn(frames)
    assert calls == [4]  # only the four non-blank frames went through the convolutions
    reference = cnn.cnn(frames)
    th.testing.assert_close(features, reference, rtol=1e-5, atol=1e-6)
    grads = th.autograd.grad((features * th.arange(features.shape[1])).sum(), list(cnn.parameters()))
    reference_grads = th.autograd.grad((reference * th.arange(features.shape[1])).sum(), list(cnn.parameters()))
    for grad, expected in zip(grads, reference_grads, strict=True):
        th.testing.assert_close(grad, expected, rtol=1e-4, atol=1e-4 * float(expected.abs().max()))
    for batch in (th.zeros(1, *shape), th.zeros(3, *shape), frames[1:3], frames[:1]):  # one, all, none blank
        th.testing.assert_close(cnn(batch), cnn.cnn(batch), rtol=1e-5, atol=1e-6)
        assert cnn(batch).shape == (batch.shape[0], cnn.features_dim)


def test_blank_frame_shortcut_edge_cases():
    th.manual_seed(0)
    cnn = PaperCNN(spaces.Box(0, 255, (1, 84, 84), dtype=np.uint8))
    blank = th.zeros(4, 1, 84, 84)
    cnn(blank).sum().backward()  # a whole batch blank: every weight gets a gradient (zero for the first kernel)
    assert all(p.grad is not None for p in cnn.parameters())
    assert not cnn.cnn[0].weight.grad.any() and cnn.cnn[0].bias.grad.any()
    frames = th.rand(3, 1, 84, 84)
    frames[1] = 0
    frames.requires_grad_(True)
    grad = th.autograd.grad(cnn(frames).sum(), frames)[0]  # gradients for the frames: the convolutions for all
    th.testing.assert_close(grad, th.autograd.grad(cnn.cnn(frames).sum(), frames)[0])
    assert grad[1].any()
    flat = PaperCNN(spaces.Box(0, 255, (1, 4, 4), dtype=np.uint8), conv_layers=[])  # no convolutions at all
    assert flat(th.zeros(2, 1, 4, 4)).shape == (2, 16)


@pytest.mark.parametrize("action_input", ["coupled", "decoupled"])
@pytest.mark.parametrize("layers", [1, 2])
def test_chrono_init_sets_the_gate_biases_of_every_lstm(action_input, layers):
    policy = make_policy(action_input, chrono_init=50, n_lstm_layers=layers, weight_average=True)
    for net in (policy.q_net, policy.q_net_target, policy.q_net_average):
        for lstm in net._lstms():
            hidden = lstm.hidden_size
            for layer in range(layers):
                bias_ih, bias_hh = getattr(lstm, f"bias_ih_l{layer}"), getattr(lstm, f"bias_hh_l{layer}")
                forget = bias_ih[hidden : 2 * hidden]
                assert th.all(forget >= 0.0) and th.all(forget <= np.log(49.0) + 1e-6)
                assert forget.std() > 0  # drawn, not one value
                th.testing.assert_close(bias_ih[:hidden], -forget)
                assert th.all(bias_hh[: 2 * hidden] == 0.0)
                # The cell and output gates keep PyTorch's initialisation, U(-1/sqrt(hidden), 1/sqrt(hidden)).
                for rest in (bias_ih[2 * hidden :], bias_hh[2 * hidden :]):
                    assert rest.abs().max() <= 1 / np.sqrt(hidden) and th.all(rest != 0.0)
    # At initialisation a cell keeps a good part of its content over 20 zero-input steps; PyTorch's loses nearly all.
    plain = make_policy(action_input, n_lstm_layers=layers)
    for p, chrono in ((policy, True), (plain, False)):
        lstm = p.q_net.lstm
        hidden = lstm.hidden_size
        forget_gate = th.sigmoid(lstm.bias_ih_l0[hidden : 2 * hidden] + lstm.bias_hh_l0[hidden : 2 * hidden])
        kept = (forget_gate**20).mean()
        assert kept > 0.15 if chrono else kept < 1e-3


def test_chrono_init_is_saved_and_old_files_load_without_it(tmp_path):
    env = PrevActionWrapper(gym.make("CartPole-v1"))
    model = ADRQN("MlpLstmPolicy", env, policy_kwargs=dict(chrono_init=np.int64(40)), learning_starts=10_000, seed=0)
    assert type(model.policy.chrono_init) is int
    model.save(tmp_path / "model")
    loaded = ADRQN.load(tmp_path / "model")
    assert loaded.policy.chrono_init == 40 and loaded.policy.q_net.chrono_init == 40
    assert "chrono_init" in loaded.policy._get_constructor_parameters()
    # A file whose policy_kwargs lack the keyword (all files saved before it) loads with PyTorch's initialisation.
    old = ADRQN("MlpLstmPolicy", env, learning_starts=10_000, seed=0)
    assert "chrono_init" not in old.policy_kwargs
    old.save(tmp_path / "old")
    assert ADRQN.load(tmp_path / "old").policy.chrono_init is None
    assert make_policy().chrono_init is None


@pytest.mark.parametrize("value", [0, 2, 2.5, 10.0, "100", True])
def test_chrono_init_rejects_what_is_not_a_memory_length(value):
    with pytest.raises(ValueError, match="chrono_init must be None or an integer >= 3"):
        make_policy(chrono_init=value)


def test_chrono_init_needs_lstm_biases_and_a_length():
    with pytest.raises(ValueError, match="chrono_init needs LSTM biases"):
        make_policy(chrono_init=10, lstm_kwargs=dict(bias=False))
    from sb3_adrqn.adrqn.policies import chrono_init_

    with pytest.raises(ValueError, match="chrono_init must be None or an integer >= 3"):
        chrono_init_(th.nn.LSTM(3, 4), 2)


def test_optimizer_steps_foreach_unless_the_user_chose():
    model = ADRQN("MlpLstmPolicy", "CartPole-v1", seed=0)
    assert model.policy.optimizer.param_groups[0]["foreach"] is True  # torch leaves it off on the CPU
    assert model.policy.optimizer_kwargs == {}  # what is saved stays the user's
    assert optimizer_keywords(th.optim.Adam, {"eps": 1e-5}) == {"eps": 1e-5, "foreach": True}
    for chosen in ({"foreach": False}, {"fused": True}):
        assert optimizer_keywords(th.optim.Adam, chosen) == chosen
    assert optimizer_keywords(th.optim.NAdam, {}) == {}  # its foreach step rounds otherwise: left as torch sets it
    kept = ADRQN("MlpLstmPolicy", "CartPole-v1", policy_kwargs=dict(optimizer_kwargs=dict(foreach=False)))
    assert kept.policy.optimizer.param_groups[0]["foreach"] is False


@pytest.mark.parametrize("optimizer_class", [th.optim.Adam, th.optim.Adadelta])
def test_foreach_steps_train_the_same_weights_bit_for_bit(optimizer_class):
    def weights(foreach):
        kwargs = dict(optimizer_class=optimizer_class, optimizer_kwargs=dict(foreach=foreach), lstm_hidden_size=16)
        model = ADRQN(
            "MlpLstmPolicy",
            "FlickerCartPole-v1",
            learning_starts=100,
            train_freq=32,
            gradient_steps=8,
            batch_size=8,
            policy_kwargs=kwargs,
            seed=0,
        )
        model.learn(500)
        assert model._n_updates > 50
        return th.cat([p.detach().flatten() for p in model.q_net.parameters()])

    assert th.equal(weights(True), weights(False))
