import pickle

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from hypothesis import given, settings
from hypothesis import strategies as st

from sb3_adrqn.common.buffers import PrioritizedSequenceReplayBuffer, RecurrentSequenceReplayBuffer
from sb3_adrqn.common.type_aliases import SequenceBatch

OBS_SPACE = spaces.Box(-np.inf, np.inf, shape=(4,), dtype=np.float32)  # [env, episode, step, terminal flag]
N_ACTIONS = 3


def fill(buffer, n_envs, n_steps, rng, max_len=12, p_timeout=0.3, dict_obs=False):
    """Drive the buffer as SB3's collect_rollouts does, with observations that encode (env, episode, step)."""
    episode = np.zeros(n_envs, dtype=int)
    step = np.zeros(n_envs, dtype=int)
    length = rng.integers(1, max_len + 1, size=n_envs)

    def make(ep, st_, flag):
        return np.stack([np.arange(n_envs), ep, st_, flag], axis=1).astype(np.float32)

    obs = make(episode, step, np.zeros(n_envs))
    for _ in range(n_steps):
        done = step + 1 >= length
        timeout = done & (rng.random(n_envs) < p_timeout)
        next_obs = make(episode, step + 1, done.astype(float))  # terminal observations carry flag 1
        actions = (step % N_ACTIONS).astype(np.int64)
        rewards = (100 * episode + step).astype(np.float32)
        infos = [{"TimeLimit.truncated": bool(t)} for t in timeout]
        if dict_obs:
            buffer.add({"x": obs, "prev": actions}, {"x": next_obs, "prev": actions}, actions, rewards, done, infos)
        else:
            buffer.add(obs, next_obs, actions, rewards, done, infos)
        episode = np.where(done, episode + 1, episode)
        step = np.where(done, 0, step + 1)
        length = np.where(done, rng.integers(1, max_len + 1, size=n_envs), length)
        obs = make(episode, step, np.zeros(n_envs))  # auto-reset observation for the envs that finished
    return episode, step


def check_windows(samples, seq_len, heads):
    """Every window: one env, one episode, consecutive steps, the right next observation, zero padding; a window
    shorter than ``seq_len`` stops at an episode end or at the newest step of its env (``heads``: episode, step)."""
    obs = samples.observations.numpy()
    mask = samples.mask.numpy().astype(bool)
    for b in range(obs.shape[0]):
        n_valid = int(mask[b].sum())
        assert n_valid >= 1
        assert mask[b, :n_valid].all() and not mask[b, n_valid:].any()  # a prefix
        env, ep, start = obs[b, 0, :3]
        for k in range(n_valid):
            np.testing.assert_array_equal(obs[b, k], [env, ep, start + k, 0])  # one episode, one env, consecutive
            assert samples.rewards[b, k] == 100 * ep + start + k
            assert samples.actions[b, k] == (start + k) % N_ACTIONS
        nxt = obs[b, n_valid]
        np.testing.assert_array_equal(nxt[:3], [env, ep, start + n_valid])  # the next observation of the last step
        ended = nxt[3] == 1
        if n_valid < seq_len and not ended:
            # cut by the write head: the next observation is the written-ahead one of the running episode
            assert (ep, start + n_valid) == (heads[0][int(env)], heads[1][int(env)])
        if not ended:
            assert samples.dones[b, n_valid - 1] == 0
        assert not obs[b, n_valid + 1 :].any()  # padding is zeros
        assert not samples.dones[b, : n_valid - 1].any()
        assert not samples.rewards[b, n_valid:].any()


def check_burn_in(samples, burn_in, seq_len, heads, buffer):
    """Windows with burn-in: the trained part is a valid window (check_windows); before it come the real burn-in steps
    of the same episode and env, consecutive up to the step before the start, after front padding of zeros. There are
    min(burn_in, steps of the episode before the start) of them, fewer only where older steps were overwritten."""
    obs = samples.observations.numpy()
    burn = samples.burn_in_observations.numpy()
    assert burn.shape == (obs.shape[0], burn_in, 4)
    lengths = samples.burn_in_lengths.numpy()
    assert samples.burn_in_lengths.device.type == "cpu" and samples.burn_in_lengths.dtype == th.int64
    check_windows(samples, seq_len, heads)
    # What the buffer still holds, without the write head (its slot is the next observation of the newest step).
    if buffer.full:
        kept, kept_dones = np.delete(buffer.observations, buffer.pos, axis=0), np.delete(buffer.dones, buffer.pos, axis=0)
    else:
        kept, kept_dones = buffer.observations[: buffer.pos], buffer.dones[: buffer.pos]
    stored = {tuple(o) for o in kept.reshape(-1, 4)[:, :3].tolist()}
    done_of = dict(zip(map(tuple, kept.reshape(-1, 4)[:, :3].tolist()), kept_dones.reshape(-1).tolist(), strict=True))
    for b in range(obs.shape[0]):
        n = int(lengths[b])
        env, ep, start = obs[b, 0, :3]
        for j in range(1, n + 1):
            np.testing.assert_array_equal(burn[b, burn_in - j], [env, ep, start - j, 0])
            assert done_of[(env, ep, start - j)] == 0  # no episode ends inside the burn-in
        assert not burn[b, : burn_in - n].any()  # front padding is zeros
        if n < min(burn_in, start):
            assert (env, ep, start - n - 1) not in stored  # cut only where the older step is gone


