import csv
import inspect
import json
import zipfile

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from envs import CueMemoryEnv, TinyImageEnv
from gymnasium import spaces
from old_layout import to_version_1_layout, without_saved_attribute
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure
from stable_baselines3.common.save_util import save_to_pkl
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_adrqn import ADRQN, DDRQN, DRQN, paper_hyperparameters
from sb3_adrqn.adrqn.adrqn import LEGACY_DEFAULTS
from sb3_adrqn.common.buffers import PrioritizedSequenceReplayBuffer, RecurrentSequenceReplayBuffer
from sb3_adrqn.envs import make_flicker_env
from sb3_adrqn.wrappers import FlickerObservation, PrevActionWrapper

SMALL = dict(lstm_hidden_size=16, action_embedding_dim=8)
FAST = dict(learning_starts=50, buffer_size=2000, target_update_interval=100, batch_size=8, gradient_steps=1, train_freq=2)


def image_env(n_envs=1, seed=0):
    return make_vec_env(lambda: PrevActionWrapper(FlickerObservation(TinyImageEnv(), 0.5)), n_envs=n_envs, seed=seed)


def test_cnn_lstm_policy_on_small_images():
    model = ADRQN("CnnLstmPolicy", image_env(), policy_kwargs=dict(lstm_hidden_size=32), seed=0, **FAST)
    model.learn(300)
    assert model.observation_space["obs"].shape == (1, 36, 36)  # transposed to channel-first by SB3
    assert model.replay_buffer.observations["obs"].dtype == np.uint8
    assert model._n_updates > 0
    mean, std = evaluate_policy(model, model.get_env(), n_eval_episodes=2)
    assert np.isfinite(mean)


@pytest.mark.parametrize("algo", [ADRQN, DDRQN, DRQN])
def test_mlp_lstm_cartpole_multi_env(algo):
    env = make_flicker_env("CartPole-v1", n_envs=4, flicker_prob=0.5, seed=0)
    model = algo("MlpLstmPolicy", env, policy_kwargs=SMALL, seed=0, **FAST)
    model.learn(400)
    assert model.num_timesteps == 400 and model.replay_buffer.pos == 100  # 100 steps of each of the 4 envs, one slot each
    assert model.policy.action_input == algo.default_action_input
    states = model._last_lstm_states[0]
    assert states.shape == (1, 4, model.policy.lstm_state_shape[1])
    assert len({states[0, i].tobytes() for i in range(4)}) == 4  # each env carries its own state
    buffer = model.replay_buffer
    if "prev_action" in buffer.observations:  # each env's column holds that env's steps, in order
        within = buffer.dones[:99] == 0  # step t + 1 continues the episode of step t
        np.testing.assert_array_equal(buffer.observations["prev_action"][1:100][within], buffer.actions[:99][within])


def test_drqn_runs_on_a_plain_env():
    model = DRQN("MlpLstmPolicy", "CartPole-v1", policy_kwargs=SMALL, **FAST)
    model.learn(200)
    with pytest.raises(ValueError, match="action_input"):
        DRQN("MlpLstmPolicy", "CartPole-v1", policy_kwargs=dict(action_input="coupled"))


@pytest.mark.parametrize("algo", [ADRQN, DDRQN, DRQN])
def test_an_env_id_is_made_with_the_previous_action_it_needs(algo):
    # As SB3's DQN("MlpPolicy", "CartPole-v1"): the model makes the env from its id, and adds what its network reads.
    model = algo("MlpLstmPolicy", "FlickerCartPole-v1", policy_kwargs=SMALL, **FAST)
    has_prev_action = isinstance(model.observation_space, spaces.Dict) and "prev_action" in model.observation_space.spaces
    assert has_prev_action == (algo is not DRQN)  # DRQN reads observations only: its env is left as made
    model.learn(300)
    env = model.get_env()
    obs = env.reset()
    actions, state = model.predict(obs, state=None, episode_start=np.ones(1, dtype=bool), deterministic=True)
    assert actions.shape == (1,) and state is not None
    mean, _ = evaluate_policy(model, env, n_eval_episodes=2)
    assert mean > 0


def test_an_env_that_has_the_previous_action_is_not_wrapped_twice():
    wrapped = ADRQN("MlpLstmPolicy", make_vec_env("CartPole-v1", n_envs=1, wrapper_class=PrevActionWrapper), **FAST)
    assert set(wrapped.observation_space.spaces) == {"obs", "prev_action"}


@pytest.mark.parametrize("env_id", ["Pendulum-v1", "MountainCarContinuous-v0"])
def test_box_action_space_rejected(env_id):
    with pytest.raises(ValueError, match="Discrete action spaces"):
        ADRQN("MlpLstmPolicy", env_id)


