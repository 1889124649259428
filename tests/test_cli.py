import csv
import json
import subprocess
import sys

import numpy as np
import pytest
import torch as th

from sb3_adrqn import ADRQN
from sb3_adrqn.cli import main
from sb3_adrqn.experiments import latest_checkpoint, parse_grid, train

# An update every 4 steps: a budget of a few hundred steps stops where asked (the default train_freq=256 rounds a
# learn() call up to whole phases of 256 steps, as SB3's DQN does).
TINY = {"learning_starts": 100, "buffer_size": 1000, "train_freq": 4, "gradient_steps": 1}


def test_train_command_tiny_budget(tmp_path, capsys):
    threads = th.get_num_threads()
    try:
        code = main(
            [
                "train",
                "--timesteps",
                "300",
                "--eval-episodes",
                "2",
                "--output",
                str(tmp_path),
                "--no-progress-bar",
                "--num-threads",
                "1",
                "--hyperparams",
                json.dumps(TINY),
            ]
        )
    finally:
        th.set_num_threads(threads)
    assert code == 0
    out = capsys.readouterr().out
    assert "final evaluation over 2 episodes" in out and "±" in out
    run_dir = tmp_path / "adrqn_CartPole-v1_flicker0.5_seed0"
    results = json.loads((run_dir / "results.json").read_text())
    assert results["timesteps"] >= 300 and results["flicker"] == 0.5
    assert results["torch_threads"] == 1  # --num-threads reached torch
    model = ADRQN.load(run_dir / "model.zip")
    assert model.policy.action_input == "coupled"
    assert list((run_dir / "monitor").glob("*.monitor.csv"))
    assert list((run_dir / "tb").rglob("events.out.tfevents.*"))


def test_train_variants_and_arguments(tmp_path):
    for algo in ("drqn", "ddrqn"):
        results = train(
            algo=algo,
            env="Acrobot-v1",
            flicker=0.2,
            timesteps=200,
            seed=3,
            eval_episodes=1,
            output=tmp_path,
            progress_bar=False,
            hyperparams={"learning_starts": 50},
        )
        assert results["algo"] == algo and results["seed"] == 3
        assert (tmp_path / f"{algo}_Acrobot-v1_flicker0.2_seed3" / "model.zip").exists()


def _monitor_rows(run_dir):
    rows = []
    for path in sorted((run_dir / "monitor").glob("*.monitor.csv")):
        lines = path.read_text().splitlines()[2:]
        rows.append([(float(r), int(n)) for r, n, _ in (line.split(",") for line in lines)])  # time column differs
    return rows


def test_periodic_evaluation_checkpoints_and_resume(tmp_path):
    import shutil

    args = dict(timesteps=600, eval_episodes=2, progress_bar=False, hyperparams=TINY, eval_freq=200, checkpoint_freq=200)
    reference = train(output=tmp_path / "a", **args)
    run_dir = tmp_path / "a" / "adrqn_CartPole-v1_flicker0.5_seed0"
    evaluations = np.load(run_dir / "evaluations.npz")
    assert list(evaluations["timesteps"]) == [200, 400, 600]
    checkpoint, buffer = latest_checkpoint(run_dir)
    assert checkpoint.name == "model_600_steps.zip" and buffer is not None
    # A crash after the checkpoint at step 400: its run folder still has the logs written up to step 600. The folder
    # is copied without its timestamps (the checkpoint's mtime becomes the copy time).
    crashed = tmp_path / "b" / run_dir.name
    shutil.copytree(run_dir, crashed, copy_function=shutil.copy)
    for name in ("model_600_steps.zip", "model_replay_buffer_600_steps.pkl"):
        (crashed / "checkpoints" / name).unlink()
    resumed = train(output=tmp_path / "b", resume=True, **args)
    assert resumed["resumed_from"].endswith("model_400_steps.zip")
    assert resumed["timesteps"] == 600 == reference["timesteps"]
    # The resumed run is the uninterrupted one: same weights, same evaluations, same training episodes (no Monitor
    # row lost or written twice), same test score.
    reference_model, resumed_model = ADRQN.load(run_dir / "model.zip"), ADRQN.load(crashed / "model.zip")
    for p, q in zip(reference_model.policy.parameters(), resumed_model.policy.parameters(), strict=True):
        np.testing.assert_allclose(p.detach().numpy(), q.detach().numpy(), rtol=0, atol=1e-6)
    again = np.load(crashed / "evaluations.npz")
    np.testing.assert_array_equal(again["timesteps"], evaluations["timesteps"])
    np.testing.assert_allclose(again["results"], evaluations["results"])
    assert _monitor_rows(crashed) == _monitor_rows(run_dir)
    assert resumed["mean_reward"] == reference["mean_reward"]


def test_evaluate_is_deterministic_at_epsilon_zero(tmp_path, capsys):
    train(timesteps=300, eval_episodes=1, output=tmp_path, progress_bar=False, hyperparams=TINY)
    model = str(tmp_path / "adrqn_CartPole-v1_flicker0.5_seed0" / "model.zip")
    outputs = []
    for name in ("a", "b"):
        assert (
            main(
                [
                    "evaluate",
                    model,
                    "--episodes",
                    "3",
                    "--seed",
                    "5",
                    "--csv",
                    str(tmp_path / f"{name}.csv"),
                    "--json",
                    str(tmp_path / f"{name}.json"),
                ]
            )
            == 0
        )
        outputs.append(json.loads((tmp_path / f"{name}.json").read_text()))
    assert outputs[0]["episode_rewards"] == outputs[1]["episode_rewards"]
    rows = list(csv.DictReader(open(tmp_path / "a.csv")))
    assert len(rows) == 3 and float(rows[0]["reward"]) == outputs[0]["episode_rewards"][0]
    assert "± " in capsys.readouterr().out
    assert main(["evaluate", model, "--epsilon", "2"]) == 2
    assert "sb3-adrqn: error: epsilon must be in [0, 1]" in capsys.readouterr().err


