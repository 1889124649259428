import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from old_layout import to_version_1_layout
from stable_baselines3.common.save_util import save_to_pkl
from test_buffers import N_ACTIONS, OBS_SPACE, check_windows, fill

from sb3_adrqn import ADRQN
from sb3_adrqn.adrqn.adrqn import sequence_priorities
from sb3_adrqn.common import sum_tree
from sb3_adrqn.common.buffers import PrioritizedSequenceReplayBuffer, RecurrentSequenceReplayBuffer
from sb3_adrqn.common.sum_tree import SumTree
from sb3_adrqn.envs import make_flicker_env

SMALL = dict(lstm_hidden_size=16, action_embedding_dim=8)
FAST = dict(learning_starts=50, buffer_size=2000, target_update_interval=100, batch_size=8, gradient_steps=1, train_freq=2)


def test_sum_tree_sums_and_proportional_search():
    rng = np.random.default_rng(0)
    tree = SumTree(13)  # not a power of two
    values = rng.random(13) * (rng.random(13) > 0.3)  # some zero leaves
    tree.update(np.arange(13), values)
    assert tree.total == pytest.approx(values.sum())
    np.testing.assert_array_equal(tree[np.arange(13)], values)
    # Uniform masses land on each leaf in proportion to its value, never on a zero leaf.
    found = tree.find(rng.random(200_000) * tree.total)
    freq = np.bincount(found, minlength=13) / found.size
    np.testing.assert_allclose(freq, values / values.sum(), atol=0.005)
    assert not np.isin(found, np.flatnonzero(values == 0)).any()
    # Masses on the boundaries between leaves, and the largest mass below the total, still avoid zero leaves.
    edges = np.concatenate([[0.0], np.cumsum(values)[:-1], [np.nextafter(tree.total, 0)]])
    assert (tree[tree.find(edges)] > 0).all()
    # Updates keep the sums exact (recomputed, no drift), duplicates: the last value wins.
    tree.update(np.array([2, 2, 5]), np.array([1.0, 4.0, 0.0]))
    values[2], values[5] = 4.0, 0.0
    assert tree.total == pytest.approx(values.sum())
    # Stratified sampling of a batch follows the priorities too.
    counts = np.bincount(np.concatenate([tree.sample(64) for _ in range(2000)]), minlength=13)
    np.testing.assert_allclose(counts / counts.sum(), values / values.sum(), atol=0.005)
    assert tree.sample(0).shape == (0,)  # none to draw (a batch of episode-start windows only)


def test_sum_tree_few_leaf_updates_are_the_vectorised_ones_bit_for_bit(monkeypatch):
    # The acting step writes two leaves per env in plain Python; any sequence of such small updates, repeated and
    # neighbouring leaves included, leaves the same float64 tree as the vectorised update.
    rng = np.random.default_rng(3)
    updates = [(rng.integers(0, 37, size=rng.integers(1, 9)), rng.random(8) * 10.0) for _ in range(300)]
    updates += [(np.array([5, 5, 6]), np.array([1.0, 2.5, 0.0])), (np.array([36, 0]), np.array([0.0, 7.0]))]
    trees = []
    for scalar_max in (8, 0):  # 0: every update vectorised
        monkeypatch.setattr(sum_tree, "_SCALAR_UPDATE_MAX", scalar_max)
        tree = SumTree(37)
        for indices, values in updates:
            tree.update(indices, values[: indices.size])
        trees.append(tree._tree.copy())
    np.testing.assert_array_equal(trees[0], trees[1])
    assert trees[0][1] > 0 and trees[0][1] == trees[0][2] + trees[0][3]  # the root sums its children
    assert tree[np.array([5, 6])].tolist() == [2.5, 0.0]  # a repeated index: the last value wins


def test_sum_tree_errors():
    tree = SumTree(4)
    with pytest.raises(ValueError, match="all zero"):
        tree.sample(2)
    with pytest.raises(IndexError, match="out of range"):
        tree.update(np.array([4]), np.array([1.0]))
    with pytest.raises(ValueError, match="finite and >= 0"):
        tree.update(np.array([0]), np.array([np.nan]))
    with pytest.raises(ValueError, match="finite and >= 0"):
        tree.update(np.array([0]), np.array([-1.0]))
    with pytest.raises(IndexError, match="out of range"):
        tree.update(np.array([-1, 0]), np.array([1.0, 1.0]))
    with pytest.raises(ValueError, match="finite and >= 0"):
        tree.update(np.array([1, 2]), np.array([1.0, np.inf]))
    assert tree.total == 0.0  # a refused update changes nothing
    with pytest.raises(ValueError, match="capacity"):
        SumTree(0)
    single = SumTree(1)
    single.update(np.array([0]), np.array([2.0]))
    np.testing.assert_array_equal(single.sample(3), [0, 0, 0])


