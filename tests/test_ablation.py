"""``benchmarks/ablation.py``: every row of the table switches what it names, against the paper's options."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

from sb3_adrqn.experiments import default_hyperparams

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def ablation():
    sys.path.insert(0, str(ROOT / "benchmarks"))  # the script imports its sibling _report, as when run
    try:
        spec = importlib.util.spec_from_file_location("ablation", ROOT / "benchmarks" / "ablation.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    return module


def effective(env_id, overrides):
    """The keywords a run gets: the ``sb3-adrqn train`` defaults with the overrides (policy_kwargs merged, as train())."""
    _, settings = default_hyperparams(env_id)
    merged = {**settings, **overrides}
    merged["policy_kwargs"] = {**settings.get("policy_kwargs", {}), **overrides.get("policy_kwargs", {})}
    return merged


@pytest.mark.parametrize("env_id", ["CartPole-v1", "MinAtar/Breakout-v1"])
def test_every_option_changes_the_run_it_names(ablation, env_id):
    paper_overrides, paper_reward = ablation.CONFIGS["paper"]
    paper = effective(env_id, paper_overrides)
    for key in ("stored_state", "prioritized", "value_rescaling", "double_q"):  # today's defaults switch some on
        assert paper[key] is False, key
    assert paper["n_steps"] == 1 and paper["burn_in"] == 0 and not paper_reward
    for name, (overrides, prev_reward) in ablation.CONFIGS.items():
        if name == "paper":
            continue
        run = effective(env_id, overrides)
        changed = {key for key in set(run) | set(paper) if run.get(key) != paper.get(key)}
        if prev_reward:
            changed.add("prev_reward")
        assert changed, f"{name} runs the paper's settings"  # a no-op row would measure nothing
        if name != "R2D2-style":
            assert len(changed) == 1, (name, changed)  # one option at a time
