"""``benchmarks/velocity_probe.py``: what the greedy LSTM knows of CartPoleNoVel's hidden velocities."""

import json

import gymnasium as gym
import numpy as np
import pytest
from benchmark_scripts import load_benchmark

from sb3_adrqn import ADRQN
from sb3_adrqn.wrappers import PrevActionWrapper


@pytest.fixture(scope="module")
def script():
    return load_benchmark("velocity_probe")


def test_the_probe_scores_held_out_steps_per_stretch(script):
    rng = np.random.default_rng(0)
    n = 2_000
    features = rng.normal(size=(n, 5))
    features[:, 2] *= 1e-3  # a tiny feature (a position difference) must count as much as the others
    index = np.tile(np.arange(1, 501), n // 500)
    train = np.arange(n) < n // 2
    linear = features @ np.array([0.5, -1.0, 300.0, 0.0, 2.0]) + 0.1
    scores = script.probe_r2(features, linear, train, index)
    assert len(scores) == len(script.STRETCHES) and all(s > 0.999 for s in scores)
    noise = rng.normal(size=n)
    assert all(abs(s) < 0.1 for s in script.probe_r2(features, noise, train, index))
    early = index <= 50
    assert script.probe_r2(features[early], linear[early], train[early], index[early])[1:] == [None, None]


@pytest.mark.parametrize("algo", ["adrqn", "drqn"])
def test_greedy_step_is_predict(script, algo):
    """One pass of the greedy network gives ``predict``'s action and state, and the Q-values it picked by."""
    from sb3_adrqn import DRQN

    env = gym.make("CartPoleNoVel-v1")
    model = (ADRQN if algo == "adrqn" else DRQN)("MlpLstmPolicy", PrevActionWrapper(env) if algo == "adrqn" else env, seed=0)
    model.learn(600)  # a weight average that differs from the online network
    obs = model.get_env().reset()
    state, start = None, np.ones((1,), dtype=bool)
    for _ in range(20):
        q, action, next_state = script.greedy_step(model, obs, state, start)
        expected, expected_state = model.predict(obs, state=state, episode_start=start, deterministic=True)
        assert action == int(expected[0]) == int(np.argmax(q))
        np.testing.assert_array_equal(next_state[0], expected_state[0])
        np.testing.assert_array_equal(next_state[1], expected_state[1])
        obs, _, done, _ = model.get_env().step(np.array([action]))
        state, start = next_state, done


def test_play_records_each_step_against_the_true_state(script):
    env = PrevActionWrapper(gym.make("CartPoleNoVel-v1"))
    model = ADRQN("MlpLstmPolicy", env, seed=0)  # untrained: its poles fall within a few dozen steps
    played = script.play(model, episodes=8, seed=123)
    steps = sum(played["lengths"])
    assert len(played["lengths"]) == len(played["ends"]) == 8 and set(played["ends"]) <= set(script.ENDS)
    assert played["memory"].shape == (steps, 2 * model.policy.lstm_hidden_size)
    assert played["true"].shape == (steps, 4) and played["last_two"].shape == (steps, 5)
    # What the agent saw is the true state's position and angle; the velocities are what the probes have to infer.
    np.testing.assert_allclose(played["last_two"][:, :2], played["true"][:, [0, 2]], rtol=1e-6)
    starts = np.flatnonzero(played["index"] == 1)
    assert list(played["episode"][starts]) == list(range(8)) and np.all(played["last_two"][starts, 2:] == 0)
    # The position difference after a step is τ × the velocity before it (CartPole's Euler step).
    later = played["index"] > 1
    np.testing.assert_allclose(played["last_two"][later, 2], 0.02 * played["true"][np.flatnonzero(later) - 1, 1], atol=1e-6)
    assert np.all(np.abs(played["last_two"][later, 4]) == 1)
    # The Q-values recorded are those predict picked by: each push taken is their argmax.
    assert played["q_values"].shape == (steps, 2)
    pushes = played["last_two"][later, 4]  # the push before each later step, from the step before
    np.testing.assert_array_equal(pushes, 2.0 * played["q_values"][np.flatnonzero(later) - 1].argmax(axis=1) - 1.0)
    summary = script.summarise(played)
    assert len(summary["action_gap_by_position"]) == len(script.POSITION_BINS)
    assert summary["action_gap_by_position"][0] > 0  # an untrained model's carts stay near the centre
    json.dumps(summary)  # the seed's record holds it
    assert sum(summary["ends"].values()) == 8 and summary["at_limit"] == 0.0
    assert len(summary["cart_velocity_memory_r2"]) == len(script.STRETCHES)
    assert summary["cart_velocity_last_two_r2"][0] > 0.99  # two observations and the push give ẋ almost exactly


def test_run_seed_probes_at_the_asked_steps(script):
    record = script.run_seed(seed=0, budget=300, steps=[100, 300], episodes=2, episode_seed=7)
    assert sorted(record["probes"]) == ["100", "300"] and record["budget"] == 300
    assert all(p["mean_return"] > 0 for p in record["probes"].values())
    assert "| 0.1k |" in script.table([record], [100, 300]) and "| 0.3k |" in script.table([record], [100, 300])


@pytest.mark.parametrize("argv", [["--steps", "0"], ["--steps", "60000"], ["--episodes", "1"]])
def test_bad_arguments_are_refused(script, monkeypatch, tmp_path, argv):
    monkeypatch.setattr("sys.argv", ["velocity_probe.py", "--output", str(tmp_path), *argv])
    with pytest.raises(SystemExit):
        script.main()