def make_buffer(n_envs=2, per_env=30, seq_len=5, alpha=1.0):
    return PrioritizedSequenceReplayBuffer(
        per_env * n_envs, OBS_SPACE, spaces.Discrete(N_ACTIONS), "cpu", n_envs, sequence_length=seq_len, alpha=alpha
    )


@pytest.mark.parametrize("steps", [20, 200])  # before and after the buffer wraps around
def test_prioritized_windows_are_valid_and_new_steps_get_max_priority(steps):
    rng = np.random.default_rng(1)
    np.random.seed(1)
    buffer = make_buffer()
    heads = fill(buffer, 2, steps, rng)
    samples = buffer.sample(64, beta=0.5)
    check_windows(samples, 5, heads)  # same window semantics as the uniform buffer
    assert samples.weights.shape == (64,) and samples.indices.shape == (64,)
    stored = np.arange(buffer.size()) if not buffer.full else np.delete(np.arange(buffer.buffer_size), buffer.pos)
    leaves = buffer.priorities[(stored[:, None] * 2 + np.arange(2)).reshape(-1)]
    np.testing.assert_allclose(leaves, 1.0)  # every stored start: the initial max priority
    head = buffer.priorities[buffer.pos * 2 + np.arange(2)]
    np.testing.assert_array_equal(head, 0.0)  # the write head is never a start
    buffer.update_priorities(samples.indices[:1], np.array([7.0]))
    fill(buffer, 2, 1, rng)
    np.testing.assert_allclose(buffer.priorities[((buffer.pos - 1) % buffer.buffer_size) * 2 + np.arange(2)], 7.0 + buffer.eps)


def test_priorities_change_sampling_frequencies_and_weights():
    rng = np.random.default_rng(2)
    np.random.seed(2)
    buffer = make_buffer(alpha=0.5)
    fill(buffer, 2, 25, rng)
    indices = np.arange(50)
    priorities = np.ones(50)
    priorities[7], priorities[30] = 16.0, 4.0  # p^α: 4 and 2 against 1 for the 48 others
    buffer.update_priorities(indices, priorities - buffer.eps)
    expected = np.sqrt(priorities) / np.sqrt(priorities).sum()
    counts = np.zeros(50)
    for _ in range(1500):
        samples = buffer.sample(32, beta=0.7)
        counts += np.bincount(samples.indices, minlength=50)
    np.testing.assert_allclose(counts / counts.sum(), expected, atol=0.004)
    # Windows start where their index says.
    starts, envs = np.divmod(samples.indices, 2)
    np.testing.assert_array_equal(samples.observations[:, 0].numpy(), buffer.observations[starts, envs])
    # Importance weights: (P_min / P_i)^β over the batch, the largest is 1.
    probs = expected[samples.indices]
    np.testing.assert_allclose(samples.weights.numpy(), (probs.min() / probs) ** 0.7, rtol=1e-5)
    assert samples.weights.max() == pytest.approx(1.0)
    with pytest.raises(ValueError, match="Non-finite priorities"):
        buffer.update_priorities(indices[:1], np.array([np.inf]))
    with pytest.raises(ValueError, match="alpha"):
        make_buffer(alpha=-1.0)