def test_bad_arguments():
    env = make_flicker_env("CartPole-v1", seed=0)
    with pytest.raises(ValueError, match="sequence_length"):
        ADRQN("MlpLstmPolicy", env, sequence_length=0)
    with pytest.raises(ValueError, match="longer than the buffer"):
        ADRQN("MlpLstmPolicy", env, buffer_size=8, sequence_length=10)
    with pytest.raises(ValueError, match="loss"):
        ADRQN("MlpLstmPolicy", env, loss="l1")
    with pytest.raises(ValueError, match="RecurrentSequenceReplayBuffer"):
        from stable_baselines3.common.buffers import DictReplayBuffer

        ADRQN("MlpLstmPolicy", env, replay_buffer_class=DictReplayBuffer)


def test_save_load_gives_identical_predictions(tmp_path):
    env = make_flicker_env("CartPole-v1", n_envs=2, flicker_prob=0.5, seed=1)
    model = ADRQN("MlpLstmPolicy", env, policy_kwargs=SMALL, seed=1, **FAST)
    model.learn(300)
    model.save(tmp_path / "model.zip")
    with zipfile.ZipFile(tmp_path / "model.zip") as archive:
        data = json.loads(archive.read("data"))
    assert "_last_lstm_states" not in data
    loaded = ADRQN.load(tmp_path / "model.zip", env=env)
    assert loaded.sequence_length == model.sequence_length and loaded.policy.action_input == "coupled"

    obs_env = make_flicker_env("CartPole-v1", n_envs=2, flicker_prob=0.5, seed=5)
    obs = obs_env.reset()
    states = [None, None]
    starts = np.ones(2, dtype=bool)
    for _ in range(30):
        a0, states[0] = model.predict(obs, state=states[0], episode_start=starts, deterministic=True)
        a1, states[1] = loaded.predict(obs, state=states[1], episode_start=starts, deterministic=True)
        np.testing.assert_array_equal(a0, a1)
        np.testing.assert_array_equal(states[0][0], states[1][0])
        obs_t, _ = model.policy.obs_to_tensor(obs)
        with th.no_grad():
            q0 = model.q_net(obs_t, tuple(th.as_tensor(s) for s in states[0]), th.zeros(2))[0]
            q1 = loaded.q_net(obs_t, tuple(th.as_tensor(s) for s in states[1]), th.zeros(2))[0]
        assert th.equal(q0, q1)
        obs, _, starts, _ = obs_env.step(a0)


def test_replay_buffer_save_load(tmp_path):
    env = make_flicker_env("CartPole-v1", seed=0)
    model = ADRQN("MlpLstmPolicy", env, policy_kwargs=SMALL, **FAST)
    model.learn(200)
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    other = ADRQN("MlpLstmPolicy", env, policy_kwargs=SMALL, **FAST)
    other.load_replay_buffer(tmp_path / "buffer.pkl")
    assert isinstance(other.replay_buffer, RecurrentSequenceReplayBuffer)
    assert other.replay_buffer.size() == model.replay_buffer.size()
    np.testing.assert_array_equal(other.replay_buffer.observations["obs"], model.replay_buffer.observations["obs"])
    other.learn(100, reset_num_timesteps=False)


def test_state_advances_on_warmup_and_random_steps():
    env = make_flicker_env("CartPole-v1", n_envs=2, flicker_prob=0.0, seed=0)
    model = ADRQN("MlpLstmPolicy", env, policy_kwargs=SMALL, learning_starts=10_000, seed=0)
    model.learn(20)  # warm-up only: every action is random
    assert model._n_updates == 0
    assert np.abs(model._last_lstm_states[0]).sum() > 0


def test_collection_resets_state_at_episode_start():
    env = make_flicker_env("CartPole-v1", n_envs=2, flicker_prob=0.0, seed=0)
    model = ADRQN("MlpLstmPolicy", env, policy_kwargs=SMALL, learning_starts=0, seed=0)
    model.learn(10)
    model.exploration_rate = 0.0
    hidden = np.random.default_rng(0).normal(size=model._last_lstm_states[0].shape).astype(np.float32)
    model._last_lstm_states = (hidden, hidden.copy())
    model._last_episode_starts = np.array([True, False])
    model._sample_action(learning_starts=0, n_envs=2)
    _, fresh = model.policy.predict(model._last_obs, state=None)
    _, kept = model.policy.predict(model._last_obs, state=(hidden, hidden.copy()))
    # The next state waits for the step to be stored (it is committed with the next observation).
    next_states = model._steps.next_lstm_states
    np.testing.assert_allclose(next_states[0][:, 0], fresh[0][:, 0], rtol=1e-6)
    np.testing.assert_allclose(next_states[0][:, 1], kept[0][:, 1], rtol=1e-6)


def test_exploration_is_per_env_and_keeps_state():
    env = make_flicker_env("CartPole-v1", n_envs=8, flicker_prob=0.0, seed=0)
    model = ADRQN("MlpLstmPolicy", env, policy_kwargs=SMALL, seed=0)
    obs = env.reset()
    model.exploration_rate = 1.0
    np.random.seed(0)
    actions, state = model.predict(obs)
    greedy, greedy_state = model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(state[0], greedy_state[0])  # random actions still advance the state
    assert len(set(actions.tolist())) == 2
    single, _ = model.predict({k: v[0] for k, v in obs.items()}, deterministic=True)
    assert np.shape(single) == ()