@settings(max_examples=80, deadline=None)
@given(
    n_envs=st.integers(1, 4),
    per_env=st.integers(12, 40),
    steps=st.integers(1, 200),
    seq_len=st.integers(1, 10),
    burn_in=st.one_of(st.just(0), st.integers(1, 5)),
    seed=st.integers(0, 2**16),
)
def test_windows_never_mix_episodes_or_envs(n_envs, per_env, steps, seq_len, burn_in, seed):
    """Valid windows (check_windows) for any buffer; with burn-in, also front-padded inside their episode."""
    if burn_in + seq_len + 1 > per_env:
        return
    rng = np.random.default_rng(seed)
    np.random.seed(seed)
    buffer = RecurrentSequenceReplayBuffer(
        per_env * n_envs,
        OBS_SPACE,
        spaces.Discrete(N_ACTIONS),
        "cpu",
        n_envs,
        sequence_length=seq_len,
        burn_in=burn_in,
    )
    assert buffer.window_length == burn_in + seq_len
    heads = fill(buffer, n_envs, steps, rng)
    samples = buffer.sample(64)
    # The batch's parts: the trained steps and their next observation; the burn-in apart (check_burn_in).
    assert samples.observations.shape == (64, seq_len + 1, 4)
    assert samples.mask.shape == samples.actions.shape == samples.rewards.shape == samples.dones.shape == (64, seq_len)
    assert samples.start_states is None and samples.indices is None and th.equal(samples.weights, th.ones(64))
    if burn_in:
        check_burn_in(samples, burn_in, seq_len, heads, buffer)
    else:
        assert samples.burn_in_lengths is None and samples.burn_in_observations is None
        check_windows(samples, seq_len, heads)


def test_burn_in_trains_the_first_steps_of_every_episode():
    rng = np.random.default_rng(7)
    np.random.seed(7)
    buffer = RecurrentSequenceReplayBuffer(300, OBS_SPACE, spaces.Discrete(N_ACTIONS), "cpu", 1, sequence_length=3, burn_in=4)
    heads = fill(buffer, 1, 250, rng, max_len=10)
    samples = buffer.sample(3000)
    check_burn_in(samples, 4, 3, heads, buffer)
    first_trained = samples.observations.numpy()[:, 0, 2]
    lengths = samples.burn_in_lengths.numpy()
    assert set(first_trained.astype(int).tolist()) >= set(range(10))  # episode steps 0.. are all trained starts
    np.testing.assert_array_equal(lengths, np.minimum(first_trained, 4))  # nothing overwritten yet
    assert (samples.mask.numpy()[:, 0] == 1).all()  # every window has a trained step


def test_burn_in_stored_state_is_taken_at_the_first_real_step():
    rng = np.random.default_rng(8)
    buffer = RecurrentSequenceReplayBuffer(
        60, OBS_SPACE, spaces.Discrete(N_ACTIONS), "cpu", 1, sequence_length=2, burn_in=3, stored_state=True
    )
    original_add = buffer.add

    def add(obs, *args):  # the acting state of each step encodes that step's (episode, step)
        buffer.set_acting_states((obs[None, :, 1:2], obs[None, :, 2:3]))
        return original_add(obs, *args)

    buffer.add = add
    fill(buffer, 1, 45, rng, max_len=9)
    samples = buffer.sample(200)
    window = np.concatenate([samples.burn_in_observations.numpy(), samples.observations.numpy()], axis=1)
    first = 3 - samples.burn_in_lengths.numpy()
    rows = np.arange(len(first))
    np.testing.assert_array_equal(samples.start_states[0].numpy()[0, :, 0], window[rows, first, 1])
    np.testing.assert_array_equal(samples.start_states[1].numpy()[0, :, 0], window[rows, first, 2])