def test_episode_start_windows_beside_prioritised_ones():
    # episode_start_fraction with prioritised replay: the first round(f·B) windows begin at an episode start, drawn
    # uniformly among them, weight 1 (uncorrected, as in uniform replay); the rest are drawn by priority, their
    # weights (P_min / P_i)^β over the prioritised part; every window's index can be given its priority back.
    rng = np.random.default_rng(4)
    np.random.seed(4)
    buffer = PrioritizedSequenceReplayBuffer(
        100, OBS_SPACE, spaces.Discrete(N_ACTIONS), "cpu", 2, sequence_length=5, alpha=1.0, episode_start_fraction=0.25
    )
    heads = fill(buffer, 2, 40, rng, max_len=12)
    priorities = np.full(80, 1.0)
    priorities[[13, 51]] = 40.0  # two starts hold about half of the mass
    buffer.update_priorities(np.arange(80), priorities - buffer.eps)
    firsts = set(buffer.episode_start_indices())
    counts = np.zeros(80)
    for _ in range(400):
        samples = buffer.sample(16, beta=0.5)
        check_windows(samples, 5, heads)
        assert set(samples.indices[:4]) <= firsts and (samples.observations[:4, 0, 2] == 0).all()
        np.testing.assert_array_equal(samples.weights[:4].numpy(), 1.0)
        probs = priorities[samples.indices[4:]]
        np.testing.assert_allclose(samples.weights[4:].numpy(), (probs.min() / probs) ** 0.5, rtol=1e-5)
        counts += np.bincount(samples.indices[4:], minlength=80)
    np.testing.assert_allclose(counts / counts.sum(), priorities / priorities.sum(), atol=0.01)
    buffer.update_priorities(samples.indices, np.full(16, 2.0))  # the episode-start windows' too
    np.testing.assert_allclose(buffer.priorities[samples.indices], 2.0 + buffer.eps)
    # No episode start stored yet (one long running episode): the whole batch by priority.
    long = PrioritizedSequenceReplayBuffer(
        60, OBS_SPACE, spaces.Discrete(N_ACTIONS), "cpu", 1, sequence_length=5, episode_start_fraction=1.0
    )
    fill(long, 1, 80, rng, max_len=10_000)
    assert long.full and long.episode_start_indices().size == 0
    assert long.sample(8).weights.shape == (8,)
    # A batch of episode-start windows only (episode_start_fraction=1): none drawn by priority, all weigh 1.
    every = PrioritizedSequenceReplayBuffer(
        100, OBS_SPACE, spaces.Discrete(N_ACTIONS), "cpu", 2, sequence_length=5, episode_start_fraction=1.0
    )
    heads = fill(every, 2, 40, rng, max_len=12)
    samples = every.sample(8, beta=0.5)
    check_windows(samples, 5, heads)
    assert set(samples.indices) <= set(every.episode_start_indices()) and th.equal(samples.weights, th.ones(8))


def weighed_pair(
    size, n_envs, steps, max_len, priorities, fill_seed, setting="episode_start_weight", values=("one", "mean"), **kwargs
):
    """Prioritised buffers, one per value of ``setting`` (episode_start_weight "one" and "mean" by default), holding the
    same steps and priorities."""
    buffers = {
        value: PrioritizedSequenceReplayBuffer(
            size, OBS_SPACE, spaces.Discrete(N_ACTIONS), "cpu", n_envs, **{setting: value}, **kwargs
        )
        for value in values
    }
    for buffer in buffers.values():
        fill(buffer, n_envs, steps, np.random.default_rng(fill_seed), max_len=max_len)
        buffer.update_priorities(np.arange(len(priorities)), priorities)
    return buffers


def same_draws(buffers, rng, batch_size, beta):
    """One batch from each of ``buffers`` (by the same key), drawn with the same numpy seed, taken from ``rng``."""
    seed = int(rng.integers(1 << 30))
    samples = {}
    for key, buffer in buffers.items():
        np.random.seed(seed)
        samples[key] = buffer.sample(batch_size, beta=beta)
    return samples


def test_episode_start_weight_mean_weighs_the_start_windows_as_the_prioritised_ones_on_average():
    # episode_start_weight="mean": each episode-start window weighs the batch's mean prioritised weight, so that the
    # two parts of a batch weigh in proportion to their share; how windows are drawn does not change.
    rng = np.random.default_rng(5)
    kwargs = dict(sequence_length=5, alpha=1.0, episode_start_fraction=0.5)
    buffers = weighed_pair(100, 2, 40, 12, rng.random(80) * 10, 6, **kwargs)
    for _ in range(20):
        samples = same_draws(buffers, rng, 16, 0.8)
        np.testing.assert_array_equal(samples["one"].indices, samples["mean"].indices)  # the same windows
        one, mean = samples["one"].weights.numpy(), samples["mean"].weights.numpy()
        np.testing.assert_array_equal(one[:8], 1.0)
        np.testing.assert_array_equal(mean[8:], one[8:])  # the prioritised windows' weights are unchanged
        np.testing.assert_allclose(mean[:8], one[8:].mean(), rtol=1e-6)
        assert mean[:8].sum() == pytest.approx(mean[8:].sum(), rel=1e-5)  # half the batch, half its weight
    with pytest.raises(ValueError, match=r"episode_start_weight must be one of \('one', 'mean'\), got 'Mean'"):
        PrioritizedSequenceReplayBuffer(100, OBS_SPACE, spaces.Discrete(N_ACTIONS), "cpu", 1, episode_start_weight="Mean")