def test_logs_tensorboard_and_progress_bar(tmp_path):
    env = make_flicker_env("CartPole-v1", seed=0)
    model = ADRQN("MlpLstmPolicy", env, policy_kwargs=SMALL, tensorboard_log=str(tmp_path / "tb"), **FAST)
    model.learn(300, progress_bar=True, log_interval=1)
    assert list((tmp_path / "tb").glob("ADRQN_1/events.out.tfevents.*"))
    model.set_logger(configure(str(tmp_path / "csv"), ["csv"]))
    model.learn(300, log_interval=1, reset_num_timesteps=False)
    header = (tmp_path / "csv" / "progress.csv").read_text().splitlines()[0].split(",")
    for key in ("train/loss", "train/q_values", "rollout/exploration_rate", "rollout/ep_rew_mean"):
        assert key in header


def test_training_reduces_td_error_on_a_fixed_batch():
    env = DummyVecEnv([lambda: PrevActionWrapper(CueMemoryEnv())])
    model = ADRQN("MlpLstmPolicy", env, policy_kwargs=SMALL, learning_rate=3e-3, seed=0, **FAST)
    model.learn(300)
    model.set_logger(configure(None, []))
    losses = []
    for _ in range(3):
        model.train(gradient_steps=40, batch_size=16)
        losses.append(model.logger.name_to_value["train/loss"])
    assert losses[-1] < losses[0]


def test_paper_hyperparameters_build():
    kwargs = paper_hyperparameters(total_timesteps=10_000_000)
    assert kwargs["exploration_fraction"] == pytest.approx(0.1)
    kwargs.update(buffer_size=1000, learning_starts=1000)
    model = ADRQN("MlpLstmPolicy", make_flicker_env("CartPole-v1"), **kwargs)
    assert isinstance(model.policy.optimizer, th.optim.Adadelta) and model.loss == "mse"
    assert model.sequence_length == 10 and model.target_update_interval == 10_000
    # Everything the class defaults turn on for small POMDPs is turned off, and the network is the paper's.
    assert model.tau == 1.0 and not model.double_q and model.n_steps == 1 and model.burn_in == 0
    assert not model.stored_state and not model.prioritized and model.average_tau == 0.0
    assert (model.policy.lstm_hidden_size, model.policy.action_embedding_dim) == (512, 512)


def test_class_defaults_serve_small_pomdps():
    model = ADRQN("MlpLstmPolicy", make_flicker_env("CartPole-v1"))
    assert (model.policy.lstm_hidden_size, model.policy.action_embedding_dim) == (64, 16)
    assert model.learning_rate == 1e-3 and model.buffer_size == 50_000 and model.learning_starts == 1_000
    # Updates in phases: 128 gradient steps on 64 windows every 256 steps, against a target copied once per phase.
    assert model.tau == 1.0 and model.target_update_interval == 256 and not model.double_q and model.n_steps == 3
    assert model.train_freq.frequency == 256 and model.gradient_steps == 128 and model.batch_size == 64
    assert model.exploration_fraction == 0.2 and model.exploration_final_eps == 0.02
    assert model.average_tau == 0.0005 and not model.munchausen
    # Windows drawn by prioritised replay (R2D2's), α 0.6, β annealed from 0.4.
    assert model.prioritized and type(model.replay_buffer) is PrioritizedSequenceReplayBuffer
    assert (model.priority_alpha, model.priority_beta) == (0.6, 0.4)


@pytest.mark.parametrize("name", sorted(LEGACY_DEFAULTS))
def test_a_file_without_an_attribute_whose_default_changed_loads_with_its_old_value(tmp_path, name):
    old_value = LEGACY_DEFAULTS[name]
    model = ADRQN("MlpLstmPolicy", make_flicker_env("CartPole-v1"), policy_kwargs=SMALL, **{name: old_value})
    model.save(tmp_path / "new.zip")
    without_saved_attribute(tmp_path / "new.zip", name, tmp_path / "old.zip")  # saved before the attribute existed
    assert model_default(name) != old_value  # the default moved on
    assert getattr(ADRQN.load(tmp_path / "old.zip"), name) == old_value
    saved_default = ADRQN("MlpLstmPolicy", make_flicker_env("CartPole-v1"), policy_kwargs=SMALL)
    saved_default.save(tmp_path / "default.zip")  # a file that holds the attribute keeps its own
    assert getattr(ADRQN.load(tmp_path / "default.zip"), name) == model_default(name)


def model_default(name):
    return inspect.signature(ADRQN).parameters[name].default


def test_load_into_env_with_other_spaces(tmp_path):
    model = ADRQN("MlpLstmPolicy", make_flicker_env("CartPole-v1"), policy_kwargs=SMALL)
    model.save(tmp_path / "m.zip")
    other = DummyVecEnv([lambda: PrevActionWrapper(gym.make("Acrobot-v1"))])
    with pytest.raises(ValueError, match="spaces do not match"):
        ADRQN.load(tmp_path / "m.zip", env=other)