def test_select_takes_whole_windows_of_a_batch():
    # SequenceBatch.select(idx): the windows idx with every part of each (burn-in and its lengths, trained steps, stored
    # start state, weight, index), in the order given, repeats allowed; the episode-start part is left out.
    rng = np.random.default_rng(5)
    np.random.seed(5)
    buffer = PrioritizedSequenceReplayBuffer(
        120,
        OBS_SPACE,
        spaces.Discrete(N_ACTIONS),
        "cpu",
        2,
        sequence_length=3,
        burn_in=2,
        stored_state=True,
        episode_start_fraction=0.25,
        episode_start_length=6,
    )
    original_add = buffer.add

    def add(obs, *args):
        buffer.set_acting_states((obs[None, :, 1:2], obs[None, :, 2:3]))
        return original_add(obs, *args)

    buffer.add = add
    fill(buffer, 2, 50, rng, max_len=9)
    batch = buffer.sample(16, beta=0.5)
    assert batch.episode_starts is not None
    idx = th.tensor([7, 0, 7, 3])
    chosen = batch.select(idx)
    assert chosen.episode_starts is None
    for name in ("burn_in_observations", "burn_in_lengths", "observations", "actions", "rewards", "dones", "mask", "weights"):
        assert th.equal(getattr(chosen, name), getattr(batch, name)[idx]), name
    for mine, theirs in zip(chosen.start_states, batch.start_states, strict=True):
        assert th.equal(mine, theirs[:, idx])
    np.testing.assert_array_equal(chosen.indices, batch.indices[[7, 0, 7, 3]])
    whole = batch.select(th.arange(12))
    for name in SequenceBatch._fields:
        if name not in ("start_states", "indices", "episode_starts", "step_weights"):
            assert th.equal(getattr(whole, name), getattr(batch, name)), name
    # Dict observations: each key's windows.
    space = spaces.Dict({"x": OBS_SPACE, "prev": spaces.Discrete(N_ACTIONS)})
    dict_buffer = RecurrentSequenceReplayBuffer(120, space, spaces.Discrete(N_ACTIONS), "cpu", 2, sequence_length=3, burn_in=2)
    fill(dict_buffer, 2, 50, rng, max_len=9, dict_obs=True)
    dict_batch = dict_buffer.sample(8)
    picked = dict_batch.select(th.tensor([5, 1]))
    for key in ("x", "prev"):
        assert th.equal(picked.observations[key], dict_batch.observations[key][[5, 1]])
        assert th.equal(picked.burn_in_observations[key], dict_batch.burn_in_observations[key][[5, 1]])
    assert picked.indices is None and picked.start_states is None


def test_terminal_vs_timeout_and_terminal_observation():
    rng = np.random.default_rng(0)
    np.random.seed(0)
    buffer = RecurrentSequenceReplayBuffer(400, OBS_SPACE, spaces.Discrete(N_ACTIONS), "cpu", 2, sequence_length=5)
    heads = fill(buffer, 2, 1000, rng, max_len=6, p_timeout=0.5)
    samples = buffer.sample(2000)
    obs, mask = samples.observations.numpy(), samples.mask.numpy().astype(bool)
    n_valid = mask.sum(1)
    rows = np.arange(len(n_valid))
    ended = obs[rows, n_valid, 3] == 1
    last_done = samples.dones.numpy()[rows, n_valid - 1]
    # Terminal windows: done=1 and a terminal observation; timeouts: terminal observation but done=0 (bootstrap).
    assert ((last_done == 1) <= ended).all()
    assert (last_done[ended] == 1).any() and (last_done[ended] == 0).any()
    assert (n_valid < 5).any()
    check_windows(samples, 5, heads)


def test_episodes_shorter_than_window_are_padded():
    rng = np.random.default_rng(1)
    buffer = RecurrentSequenceReplayBuffer(100, OBS_SPACE, spaces.Discrete(N_ACTIONS), "cpu", 1, sequence_length=10)
    heads = fill(buffer, 1, 60, rng, max_len=4)
    samples = buffer.sample(50)
    assert (samples.mask.sum(1) <= 4).all()
    check_windows(samples, 10, heads)


def test_wrap_around_and_write_head():
    rng = np.random.default_rng(2)
    np.random.seed(2)
    buffer = RecurrentSequenceReplayBuffer(30, OBS_SPACE, spaces.Discrete(N_ACTIONS), "cpu", 1, sequence_length=8)
    episode, step = fill(buffer, 1, 30 * 20 + 7, rng, max_len=50, p_timeout=0.0)  # 20+ cycles, long episodes
    assert buffer.full
    samples = buffer.sample(3000)
    check_windows(samples, 8, (episode, step))
    obs = samples.observations.numpy()
    # No window starts at the write head, whose slot holds the next observation of the newest step.
    assert not (obs[:, 0, 1:3] == [episode[0], step[0]]).all(axis=1).any()
    # The oldest windows start right after the head: 29 distinct starts in a 30-slot buffer.
    assert len({tuple(o) for o in obs[:, 0, 1:3]}) == 29