def test_episode_start_weight_reaches_the_buffer_survives_loading_and_needs_prioritised_replay(tmp_path):
    env = make_flicker_env("CartPole-v1", seed=0)
    kwargs = dict(FAST, policy_kwargs=SMALL, sequence_length=8, prioritized=True, seed=0)
    starts = dict(episode_start_fraction=0.5, episode_start_weight="mean")
    model = ADRQN("MlpLstmPolicy", env, replay_buffer_kwargs=starts, **kwargs)
    assert model.replay_buffer.episode_start_weight == "mean"
    model.learn(300)
    batch = model.replay_buffer.sample(8, beta=1.0)
    np.testing.assert_allclose(batch.weights[:4].numpy(), batch.weights[4:].numpy().mean(), rtol=1e-6)
    model.save(tmp_path / "model.zip")
    model.save_replay_buffer(tmp_path / "buffer")
    loaded = ADRQN.load(tmp_path / "model.zip", env=env)
    loaded.load_replay_buffer(tmp_path / "buffer")
    assert loaded.replay_buffer.episode_start_weight == "mean"
    # How windows are weighed is the loading model's setting, not the file's: the default weighs them 1.
    default = ADRQN("MlpLstmPolicy", env, replay_buffer_kwargs=dict(episode_start_fraction=0.5), **kwargs)
    default.load_replay_buffer(tmp_path / "buffer")
    assert default.replay_buffer.episode_start_weight == "one"
    # A buffer file written before the setting existed (no such attribute) loads with the model's.
    del vars(model.replay_buffer)["episode_start_weight"]
    model.save_replay_buffer(tmp_path / "old")
    loaded.load_replay_buffer(tmp_path / "old")
    assert loaded.replay_buffer.episode_start_weight == "mean"
    with pytest.raises(ValueError, match=r"episode_start_weight'\] weighs .* needs prioritized=True"):
        ADRQN("MlpLstmPolicy", env, replay_buffer_kwargs=starts, **dict(kwargs, prioritized=False))
    with pytest.raises(ValueError, match="episode_start_weight must be one of"):
        ADRQN("MlpLstmPolicy", env, replay_buffer_kwargs=dict(episode_start_weight="median"), **kwargs)


def test_sequence_priorities_by_hand():
    td = th.tensor([[1.0, -3.0, 2.0, 100.0], [0.5, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]])
    mask = th.tensor([[1.0, 1.0, 1.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]])  # padding is ignored
    p = sequence_priorities(td, mask, eta=0.9)
    th.testing.assert_close(p, th.tensor([0.9 * 3 + 0.1 * 2, 0.5, 0.0]))


def test_adrqn_prioritized_training_updates_priorities(tmp_path):
    env = make_flicker_env("CartPole-v1", seed=0)
    model = ADRQN("MlpLstmPolicy", env, policy_kwargs=SMALL, prioritized=True, priority_alpha=0.9, seed=0, **FAST)
    assert isinstance(model.replay_buffer, PrioritizedSequenceReplayBuffer) and model.replay_buffer.alpha == 0.9
    given = []
    original = model.replay_buffer.update_priorities

    def spy(indices, priorities):
        given.append((indices.copy(), priorities.copy()))
        original(indices, priorities)

    model.replay_buffer.update_priorities = spy
    model.learn(300)
    assert model._n_updates > 0 and len(given) == model._n_updates
    indices, priorities = given[-1]
    assert indices.shape == priorities.shape == (8,) and np.all(priorities >= 0)
    np.testing.assert_allclose(model.replay_buffer.priorities[indices[-1:]], (priorities[-1] + 1e-6) ** 0.9, rtol=1e-6)
    assert 0.4 < model.logger.name_to_value["train/priority_beta"] <= 1.0  # annealed from priority_beta towards 1
    # The replay buffer round-trips, and a prioritized buffer does not load into a uniform model.
    del model.replay_buffer.update_priorities
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    model.load_replay_buffer(tmp_path / "buffer.pkl")
    assert isinstance(model.replay_buffer, PrioritizedSequenceReplayBuffer)
    uniform = ADRQN("MlpLstmPolicy", env, policy_kwargs=SMALL, prioritized=False, **FAST)
    with pytest.raises(ValueError, match="prioritized"):
        uniform.load_replay_buffer(tmp_path / "buffer.pkl")