def test_double_q_target_uses_online_argmax_and_target_values():
    env = make_flicker_env("CartPole-v1", seed=0)
    model = ADRQN(
        "MlpLstmPolicy",
        env,
        policy_kwargs=SMALL,
        double_q=True,
        n_steps=1,
        value_rescaling=False,
        learning_rate=0.0,
        stored_state=False,  # windows from zeros, as the recomputation below starts them
        prioritized=False,  # every window weighs alike, as in the recomputation below
        seed=0,
        **FAST,
    )
    model.learn(200)
    with th.no_grad():  # make the two nets differ so that the choice matters
        for p in model.q_net_target.parameters():
            p.add_(0.1 * th.randn_like(p))
    np.random.seed(3)
    data = model.replay_buffer.sample(8)
    with th.no_grad():
        online_next = model.q_net.q_values_sequence(data.observations)[:, 1:]
        target_next = model.q_net_target.q_values_sequence(data.observations)[:, 1:]
    chosen = online_next.argmax(dim=2, keepdim=True)
    expected = data.rewards + (1 - data.dones) * model.gamma * target_next.gather(2, chosen).squeeze(-1)
    plain = data.rewards + (1 - data.dones) * model.gamma * target_next.max(dim=2).values
    assert not th.allclose(expected, plain)  # double Q differs from the max of the target net here
    # Recompute the loss as train() does and compare with the logged one (learning_rate=0: weights unchanged).
    current = model.q_net.q_values_sequence({k: v[:, :10] for k, v in data.observations.items()})
    current = current.gather(2, data.actions.unsqueeze(-1)).squeeze(-1)
    expected_loss = (th.nn.functional.smooth_l1_loss(current, expected, reduction="none") * data.mask).sum() / data.mask.sum()
    model.set_logger(configure(None, []))
    np.random.seed(3)
    model.train(gradient_steps=1, batch_size=8)
    assert model.logger.name_to_value["train/loss"] == pytest.approx(expected_loss.item(), rel=1e-5)


def test_dueling_head():
    env = make_flicker_env("CartPole-v1", seed=0)
    model = ADRQN("MlpLstmPolicy", env, policy_kwargs=dict(SMALL, dueling=True, net_arch=[8]), **FAST)
    head = model.q_net.q_net
    latent = th.randn(5, 16)
    value, advantage = head.value(latent), head.advantage(latent)
    th.testing.assert_close(head(latent), value + advantage - advantage.mean(dim=1, keepdim=True))
    model.learn(200)
    assert model._n_updates > 0


@pytest.mark.parametrize("dueling", [False, True])
def test_layer_norm_head(tmp_path, dueling):
    env = make_flicker_env("CartPole-v1", seed=0)
    kwargs = dict(SMALL, layer_norm=True, dueling=dueling, net_arch=[8])
    model = ADRQN("MlpLstmPolicy", env, policy_kwargs=kwargs, seed=0, **FAST)
    head = model.q_net.q_net
    assert isinstance(head[0], th.nn.LayerNorm) and head[0].normalized_shape == (16,)
    latent = th.randn(5, 16)
    th.testing.assert_close(head(latent), head[1:](th.nn.functional.layer_norm(latent, (16,))))  # fresh affine: 1, 0
    model.learn(200)
    assert model._n_updates > 0
    model.save(tmp_path / "model.zip")
    loaded = ADRQN.load(tmp_path / "model.zip")
    assert loaded.policy.layer_norm and isinstance(loaded.q_net.q_net[0], th.nn.LayerNorm)
    env.seed(1)
    obs = env.reset()  # a VecEnv (make_flicker_env's)
    state, loaded_state = None, None
    for _ in range(20):  # the same greedy actions and states, step after step
        action, state = model.predict(obs, state, deterministic=True)
        loaded_action, loaded_state = loaded.predict(obs, loaded_state, deterministic=True)
        np.testing.assert_array_equal(action, loaded_action)
        np.testing.assert_array_equal(state[0], loaded_state[0])
        obs, *_ = env.step(action)
    # Without it the head keeps the state-dict keys of earlier versions (checkpoints load as before).
    plain = ADRQN("MlpLstmPolicy", env, policy_kwargs=dict(SMALL, net_arch=[8]), **FAST)
    assert not plain.policy.layer_norm
    assert not any(isinstance(m, th.nn.LayerNorm) for m in plain.q_net.modules())
    assert "q_net.q_net.0.weight" in plain.policy.state_dict()
    assert plain.q_net.q_net[0].weight.shape == (8, 16)


