"""A KeyboardInterrupt at any point of a step leaves model, replay buffer and collection state consistent."""

import itertools
import os
import signal

import gymnasium as gym
import numpy as np
import pytest
from callbacks import InterruptAt
from gymnasium import spaces
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_adrqn import DRQN
from sb3_adrqn.common import interrupts

N_ENVS = 2
_instances = itertools.count(1)


class CountingEnv(gym.Env):
    """Observations ``[episode, t]`` (episodes unique per instance), episodes of 3 to 7 steps; get/set_state."""

    observation_space = spaces.Box(-1e6, 1e6, (2,), np.float32)
    action_space = spaces.Discrete(2)

    def __init__(self) -> None:
        self.episode, self.t = next(_instances) * 10_000 - 1, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.episode, self.t = self.episode + 1, 0
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        return self._obs(), 1.0, self.t >= 3 + self.episode % 5, False, {}

    def _obs(self):
        return np.array([self.episode, self.t], dtype=np.float32)

    def get_state(self):
        return dict(episode=self.episode, t=self.t)

    def set_state(self, state):
        self.episode, self.t = state["episode"], state["t"]


def make_env():
    return DummyVecEnv([lambda: Monitor(CountingEnv()) for _ in range(N_ENVS)])


def make_model():
    # learning_rate=0: the weights stay as they are, so that the stored acting LSTM states can be checked below.
    return DRQN(
        "MlpLstmPolicy",
        make_env(),
        policy_kwargs=dict(lstm_hidden_size=8),
        learning_starts=10,
        buffer_size=4000,
        batch_size=4,
        train_freq=3,
        gradient_steps=1,
        sequence_length=4,
        target_update_interval=7,
        learning_rate=0.0,
        stored_state=True,
        seed=0,
        device="cpu",
    )


def assert_consistent(model):
    """Every counted step stored once, as o_t → o_{t+1}, with the LSTM state it acted with; the counters agree."""
    buf = model.replay_buffer
    assert not buf.full
    n = buf.pos
    assert n * N_ENVS == model.num_timesteps and model._n_calls == n
    obs, dones, timeouts = buf.observations, buf.dones[:n], buf.timeouts[:n]
    assert model._episode_num == int((dones * (1 - timeouts)).sum())  # the truncations are the envs' resets
    for e in range(N_ENVS):
        seen = set()
        for t in range(n):
            key = tuple(obs[t, e])
            assert key not in seen, f"env {e}: transition from {key} stored twice"
            seen.add(key)
            next_obs = buf.terminal_observations[buf.terminal_slot[t, e]] if dones[t, e] else obs[t + 1, e]
            np.testing.assert_array_equal(next_obs, obs[t, e] + [0, 1], err_msg=f"env {e}, step {t}")
            if t and dones[t - 1, e]:
                assert obs[t, e][1] == 0, f"env {e}: step {t} starts an episode in its middle"
            if t + 1 < n and not dones[t, e]:  # the LSTM state advanced once per stored observation
                state = (buf.hidden_states[t, e][:, None], buf.cell_states[t, e][:, None])
                _, (h, c) = model.policy.predict(obs[t, e][None], state, np.array([t == 0 or bool(dones[t - 1, e])]))
                np.testing.assert_allclose(h[:, 0], buf.hidden_states[t + 1, e], atol=1e-5)
                np.testing.assert_allclose(c[:, 0], buf.cell_states[t + 1, e], atol=1e-5)
    if model._last_obs is not None:  # the next step continues from the last stored one
        last = buf.pos - 1
        for e in range(N_ENVS):
            if not dones[last, e]:
                np.testing.assert_array_equal(model._last_obs[e], obs[buf.pos, e])


def raising_once(function, after=False, skip=3):
    """``function``, except that its (skip + 1)-th call raises KeyboardInterrupt (before or after doing its work)."""
    calls = itertools.count()

    def wrapped(*args, **kwargs):
        if next(calls) != skip:
            return function(*args, **kwargs)
        if after:
            function(*args, **kwargs)
        raise KeyboardInterrupt

    return wrapped


# Each call of one step of collect_rollouts (and of train), by the object and attribute patched.
POINTS = [
    ("model", "_sample_action", False),
    ("model", "predict", False),
    ("policy", "predict", True),
    ("env", "step", False),
    ("env", "step", True),
    ("env1", "step", False),
    ("env1", "step", True),
    ("callback", None, False),
    ("model", "_update_info_buffer", False),
    ("model", "_store_transition", False),
    ("buffer", "add", False),
    ("buffer", "add", True),
    ("buffer", "_write", False),
    ("model", "_update_current_progress_remaining", False),
    ("model", "_on_step", False),
    ("model", "_on_step", True),
    ("model", "train", False),
    ("optimizer", "step", False),
    ("optimizer", "step", True),
    ("model", "dump_logs", False),
]


def interrupt_once(model, where, name, after, tmp_path):
    targets = dict(
        model=model,
        policy=model.policy,
        env=model.env,
        env1=model.env.envs[1],
        buffer=model.replay_buffer,
        optimizer=model.policy.optimizer,
    )
    callback = None
    if where == "callback":
        callback = InterruptAt(4)
    else:
        target = targets[where]
        setattr(target, name, raising_once(getattr(target, name), after))
    try:
        with pytest.raises(KeyboardInterrupt):
            model.learn(60, reset_num_timesteps=False, callback=callback, log_interval=1)
    finally:
        if callback is None:
            delattr(targets[where], name)
    assert_consistent(model)


def test_keyboard_interrupt_at_any_point_of_a_step_leaves_everything_consistent(tmp_path):
    model = make_model()
    model.learn(30)
    for where, name, after in POINTS:
        interrupt_once(model, where, name, after, tmp_path)
        model.learn(9, reset_num_timesteps=False)  # and it goes on as usual
        assert_consistent(model)
    assert model._n_updates > 0
    # Interrupted, saved, loaded (fresh envs) and continued, at each point again.
    for where, name, after in POINTS:
        interrupt_once(model, where, name, after, tmp_path)
        model.save(tmp_path / "model.zip")
        model.save_replay_buffer(tmp_path / "buffer.pkl")
        model = DRQN.load(tmp_path / "model.zip", env=make_env(), device="cpu")
        model.load_replay_buffer(tmp_path / "buffer.pkl")
        model.learn(9, reset_num_timesteps=False)
        assert_consistent(model)


def test_sigint_is_deferred_only_inside_deferred_sections():
    received = []
    previous = signal.signal(signal.SIGINT, lambda *args: received.append(args))
    try:
        with interrupts.handling_sigint():
            installed = signal.getsignal(signal.SIGINT)
            with interrupts.deferred_sigint():
                os.kill(os.getpid(), signal.SIGINT)
                assert not received  # held back
                with interrupts.deferred_sigint():  # nested sections swap nothing
                    assert signal.getsignal(signal.SIGINT) is installed
            assert len(received) == 1  # raised once the outermost section ended
            os.kill(os.getpid(), signal.SIGINT)
            assert len(received) == 2  # outside a section: at once
        assert signal.getsignal(signal.SIGINT) is not installed
    finally:
        signal.signal(signal.SIGINT, previous)
