"""``benchmarks/greedy_flips.py``: how much CartPoleNoVel's greedy pushes move between update phases."""

import copy
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from benchmark_scripts import load_benchmark
from stable_baselines3.common.callbacks import BaseCallback

from sb3_adrqn import ADRQN
from sb3_adrqn.wrappers import PrevActionWrapper


@pytest.fixture(scope="module")
def script():
    return load_benchmark("greedy_flips")


class _StopAt(BaseCallback):
    def __init__(self, step: int) -> None:
        super().__init__()
        self.step = step

    def _on_step(self) -> bool:
        return self.num_timesteps < self.step


def _model(learning_starts: int = 100) -> ADRQN:
    env = PrevActionWrapper(gym.make("CartPoleNoVel-v1"))
    return ADRQN("MlpLstmPolicy", env, seed=0, learning_starts=learning_starts, train_freq=64, gradient_steps=8)


def test_the_greedy_copy_is_what_predict_acts_with_and_leaves_the_policy_as_it_was(script):
    model = _model()
    seen = {}

    class CopyAt(BaseCallback):
        def _on_step(self) -> bool:  # mid-phase: average moves are queued since the last update
            if self.num_timesteps == 290:
                policy = self.model.policy
                seen["keep"] = policy.average_keep.item()
                before = copy.deepcopy(policy.state_dict())
                net = script.greedy_copy(policy)
                seen["unchanged"] = all(th.equal(v, before[k]) for k, v in policy.state_dict().items())
                policy.sync_average()  # what predict(..., deterministic=True) does before it acts
                seen["equal"] = all(
                    th.equal(mine, theirs)
                    for mine, theirs in zip(net.parameters(), policy.q_net_average.parameters(), strict=True)
                )
            return self.num_timesteps < 290

    model.learn(1000, callback=CopyAt())
    assert seen == {"keep": seen["keep"], "unchanged": True, "equal": True} and seen["keep"] < 1.0


def test_teacher_forced_values_are_those_the_episodes_were_played_with(script):
    model = _model()
    model.learn(300)
    policy = model.policy
    net = script.greedy_copy(policy)
    played = script.play(policy, net, episodes=3, seed=11, value_rescaling=model.value_rescaling)
    assert len(played["lengths"]) == len(played["ends"]) == 3 and set(played["ends"]) <= {"angle", "position", "limit"}
    batch, lengths = script.history_batch(policy, played["observations"])
    assert lengths == played["lengths"]
    q = script.teacher_forced_q(net, batch, lengths, model.value_rescaling)
    assert q.shape == (sum(played["lengths"]), 2)
    np.testing.assert_allclose(q, np.concatenate(played["q_values"]), rtol=1e-5, atol=1e-5)
    # The same episodes through predict: the pushes played are the greedy network's.
    env = PrevActionWrapper(gym.make("CartPoleNoVel-v1"))
    obs, _ = env.reset(seed=11)
    state, start, pushes = None, np.ones((1,), dtype=bool), []
    for _ in range(played["lengths"][0]):
        action, state = model.predict({k: v[None] for k, v in obs.items()}, state, start, deterministic=True)
        start[:] = False
        pushes.append(int(action[0]))
        obs, *_ = env.step(int(action[0]))
    np.testing.assert_array_equal(pushes, played["q_values"][0].argmax(axis=1))


def test_phase_changes_count_flips_and_gap_changes_per_bin(script):
    # Three phases, four states: two near the centre, two near the edge; the edge states' pushes flip each phase.
    q = np.array(
        [
            [[2.0, 1.0], [3.0, 1.0], [1.0, 1.5], [1.0, 0.5]],
            [[2.5, 1.0], [3.0, 1.0], [1.0, 0.5], [1.0, 1.5]],
            [[2.0, 1.0], [3.0, 1.0], [1.0, 1.5], [1.0, 0.5]],
        ]
    )
    positions = np.array([0.1, -0.2, 2.0, -1.9])
    rows = script.phase_changes(q, positions)
    assert [r["states"] for r in rows] == [2, 0, 2]
    centre, middle, edge = rows
    assert centre["flips"] == 0.0 and edge["flips"] == 1.0 and middle["gap"] is None
    assert centre["gap"] == pytest.approx(np.median([1.0, 2.0, 1.5, 2.0, 1.0, 2.0])) and edge["gap"] == 0.5
    assert centre["change"] == pytest.approx(0.25) and edge["change"] == 1.0