def test_layer_norm_is_ddrqns_default_for_vector_observations(tmp_path):
    # DDRQN on vector observations: on, written into the policy_kwargs the model saves (and so into its file).
    ddrqn = DDRQN("MlpLstmPolicy", make_flicker_env("CartPole-v1", seed=0), policy_kwargs=SMALL, **FAST)
    assert ddrqn.policy_kwargs["layer_norm"] is True and ddrqn.policy.layer_norm
    assert isinstance(ddrqn.q_net.q_net[0], th.nn.LayerNorm)
    decoupled = ADRQN(
        "MlpLstmPolicy", make_flicker_env("CartPole-v1", seed=0), policy_kwargs=dict(SMALL, action_input="decoupled")
    )
    assert decoupled.policy.layer_norm  # the network's default, whichever class builds it
    # ADRQN's and DRQN's networks: off, as measured.
    for cls in (ADRQN, DRQN):
        model = cls("MlpLstmPolicy", make_flicker_env("CartPole-v1", seed=0), policy_kwargs=SMALL, **FAST)
        assert model.policy_kwargs["layer_norm"] is False and not model.policy.layer_norm
    # What the user gives wins; images (CnnLstmPolicy, or an image space) keep the paper's network, without it.
    assert not DDRQN(
        "MlpLstmPolicy", make_flicker_env("CartPole-v1", seed=0), policy_kwargs=dict(SMALL, layer_norm=False)
    ).policy.layer_norm
    assert ADRQN(
        "MlpLstmPolicy", make_flicker_env("CartPole-v1", seed=0), policy_kwargs=dict(SMALL, layer_norm=True)
    ).policy.layer_norm
    tiny = dict(lstm_hidden_size=16, action_embedding_dim=8)
    for policy in ("CnnLstmPolicy", "MlpLstmPolicy"):  # by the extractor or by the observation space
        assert not DDRQN(policy, image_env(), policy_kwargs=tiny, **FAST).policy.layer_norm
    assert DDRQN("CnnLstmPolicy", image_env(), policy_kwargs=dict(tiny, layer_norm=True), **FAST).policy.layer_norm
    assert paper_hyperparameters(1_000_000)["policy_kwargs"]["layer_norm"] is False
    # The saved file keeps it: a reload builds the same network with the same greedy values.
    ddrqn.save(tmp_path / "new.zip")
    reloaded = DDRQN.load(tmp_path / "new.zip")
    assert reloaded.policy.layer_norm
    for name, tensor in ddrqn.policy.state_dict().items():
        th.testing.assert_close(reloaded.policy.state_dict()[name], tensor)
    # A DDRQN file saved before the default (its policy_kwargs without the key) loads without layer normalisation,
    # as it was trained: the saved policy_kwargs, not the new default, build the loaded policy.
    old = DDRQN("MlpLstmPolicy", make_flicker_env("CartPole-v1", seed=0), policy_kwargs=dict(SMALL, layer_norm=False))
    del old.policy_kwargs["layer_norm"]
    old.save(tmp_path / "old.zip")
    loaded = DDRQN.load(tmp_path / "old.zip", env=make_flicker_env("CartPole-v1", seed=1))
    assert "layer_norm" not in loaded.policy_kwargs and not loaded.policy.layer_norm
    for name, tensor in old.policy.state_dict().items():
        th.testing.assert_close(loaded.policy.state_dict()[name], tensor)


