"""RL Zoo integration: every YAML entry trains a few hundred steps, enjoy replays it, optimize runs two trials."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

pytest.importorskip("rl_zoo3")

from sb3_adrqn.zoo import main  # noqa: E402

CONFIGS = Path(__file__).resolve().parent.parent / "rl_zoo_configs"
ENTRIES = [
    (algo, env_id)
    for algo in ("adrqn", "drqn", "ddrqn")
    for env_id in ("CartPoleNoVel-v1", "FlickerCartPole-v1", "MinAtar/Breakout-v1", "PongNoFrameskip-v4")
] + [("adrqn", "FlickerAcrobot-v1"), ("adrqn", "TMaze-v0")]


def test_yaml_conventions():
    for algo in ("adrqn", "drqn", "ddrqn"):
        config = yaml.safe_load((CONFIGS / f"{algo}.yml").read_text())
        assert {"atari", "CartPoleNoVel-v1", "FlickerCartPole-v1", "MinAtar/Breakout-v1"} <= set(config)
        atari = config["atari"]
        assert atari["policy"] == "CnnLstmPolicy" and "frame_stack" not in atari
        wrappers = [w if isinstance(w, str) else next(iter(w)) for w in atari["env_wrapper"]]
        assert "sb3_adrqn.wrappers.FlickerObservation" in wrappers
        assert ("sb3_adrqn.wrappers.PrevActionWrapper" in wrappers) == (algo != "drqn")
        assert atari["buffer_size"] == 400_000 and atari["target_update_interval"] == 10_000
        # The atari block is the paper's settings: each one paper_hyperparameters sets is in the block with the same
        # value (exploration as a fraction of the block's own 1e7 steps), or the block leaves it to a class default
        # that already equals it.
        import inspect

        from sb3_adrqn import ADRQN, paper_hyperparameters

        paper = paper_hyperparameters(int(atari["n_timesteps"]))
        paper.pop("policy_kwargs")
        defaults = {k: p.default for k, p in inspect.signature(ADRQN.__init__).parameters.items()}
        for key, value in paper.items():
            assert atari.get(key, defaults[key]) == value, f"{algo}.yml atari: {key}"


def _train(tmp_path, algo, env_id, *extra, learning_starts=100):
    args = [
        "train",
        "--algo",
        algo,
        "--env",
        env_id,
        "-conf",
        str(CONFIGS / f"{algo}.yml"),
        "-f",
        str(tmp_path),
        "--seed",
        "0",
        "--eval-freq",
        "-1",
        "--hyperparams",
        f"learning_starts:{learning_starts}",
        "buffer_size:2000",
        *extra,
    ]
    assert main(args) == 0


@pytest.mark.parametrize("algo,env_id", ENTRIES)
def test_train_then_enjoy(tmp_path, algo, env_id, capsys):
    # On Pong the paper's network updates after every step at about 0.5 s each on 2 cores: 10 updates show the plumbing
    pong = "Pong" in env_id
    argv = list(sys.argv)
    _train(tmp_path, algo, env_id, "-n", "200" if pong else "300", learning_starts=190 if pong else 100)
    assert sys.argv == argv  # rl_zoo3 reads sys.argv: main() sets it for the call and puts the process's back
    run = tmp_path / algo / f"{env_id.replace('/', '-')}_1"
    assert (run / f"{env_id.replace('/', '-')}.zip").exists() or list(run.glob("*.zip"))
    assert "LstmPolicy" in (run / env_id.replace("/", "-") / "config.yml").read_text()
    capsys.readouterr()
    assert (
        main(
            [
                "enjoy",
                "--algo",
                algo,
                "--env",
                env_id,
                "-f",
                str(tmp_path),
                "--no-render",
                "-n",
                "150",
                "--exp-id",
                "1",
                "--deterministic",
            ]
        )
        == 0
    )
    if "Pong" not in env_id and "Acrobot" not in env_id:  # 150 steps end several CartPole / Breakout episodes
        assert "Episode Reward" in capsys.readouterr().out


def test_zoo_features_a_dqn_user_relies_on(tmp_path):
    _train(
        tmp_path,
        "adrqn",
        "FlickerCartPole-v1",
        "-n",
        "400",
        "--eval-freq",
        "200",
        "--eval-episodes",
        "2",
        "--save-freq",
        "200",
        "--tensorboard-log",
        str(tmp_path / "tb"),
        "--save-replay-buffer",
    )
    run = tmp_path / "adrqn" / "FlickerCartPole-v1_1"
    assert (run / "evaluations.npz").exists() and (run / "best_model.zip").exists()
    assert list(run.glob("rl_model_*_steps.zip"))
    assert (run / "replay_buffer.pkl").exists()
    assert (run / "FlickerCartPole-v1" / "args.yml").exists()
    assert list((tmp_path / "tb").rglob("events.out.tfevents.*"))


def test_optimize_two_trials(tmp_path):
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    _train(
        tmp_path,
        "adrqn",
        "CartPoleNoVel-v1",
        "-n",
        "300",
        "--optimize",
        "--n-trials",
        "2",
        "--n-jobs",
        "1",
        "--sampler",
        "random",
        "--pruner",
        "none",
        "--n-evaluations",
        "1",
        "--eval-episodes",
        "2",
        "--storage",
        storage,
        "--study-name",
        "adrqn-test",
    )
    import optuna

    study = optuna.load_study(study_name="adrqn-test", storage=storage)
    assert len([t for t in study.trials if t.state.name == "COMPLETE"]) == 2
    assert {"learning_rate", "sequence_length", "lstm_hidden_size", "buffer_size"} <= set(study.trials[0].params)


def test_sampler_owns_the_replay_ratio():
    import optuna

    from sb3_adrqn.zoo import sample_adrqn_params

    params = dict(
        one_minus_gamma=0.01,
        learning_rate=1e-3,
        buffer_size=50_000,
        sequence_length=10,
        lstm_hidden_size=64,
        batch_size=32,
        train_freq=4,
        target_update_interval=500,
        exploration_fraction=0.2,
        exploration_final_eps=0.02,
    )
    sampled = sample_adrqn_params(optuna.trial.FixedTrial(params), 2, 1, {})
    assert sampled["train_freq"] == 4 and sampled["gradient_steps"] == 1


def test_usage_error():
    argv = list(sys.argv)
    assert main([]) == 2
    assert main(["fly"]) == 2
    assert sys.argv == argv  # the Zoo's parser is given its own argv: the process's is left as it was


def test_no_registry_override_warning(tmp_path):
    # rl_zoo3.import_envs registers CartPoleNoVel-v1 unconditionally, after `import sb3_adrqn` registered it: a fresh
    # process shows whether gymnasium warns "Overriding environment CartPoleNoVel-v1 already in registry".
    root = str(Path(__file__).resolve().parent.parent)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([root, os.environ.get("PYTHONPATH", "")]), "PYTHONWARNINGS": "default"}
    args = [
        "train",
        "--algo",
        "adrqn",
        "--env",
        "CartPoleNoVel-v1",
        "-conf",
        str(CONFIGS / "adrqn.yml"),
        "-f",
        str(tmp_path),
        "--seed",
        "0",
        "--eval-freq",
        "-1",
        "--num-threads",
        "1",
        "--hyperparams",
        "learning_starts:100",
        "buffer_size:2000",
        "-n",
        "200",
    ]
    run = subprocess.run(
        [sys.executable, "-m", "sb3_adrqn.zoo", *args], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300
    )
    assert run.returncode == 0, run.stderr
    assert "Overriding environment" not in run.stderr + run.stdout
    assert (tmp_path / "adrqn" / "CartPoleNoVel-v1_1").is_dir()
    import gymnasium as gym

    from sb3_adrqn.zoo import import_zoo_envs

    import_zoo_envs()
    spec = gym.spec("CartPoleNoVel-v1")  # the Zoo's registration, or ours when the Zoo's is missing: same env
    cartpole = gym.make(spec)
    assert np.all(cartpole.reset(seed=0)[0][[1, 3]] == 0)  # velocities masked
    assert cartpole.get_wrapper_attr("_max_episode_steps") == 500  # CartPole-v1's TimeLimit inside


def test_shipped_config_is_the_default_and_conf_overrides():
    from sb3_adrqn.zoo import config_dir, default_config_args

    assert (config_dir() / "adrqn.yml").read_text() == (CONFIGS / "adrqn.yml").read_text()
    assert default_config_args(["--algo", "drqn", "--env", "X"])[-2:] == ["-conf", str(config_dir() / "drqn.yml")]
    assert default_config_args(["--algo=ddrqn"])[-1].endswith("ddrqn.yml")
    assert default_config_args(["--algo", "adrqn", "-conf", "mine.yml"]) == ["--algo", "adrqn", "-conf", "mine.yml"]
    assert default_config_args(["--algo", "dqn"]) == ["--algo", "dqn"]  # the Zoo's own algorithms keep its configs


def test_train_without_conf_uses_the_shipped_config(tmp_path):
    args = [
        "train",
        "--algo",
        "adrqn",
        "--env",
        "CartPoleNoVel-v1",
        "-f",
        str(tmp_path),
        "--seed",
        "0",
        "--eval-freq",
        "-1",
        "-n",
        "200",
        "--hyperparams",
        "learning_starts:100",
        "buffer_size:2000",
    ]
    assert main(args) == 0
    config = (tmp_path / "adrqn" / "CartPoleNoVel-v1_1" / "CartPoleNoVel-v1" / "config.yml").read_text()
    shipped = yaml.safe_load((CONFIGS / "adrqn.yml").read_text())["CartPoleNoVel-v1"]
    assert "MlpLstmPolicy" in config and str(shipped["target_update_interval"]) in config


def test_tmaze_entry_trains_with_its_long_memory_settings(tmp_path):
    from sb3_adrqn import ADRQN

    _train(tmp_path, "adrqn", "TMaze-v0", "-n", "300")
    model = ADRQN.load(next((tmp_path / "adrqn" / "TMaze-v0_1").glob("TMaze-v0.zip")))
    assert model.sequence_length == 32 and model.munchausen
    assert model.replay_buffer_kwargs["episode_start_fraction"] == 0.5
    assert model.n_steps == 3 and model.stored_state  # the class defaults otherwise