def test_generalize_covers_the_grid(tmp_path, capsys):
    train(algo="drqn", timesteps=200, eval_episodes=1, output=tmp_path, progress_bar=False, hyperparams=TINY)
    model = str(tmp_path / "drqn_CartPole-v1_flicker0.5_seed0" / "model.zip")
    assert main(["generalize", model, "--probs", "0:1:0.25", "--episodes", "2", "--output", str(tmp_path / "gen")]) == 0
    rows = list(csv.DictReader(open(tmp_path / "gen" / "generalize.csv")))
    assert [float(r["observation_prob"]) for r in rows] == [0.0, 0.25, 0.5, 0.75, 1.0]
    assert (tmp_path / "gen" / "generalize.png").stat().st_size > 1000
    assert parse_grid("0:1:0.1") == pytest.approx([i / 10 for i in range(11)])
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        parse_grid("0:2:0.5")


def test_compare_runs(tmp_path, capsys):
    for algo in ("drqn", "adrqn"):
        for seed in (0, 1):
            train(
                algo=algo,
                timesteps=250,
                seed=seed,
                eval_episodes=1,
                output=tmp_path / "runs",
                progress_bar=False,
                hyperparams=TINY,
            )
    runs = [str(p) for p in sorted((tmp_path / "runs").iterdir())]
    assert main(["compare", *runs, "--output", str(tmp_path / "cmp")]) == 0
    table = (tmp_path / "cmp" / "compare.md").read_text().splitlines()
    assert table[0].startswith("| game | setting | DRQN") and "ADRQN" in table[0]
    assert "CartPole-v1 | flicker 0.5" in table[2] and "n=2" in table[2]
    assert (tmp_path / "cmp" / "compare.png").stat().st_size > 1000


def test_module_entry_point_help():
    out = subprocess.run([sys.executable, "-m", "sb3_adrqn", "train", "--help"], capture_output=True, text=True, check=True)
    assert "--flicker" in out.stdout and "--algo" in out.stdout and "--resume" in out.stdout


def test_prev_reward_option_trains_and_evaluates(tmp_path, capsys):
    code = main(
        [
            "train",
            "--timesteps",
            "300",
            "--eval-episodes",
            "1",
            "--output",
            str(tmp_path),
            "--no-progress-bar",
            "--prev-reward",
            "--hyperparams",
            json.dumps(TINY),
        ]
    )
    assert code == 0
    model_path = tmp_path / "adrqn_CartPole-v1_flicker0.5_seed0" / "model.zip"
    assert "prev_reward" in ADRQN.load(model_path).observation_space.spaces
    # evaluate builds the env the model was trained on (the previous reward included)
    assert main(["evaluate", str(model_path), "--episodes", "2"]) == 0
    with pytest.raises(ValueError, match="prev_reward needs an action-using variant"):
        train(algo="drqn", timesteps=10, output=tmp_path, prev_reward=True, progress_bar=False)


def test_resume_trims_monitor_rows_by_time_without_an_env_snapshot(tmp_path):
    """Envs whose state is not saved (Atari, MinAtar): rows are cut at the checkpoint's saved_at time."""
    import gymnasium as gym
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sb3_adrqn.experiments.runs import _monitor_episode_counts, _resume_monitor_logs

    (tmp_path / "0.monitor.csv").write_text('#{"t_start": 100.0, "env_id": "x"}\nr,l,t\n1,10,1.0\n2,20,2.0\n3,30,3.0\n')
    venv = DummyVecEnv([lambda: Monitor(gym.make("CartPole-v1"))])
    assert _monitor_episode_counts({"num_timesteps": 5, "unsupported": "ALE"}) is None
    _resume_monitor_logs(tmp_path, venv, None, saved_at=102.5)
    assert (tmp_path / "0.monitor.csv").read_text().splitlines()[2:] == ["1,10,1.0", "2,20,2.0"]
    assert venv.envs[0].get_wrapper_attr("t_start") == 100.0
    _resume_monitor_logs(tmp_path, venv, [1], saved_at=0.0)  # with a snapshot: its episode count
    assert (tmp_path / "0.monitor.csv").read_text().splitlines()[2:] == ["1,10,1.0"]
    with pytest.warns(UserWarning, match="another run"):  # fewer rows than the snapshot's episodes: kept, with a warning
        _resume_monitor_logs(tmp_path, venv, [4], saved_at=0.0)
    assert (tmp_path / "0.monitor.csv").read_text().splitlines()[2:] == ["1,10,1.0"]


def test_resume_writes_a_header_for_a_missing_monitor_log(tmp_path):
    import gymnasium as gym
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sb3_adrqn.experiments.runs import _resume_monitor_logs

    path = tmp_path / "0.monitor.csv"
    venv = DummyVecEnv([lambda: Monitor(gym.make("CartPole-v1"), str(path), override_existing=False)])
    assert path.read_text() == ""  # appending to a log that did not exist: no header yet
    _resume_monitor_logs(tmp_path, venv, [3], saved_at=0.0)
    venv.reset()
    for _ in range(60):
        venv.step([0])
    venv.close()
    from stable_baselines3.common.monitor import load_results

    assert len(load_results(str(tmp_path))) >= 1  # a readable log