@pytest.mark.parametrize("wrapped", [False, True])
def test_old_prioritized_burn_in_buffer_gets_fresh_priorities(tmp_path, wrapped):
    """A prioritised buffer pickled before burn-in windows were front-padded kept priorities for the old window starts
    (burn_in steps earlier); on load every stored start gets the max priority again and the write head none."""
    env = make_flicker_env("CartPole-v1", seed=0)
    model = ADRQN(
        "MlpLstmPolicy",
        env,
        policy_kwargs=SMALL,
        prioritized=True,
        burn_in=3,
        sequence_length=4,
        seed=0,
        **{**FAST, "buffer_size": 300 if wrapped else 2000},
    )
    model.learn(400)
    buffer = model.replay_buffer
    assert buffer.full == wrapped
    capacity = buffer.priorities.capacity
    buffer.priorities.update(np.arange(capacity), np.random.default_rng(0).random(capacity))
    to_version_1_layout(buffer, burn_in=False)
    save_to_pkl(tmp_path / "old.pkl", model.replay_buffer)  # the format of earlier versions
    with pytest.warns(UserWarning, match="pickled replay buffer"):
        model.load_replay_buffer(tmp_path / "old.pkl")
    loaded = model.replay_buffer
    assert loaded.burn_in == 3 and loaded.sequence_length == 4
    leaves = loaded.priorities[np.arange(loaded.priorities.capacity)]
    stored = np.zeros(loaded.buffer_size, dtype=bool)
    stored[: loaded.pos] = True
    if loaded.full:
        stored[:] = True
        stored[loaded.pos] = False
    np.testing.assert_allclose(leaves[np.repeat(stored, loaded.n_envs)], loaded.max_priority**loaded.alpha)
    assert not leaves[np.repeat(~stored, loaded.n_envs)].any()
    model.learn(50, reset_num_timesteps=False)  # and it trains on


def test_prioritized_argument_errors():
    env = make_flicker_env("CartPole-v1", seed=0)
    with pytest.raises(ValueError, match="contradicts prioritized"):
        ADRQN("MlpLstmPolicy", env, prioritized=True, replay_buffer_class=RecurrentSequenceReplayBuffer)
    with pytest.raises(ValueError, match="contradicts prioritized"):
        ADRQN("MlpLstmPolicy", env, prioritized=False, replay_buffer_class=PrioritizedSequenceReplayBuffer)
    # Prioritised replay is the default: a uniform buffer class alone is refused, with the way out in the message.
    with pytest.raises(ValueError, match="give prioritized=False"):
        ADRQN("MlpLstmPolicy", env, replay_buffer_class=RecurrentSequenceReplayBuffer)
    assert ADRQN("MlpLstmPolicy", env, prioritized=False, replay_buffer_class=RecurrentSequenceReplayBuffer).replay_buffer
    with pytest.raises(ValueError, match="priority_alpha"):
        ADRQN("MlpLstmPolicy", env, prioritized=True, priority_alpha=-0.1)
    with pytest.raises(ValueError, match="priority_beta"):
        ADRQN("MlpLstmPolicy", env, prioritized=True, priority_beta=1.5)
    with pytest.raises(ValueError, match="priority_eta"):
        ADRQN("MlpLstmPolicy", env, prioritized=True, priority_eta=float("nan"))


