"""The CLI's answer to user mistakes: one line ``sb3-adrqn: error: ...``, exit status 2, and nothing created or
damaged on disk."""

import json
import subprocess
import sys

import pytest

from sb3_adrqn.cli import main
from sb3_adrqn.experiments import train

# An update every 4 steps: a budget of a few hundred steps stops where asked (the default train_freq=256 rounds a
# learn() call up to whole phases of 256 steps, as SB3's DQN does).
TINY = {"learning_starts": 50, "buffer_size": 500, "train_freq": 4, "gradient_steps": 1}


def _error(capsys, argv):
    with pytest.raises(SystemExit) as exit_info:
        code = main(argv)
        raise SystemExit(code)
    err = capsys.readouterr().err
    assert exit_info.value.code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sb3-adrqn: error: "), err
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["train", "--env", "CartPol-v1"], "unknown env id 'CartPol-v1' (did you mean CartPole-v1"),
        (["train", "--flicker", "1.5"], "flicker must be in [0, 1], got 1.5"),
        (["train", "--flicker", "nan"], "flicker must be in [0, 1]"),
        (["train", "--hyperparams", '{"learnin_rate": 1e-3}'], "'learnin_rate' (did you mean learning_rate"),
        (["train", "--hyperparams", '{"seed": 5}'], "'seed' is set by --seed"),
        (["train", "--hyperparams", '{"sequence_length": "ten"}'], "'sequence_length' must be int, got 'ten'"),
        (["train", "--hyperparams", '{"sequence_length": 2.5}'], "'sequence_length' must be int, got 2.5"),
        (["train", "--hyperparams", '{"gamma": 1.5}'], "gamma must be a number in [0, 1], got 1.5"),
        (["train", "--hyperparams", '{"batch_size": 0}'], "batch_size must be an integer >= 1, got 0"),
        (["train", "--hyperparams", '{"policy_kwargs": {"lstm_size": 8}}'], "unknown policy_kwargs key 'lstm_size'"),
        (["train", "--hyperparams", '{"replay_buffer_class": "X"}'], "takes a Python class or function"),
        (["train", "--hyperparams", '{"buffer_size": 5}'], "cannot be built with these hyperparameters: The training window"),
        (["train", "--hyperparams", "{bad"], "--hyperparams: not valid JSON"),
        (["train", "--hyperparams", "[1]"], "--hyperparams: must be a JSON object"),
        (["train", "--n-envs", "0"], "n_envs must be an integer >= 1, got 0"),
        (["train", "--timesteps", "-5"], "timesteps must be an integer >= 1, got -5"),
        (["train", "--timesteps", "ten"], "argument --timesteps: invalid int value: 'ten'"),
        (["train", "--algo", "dqn"], "argument --algo: invalid choice: 'dqn'"),
        (["train", "--resume", "--overwrite"], "pass one of them"),
        (["train", "--resume"], "--resume: there is no run folder"),
        (["train", "--algo", "drqn", "--prev-reward"], "prev_reward needs an action-using variant"),
        (["evaluate", "does/not/exist.zip"], "model file does/not/exist.zip not found"),
        (["evaluate", "x.zip", "--episodes", "0"], "episodes must be an integer >= 1, got 0"),
        (["evaluate", "x.zip", "--epsilon", "2"], "epsilon must be in [0, 1], got 2"),
        (["generalize", "x.zip", "--probs", "a:b"], "observation probabilities must be start:stop:step"),
        (["generalize", "x.zip", "--probs", "0:2:0.5"], "[0, 1]"),
        (["generalize", "x.zip", "--probs", "0:1:0"], "the grid step must be > 0"),
        (["compare", "no/such/run"], "run folder no/such/run not found"),
        (["train", "--bogus"], "unrecognized arguments: --bogus"),
        (["train", "--num-threads", "0"], "argument --num-threads: must be a positive number of threads, or -1"),
        (["evaluate", "x.zip", "--num-threads", "two"], "argument --num-threads: must be a whole number, got 'two'"),
    ],
)
def test_mistakes_are_one_line_errors_and_create_nothing(tmp_path, monkeypatch, capsys, argv, message):
    monkeypatch.chdir(tmp_path)
    line = _error(capsys, argv)
    assert message in line
    assert list(tmp_path.iterdir()) == []  # no run folder, no runs/


def test_unreadable_model_file(tmp_path, capsys):
    (tmp_path / "bad.zip").write_text("not a zip")
    line = _error(capsys, ["evaluate", str(tmp_path / "bad.zip")])
    assert "cannot load" in line and "bad.zip" in line


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    train(timesteps=200, eval_episodes=1, output=out, progress_bar=False, hyperparams=TINY, checkpoint_freq=100)
    return out / "adrqn_CartPole-v1_flicker0.5_seed0"


def test_an_existing_run_is_never_damaged(trained_run, capsys):
    out = str(trained_run.parent)
    monitor = trained_run / "monitor" / "0.monitor.csv"
    before = {p: p.read_bytes() for p in trained_run.rglob("*") if p.is_file()}
    base = ["train", "--timesteps", "200", "--eval-episodes", "1", "--no-progress-bar", "--output", out]
    line = _error(capsys, [*base, "--hyperparams", json.dumps(TINY)])
    assert "already holds a run" in line and "--resume" in line and "--overwrite" in line
    # A misspelled key on an existing run name: refused before the Monitor log is opened.
    assert "unknown hyperparameter" in _error(capsys, [*base, "--hyperparams", '{"learnin_rate": 1}'])
    # --resume with what a checkpoint fixes: refused, naming the keys.
    line = _error(
        capsys,
        [
            *base,
            "--resume",
            "--hyperparams",
            '{"buffer_size": 800, "sequence_length": 4, "policy_kwargs": {"lstm_hidden_size": 3}}',
        ],
    )
    assert "--resume cannot change buffer_size, policy_kwargs.lstm_hidden_size, sequence_length" in line
    after = {p: p.read_bytes() for p in trained_run.rglob("*") if p.is_file()}
    assert after == before and len(monitor.read_text().splitlines()) > 2


