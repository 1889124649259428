"""The study runner (sb3_adrqn.suite) and its long-memory task (TMaze-v0)."""

import json
import os
import shutil
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from benchmark_scripts import load_benchmark
from stable_baselines3.common.env_util import make_vec_env

import sb3_adrqn  # registers TMaze-v0
from sb3_adrqn import suite
from sb3_adrqn.common import env_state
from sb3_adrqn.envs import TMaze

# --------------------------------------------------------------------------------------------------------------------
# TMaze


def _play(env, policy, seed):
    """One episode; ``policy(obs, history)`` gives the action. Returns (observations, return, info at the end)."""
    obs, _ = env.reset(seed=seed)
    history, total = [obs], 0.0
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs, history))
        history.append(obs)
        total += reward
        if terminated or truncated:
            return history, total, info


def memory_policy(obs, history):
    """Walk forward, and at the junction take the arm that the first observation cued."""
    if obs[2] == 1.0:
        return TMaze.UP if history[0][0] == 1.0 else TMaze.DOWN
    return TMaze.FORWARD


def test_tmaze_is_registered_with_a_long_corridor():
    env = gym.make("TMaze-v0")
    assert env.unwrapped.corridor_length >= 20
    assert isinstance(env.observation_space, gym.spaces.Box) and isinstance(env.action_space, gym.spaces.Discrete)
    assert gym.make("TMaze-v0", corridor_length=25).unwrapped.corridor_length == 25


def test_tmaze_optimal_memory_policy_always_succeeds():
    env = gym.make("TMaze-v0")
    for seed in range(40):
        history, total, info = _play(env, memory_policy, seed)
        assert info["is_success"] is True
        assert len(history) == env.unwrapped.corridor_length + 2  # reset, the corridor, the arm
        assert total == pytest.approx(1.0 - env.unwrapped.corridor_length * env.unwrapped.step_penalty)


def test_tmaze_observations_after_the_first_do_not_depend_on_the_cue():
    env = TMaze(corridor_length=20)
    by_cue = {}
    for seed in range(20):
        history, _, _ = _play(env, memory_policy, seed)
        by_cue.setdefault(env.cue, history)
    assert set(by_cue) == {0, 1}
    up, down = by_cue[0], by_cue[1]
    assert not np.array_equal(up[0], down[0])  # the cue
    for a, b in zip(up[1:-1], down[1:-1], strict=True):  # corridor and junction: identical for both cues
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(up[-2], [0, 0, 1])  # the junction flag


@pytest.mark.parametrize("arm", [TMaze.UP, TMaze.DOWN])
def test_tmaze_memoryless_policies_score_chance(arm):
    """A policy of the current observation alone takes the same arm for both cues: success 1/2 in expectation."""
    env = TMaze(corridor_length=20)

    def memoryless(obs, history):
        return arm if obs[2] == 1.0 else TMaze.FORWARD

    n = 400
    successes = np.array([_play(env, memoryless, seed)[2]["is_success"] for seed in range(n)])
    assert abs(successes.mean() - 0.5) < 4 * np.sqrt(0.25 / n)


def test_tmaze_dawdling_times_out_as_a_failure():
    env = TMaze(corridor_length=5, max_steps=12)
    history, total, info = _play(env, lambda obs, history: TMaze.UP, seed=0)  # bumps into the corridor wall
    assert info["is_success"] is False and len(history) == 13
    assert total == pytest.approx(-12 * env.step_penalty)
    with pytest.raises(ValueError, match="too short"):
        TMaze(corridor_length=5, max_steps=5)


def test_tmaze_seeding_is_deterministic():
    def cues(seed):
        env = TMaze()
        env.reset(seed=seed)
        out = [env.cue]
        for _ in range(30):
            env.reset()
            out.append(env.cue)
        return out

    assert cues(3) == cues(3)
    assert cues(3) != cues(4)
    assert 5 < sum(cues(3)) < 26


def test_tmaze_state_round_trip_resumes_the_episode():
    venv = make_vec_env("TMaze-v0", n_envs=2, seed=0)
    venv.reset()
    for _ in range(7):
        venv.step(np.zeros(2, dtype=np.int64))
    saved = env_state.get_vec_env_state(venv)
    saved = json.loads(json.dumps(saved))  # plain JSON
    steps_a = [venv.step(np.array([a, a]))[:3] for a in [0] * 20 + [1]]
    env_state.set_vec_env_state(venv, saved)
    steps_b = [venv.step(np.array([a, a]))[:3] for a in [0] * 20 + [1]]
    for (oa, ra, da), (ob, rb, db) in zip(steps_a, steps_b, strict=True):
        np.testing.assert_array_equal(oa, ob)
        np.testing.assert_array_equal(ra, rb)
        np.testing.assert_array_equal(da, db)
    assert venv.render().ndim == 3