def test_episode_start_fraction_reaches_the_buffer_and_a_loaded_buffer_samples_as_the_model_says(tmp_path):
    env = make_flicker_env("CartPole-v1", seed=0)
    kwargs = dict(FAST, replay_buffer_kwargs=dict(episode_start_fraction=0.5))
    model = ADRQN("MlpLstmPolicy", env, policy_kwargs=SMALL, sequence_length=8, seed=0, **kwargs)
    assert model.replay_buffer.episode_start_fraction == 0.5
    model.learn(300)
    assert model._n_updates > 0
    batch = model.replay_buffer.sample(8)
    obs = batch.observations["obs"].numpy()
    starts = {
        tuple(o)
        for o in model.replay_buffer.observations["obs"][np.divmod(model.replay_buffer.episode_start_indices(), 1)[0], 0]
    }
    assert all(tuple(o) in starts for o in obs[:4, 0])  # the first half of the batch begins episodes
    model.save(tmp_path / "model.zip")
    model.save_replay_buffer(tmp_path / "buffer")
    loaded = ADRQN.load(tmp_path / "model.zip", env=env)
    assert loaded.replay_buffer_kwargs["episode_start_fraction"] == 0.5
    loaded.load_replay_buffer(tmp_path / "buffer")
    assert loaded.replay_buffer.episode_start_fraction == 0.5
    # The same data into a model configured for uniform windows: it samples uniformly (how windows are drawn is the
    # model's setting, not the file's).
    uniform = ADRQN("MlpLstmPolicy", env, policy_kwargs=SMALL, sequence_length=8, **FAST)
    uniform.load_replay_buffer(tmp_path / "buffer")
    assert uniform.replay_buffer.episode_start_fraction == 0.0
    # With prioritised replay too (the rest of each batch drawn by priority), into the prioritised buffer.
    per = ADRQN("MlpLstmPolicy", env, policy_kwargs=SMALL, sequence_length=8, prioritized=True, seed=0, **kwargs)
    assert type(per.replay_buffer) is PrioritizedSequenceReplayBuffer
    assert per.replay_buffer.episode_start_fraction == 0.5
    per.learn(300)
    assert per._n_updates > 0
    # "auto" (the share of stored steps in first windows) through the model, its save and a loaded buffer.
    auto = ADRQN(
        "MlpLstmPolicy",
        env,
        policy_kwargs=SMALL,
        sequence_length=8,
        seed=0,
        **dict(FAST, replay_buffer_kwargs=dict(episode_start_fraction="auto")),
    )
    auto.set_logger(configure(str(tmp_path / "log"), ["csv"]))
    auto.learn(300)
    with open(tmp_path / "log" / "progress.csv") as file:
        rows = list(csv.DictReader(file))
    logged = [float(row["train/episode_start_fraction"]) for row in rows if row.get("train/episode_start_fraction")]
    assert logged and all(0 < share <= 0.5 for share in logged)  # the share each phase used
    assert auto.replay_buffer.episode_start_fraction == "auto" and 0 < auto.replay_buffer.current_start_fraction() <= 0.5
    auto.save(tmp_path / "auto.zip")
    again = ADRQN.load(tmp_path / "auto.zip", env=env)
    again.load_replay_buffer(tmp_path / "buffer")
    assert again.replay_buffer.episode_start_fraction == "auto"
    assert (again.replay_buffer.auto_start_horizon, again.replay_buffer.auto_start_scale) == (None, 1.0)
    # Its horizon and scale reach the buffer, and a loaded buffer takes the loading model's (how windows are drawn).
    recent = dict(episode_start_fraction="auto", auto_start_horizon=100, auto_start_scale=0.5, episode_start_draw="step")
    shaped = ADRQN("MlpLstmPolicy", env, policy_kwargs=SMALL, sequence_length=8, **dict(FAST, replay_buffer_kwargs=recent))
    assert (shaped.replay_buffer.auto_start_horizon, shaped.replay_buffer.auto_start_scale) == (100, 0.5)
    assert shaped.replay_buffer.episode_start_draw == "step"
    shaped.load_replay_buffer(tmp_path / "buffer")
    assert (shaped.replay_buffer.auto_start_horizon, shaped.replay_buffer.auto_start_scale) == (100, 0.5)
    assert shaped.replay_buffer.episode_start_draw == "step"
    assert 0 < shaped.replay_buffer.current_start_fraction() <= 0.5
    again.replay_buffer = shaped.replay_buffer
    again.save_replay_buffer(tmp_path / "shaped")
    again.load_replay_buffer(tmp_path / "shaped")  # the file's horizon, scale and draw give way to the model's
    assert (again.replay_buffer.auto_start_horizon, again.replay_buffer.auto_start_scale) == (None, 1.0)
    assert again.replay_buffer.episode_start_draw == "episode"
    for name in ("auto_start_horizon", "auto_start_scale", "episode_start_draw"):  # a file written before they existed
        del vars(shaped.replay_buffer)[name]
    shaped.save_replay_buffer(tmp_path / "older")
    shaped.load_replay_buffer(tmp_path / "older")
    assert (shaped.replay_buffer.auto_start_horizon, shaped.replay_buffer.auto_start_scale) == (100, 0.5)
    assert shaped.replay_buffer.episode_start_draw == "step"
    with pytest.raises(ValueError, match="auto_start_horizon shapes the share that episode_start_fraction='auto' chooses"):
        ADRQN("MlpLstmPolicy", env, replay_buffer_kwargs=dict(episode_start_fraction=0.25, auto_start_horizon=100))
    with pytest.raises(ValueError, match="episode_start_fraction must be a number in \\[0, 1\\] or 'auto'"):
        ADRQN("MlpLstmPolicy", env, replay_buffer_kwargs=dict(episode_start_fraction="half"))


def test_burn_in_training():
    env = make_flicker_env("CartPole-v1", seed=0)
    model = ADRQN("MlpLstmPolicy", env, policy_kwargs=SMALL, sequence_length=6, burn_in=4, **FAST)
    assert model.replay_buffer.sequence_length == 6  # one meaning: the trained steps
    assert model.replay_buffer.window_length == 10  # windows of burn_in + sequence_length
    model.learn(200)
    assert model._n_updates > 0
    model.train(gradient_steps=1, batch_size=8)  # the logger's values are dumped at episode ends: one more update
    assert np.isfinite(model.logger.name_to_value["train/loss"])
    with pytest.raises(ValueError, match="burn_in"):
        ADRQN("MlpLstmPolicy", env, burn_in=-1)
    assert model.replay_buffer.burn_in == 4
    data = model.replay_buffer.sample(64)
    assert data.burn_in_observations["obs"].shape == (64, 4, 4) and data.observations["obs"].shape == (64, 7, 4)
    assert (data.mask[:, 0] == 1).all()  # every window trains at least its first step
    assert (data.burn_in_lengths < 4).any()  # episode starts are trained starts too (front-padded burn-in)