@pytest.mark.parametrize("head_scale", [1.0, 0.3])
def test_long_episode_start_windows_train_beside_the_others_and_get_their_priorities_back(tmp_path, head_scale):
    # replay_buffer_kwargs=dict(episode_start_length=...): each update unrolls the two parts of its batch at their own
    # lengths; the loss is the weighted TD loss over the real steps of both (with episode_start_head_scale, the start
    # windows' first sequence_length steps weighed by it); every window gets its priority back.
    env = make_flicker_env("CartPole-v1", seed=0)
    starts = dict(episode_start_fraction=0.5, episode_start_length=12, episode_start_head_scale=head_scale)
    kwargs = dict(FAST, policy_kwargs=SMALL, sequence_length=4, prioritized=True, seed=0, replay_buffer_kwargs=starts)
    model = ADRQN("MlpLstmPolicy", env, **kwargs)
    model.learn(300)
    assert model._n_updates > 0
    buffer = model.replay_buffer
    batch = buffer.sample(8, beta=1.0)
    main, first = batch.parts()
    assert main.actions.shape == (4, 4) and first.actions.shape == (4, 12)
    # One update from this batch, the weights frozen: the loss logged is the by-hand one of the two parts.
    given = []
    buffer.sample = lambda *args, **kw: batch
    buffer.update_priorities = lambda indices, priorities: given.append((indices, priorities))
    model.learning_rate, model.lr_schedule = 0.0, lambda _: 0.0
    model.train(1, 8)
    total, n_real = 0.0, 0.0
    head = th.ones(12)
    head[:4] = head_scale
    with th.no_grad():
        for part, steps in ((main, th.ones(4)), (first, head)):
            online = model.q_net.q_values_batch(part, include_next=False)
            target = model._td_target(part, online)
            current = online.gather(2, part.actions.unsqueeze(-1)).squeeze(-1)
            huber = th.nn.functional.smooth_l1_loss(current, target, reduction="none")
            total += float((huber * part.mask * part.weights[:, None] * steps).sum())
            n_real += float(part.mask.sum())
    assert model.logger.name_to_value["train/loss"] == pytest.approx(total / n_real, rel=1e-5)
    ((indices, priorities),) = given
    np.testing.assert_array_equal(indices, np.concatenate([main.indices, first.indices]))
    assert priorities.shape == (8,) and np.all(priorities >= 0)


def test_long_episode_start_windows_with_munchausen_uniform_replay_save_and_load(tmp_path):
    env = make_flicker_env("CartPole-v1", seed=0)
    starts = dict(episode_start_fraction=0.5, episode_start_length=12)
    for extra in (dict(munchausen=True), dict(prioritized=False), dict(burn_in=2)):
        model = ADRQN(
            "MlpLstmPolicy",
            env,
            **dict(FAST, policy_kwargs=SMALL, sequence_length=4, seed=0, **extra),
            replay_buffer_kwargs=starts,
        )
        model.learn(200)
        assert model._n_updates > 0 and model.replay_buffer.start_window_length == 12
    model.save(tmp_path / "model.zip")
    model.save_replay_buffer(tmp_path / "buffer")
    loaded = ADRQN.load(tmp_path / "model.zip", env=env)
    loaded.load_replay_buffer(tmp_path / "buffer")
    assert loaded.replay_buffer.episode_start_length == 12
    assert loaded.replay_buffer.sample(8, beta=1.0).episode_starts.actions.shape == (4, 12)
    # The length is sampling, not data: a model without it samples the same data at sequence_length, and a buffer
    # file written before the setting existed loads with the model's.
    plain = ADRQN(
        "MlpLstmPolicy",
        env,
        **dict(FAST, policy_kwargs=SMALL, sequence_length=4, burn_in=2),
        replay_buffer_kwargs=dict(episode_start_fraction=0.5),
    )
    plain.load_replay_buffer(tmp_path / "buffer")
    assert plain.replay_buffer.episode_start_length is None and plain.replay_buffer.sample(8).episode_starts is None
    del vars(model.replay_buffer)["episode_start_length"]
    model.save_replay_buffer(tmp_path / "old")
    loaded.load_replay_buffer(tmp_path / "old")
    assert loaded.replay_buffer.episode_start_length == 12
    with pytest.raises(ValueError, match="episode_start_fraction is 0"):
        ADRQN("MlpLstmPolicy", env, **dict(FAST, policy_kwargs=SMALL), replay_buffer_kwargs=dict(episode_start_length=12))


def test_episode_start_weight_mean_with_longer_start_windows_weighs_each_as_one_of_the_others():
    # episode_start_weight="mean" with an episode_start_length of their own: the start windows' weight is the batch's
    # mean prioritised weight scaled by sequence_length / episode_start_length, so that a quarter of the windows is a
    # quarter of the weight when the windows are whole ("one" keeps 1 per step).
    rng = np.random.default_rng(8)
    kwargs = dict(sequence_length=4, alpha=1.0, episode_start_fraction=0.25, episode_start_length=16)
    buffers = weighed_pair(400, 1, 399, 200, rng.random(400) * 10, 9, **kwargs)  # long episodes: whole windows
    whole = 0
    for _ in range(10):
        samples = same_draws(buffers, rng, 16, 0.8)
        one, mean = samples["one"], samples["mean"]
        np.testing.assert_array_equal(one.episode_starts.weights.numpy(), 1.0)
        np.testing.assert_array_equal(mean.weights.numpy(), one.weights.numpy())  # the other windows: unchanged
        np.testing.assert_allclose(mean.episode_starts.weights.numpy(), one.weights.numpy().mean() * 4 / 16, rtol=1e-6)
        parts = [(part.mask * part.weights[:, None]).sum() for part in (mean.episode_starts, mean)]
        if bool((mean.episode_starts.mask.sum(dim=1) == 16).all() and (mean.mask.sum(dim=1) == 4).all()):
            assert float(parts[0] / (parts[0] + parts[1])) == pytest.approx(0.25, rel=1e-5)
            whole += 1
    assert whole > 0