# --------------------------------------------------------------------------------------------------------------------
# The runner (local Ray, one session-scoped instance: it takes ~10 s to start)

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session")
def local_ray():
    ray = pytest.importorskip("ray")
    if not ray.is_initialized():
        ray.init(
            num_cpus=2,
            include_dashboard=False,
            runtime_env={"env_vars": {"PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}},
        )
    yield ray
    ray.shutdown()


TINY = dict(tasks=["FlickerCartPole-v1"], algos=["adrqn", "dqn"], seeds=[0], budget_scale=0.004, eval_episodes=2, log=None)


def test_runner_writes_skips_finished_and_redoes_half_written_runs(tmp_path, local_ray):
    out = tmp_path / "runs"
    first = suite.run_suite(out, command="pytest tiny", **TINY)
    assert sorted(first.ran) == ["FlickerCartPole-v1/adrqn/seed0", "FlickerCartPole-v1/dqn/seed0"] and not first.failed
    for algo in ("adrqn", "dqn"):
        folder = out / "FlickerCartPole-v1" / algo / "seed0"
        assert {p.name for p in folder.iterdir()} == {"curve.csv", "result.json", "done.json"}
        result = json.loads((folder / "result.json").read_text())
        # learn() collects whole rollouts, as in SB3: ADRQN's updates come every 256 steps, so 200 steps become 256.
        steps = {"adrqn": 256, "dqn": 200}[algo]
        assert result["budget"] == 200 and result["num_timesteps"] == steps
        assert [p["timesteps"] for p in result["curve"]] == list(range(20, steps + 1, 20))  # every 0.004 * 5000 steps
        assert len(result["final"]["returns"]) == 2 and result["steps_per_second"] > 0
        assert result["versions"]["stable_baselines3"] and result["machine"]["cpu_count"]
        assert result["machine"]["cpu_model"] and result["machine"]["cpu_capability"]  # which CPUs repeat the run
        done = json.loads((folder / "done.json").read_text())
        assert done["config"]["budget"] == 200 and done["result"]["final_score"] == result["final_score"]
        assert len((folder / "curve.csv").read_text().splitlines()) == len(result["curve"]) + 1
    mtimes = {p: p.stat().st_mtime_ns for p in out.glob("*/*/seed0/*")}

    again = suite.run_suite(out, **TINY)  # nothing trains again
    assert again.ran == [] and len(again.skipped) == 2
    assert {p: p.stat().st_mtime_ns for p in out.glob("*/*/seed0/*")} == mtimes

    dqn = out / "FlickerCartPole-v1" / "dqn" / "seed0"
    (dqn / "done.json").unlink()  # interrupted before its done.json: redone from scratch
    (dqn / "leftover.tmp").write_text("half-written")
    redo = suite.run_suite(out, **TINY)
    assert redo.ran == ["FlickerCartPole-v1/dqn/seed0"] and redo.skipped == ["FlickerCartPole-v1/adrqn/seed0"]
    assert (dqn / "done.json").exists() and not (dqn / "leftover.tmp").exists()
    adrqn = out / "FlickerCartPole-v1" / "adrqn" / "seed0" / "result.json"
    assert adrqn.stat().st_mtime_ns == mtimes[adrqn]

    # A run made with another library default (an older release's done.json, say) is not taken for this one.
    done_file = out / "FlickerCartPole-v1" / "adrqn" / "seed0" / "done.json"
    done = json.loads(done_file.read_text())
    assert done["config"]["settings"]["defaults"]["average_tau"] == 0.0005 and done["config"]["settings"]["kwargs"] == {}
    done["config"]["settings"]["defaults"]["average_tau"] = 0.0
    done_file.write_text(json.dumps(done))
    changed = suite.run_suite(out, **TINY)
    assert changed.ran == ["FlickerCartPole-v1/adrqn/seed0"] and changed.skipped == ["FlickerCartPole-v1/dqn/seed0"]
    assert json.loads(done_file.read_text())["config"]["settings"]["defaults"]["average_tau"] == 0.0005

    # The report of these runs (through the CLI): section with the command, tables, figures.
    docs = tmp_path / "docs"
    (docs).mkdir()
    (docs / "results.md").write_text("# Results\n\nkept\n\n<!-- suite -->\nold\n<!-- /suite -->\n\nafter\n")
    cli = _load_cli()
    cli.main(["--output", str(out), "--report-only", "--docs", str(docs), "--reps", "200"])
    text = (docs / "results.md").read_text()
    assert text.startswith("# Results\n\nkept\n") and text.endswith("after\n") and "\nold\n" not in text
    section = text[text.index("<!-- suite -->") : text.index("<!-- /suite -->")]
    assert "pytest tiny" in section and "--report-only" in section and f"{os.cpu_count()} CPU cores" in section
    assert f"({suite.cpu_model()}, " in section  # the CPU the runs were made on (seeds repeat on the same one)
    assert "| adrqn | 1 |" in section and "| dqn | 1 |" in section and "### FlickerCartPole-v1" in section
    assert "Missing runs: none." in section
    for name in ("suite_curves_FlickerCartPole-v1.png", "suite_iqm.png", "suite_profile.png"):
        assert (docs / "figures" / name).stat().st_size > 1000


def test_an_interrupted_suite_still_records_its_command(tmp_path, monkeypatch):
    # The invocation is written when it starts: a suite stopped part-way (killed, Ctrl-C) leaves its finished runs
    # with the command that made them; a completed one replaces its own entry, keeping the others.
    out = tmp_path / "runs"
    monkeypatch.setattr(suite, "run_jobs", lambda *args, **kwargs: suite.JobsReport([], [], [], []))
    suite.run_suite(out, command="first", **TINY)

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(suite, "run_jobs", interrupted)
    with pytest.raises(KeyboardInterrupt):
        suite.run_suite(out, command="stopped", **TINY)
    invocations = suite.read_manifest(out)
    assert [inv["command"] for inv in invocations] == ["first", "stopped"]
    assert invocations[0]["finished_at"] is not None and invocations[0]["ran"] == 0
    assert invocations[1]["finished_at"] is None and "ran" not in invocations[1]


def test_run_jobs_skips_jobs_whose_done_file_matches_and_reports_failures(tmp_path, local_ray):
    target, done = tmp_path / "out.json", tmp_path / "done.json"
    jobs = [
        suite.Job(suite.write_json_atomic, {"path": str(target), "data": [1, 2]}, done, {"v": 1}, "write"),
        suite.Job(suite.write_json_atomic, {"path": str(tmp_path / "bad.json"), "data": object()}, name="bad"),
    ]
    report = suite.run_jobs(jobs, raise_errors=False, log=None)
    assert report.ran == ["write"] and [name for name, _ in report.failed] == ["bad"]
    assert json.loads(target.read_text()) == [1, 2] and json.loads(done.read_text())["config"] == {"v": 1}
    stamp = target.stat().st_mtime_ns
    assert suite.run_jobs(jobs[:1], log=None).skipped == ["write"] and target.stat().st_mtime_ns == stamp
    jobs[0].config = {"v": 2}  # other settings: the done file does not count
    assert suite.run_jobs(jobs[:1], log=None).ran == ["write"]
    with pytest.raises(RuntimeError, match="bad"):
        suite.run_jobs(jobs[1:], log=None)


def _load_cli():
    return load_benchmark("pomdp_suite")


# --------------------------------------------------------------------------------------------------------------------
# Normalisation and aggregation


def test_normalise():
    assert suite.normalise(22.0, 22.0, 500.0) == 0.0 and suite.normalise(500.0, 22.0, 500.0) == 1.0
    assert suite.normalise(-60.0, -500.0, -60.0) == 1.0 and suite.normalise(0.75, 0.5, 1.0) == 0.5
    np.testing.assert_allclose(suite.normalise(np.array([0.0, 1.0]), 0.0, 2.0), [0.0, 0.5])


def _synthetic_runs(values):
    """Runs whose final scores normalise to ``values[algo][task][seed]`` (random 0, max 500)."""
    runs = []
    for algo, per_task in values.items():
        for task, scores in per_task.items():
            for seed, value in enumerate(scores):
                runs.append({"task": task, "algo": algo, "seed": seed, "final_score": 500.0 * value})
    return runs


def test_aggregate_gives_the_known_iqm_and_probability_of_improvement():
    a, b = "FlickerCartPole-v1", "CartPoleNoVel-v1"
    runs = _synthetic_runs(
        {
            "adrqn": {a: [0.1, 0.2, 0.3, 0.4], b: [0.5, 0.6, 0.7, 0.8], "TMaze-v0": [1.0]},
            "drqn": {a: [0.2] * 4, b: [0.2] * 4},
        }
    )
    randoms = {a: 0.0, b: 0.0, "TMaze-v0": 0.0}
    expected = {"tasks": [a, b, "TMaze-v0"], "algos": ["adrqn", "drqn"], "seeds": [0, 1, 2, 3, 4]}
    agg = suite.aggregate(runs, randoms, expected, reps=500)
    assert agg.algos == ["adrqn", "drqn"] and agg.tasks == [a, b]
    assert agg.excluded_tasks == ["TMaze-v0"]  # DRQN has no run there
    assert agg.scores["adrqn"].shape == (4, 2)
    # IQM of 0.1..0.8: the mean of the middle half, (0.3 + 0.4 + 0.5 + 0.6) / 4.
    assert agg.point["adrqn"][0] == pytest.approx(0.45) and agg.point["drqn"][0] == pytest.approx(0.2)
    assert agg.point["adrqn"][2] == pytest.approx(0.45)  # mean
    lo, hi = agg.interval["adrqn"][:, 0]
    assert lo <= 0.45 <= hi and hi - lo > 0
    # P(ADRQN > DRQN): task a: (0 + 4 * 0.5 + 4 + 4) / 16 = 0.625 (ties count half), task b: 1; mean 0.8125.
    assert agg.improvement["adrqn>drqn"]["point"] == pytest.approx(0.8125)
    assert agg.improvement["adrqn>drqn"]["tasks"] == [a, b]
    assert any("seeds [4]" in m for m in agg.missing) and any("TMaze-v0 / drqn" in m for m in agg.missing)
    assert agg.profiles["adrqn"].shape == agg.tau.shape


def test_aggregate_intervals_are_reproducible_and_each_algorithms_own():
    a, b = "FlickerCartPole-v1", "CartPoleNoVel-v1"
    scores = {
        "adrqn": {a: [0.1, 0.5, 0.3, 0.9, 0.2], b: [0.5, 0.6, 0.2, 0.8, 0.4]},
        "drqn": {a: [0.2, 0.4, 0.1, 0.6, 0.3], b: [0.3, 0.7, 0.2, 0.5, 0.1]},
    }
    randoms = {a: 0.0, b: 0.0}
    first = suite.aggregate(_synthetic_runs(scores), randoms, reps=300)
    np.random.seed(123)  # whatever the global generator held before: rliable draws from it
    again = suite.aggregate(_synthetic_runs(scores), randoms, reps=300)
    more = suite.aggregate(_synthetic_runs({**scores, "ddrqn": {a: [0.0, 0.1] * 2 + [0.3], b: [0.2] * 5}}), randoms, reps=300)
    for other in (again, more):  # the same runs give the same intervals, whoever else is in the report
        for algo in ("adrqn", "drqn"):
            np.testing.assert_array_equal(first.interval[algo], other.interval[algo])
        assert first.improvement["adrqn>drqn"]["interval"] == other.improvement["adrqn>drqn"]["interval"]
    assert first.improvement["adrqn>drqn"]["interval"][0] < first.improvement["adrqn>drqn"]["interval"][1]


def test_probability_of_improvement_covers_entries_of_one_task():
    # The T-maze entries run on TMaze-v0 only: aggregate() compares none of them (it needs every task), but their
    # probability of improvement is still defined on the task they share.
    runs = _synthetic_runs(
        {"adrqn_window32": {"TMaze-v0": [0.2, 0.4, 0.6]}, "adrqn_episodes": {"TMaze-v0": [0.4, 0.4, 0.4, 0.9]}}
    )
    randoms = {"TMaze-v0": 0.0}
    assert all(suite.ALGOS[a].tasks == ("TMaze-v0",) for a in ("adrqn_window32", "adrqn_episodes"))
    assert suite.aggregate(runs, randoms, reps=50, pairs=[("adrqn_episodes", "adrqn_window32")]) is None
    found = suite.probability_of_improvement(runs, randoms, [("adrqn_episodes", "adrqn_window32"), ("adrqn", "drqn")], 50)
    assert set(found) == {"adrqn_episodes>adrqn_window32"}  # a pair with no task in common is left out
    p = found["adrqn_episodes>adrqn_window32"]
    # Seeds 0-2 in common: 0.4 against 0.2 / 0.4 / 0.6 wins, ties (half) and loses: (1 + 0.5 + 0) / 3 = 0.5.
    assert p["point"] == pytest.approx(0.5) and p["tasks"] == ["TMaze-v0"] and p["runs"] == 3
    assert p["interval"][0] <= 0.5 <= p["interval"][1]


def test_early_score_is_the_mean_of_the_first_evaluations():
    # "early": the mean greedy evaluation in the first 60% of the budget (5k-30k of 50k), how soon a run learns.
    def run(algo, seed, scores):
        curve = [{"timesteps": 5000 * (i + 1), "score": v} for i, v in enumerate(scores)]
        return {"task": "CartPoleNoVel-v1", "algo": algo, "seed": seed, "budget": 50_000, "curve": curve, "final_score": 500.0}

    soon = [run("adrqn_phase64", s, [100, 300, 500, 500, 500, 500, 500, 500, 500, 500]) for s in range(3)]
    late = [run("adrqn", s, [100, 100, 100, 100, 100, 100, 500, 500, 500, 500]) for s in range(3)]
    assert suite.run_score(soon[0], "early") == pytest.approx(2400 / 6)  # 5k..30k; 35k and later left out
    assert suite.run_score(late[0], "early") == 100 and suite.run_score(late[0]) == 500.0
    randoms = {"CartPoleNoVel-v1": 0.0}
    pair = [("adrqn_phase64", "adrqn")]
    assert suite.probability_of_improvement(soon + late, randoms, pair, 50)["adrqn_phase64>adrqn"]["point"] == 0.5
    early = suite.probability_of_improvement(soon + late, randoms, pair, 50, score="early")
    assert early["adrqn_phase64>adrqn"]["point"] == 1.0  # the same finals; one learns sooner
    with pytest.raises(ValueError, match="score must be one of"):
        suite.probability_of_improvement(soon + late, randoms, pair, 50, score="auc")
    with pytest.raises(ValueError, match="no curve evaluation in the first 60%"):
        suite.run_score({**late[0], "curve": [{"timesteps": 40_000, "score": 1.0}]}, "early")


def test_late_score_is_the_mean_of_the_final_and_the_last_evaluations():
    # "late": the final evaluation and the curve evaluations in the last 20% of the budget (40k, 45k, 50k of 50k), one
    # value each: a run that dips at its very end is not scored by that moment alone.
    def run(algo, seed, scores, final):
        curve = [{"timesteps": 5000 * (i + 1), "score": v} for i, v in enumerate(scores)]
        return {
            "task": "FlickerCartPole-v1",
            "algo": algo,
            "seed": seed,
            "budget": 50_000,
            "curve": curve,
            "final_score": final,
        }

    dips = [run("adrqn_phase64", s, [100] * 7 + [500, 500, 500], 100.0) for s in range(3)]
    peaks = [run("adrqn", s, [100] * 9 + [500], 400.0) for s in range(3)]
    assert suite.run_score(dips[0], "late") == pytest.approx((100 + 3 * 500) / 4)  # 35k and earlier left out
    assert suite.run_score(peaks[0], "late") == pytest.approx((400 + 100 + 100 + 500) / 4)
    assert suite.run_score(run("adrqn", 0, [], 250.0), "late") == 250.0  # no curve: the final alone
    randoms = {"FlickerCartPole-v1": 0.0}
    pair = [("adrqn_phase64", "adrqn")]
    assert suite.probability_of_improvement(dips + peaks, randoms, pair, 50)["adrqn_phase64>adrqn"]["point"] == 0.0
    late = suite.probability_of_improvement(dips + peaks, randoms, pair, 50, score="late")
    assert late["adrqn_phase64>adrqn"]["point"] == 1.0


def test_aggregate_uses_the_seeds_common_to_the_compared_algorithms():
    a, b = "FlickerCartPole-v1", "CartPoleNoVel-v1"
    runs = _synthetic_runs({"adrqn": {a: [0.1, 0.2, 0.3], b: [0.4, 0.5]}, "dqn": {a: [0.0, 0.0], b: [0.0, 0.0, 0.0]}})
    agg = suite.aggregate(runs, {a: 0.0, b: 0.0}, reps=100)
    assert agg.scores["adrqn"].shape == (2, 2) and agg.seeds == {a: [0, 1], b: [0, 1]}


def test_random_scores_are_measured_once_and_cached(tmp_path, monkeypatch):
    cache = tmp_path / "random.json"
    score = suite.random_score("FlickerCartPole-v1", cache=cache, episodes=20)
    assert 10 < score < 40  # a random CartPole policy lasts about 22 steps
    monkeypatch.setattr(gym, "make", lambda *a, **k: (_ for _ in ()).throw(AssertionError("measured again")))
    assert suite.random_score("FlickerCartPole-v1", cache=cache, episodes=20) == score
    assert suite.random_score("TMaze-v0") == 0.5  # chance level, fixed


# --------------------------------------------------------------------------------------------------------------------
# Models


def test_every_algorithm_builds_with_library_defaults():
    from sb3_contrib import RecurrentPPO
    from stable_baselines3 import DQN

    from sb3_adrqn import ADRQN, DDRQN, DRQN

    expected = {"adrqn": ADRQN, "drqn": DRQN, "ddrqn": DDRQN, "rppo": RecurrentPPO, "dqn": DQN, "dqn_stack4": DQN}
    for algo, cls in expected.items():
        model, eval_env, settings = suite.build(algo, "TMaze-v0", seed=0)
        assert type(model) is cls and eval_env.num_envs == 1
        assert model.n_envs == (8 if algo == "rppo" else 1) and settings["hyperparameters"] == {}
        assert isinstance(model.observation_space, gym.spaces.Dict) == (algo in ("adrqn", "ddrqn"))
        if algo in ("adrqn", "drqn", "ddrqn"):
            assert model.policy.layer_norm == (algo == "ddrqn")  # DDRQN's default for vector observations
    model, _, _ = suite.build("dqn_stack4", "TMaze-v0", seed=0)
    assert model.observation_space.shape == (12,)
    model, _, _ = suite.build("adrqn", "TMaze-v0", seed=0)
    assert model.buffer_size == ADRQN.__init__.__defaults__[1]  # nothing passed but the env and the seed


def test_every_sb3_adrqn_entry_builds_with_its_settings():
    # An entry whose kwargs a class refuses, or that lands on another attribute, would fail mid-suite (a Ray task's
    # error after the others ran) or measure something else: build each once, on the first task it runs on.
    vector_tasks = [t for t in suite.TASKS if not t.startswith("MinAtar")]
    for name, algo in suite.ALGOS.items():
        if algo.model_class is None:
            continue
        task = next(t for t in vector_tasks if algo.runs_on(t))
        model, _, _ = suite.build(name, task, seed=0)
        assert type(model).__name__ == algo.model_class, name
        for key in ("sequence_length", "gradient_steps", "batch_size", "n_steps", "prioritized", "stored_state"):
            if key in algo.kwargs:
                assert getattr(model, key) == algo.kwargs[key], (name, key)
        buffer_kwargs = algo.kwargs.get("replay_buffer_kwargs", {})
        fraction = buffer_kwargs.get("episode_start_fraction")
        if fraction is not None:
            assert model.replay_buffer.episode_start_fraction == fraction, name
        if "episode_start_weight" in buffer_kwargs:
            assert model.replay_buffer.episode_start_weight == buffer_kwargs["episode_start_weight"], name


def test_learning_rate_strings_are_zoo_schedules():
    # An entry's "lin_<x>" learning rate stays a string in its config and becomes the Zoo's linear schedule in the model.
    assert suite.ALGOS["adrqn_phase64_b128_lin"].kwargs["learning_rate"] == "lin_1e-3"
    model, _, settings = suite.build("adrqn_phase64_b128_lin", "CartPoleNoVel-v1", seed=0)
    assert model.lr_schedule(1.0) == pytest.approx(1e-3) and model.lr_schedule(0.25) == pytest.approx(2.5e-4)
    assert "LinearSchedule" in settings["hyperparameters"]["learning_rate"]
    model.learn(1_024)  # its one update phase (learning starts at 1k) runs at the end: the rate has decayed to 0
    assert model.policy.optimizer.param_groups[0]["lr"] == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError, match="Unknown schedule"):
        suite.zoo_schedule("exp_1e-3")


def test_rppo_zoo_reads_the_zoo_entry():
    pytest.importorskip("rl_zoo3")
    from stable_baselines3.common.vec_env import VecNormalize

    hyperparams, n_envs, normalize = suite.zoo_hyperparams()
    assert n_envs == 8 and normalize == {"gamma": 0.98}
    assert hyperparams["n_steps"] == 32 and hyperparams["learning_rate"](1.0) == pytest.approx(1e-3)
    assert hyperparams["learning_rate"](0.5) == pytest.approx(5e-4)
    assert hyperparams["policy_kwargs"]["lstm_hidden_size"] == 64
    model, eval_env, _ = suite.build("rppo_zoo", "CartPoleNoVel-v1", seed=0)
    assert isinstance(model.get_env(), VecNormalize) and model.n_envs == 8 and model.gamma == 0.98
    assert isinstance(eval_env, VecNormalize) and not eval_env.training and not eval_env.norm_reward
    assert not suite.ALGOS["rppo_zoo"].runs_on("FlickerCartPole-v1")


def test_algo_settings_name_the_class_its_defaults_and_the_entry():
    settings = suite.algo_settings("adrqn_0.2")
    assert settings["class"] == "sb3_adrqn.adrqn.adrqn.ADRQN" and settings["defaults"]["gradient_steps"] == 128
    assert settings["kwargs"] == json.loads(json.dumps(suite.DEFAULTS_0_2)) and settings["prev_action"]
    assert suite.algo_settings("dqn_stack4")["frame_stack"] == 4
    assert suite.algo_settings("rppo")["class"].endswith("RecurrentPPO") and suite.algo_settings("rppo")["n_envs"] == 8
    assert suite.algo_settings("rppo_zoo")["zoo_entry"]["entry"] == list(suite.ZOO_ENTRY)
    assert suite.algo_settings("adrqn") != suite.algo_settings("adrqn_dq")
    # What the policy_kwargs resolve to is part of it: DDRQN's layer-norm default (set in ADRQN.__init__) included.
    assert suite.algo_settings("ddrqn")["vector_policy_defaults"]["layer_norm"] is True
    assert suite.algo_settings("adrqn")["vector_policy_defaults"]["layer_norm"] is False
    assert suite.algo_settings("ddrqn")["vector_policy_defaults"]["lstm_hidden_size"] == 64
    json.dumps(suite.run_config("TMaze-v0", "adrqn", 0))  # plain JSON, as done.json holds it


def test_entries_measured_before_prioritised_replay_keep_uniform_windows():
    # As with 3-step returns below: the entries measured before the default moved on keep what they measured.
    for name, algo in suite.ALGOS.items():
        if algo.model_class is None or name in suite.CURRENT_DEFAULTS:
            assert "prioritized" not in algo.kwargs
        elif name not in {a.name for a in suite.SINCE_PRIORITIZED}:
            assert algo.kwargs["prioritized"] in (False, True), name
    assert suite.ALGOS["adrqn_uniform"].kwargs == {"prioritized": False}
    assert suite.ALGOS["adrqn_munchausen"].kwargs == {"munchausen": True, "prioritized": False}
    assert "uniform windows" in suite.ALGOS["adrqn_munchausen"].description
    assert suite.ALGOS["adrqn_n1"].kwargs == {"n_steps": 1, "prioritized": False}
    assert suite.ALGOS["adrqn_window32_per"].kwargs["prioritized"] is True  # chose it itself: as it was
    assert "adrqn_per" not in suite.ALGOS  # today's defaults: its records are those of adrqn
    assert suite.algo_settings("adrqn")["defaults"]["prioritized"] is True
    assert suite.algo_settings("adrqn_uniform")["kwargs"] == {"prioritized": False}


def test_entries_measured_before_three_step_returns_keep_one_step_targets():
    # A class default that moves on must not change what an entry's committed records measured.
    for name, algo in suite.ALGOS.items():
        if algo.model_class is None:
            assert "n_steps" not in algo.kwargs
        elif name in suite.CURRENT_DEFAULTS or name in {a.name for a in suite.SINCE_THREE_STEP + suite.SINCE_PRIORITIZED}:
            # today's class default, unless the entry is about the returns' length (adrqn_n5: n_steps=5, by name)
            assert "n_steps" not in algo.kwargs or name == f"adrqn_n{algo.kwargs['n_steps']}", name
        else:
            assert algo.kwargs["n_steps"] in (1, 3), name
    assert suite.ALGOS["adrqn_zero_state"].kwargs == {"stored_state": False, "n_steps": 1, "prioritized": False}
    assert suite.ALGOS["adrqn_n1"].kwargs["n_steps"] == 1 and "n_steps=1" in suite.ALGOS["adrqn_n1"].description
    assert "one-step targets" in suite.ALGOS["adrqn_dq"].description
    assert suite.DEFAULTS_0_2["n_steps"] == 1
    # Entries defined since then measure on top of today's defaults (adrqn_munchausen once got one-step targets).
    assert suite.ALGOS["adrqn_munchausen"].kwargs["munchausen"] and "n_steps" not in suite.ALGOS["adrqn_munchausen"].kwargs
    assert "one-step" not in suite.ALGOS["adrqn_munchausen"].description
    # The settings a run records (and a rerun compares) name both, so the runs made before are redone, not reused.
    assert suite.algo_settings("adrqn")["defaults"]["n_steps"] == 3
    assert suite.algo_settings("adrqn_n1")["kwargs"] == {"n_steps": 1, "prioritized": False}
    assert suite.algo_settings("adrqn_n5")["kwargs"] == {"n_steps": 5}  # on today's (prioritised) defaults


def test_every_algorithm_has_a_colour_of_its_own():
    colours = [suite.algo_color(algo) for algo in suite.ALGOS]
    assert len(suite.ALGOS) > 20  # more than tab10 and tab20 have: they once shared their last colours
    assert len(set(colours)) == len(colours)
    assert suite.algo_color("adrqn") == suite.algo_color("adrqn")  # the same in every figure
    # Colours that look alike (tab20c's first blue is nearly tab20's) come with different line styles in the curves.
    for i, a in enumerate(suite.ALGOS):
        for b in list(suite.ALGOS)[i + 1 :]:
            close = max(abs(x - y) for x, y in zip(suite.algo_color(a), suite.algo_color(b), strict=True)) < 0.09
            assert not close or suite.algo_linestyle(a) != suite.algo_linestyle(b), (a, b)


def test_the_profile_draws_each_algorithm_in_its_line_style(tmp_path, monkeypatch):
    # adrqn's and dqn's colours come close: the performance profile and its legend tell them apart by line style.
    folder = ROOT / "benchmarks" / "results" / "suite-n3-2026-12-20"
    runs = [r for r in suite.load_runs(folder) if r["task"] == "FlickerAcrobot-v1" and r["algo"] in ("adrqn", "dqn")]
    randoms = {"FlickerAcrobot-v1": suite.random_score("FlickerAcrobot-v1", cache=folder / "random_scores.json")}
    agg = suite.aggregate(runs, randoms, None, reps=20)
    _, _, plot_utils = suite.import_rliable()
    real, seen = plot_utils.plot_performance_profiles, {}

    def spy(*args, **kwargs):
        seen.update(kwargs)
        return real(*args, **kwargs)

    monkeypatch.setattr(plot_utils, "plot_performance_profiles", spy)
    paths = suite.plot_aggregates(agg, tmp_path)
    assert seen["linestyles"] == {"adrqn": suite.algo_linestyle("adrqn"), "dqn": suite.algo_linestyle("dqn")}
    assert seen["linestyles"]["adrqn"] != seen["linestyles"]["dqn"] and all(p.exists() for p in paths)


def test_versions_name_the_code_that_ran():
    from sb3_adrqn.suite import versions

    found = versions()
    assert found["sb3_adrqn"] == sb3_adrqn.__version__  # not an editable install's stale metadata
    assert {"python", "numpy", "torch", "gymnasium", "stable_baselines3"} <= set(found)


def test_effective_hyperparameters_include_the_defaults():
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_adrqn import ADRQN
    from sb3_adrqn.suite import effective_hyperparameters
    from sb3_adrqn.wrappers import PrevActionWrapper

    env = make_vec_env("CartPoleNoVel-v1", n_envs=1, wrapper_class=PrevActionWrapper)
    found = effective_hyperparameters(ADRQN("MlpLstmPolicy", env, batch_size=16))
    json.dumps(found)  # the result file can hold it
    algorithm, policy = found["algorithm"], found["policy"]
    assert algorithm["batch_size"] == 16 and algorithm["target_update_interval"] == 256  # given, and a class default
    assert algorithm["sequence_length"] == 10 and algorithm["learning_rate"] == 1e-3
    assert (policy["lstm_hidden_size"], policy["action_embedding_dim"]) == (64, 16)  # resolved from None


def test_suite_seeds_script_on_the_committed_records(capsys, monkeypatch):
    # benchmarks/suite_seeds.py: the seed-by-seed rows of docs/results.md, read from the records, and clear errors.
    module = load_benchmark("suite_seeds")
    folder = ROOT / "benchmarks" / "results" / "suite-n3-2026-12-20"
    argv = ["suite_seeds.py", "--output", str(folder), "--tasks", "CartPoleNoVel-v1", "TMaze-v0", "--algos", "adrqn"]
    monkeypatch.setattr("sys.argv", [*argv, "--seeds", "0", "1", "2", "3", "4"])
    module.main()
    header, _, novel, tmaze = capsys.readouterr().out.strip().splitlines()
    assert header.startswith("| seeds | final | first eval at max | by 30k | stable | mean greedy score at 10k / 20k")
    runs = sorted(
        (json.loads(p.read_text()) for p in (folder / "CartPoleNoVel-v1" / "adrqn").glob("seed[0-4]/result.json")),
        key=lambda r: r["seed"],
    )
    cells = [c.strip() for c in novel.split("|")[1:-1]]
    finals = np.array([r["final_score"] for r in runs])
    assert cells[0] == "`CartPoleNoVel-v1`, `adrqn`" and cells[1].startswith(f"{finals.mean():.1f} ± {finals.std():.1f}")
    firsts = [next((p["timesteps"] for p in r["curve"] if p["score"] >= 500), None) for r in runs]
    assert cells[2] == ", ".join("never" if f is None else f"{f // 1000}k" for f in firsts)
    assert cells[3] == f"{sum(f is not None and f <= 30_000 for f in firsts)}/5"
    shares = [np.mean([x >= 500 for x in r["final"]["returns"]]) for r in runs]
    assert cells[6] == ", ".join(f"{s:.2f}" for s in shares)
    assert tmaze.split("|")[7].strip() == "—"  # a success task: its final score is that share already
    for bad in (["--algos", "nope"], ["--tasks", "Pong"], ["--algos", "adrqn_phase64_b128", "--tasks", "TMaze-v0"]):
        monkeypatch.setattr("sys.argv", ["suite_seeds.py", "--output", str(folder), "--tasks", "CartPoleNoVel-v1", *bad])
        with pytest.raises(SystemExit):
            module.main()


def test_suite_seeds_script_leaves_a_records_folder_as_it_found_it(capsys, monkeypatch, tmp_path):
    # A folder without the suite's random_scores.json (a copy of some records, a read-only share): nothing is written.
    module = load_benchmark("suite_seeds")
    source = ROOT / "benchmarks" / "results" / "suite-n3-2026-12-20" / "CartPoleNoVel-v1" / "adrqn"
    shutil.copytree(source, tmp_path / "CartPoleNoVel-v1" / "adrqn")
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    argv = ["suite_seeds.py", "--output", str(tmp_path), "--tasks", "CartPoleNoVel-v1", "--algos", "adrqn"]
    monkeypatch.setattr("sys.argv", [*argv, "--seeds", "0", "1"])
    module.main()
    assert "`CartPoleNoVel-v1`, `adrqn`" in capsys.readouterr().out
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before


def test_suite_pairs_script_on_the_committed_records(capsys, monkeypatch):
    # benchmarks/suite_pairs.py: P(X > Y) for any pair on any tasks of a records folder, and a clear error otherwise.
    module = load_benchmark("suite_pairs")
    folder = str(ROOT / "benchmarks" / "results" / "suite-ln-2026-12-15")
    # The second pair is no report pair.
    pairs = ["ddrqn_ln:ddrqn_noln@CartPoleNoVel-v1", "adrqn_zero_state:ddrqn_ln@CartPoleNoVel-v1"]
    assert ("adrqn_zero_state", "ddrqn_ln") not in suite.IMPROVEMENT_PAIRS
    monkeypatch.setattr("sys.argv", ["suite_pairs.py", "--output", folder, "--reps", "50", *pairs])
    module.main()
    rows = capsys.readouterr().out.strip().splitlines()[-2:]
    assert rows[0].startswith("| ddrqn_ln > ddrqn_noln | CartPoleNoVel-v1 | 5 | ")
    assert rows[1].startswith("| adrqn_zero_state > ddrqn_ln | CartPoleNoVel-v1 | 5 | ")
    for row in rows:
        point = float(row.split("|")[4].split()[0])
        assert 0.0 <= point <= 1.0
    monkeypatch.setattr("sys.argv", ["suite_pairs.py", "--output", folder, "--reps", "50", "--score", "early", pairs[0]])
    module.main()
    early = capsys.readouterr().out.strip().splitlines()
    assert early[0].startswith("| probability of improvement (early scores) |")
    assert early[-1].startswith("| ddrqn_ln > ddrqn_noln | CartPoleNoVel-v1 | 5 | ")
    tmaze = str(ROOT / "benchmarks" / "results" / "suite-tmaze-2026-12-15")  # entries of one task only
    monkeypatch.setattr(
        "sys.argv", ["suite_pairs.py", "--output", tmaze, "--reps", "50", "adrqn_episodes_explore:adrqn_window32"]
    )
    module.main()
    assert (
        capsys.readouterr()
        .out.strip()
        .splitlines()[-1]
        .startswith("| adrqn_episodes_explore > adrqn_window32 | TMaze-v0 | 5 | ")
    )
    for bad in ("nope:ddrqn", "ddrqn_ln:ddrqn_noln@TMaze-v0"):
        monkeypatch.setattr("sys.argv", ["suite_pairs.py", "--output", folder, bad])
        with pytest.raises(SystemExit):
            module.main()
        assert bad.split("@")[0] in capsys.readouterr().err


def test_report_only_covers_the_tasks_and_algorithms_asked_for(tmp_path, capsys):
    # --tasks and --algos narrow a report of finished runs as they narrow a run; an unknown name is an error.
    folder = str(ROOT / "benchmarks" / "results" / "suite-tmaze-2026-12-15")
    cli = _load_cli()
    cli.main(
        ["--output", folder, "--report-only", "--no-write", "--reps", "50", "--algos", "adrqn_window32", "adrqn_episodes"]
    )
    section = capsys.readouterr().out
    rows = {line.split("|")[1].strip() for line in section.splitlines() if line.startswith("| adrqn")}
    assert {"adrqn_window32", "adrqn_episodes"} <= rows and "adrqn_starts32" not in rows  # all five have records
    assert "Missing runs: none." in section  # the runs asked for at the time, within the two
    cli.main(["--output", folder, "--report-only", "--no-write", "--reps", "50", "--tasks", "CartPoleNoVel-v1"])
    assert "adrqn_window32 |" not in capsys.readouterr().out.split("| algorithm | IQM")[0].split("| task |")[-1]
    with pytest.raises(ValueError, match="Unknown algorithm"):
        suite.report(folder, docs=tmp_path, algos=["adrqn_nope"], write=False, log=None)


def test_report_names_the_commands_of_the_runs_it_covers():
    # A folder that holds several studies: a report of some of its runs lists only the commands that asked for them,
    # among the invocations with the latest settings.
    def inv(command, tasks, algos, scale=1.0):
        return dict(command=command, tasks=tasks, algos=algos, seeds=[0], budget_scale=scale, eval_episodes=None, device="cpu")

    invocations = [
        inv("a", ["CartPoleNoVel-v1"], ["adrqn", "rppo"]),
        inv("b", ["TMaze-v0"], ["adrqn"]),
        inv("quick", ["CartPoleNoVel-v1"], ["adrqn"], scale=0.01),
        inv("c", ["CartPoleNoVel-v1", "TMaze-v0"], ["drqn"]),
        inv("a", ["CartPoleNoVel-v1"], ["adrqn"]),
    ]
    runs = [dict(task="CartPoleNoVel-v1", algo="adrqn"), dict(task="TMaze-v0", algo="drqn")]
    assert suite.commands_for(invocations, runs) == ["a", "c"]
    assert suite.commands_for(invocations, [dict(task="TMaze-v0", algo="rppo")]) == []
    assert suite.commands_for([], runs) == []
    # The runs asked for, per pair: a pair's seeds are those its own invocations named.
    invocations[1]["seeds"] = [0, 1, 2]
    assert suite.asked_runs(invocations) == {
        ("CartPoleNoVel-v1", "adrqn", 0),
        ("CartPoleNoVel-v1", "rppo", 0),
        *(("TMaze-v0", "adrqn", s) for s in (0, 1, 2)),
        ("CartPoleNoVel-v1", "drqn", 0),
        ("TMaze-v0", "drqn", 0),
    }
    assert suite.asked_runs([]) == set()
    folder = ROOT / "benchmarks" / "results" / "suite-n3-2026-12-20"
    section = suite.report(folder, algos=["adrqn_alpha03"], tasks=["CartPoleNoVel-v1"], write=False, log=None, reps=20)
    made_by = section.split("Runs made by:")[1].split("```bash")[1].split("```")[0].strip().splitlines()
    assert made_by and all("adrqn_alpha03" in line for line in made_by), made_by
    # Ten seeds of one entry and five of another in the folder: five are not missing from the other.
    section = suite.report(folder, algos=["adrqn", "rppo"], tasks=["FlickerCartPole-v1"], write=False, log=None, reps=20)
    assert "Missing runs: none." in section


def test_report_of_runs_no_invocation_asked_for_says_so(tmp_path):
    # Runs copied into a folder without their invocation: the report does not name the folder's other commands.
    folder = ROOT / "benchmarks" / "results" / "suite-n3-2026-12-20"
    seed = tmp_path / "TMaze-v0" / "drqn" / "seed0"
    seed.mkdir(parents=True)
    for name in ("result.json", "done.json"):
        shutil.copy(folder / "TMaze-v0" / "drqn" / "seed0" / name, seed / name)
    manifest = json.loads((folder / "suite.json").read_text())
    manifest["invocations"] = [
        inv for inv in manifest["invocations"] if "TMaze-v0" not in inv["tasks"] and inv.get("budget_scale") == 1.0
    ][-1:]
    assert manifest["invocations"]
    (tmp_path / "suite.json").write_text(json.dumps(manifest))
    section = suite.report(tmp_path, docs=tmp_path / "docs", write=False, log=None, reps=20)
    made_by = section.split("Runs made by:")[1].split("```bash")[1].split("```")[0].strip().splitlines()
    assert made_by == ["(not recorded: no invocation in suite.json asked for these runs)"]
    assert manifest["invocations"][0]["command"] not in section


def test_tmaze_gaps_script_probes_the_greedy_values(capsys, monkeypatch):
    # benchmarks/tmaze_gaps.py: the greedy Q gaps along the optimal T-maze path during a suite entry's training.
    module = load_benchmark("tmaze_gaps")
    args = ["tmaze_gaps.py", "--algo", "adrqn_starts32", "--timesteps", "512", "--every", "256"]
    monkeypatch.setattr("sys.argv", args)
    module.main()
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| 256 ") or line.startswith("| 512 ")]
    assert [row.split("|")[2].strip() for row in rows] == ["up", "down", "up", "down"]
    for row in rows:
        cells = [c.strip() for c in row.split("|")[1:-1]]
        assert all(np.isfinite(float(c)) for c in cells[2:5]) and cells[5] in ("ok", "wait", "wrong")
    # A shorter forced corridor: the probes walk that maze (its junction, its delay), and a bad length is refused.
    monkeypatch.setattr("sys.argv", [*args, "--forced-corridor", "--corridor-length", "5"])
    module.main()
    out = capsys.readouterr().out
    assert "forced corridor of 5 steps" in out and "# greedy episodes in the second half:" in out
    assert module.make_maze(True, 5).unwrapped.corridor_length == 5
    monkeypatch.setattr("sys.argv", [*args, "--corridor-length", "0"])
    with pytest.raises(SystemExit):
        module.main()
    assert "--corridor-length must be >= 1" in capsys.readouterr().err


def test_cpu_model_reads_cpuinfo_and_falls_back(tmp_path, monkeypatch):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nvendor_id\t: AuthenticAMD\nmodel name\t: AMD EPYC 9654\nflags\t\t: avx2\n")
    assert suite.cpu_model(info) == "AMD EPYC 9654"
    monkeypatch.setattr(suite.platform, "processor", lambda: "arm")
    assert suite.cpu_model(tmp_path / "missing") == "arm"
    info.write_text("processor\t: 0\nmodel name\t:\n")
    assert suite.cpu_model(info) == "arm"
    monkeypatch.setattr(suite.platform, "processor", lambda: "")
    assert suite.cpu_model(tmp_path / "missing") == "unknown"