def test_memory_is_one_observation_per_transition():
    image = spaces.Box(0, 255, shape=(1, 84, 84), dtype=np.uint8)
    buffer = RecurrentSequenceReplayBuffer(1000, image, spaces.Discrete(6), "cpu", 1)
    assert buffer.observations.nbytes == 1000 * 84 * 84
    assert not hasattr(buffer, "next_observations")


def test_dict_observations_and_save_load(tmp_path):
    rng = np.random.default_rng(3)
    space = spaces.Dict({"x": OBS_SPACE, "prev": spaces.Discrete(N_ACTIONS)})
    buffer = RecurrentSequenceReplayBuffer(200, space, spaces.Discrete(N_ACTIONS), "cpu", 2, sequence_length=6)
    fill(buffer, 2, 150, rng, dict_obs=True)
    np.random.seed(5)
    samples = buffer.sample(32)
    assert samples.observations["x"].shape == (32, 7, 4)
    assert samples.observations["prev"].shape == (32, 7)
    mask = samples.mask.numpy().astype(bool)
    np.testing.assert_array_equal(samples.observations["prev"].numpy()[:, :6][mask], samples.actions.numpy()[mask])
    path = tmp_path / "buffer.pkl"
    with open(path, "wb") as f:
        pickle.dump(buffer, f)
    with open(path, "rb") as f:
        loaded = pickle.load(f)
    np.random.seed(5)
    again = loaded.sample(32)
    for key in ("x", "prev"):
        assert th.equal(samples.observations[key], again.observations[key])


def test_truncate_last_trajectory():
    rng = np.random.default_rng(4)
    buffer = RecurrentSequenceReplayBuffer(200, OBS_SPACE, spaces.Discrete(N_ACTIONS), "cpu", 1, sequence_length=10)
    fill(buffer, 1, 25, rng, max_len=100)
    buffer.truncate_last_trajectory()
    # A new episode after the reset must not be joined to the cut one.
    new_obs = np.array([[0, 99, 0, 0]], dtype=np.float32)
    for k in range(10):
        nxt = np.array([[0, 99, k + 1, 0]], dtype=np.float32)
        buffer.add(new_obs, nxt, np.array([k % N_ACTIONS]), np.array([9900.0 + k]), np.array([False]), [{}])
        new_obs = nxt
    samples = buffer.sample(500)
    obs = samples.observations.numpy()
    mask = samples.mask.numpy().astype(bool)
    for b in range(len(obs)):
        eps = obs[b, : mask[b].sum() + 1, 1]
        assert len(set(eps.tolist())) == 1
    last_dones = samples.dones.numpy()
    assert not last_dones.any()  # the cut is a truncation, bootstrapped


def test_errors():
    box = spaces.Discrete(2)
    with pytest.raises(ValueError, match="sequence_length"):
        RecurrentSequenceReplayBuffer(100, OBS_SPACE, box, "cpu", 1, sequence_length=0)
    with pytest.raises(ValueError, match="longer than the buffer"):
        RecurrentSequenceReplayBuffer(40, OBS_SPACE, box, "cpu", 4, sequence_length=10)
    with pytest.raises(ValueError, match="Discrete"):
        RecurrentSequenceReplayBuffer(100, OBS_SPACE, spaces.Box(-1, 1, (2,)), "cpu", 1)
    for burn_in in (-1, 90):  # negative; too long for the buffer with the 10 trained steps and the next observation
        with pytest.raises(ValueError, match="burn_in"):
            RecurrentSequenceReplayBuffer(100, OBS_SPACE, box, "cpu", 1, sequence_length=10, burn_in=burn_in)
    RecurrentSequenceReplayBuffer(100, OBS_SPACE, box, "cpu", 1, sequence_length=10, burn_in=89)  # 100 slots: it fits
    buffer = RecurrentSequenceReplayBuffer(100, OBS_SPACE, box, "cpu", 1)
    with pytest.raises(ValueError, match="empty"):
        buffer.sample(4)
    obs = np.zeros((1, 4), dtype=np.float32)
    with pytest.raises(ValueError, match="reward"):
        buffer.add(obs, obs, np.array([0]), np.array([np.nan]), np.array([False]), [{}])
    with pytest.raises(ValueError, match="observation"):
        buffer.add(obs + np.inf, obs, np.array([0]), np.array([0.0]), np.array([False]), [{}])
    assert buffer.size() == 0  # rejected data is not stored