def test_run_seed_keeps_every_phase_and_leaves_the_training_run_as_a_user_gets_it(script):
    record = script.run_seed(
        seed=0, budget=2000, start=1024, stop=1792, reference=1280, episodes=2, play_episodes=1, episode_seed=7
    )
    assert record["steps"] == [1024, 1280, 1536, 1792] and record["reference"] == 1280
    assert len(record["own_lengths"]) == 4 and all(len(lengths) == 1 for lengths in record["own_lengths"])
    assert {name: len(record[name]) for name in script.NETS} == {"greedy": 3, "online": 3}
    share, changes = script.own_play_summary(record)
    assert 0.0 <= share <= 1.0 and changes >= 0
    assert "| greedy |" in script.table([record]) and "| online |" in script.table([record])
    # The networks kept do not disturb training: the same seed, learnt as a user does and stopped at the same step,
    # ends with the same weights as the run that kept them.
    model = ADRQN("MlpLstmPolicy", script.ENV_ID, seed=0, device="cpu")
    model.learn(2000, callback=_StopAt(1792))
    kept = ADRQN("MlpLstmPolicy", script.ENV_ID, seed=0, device="cpu")
    nets = {}

    class Keep(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps % 256 == 0:
                nets[self.num_timesteps] = script.greedy_copy(self.model.policy)
            return self.num_timesteps < 1792

    kept.learn(2000, callback=Keep())
    for mine, theirs in zip(kept.policy.parameters(), model.policy.parameters(), strict=True):
        assert th.equal(mine, theirs)


def test_other_settings_are_kept_every_256_steps_and_a_schedule_that_does_not_fit_is_refused(script):
    fast = {"train_freq": 64, "gradient_steps": 4, "target_update_interval": 64}
    record = script.run_seed(
        seed=0,
        budget=2000,
        start=1024,
        stop=1536,
        reference=1280,
        episodes=1,
        play_episodes=1,
        episode_seed=7,
        hyperparams=fast,
    )
    assert record["steps"] == [1024, 1280, 1536]  # every 256 steps, not every 64-step phase
    with pytest.raises(ValueError, match="does not divide 256"):
        script.run_seed(
            seed=0,
            budget=600,
            start=256,
            stop=512,
            reference=256,
            episodes=1,
            play_episodes=1,
            episode_seed=7,
            hyperparams={"train_freq": 100},
        )


@pytest.mark.parametrize(
    "argv",
    [
        ["--start", "0"],
        ["--stop", "60000"],
        ["--start", "20000", "--stop", "20100"],
        ["--reference", "20001"],
        ["--reference", "40960"],
        ["--episodes", "0"],
        ["--hyperparams", "[1, 2]"],
        ["--hyperparams", "{not json"],
    ],
)
def test_bad_arguments_are_refused(script, monkeypatch, tmp_path, argv):
    monkeypatch.setattr("sys.argv", ["greedy_flips.py", "--output", str(tmp_path), *argv])
    with pytest.raises(SystemExit):
        script.main()


FAST = '{"train_freq": 64, "gradient_steps": 32, "target_update_interval": 64, "batch_size": 128}'


@pytest.mark.parametrize(
    "name, extra", [("greedy-flips-2026-12-23", []), ("greedy-flips-phase64-b128-2026-12-23", ["--hyperparams", FAST])]
)
def test_the_committed_records_print_the_results_table(script, monkeypatch, capsys, name, extra):
    # docs/results.md's tables come from these records: main() skips the finished seeds and prints them from them.
    folder = Path(__file__).resolve().parent.parent / "benchmarks" / "results" / name
    monkeypatch.setattr("sys.argv", ["greedy_flips.py", "--output", str(folder), *extra])
    main_output = folder.stat().st_mtime_ns  # nothing there is rewritten
    script.main()
    out = capsys.readouterr().out
    assert "5 finished job(s) skipped, 0 to run" in out
    greedy = next(line for line in out.splitlines() if line.startswith("| greedy |"))
    online = next(line for line in out.splitlines() if line.startswith("| online |"))
    flips = [float(cell.split()[0]) for cell in greedy.split("|")[5].split(" / ")]
    online_flips = [float(cell.split()[0]) for cell in online.split("|")[5].split(" / ")]
    assert all(g < o for g, o in zip(flips, online_flips, strict=True))  # the weight average steadies the pushes
    assert len([line for line in out.splitlines() if line.startswith("| ") and line.split("|")[1].strip().isdigit()]) == 5
    assert folder.stat().st_mtime_ns == main_output