def test_resume_applies_what_a_checkpoint_allows(trained_run, tmp_path):
    import shutil

    from sb3_adrqn import ADRQN

    run = tmp_path / trained_run.name
    shutil.copytree(trained_run, run)
    results = train(
        timesteps=300,
        eval_episodes=1,
        output=tmp_path,
        progress_bar=False,
        resume=True,
        hyperparams={**TINY, "learning_rate": 5e-4, "exploration_final_eps": 0.2},
    )  # same buffer: fine
    assert results["resumed_from"].endswith("model_200_steps.zip") and results["timesteps"] == 300
    model = ADRQN.load(run / "model.zip")
    assert model.learning_rate == 5e-4 and model.exploration_final_eps == 0.2


def test_overwrite_replaces_a_run(trained_run, tmp_path):
    import shutil

    run = tmp_path / trained_run.name
    shutil.copytree(trained_run, run)
    (run / "stale.txt").write_text("from the old run")
    train(timesteps=100, eval_episodes=1, output=tmp_path, progress_bar=False, hyperparams=TINY, overwrite=True)
    assert not (run / "stale.txt").exists() and not (run / "checkpoints").exists()
    assert json.loads((run / "results.json").read_text())["timesteps"] == 100


def test_compare_skips_incomplete_runs_with_a_warning(trained_run, tmp_path, capsys):
    half = tmp_path / "adrqn_CartPole-v1_flicker0.5_seed7"
    (half / "monitor").mkdir(parents=True)  # a run that failed before writing results.json
    with pytest.warns(UserWarning, match=f"skipping {half}: no complete results.json"):
        assert main(["compare", str(trained_run), str(half), "--output", str(tmp_path / "cmp")]) == 0
    captured = capsys.readouterr()
    assert "n=1" in captured.out and (tmp_path / "cmp" / "compare.png").exists()
    line = _error(capsys, ["compare", str(half)])
    assert "no complete run folder" in line


def test_evaluate_names_a_model_env_mismatch_and_reads_the_run_env(trained_run, capsys):
    model = str(trained_run / "model.zip")
    line = _error(capsys, ["evaluate", model, "--env", "Acrobot-v1", "--episodes", "1"])
    assert "was trained on observations" in line and "pass the --env the model was trained on" in line
    assert main(["evaluate", model, "--episodes", "1"]) == 0  # env and flicker from the run's results.json
    assert "on CartPole-v1 (flicker 0.5" in capsys.readouterr().out


def test_console_script_prints_no_traceback_unless_debug(tmp_path):
    entry = [sys.executable, "-m", "sb3_adrqn", "train", "--flicker", "1.5"]
    plain = subprocess.run(entry, capture_output=True, text=True, cwd=tmp_path)
    assert plain.returncode == 2 and plain.stderr.strip() == "sb3-adrqn: error: flicker must be in [0, 1], got 1.5"
    debug = subprocess.run(
        [sys.executable, "-m", "sb3_adrqn", "--debug", *entry[3:]], capture_output=True, text=True, cwd=tmp_path
    )
    assert debug.returncode != 0 and "Traceback" in debug.stderr and "UsageError" in debug.stderr
    # Warnings read as one line too.
    (tmp_path / "half").mkdir()
    compare = subprocess.run(
        [sys.executable, "-m", "sb3_adrqn", "compare", "half"], capture_output=True, text=True, cwd=tmp_path
    )
    assert compare.returncode == 2 and compare.stderr.splitlines()[0].startswith("sb3-adrqn: warning: skipping half")


def test_plots_read_on_their_own(trained_run, tmp_path, monkeypatch):
    """Titles name algorithm, env and flicker; every band has a legend entry; evaluations and training returns are on
    separate panels; no line starts before the runs' first point."""
    import matplotlib.figure

    figures = []
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", lambda self, *a, **k: figures.append(self))
    from sb3_adrqn import experiments
    from sb3_adrqn.experiments import reports

    experiments.compare([trained_run], output=tmp_path / "cmp")
    (figure,) = figures
    top, bottom = figure.axes
    assert "ADRQN on CartPole-v1, flicker 0.5" in top.get_title() and "greedy evaluations" in top.get_title()
    assert "training episodes (ε-greedy)" in bottom.get_title()
    assert [t.get_text() for t in bottom.get_legend().get_texts()] == ["ADRQN: 1 seed"]
    assert "train with --eval-freq" in top.texts[0].get_text()  # this run has no periodic evaluations
    first_episode_end = reports._training_curve(trained_run)[0][0]
    assert bottom.lines[0].get_xdata()[0] == first_episode_end
    figures.clear()
    experiments.generalize(trained_run / "model.zip", probs="0,1", episodes=2, output=tmp_path / "gen")
    (figure,) = figures
    (ax,) = figure.axes
    assert "ADRQN on CartPole-v1 (trained at flicker 0.5)" in ax.get_title()
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["mean test score (greedy)", "± std over 2 episodes"]