@pytest.mark.parametrize("prioritized", [False, True])
@pytest.mark.parametrize("n_envs,size,steps", [(1, 400, 300), (3, 600, 150), (2, 60, 500)])  # the last one wraps
def test_episode_start_fraction_draws_windows_from_episode_starts(n_envs, size, steps, prioritized):
    from sb3_adrqn.common.buffers import PrioritizedSequenceReplayBuffer

    rng = np.random.default_rng(5)
    np.random.seed(5)
    kwargs = dict(sequence_length=6, episode_start_fraction=0.5)
    buffer_class = PrioritizedSequenceReplayBuffer if prioritized else RecurrentSequenceReplayBuffer
    buffer = buffer_class(size, OBS_SPACE, spaces.Discrete(N_ACTIONS), "cpu", n_envs, **kwargs)
    episode, step = fill(buffer, n_envs, steps, rng, max_len=15)
    samples = buffer.sample(2000)
    check_windows(samples, 6, (episode, step))  # still whole windows of one episode
    first = samples.observations.numpy()[:, 0]
    assert (first[:1000, 2] == 0).all()  # the first half: every window begins an episode (its step 0)
    assert (first[1000:, 2] > 0).mean() > 0.5  # the rest uniform, mostly mid-episode
    # episode_start_indices lists exactly the stored first steps: the slots with step 0, but not the write head's
    # (the running episodes' next observations) nor, once wrapped, the oldest slot (its predecessor is overwritten).
    slots = np.arange(buffer.buffer_size)
    stored = slots != buffer.pos if buffer.full else slots < buffer.pos
    if buffer.full:
        stored &= slots != (buffer.pos + 1) % buffer.buffer_size
    expected = np.flatnonzero(stored[:, None] & (buffer.observations[:, :, 2] == 0))
    np.testing.assert_array_equal(buffer.episode_start_indices(), expected)
    # ... and every one of them is drawn: (env, episode) of the drawn starts against those of the stored ones.
    t, env = np.divmod(expected, n_envs)
    assert {tuple(o) for o in first[:1000, :2]} == {tuple(o) for o in buffer.observations[t, env, :2]}


@pytest.mark.parametrize("n_envs,size,steps", [(1, 400, 300), (3, 600, 150), (2, 60, 500)])  # the last one wraps
def test_auto_episode_start_fraction_is_the_share_of_steps_in_first_windows(n_envs, size, steps):
    # "auto": the share of stored steps within the first sequence_length steps of their episode (counted from the
    # oldest stored step for an episode whose beginning is overwritten), capped at one half; it sets the batch's
    # number of episode-start windows.
    from sb3_adrqn.common.buffers import AUTO_START_FRACTION_CAP

    rng = np.random.default_rng(7)
    space = spaces.Discrete(N_ACTIONS)
    buffer = RecurrentSequenceReplayBuffer(
        size, OBS_SPACE, space, "cpu", n_envs, sequence_length=3, episode_start_fraction="auto"
    )
    assert buffer.current_start_fraction() == 0.0  # nothing stored
    fill(buffer, n_envs, steps, rng, max_len=40)
    per_env = buffer.buffer_size
    order = [(buffer.pos + 1 + k) % per_env for k in range(per_env - 1)] if buffer.full else list(range(buffer.pos))
    inside = []
    for env in range(n_envs):
        first_step = buffer.observations[order[0], env, 2]  # the oldest stored step's place in its episode
        for k, t in enumerate(order):
            step = buffer.observations[t, env, 2]
            if step < first_step or (k > 0 and step == 0):
                first_step = 0  # a new episode began
            inside.append(step - first_step < 3)
    expected = min(np.mean(inside), AUTO_START_FRACTION_CAP)
    assert 0.0 < expected < AUTO_START_FRACTION_CAP  # episodes of up to 40 steps: some, not most, in a first window
    assert buffer.current_start_fraction() == pytest.approx(expected)
    np.random.seed(0)
    first = buffer.sample(200).observations.numpy()[:, 0]
    n_first = round(expected * 200)
    assert (first[:n_first, 2] == 0).all()  # that many windows begin an episode
    # Short episodes: the cap.
    short = RecurrentSequenceReplayBuffer(
        size, OBS_SPACE, space, "cpu", n_envs, sequence_length=3, episode_start_fraction="auto"
    )
    fill(short, n_envs, steps, rng, max_len=3)
    assert short.current_start_fraction() == AUTO_START_FRACTION_CAP
    with pytest.raises(ValueError, match="episode_start_fraction must be a number in \\[0, 1\\] or 'auto', got 'Auto'"):
        RecurrentSequenceReplayBuffer(200, OBS_SPACE, space, "cpu", 1, episode_start_fraction="Auto")


