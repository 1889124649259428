"""The learning diagnostics of ``benchmarks/defaults_sweep.py``: how episodes end, policy churn, the report table."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from benchmark_scripts import load_benchmark

import sb3_adrqn  # noqa: F401  (registers the ids)


@pytest.fixture(scope="module")
def sweep():
    return load_benchmark("defaults_sweep", register=True)


@pytest.mark.parametrize("env_id", ["CartPole-v1", "CartPoleNoVel-v1", "FlickerCartPole-v1"])
def test_episode_end_tells_the_cart_off_the_track_from_a_fallen_pole(sweep, env_id):
    env = gym.make(env_id)
    env.reset(seed=0)
    core = env.unwrapped
    core.state = np.array([2.39, 1.0, 0.0, 0.0])  # drifting right, pole upright: the cart leaves the track
    _, _, terminated, truncated, _ = env.step(1)
    assert terminated and sweep.episode_end(env, truncated) == "position"
    env.reset(seed=0)
    core.state = np.array([0.0, 0.0, 0.2, 1.0])  # centred, pole past 12 degrees
    _, _, terminated, truncated, _ = env.step(1)
    assert terminated and sweep.episode_end(env, truncated) == "angle"
    assert sweep.episode_end(env, True) == "limit"


def test_run_one_records_the_diagnostics_and_the_table_shows_them(sweep):
    row = sweep.run_one("CartPoleNoVel-v1", 0, "base", {}, timesteps=1_500, eval_freq=500, episodes=2)
    assert len(row["curve"]) == len(row["episode_ends"]) == 3 and row["eval_freq"] == 500
    assert all(sum(ends.values()) == 2 for ends in row["episode_ends"])  # every evaluation episode is accounted for
    assert len(row["policy_changes"]) == 2  # one per evaluation after the first
    for change in row["policy_changes"]:
        assert 0.0 <= change["churn"] <= 1.0 and change["gap"] >= 0.0
    table = sweep.diagnosis_table([row])
    assert "| ends: pole fallen |" in table and "| | 0.5k | 1k | 1.5k |" in table and "| churn | — |" in table


def test_policy_change_is_zero_for_an_unchanged_model_and_counts_flipped_actions(sweep):
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_adrqn import ADRQN
    from sb3_adrqn.wrappers import PrevActionWrapper

    env = make_vec_env(lambda: PrevActionWrapper(gym.make("CartPoleNoVel-v1")), n_envs=1, seed=0)
    model = ADRQN("MlpLstmPolicy", env, seed=0, device="cpu")
    record: list = []
    sweep.greedy_returns(model, "CartPoleNoVel-v1", 0, 1, {}, None, record)
    before = sweep.probe_q_values(model, record)
    assert before.shape == (len(record), 2)
    assert sweep.policy_change(model, record, before)["churn"] == 0.0
    flipped = before[:, ::-1].copy()  # every greedy action the other one (where the two values differ)
    expected = float(np.mean(before[:, 0] != before[:, 1]))
    assert sweep.policy_change(model, record, flipped)["churn"] == pytest.approx(expected)


def test_first_at_max_counts_the_seeds_that_reach_500_by_30k_and_their_median(sweep):
    rows = [
        {"curve": [100, 500, 200], "eval_freq": 10_000},  # first at 20k
        {"curve": [100, 200, 300, 500], "eval_freq": 10_000},  # first at 40k: after 30k
        {"curve": [100, 200, 300], "eval_freq": 10_000},  # never
        {"curve": [500, 100]},  # a row written before eval_freq was recorded: the 5k default, first at 5k
    ]
    # Sorted 5k, 20k, 40k, never: the median of four is the lower middle one, 20k.
    assert sweep.first_at_max(rows) == "2/4, 20k"
    assert sweep.first_at_max(rows[2:3]) == "0/1, —"  # never reached: no median step
    assert sweep.first_at_max(rows[1:3]) == "0/2, 40k"


def test_today_config_spells_out_the_class_defaults_that_0_2_0_differs_in(sweep):
    import inspect

    from sb3_adrqn import ADRQN

    today = sweep.CONFIGS["today"]
    assert set(today) == set(sweep.DEFAULTS_0_2)
    defaults = inspect.signature(ADRQN.__init__).parameters
    assert all(today[name] == defaults[name].default for name in today)
    assert today["prioritized"] is True and today["n_steps"] == 3  # today's, not 0.2.0's
