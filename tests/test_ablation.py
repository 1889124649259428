"""``benchmarks/ablation.py``: every row of the table switches what it names, against the paper's options."""

from __future__ import annotations

import pytest
from benchmark_scripts import load_benchmark

from sb3_adrqn.experiments import default_hyperparams


@pytest.fixture(scope="module")
def ablation():
    return load_benchmark("ablation")  # it imports its sibling _report, as when run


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
