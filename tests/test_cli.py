import json
import subprocess
import sys

from sb3_adrqn import ADRQN
from sb3_adrqn.cli import main, train


def test_train_command_tiny_budget(tmp_path, capsys):
    code = main(
        ["train", "--timesteps", "300", "--eval-episodes", "2", "--output", str(tmp_path), "--no-progress-bar",
         "--hyperparams", json.dumps({"learning_starts": 100, "buffer_size": 1000})]
    )
    assert code == 0
    out = capsys.readouterr().out
    assert "final evaluation over 2 episodes" in out and "±" in out
    run_dir = tmp_path / "adrqn_CartPole-v1_flicker0.5_seed0"
    results = json.loads((run_dir / "results.json").read_text())
    assert results["timesteps"] >= 300 and results["flicker"] == 0.5
    model = ADRQN.load(run_dir / "model.zip")
    assert model.policy.action_input == "coupled"
    assert list((run_dir / "monitor").glob("*.monitor.csv"))
    assert list((run_dir / "tb").rglob("events.out.tfevents.*"))


def test_train_variants_and_arguments(tmp_path):
    for algo in ("drqn", "ddrqn"):
        results = train(algo=algo, env="Acrobot-v1", flicker=0.2, timesteps=200, seed=3, eval_episodes=1,
                        output=tmp_path, progress_bar=False, hyperparams={"learning_starts": 50})
        assert results["algo"] == algo and results["seed"] == 3
        assert (tmp_path / f"{algo}_Acrobot-v1_flicker0.2_seed3" / "model.zip").exists()


def test_module_entry_point_help():
    out = subprocess.run([sys.executable, "-m", "sb3_adrqn", "train", "--help"], capture_output=True, text=True, check=True)
    assert "--flicker" in out.stdout and "--algo" in out.stdout