def test_burn_in_buffer_checks_and_upgrade(tmp_path):
    env = make_flicker_env("CartPole-v1", seed=0)
    model = ADRQN("MlpLstmPolicy", env, policy_kwargs=SMALL, sequence_length=5, burn_in=3, stored_state=False, **FAST)
    model.learn(100)
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    other = ADRQN("MlpLstmPolicy", env, policy_kwargs=SMALL, sequence_length=6, burn_in=2, **FAST)
    with pytest.raises(ValueError, match="burn_in is 3 in the file but 2"):  # same window length, other burn-in
        other.load_replay_buffer(tmp_path / "buffer.pkl")
    to_version_1_layout(model.replay_buffer, burn_in=False)  # a buffer pickled before buffers knew their burn-in
    save_to_pkl(tmp_path / "old.pkl", model.replay_buffer)  # the format of earlier versions
    with pytest.warns(UserWarning, match="pickled replay buffer"):
        model.load_replay_buffer(tmp_path / "old.pkl")
    assert model.replay_buffer.burn_in == 3
    assert model.replay_buffer.sequence_length == 5 and not model.replay_buffer.stored_state
    assert "store_lstm_states" not in vars(model.replay_buffer)
    with pytest.raises(ValueError, match="burn_in"):
        ADRQN("MlpLstmPolicy", env, burn_in=2, replay_buffer_kwargs=dict(burn_in=1))


def test_n_step_targets_by_hand():
    from sb3_adrqn.adrqn.adrqn import n_step_targets

    g = 0.9
    rewards = th.tensor([[1.0, 2.0, 3.0, 4.0, 0.0], [1.0, 1.0, 1.0, 1.0, 1.0]])
    mask = th.tensor([[1.0, 1.0, 1.0, 1.0, 0.0], [1.0, 1.0, 1.0, 1.0, 1.0]])
    dones = th.tensor([[0.0, 0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 0.0, 0.0]])  # window 0 ends in a terminal
    next_q = th.tensor([[10.0, 20.0, 30.0, 40.0, 50.0], [5.0, 5.0, 5.0, 5.0, 7.0]])
    y = n_step_targets(rewards, dones, mask, next_q, g, n_steps=3)
    # Window 0: t=0 → 1 + .9·2 + .81·3 + .729·Q(t=2)=30; t=1 → 2 + .9·3 + .81·4 (terminal: no bootstrap);
    # t=3 → 4 (terminal); window 1: t=3 → two steps left: 1 + .9·1 + .81·Q(t=4)=7; t=4 → 1 + .9·7.
    expected0 = [1 + g * 2 + g**2 * 3 + g**3 * 30, 2 + g * 3 + g**2 * 4, 3 + g * 4, 4.0]
    th.testing.assert_close(y[0, :4], th.tensor(expected0))
    th.testing.assert_close(y[1, 3], th.tensor(1 + g * 1 + g**2 * 7))
    th.testing.assert_close(y[1, 4], th.tensor(1 + g * 7))
    one = n_step_targets(rewards, dones, mask, next_q, g, n_steps=1)
    th.testing.assert_close(one * mask, (rewards + (1 - dones) * g * next_q) * mask)  # n=1: the one-step target