@pytest.mark.parametrize("n_envs,size,steps", [(1, 400, 300), (3, 600, 150), (2, 60, 500)])  # the last one wraps
@pytest.mark.parametrize("horizon", [1, 12, 90, 10_000])  # per env: 1, 4 or 6, 30 or 45, the whole buffer
def test_auto_start_horizon_takes_the_share_over_the_newest_steps_and_the_scale_multiplies_it(n_envs, size, steps, horizon):
    # auto_start_horizon: the "auto" share over the newest horizon // n_envs stored steps of each env (their place in
    # their episode read from the observations, counted from the oldest stored step for an episode whose beginning
    # is overwritten); beyond the stored steps, the whole buffer's share. auto_start_scale multiplies the share
    # before the cap.
    from sb3_adrqn.common.buffers import AUTO_START_FRACTION_CAP

    def make(**kwargs):
        buffer = RecurrentSequenceReplayBuffer(
            size,
            OBS_SPACE,
            spaces.Discrete(N_ACTIONS),
            "cpu",
            n_envs,
            sequence_length=3,
            episode_start_fraction="auto",
            **kwargs,
        )
        fill(buffer, n_envs, steps, np.random.default_rng(5), max_len=20)
        return buffer

    whole = make()
    per_env = whole.buffer_size
    order = [(whole.pos + 1 + k) % per_env for k in range(per_env - 1)] if whole.full else list(range(whole.pos))
    inside = np.zeros((len(order), n_envs), dtype=bool)  # [stored step from the oldest, env]: within a first window
    for env in range(n_envs):
        first_step = whole.observations[order[0], env, 2]
        for k, t in enumerate(order):
            step = whole.observations[t, env, 2]
            if step < first_step or (k > 0 and step == 0):
                first_step = 0
            inside[k, env] = step - first_step < 3
    share = float(np.mean(inside[-max(horizon // n_envs, 1) :]))
    assert whole.current_start_fraction() == pytest.approx(min(np.mean(inside), AUTO_START_FRACTION_CAP))
    for scale in (1.0, 0.5, 0.25, 4.0):
        buffer = make(auto_start_horizon=horizon, **({} if scale == 1.0 else dict(auto_start_scale=scale)))
        assert (buffer.auto_start_horizon, buffer.auto_start_scale) == (horizon, scale)
        assert buffer.current_start_fraction() == pytest.approx(min(scale * share, AUTO_START_FRACTION_CAP))
    if horizon == 90 and n_envs == 1:  # a horizon within the buffer: not the whole buffer's share
        assert share != pytest.approx(float(np.mean(inside)))


@pytest.mark.parametrize("prioritized", [False, True])
@pytest.mark.parametrize("n_envs,size,steps", [(1, 400, 300), (3, 600, 150), (2, 60, 500)])  # the last one wraps
def test_episode_start_draw_step_draws_episodes_in_proportion_to_their_stored_length(n_envs, size, steps, prioritized):
    # episode_start_draw="step": the start windows' episodes are drawn in proportion to their stored length (the
    # steps from their start up to the next start of the env, or the write head), the episode of a uniformly drawn
    # step; "episode" (the default) draws every stored episode start alike.
    from sb3_adrqn.common.buffers import PrioritizedSequenceReplayBuffer

    buffer_class = PrioritizedSequenceReplayBuffer if prioritized else RecurrentSequenceReplayBuffer
    extra = {"beta": 0.5} if prioritized else {}
    draws = {}
    for draw in ("episode", "step"):
        buffer = buffer_class(
            size, OBS_SPACE, spaces.Discrete(N_ACTIONS), "cpu", n_envs, sequence_length=3, episode_start_fraction=0.5,
            episode_start_draw=draw,
        )  # fmt: skip
        assert buffer.episode_start_draw == draw
        heads = fill(buffer, n_envs, steps, np.random.default_rng(3), max_len=25)
        firsts = buffer.episode_start_indices()
        t, env = np.divmod(firsts, n_envs)
        # Each start's stored length, from the observations: the stored steps of its (env, episode).
        stored = np.ones(buffer.buffer_size, dtype=bool)
        stored[buffer.pos] = False
        if not buffer.full:
            stored[buffer.pos :] = False
        ids = buffer.observations[:, :, :2]
        expected = np.array(
            [np.sum(stored & (ids[:, e, 1] == ids[k, e, 1]) & (ids[:, e, 0] == e)) for k, e in zip(t, env, strict=True)]
        )
        np.testing.assert_array_equal(buffer.episode_start_lengths(firsts), expected)
        np.random.seed(0)
        check_windows(buffer.sample(100, **extra), 3, heads)
        first = buffer.sample(10_000, **extra).observations.numpy()[:5_000, 0]
        assert (first[:, 2] == 0).all()  # every start window begins its episode
        keys = {(int(e), int(ids[k, e, 1])): i for i, (k, e) in enumerate(zip(t, env, strict=True))}
        counts = np.bincount([keys[(int(o[0]), int(o[1]))] for o in first], minlength=firsts.size)
        draws[draw] = counts / counts.sum()
        target = expected / expected.sum() if draw == "step" else np.full(firsts.size, 1 / firsts.size)
        np.testing.assert_allclose(draws[draw], target, atol=0.02)
    assert np.abs(draws["step"] - draws["episode"]).max() > 0.01  # the two draws differ where lengths do


def test_auto_start_options_need_auto_and_valid_values():
    space = spaces.Discrete(N_ACTIONS)

    def make(**kwargs):
        return RecurrentSequenceReplayBuffer(200, OBS_SPACE, space, "cpu", 1, **kwargs)

    for kwargs in (
        dict(auto_start_horizon=100),
        dict(auto_start_scale=0.5),
        dict(episode_start_fraction=0.25, auto_start_horizon=100),
    ):
        with pytest.raises(
            ValueError, match=r"shapes? the share that episode_start_fraction='auto' chooses, but episode_start_fraction is"
        ):
            make(**kwargs)
    for horizon in (0, -5, 2.5, True, "100"):
        with pytest.raises(ValueError, match="auto_start_horizon must be an integer >= 1"):
            make(episode_start_fraction="auto", auto_start_horizon=horizon)
    for scale in (0, -1.0, float("inf"), float("nan"), "half", None):
        with pytest.raises(ValueError, match="auto_start_scale must be a number > 0"):
            make(episode_start_fraction="auto", auto_start_scale=scale)
    with pytest.raises(ValueError, match=r"episode_start_draw must be one of \('episode', 'step'\), got 'steps'"):
        make(episode_start_fraction=0.5, episode_start_draw="steps")
    with pytest.raises(ValueError, match="episode_start_draw='step' says how .* but episode_start_fraction is 0"):
        make(episode_start_draw="step")
    buffer = make(episode_start_fraction="auto", auto_start_horizon=np.int64(50), auto_start_scale=2)
    assert (buffer.auto_start_horizon, buffer.auto_start_scale) == (50, 2.0)
    assert type(buffer.auto_start_horizon) is int and type(buffer.auto_start_scale) is float


@pytest.mark.parametrize("prioritized", [False, True])
@pytest.mark.parametrize("n_envs,size,steps,burn_in", [(1, 400, 300, 0), (3, 600, 150, 2), (2, 80, 500, 0)])  # wraps
def test_episode_start_length_gives_the_start_windows_a_batch_of_their_own(n_envs, size, steps, burn_in, prioritized):
    # episode_start_length: the episode-start windows (a quarter of the batch here) come as a batch of their own,
    # 16 trained steps from the episode's first step without burn-in; the others stay 4-step windows (with their
    # burn-in). Each part holds whole windows of one episode, cut at the episode end or the write head.
    from sb3_adrqn.common.buffers import PrioritizedSequenceReplayBuffer

    rng = np.random.default_rng(11)
    np.random.seed(11)
    kwargs = dict(sequence_length=4, burn_in=burn_in, episode_start_fraction=0.25, episode_start_length=16)
    buffer_class = PrioritizedSequenceReplayBuffer if prioritized else RecurrentSequenceReplayBuffer
    buffer = buffer_class(size, OBS_SPACE, spaces.Discrete(N_ACTIONS), "cpu", n_envs, **kwargs)
    assert buffer.start_window_length == 16
    heads = fill(buffer, n_envs, steps, rng, max_len=30)
    samples = buffer.sample(400, **({"beta": 0.5} if prioritized else {}))
    main, first = samples.parts()
    assert first is samples.episode_starts and first.episode_starts is None
    assert main.actions.shape == (300, 4) and first.actions.shape == (100, 16)
    assert first.burn_in_observations is None and first.burn_in_lengths is None
    check_windows(main, 4, heads)
    check_windows(first, 16, heads)
    assert (first.observations.numpy()[:, 0, 2] == 0).all()  # every one begins its episode
    assert (first.mask.sum(dim=1) > 4).any()  # and some reach beyond the other windows' length
    if burn_in:
        check_burn_in(main, burn_in, 4, heads, buffer)
    assert main.weights.shape == (300,) and first.weights.shape == (100,)
    if prioritized:  # each part's indices are its windows' first steps, for update_priorities
        for part in (main, first):
            t, env = np.divmod(part.indices, n_envs)
            np.testing.assert_array_equal(part.observations[:, 0].numpy(), buffer.observations[t, env])
        assert set(first.indices) <= set(buffer.episode_start_indices())
    # The share "auto" draws counts the steps within the episode-start windows' length, not sequence_length.
    auto = buffer_class(
        size, OBS_SPACE, spaces.Discrete(N_ACTIONS), "cpu", n_envs, **dict(kwargs, episode_start_fraction="auto")
    )
    fill(auto, n_envs, steps, np.random.default_rng(11), max_len=30)
    position = auto.observations[:, :, 2]
    stored = np.ones(auto.buffer_size, dtype=bool)
    stored[auto.pos] = False
    if auto.full:
        stored[(auto.pos + 1) % auto.buffer_size] = False  # the oldest, whose episode's beginning is overwritten
    else:
        stored[auto.pos :] = False
    expected = min(np.mean(position[stored] < 16), 0.5)
    assert auto.current_start_fraction() == pytest.approx(expected, abs=1.5 / stored.sum())


def test_episode_start_length_none_or_sequence_length_samples_as_before():
    # None (the default) and a length equal to sequence_length: one batch, drawn with the same random numbers.
    space = spaces.Discrete(N_ACTIONS)
    kwargs = dict(sequence_length=5, episode_start_fraction=0.5)
    buffers = [
        RecurrentSequenceReplayBuffer(200, OBS_SPACE, space, "cpu", 2, **kwargs),
        RecurrentSequenceReplayBuffer(200, OBS_SPACE, space, "cpu", 2, episode_start_length=5, **kwargs),
    ]
    batches = []
    for buffer in buffers:
        fill(buffer, 2, 150, np.random.default_rng(2))
        np.random.seed(9)
        batches.append(buffer.sample(32))
    assert batches[0].episode_starts is None and batches[1].episode_starts is None
    for a, b in zip(batches[0], batches[1], strict=True):
        if isinstance(a, th.Tensor):
            th.testing.assert_close(a, b)
    # A batch drawn wholly from episode starts is one batch of the episode-start length.
    whole = RecurrentSequenceReplayBuffer(
        200, OBS_SPACE, space, "cpu", 1, sequence_length=5, episode_start_fraction=1.0, episode_start_length=12
    )
    heads = fill(whole, 1, 150, np.random.default_rng(3), max_len=20)
    batch = whole.sample(16)
    assert batch.episode_starts is None and batch.actions.shape == (16, 12)
    check_windows(batch, 12, heads)


def test_episode_start_length_errors():
    space = spaces.Discrete(N_ACTIONS)
    for bad in (0, -3, 2.5, True, "32"):
        with pytest.raises(ValueError, match="episode_start_length must be an integer >= 1 or None"):
            RecurrentSequenceReplayBuffer(
                200, OBS_SPACE, space, "cpu", 1, episode_start_fraction=0.5, episode_start_length=bad
            )
    with pytest.raises(ValueError, match="episode_start_length=32 .* but episode_start_fraction is 0"):
        RecurrentSequenceReplayBuffer(200, OBS_SPACE, space, "cpu", 1, episode_start_length=32)
    with pytest.raises(
        ValueError, match=r"episode_start_length=100 .* need 101 slots, .* holds 50 per env; use buffer_size >= 202"
    ):
        RecurrentSequenceReplayBuffer(100, OBS_SPACE, space, "cpu", 2, episode_start_fraction=0.5, episode_start_length=100)


def test_episode_start_fraction_default_and_errors():
    rng = np.random.default_rng(0)
    space = spaces.Discrete(N_ACTIONS)
    plain = RecurrentSequenceReplayBuffer(200, OBS_SPACE, space, "cpu", 1, sequence_length=4)
    also = RecurrentSequenceReplayBuffer(200, OBS_SPACE, space, "cpu", 1, sequence_length=4, episode_start_fraction=0.0)
    for buffer in (plain, also):
        fill(buffer, 1, 150, np.random.default_rng(1))
    np.random.seed(3)
    a = plain.sample(32).observations
    np.random.seed(3)
    b = also.sample(32).observations
    th.testing.assert_close(a, b)  # 0 (the default) draws as before, with the same random numbers
    for bad in (-0.1, 1.5):
        with pytest.raises(ValueError, match="episode_start_fraction"):
            RecurrentSequenceReplayBuffer(200, OBS_SPACE, space, "cpu", 1, episode_start_fraction=bad)
    # One long running episode: no start but the first step; afterwards uniform windows fill the batch.
    long = RecurrentSequenceReplayBuffer(20, OBS_SPACE, space, "cpu", 1, sequence_length=4, episode_start_fraction=1.0)
    fill(long, 1, 50, rng, max_len=10_000)
    assert long.full and long.episode_start_indices().size == 0
    assert long.sample(8).observations.shape[0] == 8
