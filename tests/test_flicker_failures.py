"""``benchmarks/flicker_failures.py``: how greedy flickering-CartPole episodes end, and the pole-fall hazard."""

import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from benchmark_scripts import load_benchmark

from sb3_adrqn import ADRQN
from sb3_adrqn.wrappers import FlickerObservation, PrevActionWrapper

ROOT = Path(__file__).resolve().parents[1]


def _script():
    return load_benchmark("flicker_failures")  # it imports its sibling defaults_sweep, as when run


@pytest.fixture(scope="module")
def model():
    env = PrevActionWrapper(FlickerObservation(gym.make("CartPole-v1"), flicker_prob=0.5))
    return ADRQN("MlpLstmPolicy", env, seed=0)  # untrained: its poles fall within a few dozen steps


def test_episode_end_tells_the_pole_from_the_cart_and_the_limit():
    script = _script()
    env = gym.make("CartPole-v1")
    env.reset(seed=0)
    env.unwrapped.state = np.array([2.5, 0.0, 0.0, 0.0])
    assert script.episode_end(env, truncated=False) == "position"
    env.unwrapped.state = np.array([0.1, 0.0, 0.3, 0.0])
    assert script.episode_end(env, truncated=False) == "angle"
    assert script.episode_end(env, truncated=True) == "limit"


@pytest.mark.parametrize("flicker, bucket", [(0.0, 0), (1.0, 3)])
def test_every_counted_step_has_its_blank_count_and_every_late_fall_is_counted(model, flicker, bucket):
    script = _script()
    result = script.play(model, episodes=4, flicker=flicker, seed=0, window=3)
    returns = np.array(result["returns"])
    assert sum(result["ends"].values()) == 4
    # Steps with a full history of 3 observations: all of them blank-free (no flicker) or all blank (always).
    assert result["steps"].sum() == np.clip(returns - 2, 0, None).sum()
    assert result["steps"][bucket] == result["steps"].sum()
    # Each pole fall after the third step is one fall, in the same bucket.
    assert result["falls"].sum() == result["falls"][bucket] <= result["ends"]["angle"]
    assert result["falls"].sum() >= 1


def test_the_script_prints_the_ends_and_the_hazard_row(model, tmp_path):
    model.save(tmp_path / "model.zip")
    out = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "flicker_failures.py"), str(tmp_path / "model.zip")]
        + ["--episodes", "2", "--window", "4"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "over 2 episodes; ended: angle" in out
    header = next(line for line in out.splitlines() if line.startswith("| pole falls"))
    assert header.endswith("| ≤ 2 | 3 | 4 |")
    assert sum(line.startswith(f"| {tmp_path}") for line in out.splitlines()) == 1