def test_n_steps_training(monkeypatch):
    import warnings

    env = make_flicker_env("CartPole-v1", seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # SB3's "n_steps is ignored with a custom buffer" does not apply here
        model = ADRQN("MlpLstmPolicy", env, policy_kwargs=SMALL, n_steps=3, **FAST)
    assert model.n_steps == 3  # kept through SB3's _setup_model, which knows an n_steps of its own
    import sb3_adrqn.adrqn.adrqn as adrqn_module

    used = []
    original = adrqn_module.n_step_targets

    def spy(rewards, dones, mask, next_q, gamma, n_steps):
        used.append(n_steps)
        return original(rewards, dones, mask, next_q, gamma, n_steps)

    monkeypatch.setattr(adrqn_module, "n_step_targets", spy)
    model.learn(200)
    monkeypatch.undo()
    assert model._n_updates > 0 and used == [3] * model._n_updates  # every update's target is the 3-step one
    with pytest.raises(ValueError, match="n_steps"):
        ADRQN("MlpLstmPolicy", env, n_steps=0)


def test_prev_reward_training():
    env = make_vec_env("CartPole-v1", wrapper_class=lambda e: PrevActionWrapper(FlickerObservation(e, 0.5), prev_reward=True))
    model = ADRQN("MlpLstmPolicy", env, policy_kwargs=SMALL, **FAST)
    model.learn(200)
    assert "prev_reward" in model.replay_buffer.observations and model._n_updates > 0


def test_stored_state_is_the_acting_state():
    env = make_flicker_env("CartPole-v1", n_envs=2, flicker_prob=0.5, seed=0)
    model = ADRQN("MlpLstmPolicy", env, policy_kwargs=SMALL, stored_state=True, learning_starts=10_000, seed=0)
    model.learn(120)  # warm-up only: the weights do not change, so acting can be replayed exactly
    buffer = model.replay_buffer
    assert buffer.hidden_states.shape == (buffer.buffer_size, 2, 1, 16)
    n = buffer.size()
    for env_idx in range(2):
        for t in range(n - 1):
            obs = {k: v[t, env_idx][None] for k, v in buffer.observations.items()}
            state = (buffer.hidden_states[t, env_idx][:, None], buffer.cell_states[t, env_idx][:, None])
            _, after = model.policy.predict(obs, state=state, episode_start=np.array([False]))
            expected_next = (np.zeros_like(after[0]), np.zeros_like(after[1])) if buffer.dones[t, env_idx] else after
            np.testing.assert_allclose(buffer.hidden_states[t + 1, env_idx][:, None], expected_next[0], atol=1e-6)
            np.testing.assert_allclose(buffer.cell_states[t + 1, env_idx][:, None], expected_next[1], atol=1e-6)
    np.random.seed(0)
    data = buffer.sample(16)
    assert data.start_states[0].shape == (1, 16, 16)


def test_stored_state_training_with_burn_in(monkeypatch):
    env = make_flicker_env("CartPole-v1", seed=0)
    model = ADRQN(
        "MlpLstmPolicy",
        env,
        policy_kwargs=dict(SMALL, action_input="decoupled"),
        stored_state=True,
        burn_in=2,
        sequence_length=5,
        **FAST,
    )
    calls = []
    original = model.q_net.q_values_sequence

    def spy(obs, lstm_states=None, burn_in_observations=None, burn_in_lengths=None):
        calls.append((lstm_states is not None, 0 if burn_in_observations is None else burn_in_observations["obs"].shape[1]))
        return original(obs, lstm_states, burn_in_observations, burn_in_lengths)

    monkeypatch.setattr(model.q_net, "q_values_sequence", spy)
    model.learn(200)
    monkeypatch.undo()
    assert model._n_updates > 0 and set(calls) == {(True, 2)}  # every update starts from the stored state, burns in 2
    # The trained steps' Q-values equal a reference unroll: from the stored state at each window's first real step,
    # the acting forward one step at a time over the real burn-in steps and then the trained ones.
    np.random.seed(1)
    data = model.replay_buffer.sample(16)
    q_net = model.q_net
    window = {k: th.cat([data.burn_in_observations[k], v], dim=1) for k, v in data.observations.items()}
    with th.no_grad():
        batched = q_net.q_values_batch(data)
        for b in range(16):
            state = (data.start_states[0][:, b : b + 1], data.start_states[1][:, b : b + 1])
            expected = []
            for t in range(2 - int(data.burn_in_lengths[b]), 2 + 5):
                obs = {k: v[b : b + 1, t] for k, v in window.items()}
                q, state = q_net(obs, state, th.zeros(1))
                if t >= 2:
                    expected.append(q[0])
            real = data.mask[b].bool()
            th.testing.assert_close(batched[b, :5][real], th.stack(expected)[real], rtol=1e-5, atol=1e-5)
    plain = ADRQN("MlpLstmPolicy", env, policy_kwargs=SMALL, stored_state=False, **FAST)  # the paper's zero state
    plain.learn(60)
    assert plain.replay_buffer.sample(4).start_states is None


def test_value_rescaling_is_inverted_and_used_in_the_target():
    import torch as th

    from sb3_adrqn.adrqn.adrqn import inverse_value_rescale, n_step_targets, value_rescale

    x = th.tensor([-300.0, -1.0, 0.0, 0.5, 42.0, 1e4])
    th.testing.assert_close(inverse_value_rescale(value_rescale(x)), x, rtol=1e-4, atol=1e-4)
    assert value_rescale(th.tensor(99.0)).item() == pytest.approx(9.0 + 0.099)
    # One window: the rescaled target is h(r + γ h⁻¹(q')) where the model learns h(Q).
    rewards, dones, mask = th.ones(1, 2), th.zeros(1, 2), th.ones(1, 2)
    next_h = value_rescale(th.tensor([[50.0, 60.0]]))
    target = value_rescale(n_step_targets(rewards, dones, mask, inverse_value_rescale(next_h), 0.9, 1))
    th.testing.assert_close(target, value_rescale(th.tensor([[1 + 0.9 * 50.0, 1 + 0.9 * 60.0]])), rtol=1e-4, atol=1e-4)


def test_value_rescaling_trains_and_is_saved(tmp_path):
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_adrqn.wrappers import PrevActionWrapper

    env = make_vec_env("CartPole-v1", n_envs=1, seed=0, wrapper_class=PrevActionWrapper)
    model = ADRQN("MlpLstmPolicy", env, value_rescaling=True, learning_starts=50, buffer_size=500, seed=0)
    model.learn(200)
    assert model.logger.name_to_value["train/q_values"] < 5.0  # h(Q) stays small while Q is a return of steps
    model.save(tmp_path / "m.zip")
    assert ADRQN.load(tmp_path / "m.zip").value_rescaling is True


def test_the_cli_vector_defaults_are_the_class_defaults():
    """``sb3-adrqn train`` on a vector env (the README's main job) trains with the library defaults, spelled out."""
    import inspect

    from sb3_adrqn.adrqn.policies import VECTOR_SIZES
    from sb3_adrqn.experiments import VECTOR_DEFAULTS

    defaults = {k: p.default for k, p in inspect.signature(ADRQN.__init__).parameters.items()}
    for key, value in VECTOR_DEFAULTS.items():
        if key == "policy_kwargs":
            assert value == dict(VECTOR_SIZES)
        else:
            assert defaults[key] == value, key