def test_episode_start_weight_scale_multiplies_only_the_start_windows_weight():
    # episode_start_weight_scale=k: the episode-start windows weigh k times what episode_start_weight gives them (with
    # longer windows of their own too); the other windows, and which windows are drawn, do not change.
    rng = np.random.default_rng(11)
    for weight, lengths in (("one", {}), ("mean", {}), ("mean", dict(episode_start_length=16))):
        kwargs = dict(sequence_length=4, alpha=1.0, episode_start_fraction=0.25, episode_start_weight=weight, **lengths)
        scales = dict(setting="episode_start_weight_scale", values=(1.0, 0.4))
        buffers = weighed_pair(400, 1, 399, 60, rng.random(400) * 10, 12, **scales, **kwargs)
        for _ in range(5):
            samples = same_draws(buffers, rng, 16, 0.8)
            plain, scaled = samples[1.0], samples[0.4]
            starts = [sample.episode_starts if lengths else sample for sample in (plain, scaled)]
            n_first = starts[0].weights.shape[0] if lengths else 4
            np.testing.assert_array_equal(plain.indices, scaled.indices)  # the same windows
            np.testing.assert_allclose(
                starts[1].weights.numpy()[:n_first], 0.4 * starts[0].weights.numpy()[:n_first], rtol=1e-6
            )
            rest = slice(None) if lengths else slice(4, None)
            np.testing.assert_array_equal(scaled.weights.numpy()[rest], plain.weights.numpy()[rest])


def test_episode_start_weight_scale_is_checked_reaches_the_buffer_and_a_loaded_one(tmp_path):
    space = (OBS_SPACE, spaces.Discrete(N_ACTIONS), "cpu", 1)
    for bad in (0, -1.0, float("nan"), float("inf"), True, "0.5"):
        with pytest.raises(ValueError, match="episode_start_weight_scale must be a number > 0"):
            PrioritizedSequenceReplayBuffer(100, *space, episode_start_fraction=0.5, episode_start_weight_scale=bad)
    with pytest.raises(ValueError, match=r"episode_start_weight_scale=0.5 scales .* episode_start_fraction is 0"):
        PrioritizedSequenceReplayBuffer(100, *space, episode_start_weight_scale=0.5)
    starts = dict(episode_start_fraction=0.5, episode_start_weight_scale=0.5)
    reaches_loaded_buffers(tmp_path, "episode_start_weight_scale", starts, sequence_length=8)


def reaches_loaded_buffers(tmp_path, setting, starts, trained=lambda model: None, **model_kwargs):
    """
    A prioritised model given ``replay_buffer_kwargs=starts`` has ``starts[setting]`` on its buffer, ``trained(model)``
    checks it after 300 steps; a model without the setting loads that buffer with 1, one with it loads the buffer
    saved without the attribute (an older file) with the setting; with uniform replay the setting is refused by name.
    """
    env = make_flicker_env("CartPole-v1", seed=0)
    kwargs = dict(FAST, policy_kwargs=SMALL, prioritized=True, seed=0, **model_kwargs)
    model = ADRQN("MlpLstmPolicy", env, replay_buffer_kwargs=starts, **kwargs)
    assert getattr(model.replay_buffer, setting) == starts[setting]
    model.learn(300)
    trained(model)
    model.save_replay_buffer(tmp := tmp_path / "buffer")
    # How start windows are weighed is the loading model's setting; a buffer saved before the setting loads with it.
    without = {key: value for key, value in starts.items() if key != setting}
    default = ADRQN("MlpLstmPolicy", env, replay_buffer_kwargs=without, **kwargs)
    default.load_replay_buffer(tmp)
    assert getattr(default.replay_buffer, setting) == 1.0
    del vars(model.replay_buffer)[setting]
    model.save_replay_buffer(tmp)
    again = ADRQN("MlpLstmPolicy", env, replay_buffer_kwargs=starts, **kwargs)
    again.load_replay_buffer(tmp)
    assert getattr(again.replay_buffer, setting) == starts[setting]
    with pytest.raises(ValueError, match=rf"{setting}'\] weighs .* needs prioritized=True"):
        ADRQN("MlpLstmPolicy", env, replay_buffer_kwargs=starts, **dict(kwargs, prioritized=False))
    return default


def test_episode_start_head_scale_weighs_only_the_first_steps_of_the_longer_start_windows():
    # episode_start_head_scale=k: each trained step of a longer episode-start window weighs its window's weight, times
    # k for its first sequence_length steps (the episode beginnings); the later steps, the other windows, the windows
    # drawn and their weights do not change. A batch of start windows only is weighed the same way.
    rng = np.random.default_rng(12)
    for fraction, weight in ((0.25, "one"), (0.25, "mean"), (1.0, "one")):
        kwargs = dict(
            sequence_length=4, alpha=1.0, episode_start_fraction=fraction, episode_start_length=16, episode_start_weight=weight
        )
        heads = dict(setting="episode_start_head_scale", values=(1.0, 0.25))
        buffers = weighed_pair(400, 1, 399, 60, rng.random(400) * 10, 13, **heads, **kwargs)
        for _ in range(5):
            samples = same_draws(buffers, rng, 16, 0.8)
            plain, scaled = samples[1.0], samples[0.25]
            np.testing.assert_array_equal(plain.indices, scaled.indices)  # the same windows
            np.testing.assert_array_equal(scaled.weights.numpy(), plain.weights.numpy())
            starts = [sample if fraction == 1.0 else sample.episode_starts for sample in (plain, scaled)]
            np.testing.assert_array_equal(starts[1].weights.numpy(), starts[0].weights.numpy())
            assert starts[0].step_weights is None and th.equal(
                starts[0].loss_weights(), starts[0].weights[:, None].expand(-1, 16)
            )
            expected = starts[0].weights.numpy()[:, None] * np.r_[np.full(4, 0.25), np.ones(12)]
            np.testing.assert_allclose(starts[1].loss_weights().numpy(), expected, rtol=1e-6)
            if fraction < 1.0:  # the 10-step (here 4-step) windows beside them: their window weight on every step
                assert scaled.step_weights is None
                np.testing.assert_array_equal(scaled.loss_weights().numpy(), np.repeat(plain.weights.numpy()[:, None], 4, 1))


def test_episode_start_head_scale_is_checked_reaches_the_buffer_and_a_loaded_one(tmp_path):
    space = (OBS_SPACE, spaces.Discrete(N_ACTIONS), "cpu", 1)
    longer = dict(sequence_length=4, episode_start_fraction=0.5, episode_start_length=12)
    for bad in (0, -1.0, float("nan"), float("inf"), True, "0.5"):
        with pytest.raises(ValueError, match="episode_start_head_scale must be a number > 0"):
            PrioritizedSequenceReplayBuffer(100, *space, **longer, episode_start_head_scale=bad)
    with pytest.raises(ValueError, match=r"episode_start_head_scale=0.5 weighs .* episode_start_fraction is 0"):
        PrioritizedSequenceReplayBuffer(100, *space, sequence_length=4, episode_start_head_scale=0.5)
    for same in (None, 4, 3):  # start windows no longer than the others: no later steps to keep
        with pytest.raises(ValueError, match=r"episode_start_head_scale=0.5 weighs .* give an episode_start_length > 4"):
            PrioritizedSequenceReplayBuffer(
                100, *space, **dict(longer, episode_start_length=same), episode_start_head_scale=0.5
            )
    assert PrioritizedSequenceReplayBuffer(100, *space, **longer).episode_start_head_scale == 1.0
    starts = dict(episode_start_fraction=0.5, episode_start_length=12, episode_start_head_scale=0.5)

    def trained(model):
        assert model.replay_buffer.sample(8, beta=1.0).episode_starts.step_weights.tolist() == [0.5] * 4 + [1.0] * 8

    default = reaches_loaded_buffers(tmp_path, "episode_start_head_scale", starts, trained, sequence_length=4)
    assert default.replay_buffer.sample(8, beta=1.0).episode_starts.step_weights is None
