"""The flickering-Atari and MinAtar pipelines end to end at small scale."""

import numpy as np
import pytest
from gymnasium import spaces

from sb3_adrqn import ADRQN, DRQN
from sb3_adrqn.envs import make_flicker_atari_env
from sb3_adrqn.experiments import evaluate, make_env, train

pytest.importorskip("ale_py")


def test_flicker_atari_pipeline_shapes_and_semantics():
    env = make_flicker_atari_env("PongNoFrameskip-v4", n_envs=2, flicker_prob=1.0, seed=0)
    assert env.observation_space["obs"] == spaces.Box(0, 255, (84, 84, 1), np.uint8)  # one frame, no stack
    assert env.observation_space["prev_action"] == spaces.Discrete(6)  # minimal action set
    obs = env.reset()
    assert not obs["obs"].any()
    obs, rewards, _, _ = env.step(np.array([2, 3]))
    np.testing.assert_array_equal(obs["prev_action"], [2, 3])
    full = make_flicker_atari_env("PongNoFrameskip-v4", flicker_prob=0.0, full_action_space=True, seed=0)
    assert full.action_space.n == 18
    assert full.reset()["obs"].any()


def test_atari_end_to_end_small_scale(tmp_path):
    results = train(
        env="PongNoFrameskip-v4",
        timesteps=120,
        eval_episodes=1,
        output=tmp_path,
        progress_bar=False,
        hyperparams=dict(
            learning_starts=60,
            buffer_size=1000,
            batch_size=2,
            train_freq=30,
            policy_kwargs=dict(lstm_hidden_size=32, action_embedding_dim=16),
        ),
    )
    model = ADRQN.load(results["model_path"])
    assert model.observation_space["obs"].shape == (1, 84, 84)
    assert model.policy.q_net.features_extractor.obs_features_dim == 3136
    assert model._n_updates > 0
    assert -21 <= results["mean_reward"] <= 21  # an unclipped Pong score


def test_minatar_pipeline(tmp_path):
    pytest.importorskip("minatar")
    env = make_env("MinAtar/Breakout-v1", flicker=0.5, seed=0, prev_action=False)
    assert env.observation_space.dtype == np.uint8 and env.observation_space.shape == (10, 10, 4)
    model = DRQN(
        "CnnLstmPolicy",
        env,
        learning_starts=50,
        buffer_size=1000,
        batch_size=4,
        policy_kwargs=dict(features_extractor_kwargs=dict(conv_layers=[(8, 3, 1)]), lstm_hidden_size=16),
    )
    assert model.observation_space.shape == (4, 10, 10)  # SB3 transposes the image to channel-first
    model.learn(150)
    path = tmp_path / "drqn.zip"
    model.save(path)
    res = evaluate(str(path), env="MinAtar/Breakout-v1", episodes=2, seed=1)
    assert len(res["episode_rewards"]) == 2


def test_flicker_atari_in_subprocess_workers():
    """SubprocVecEnv's spawned workers register the ALE themselves (they do not inherit the parent's registry)."""
    from stable_baselines3.common.vec_env import SubprocVecEnv

    env = make_flicker_atari_env(
        "PongNoFrameskip-v4",
        n_envs=2,
        flicker_prob=0.0,
        seed=0,
        vec_env_cls=SubprocVecEnv,
        vec_env_kwargs=dict(start_method="spawn"),
    )
    try:
        obs = env.reset()
        assert obs["obs"].shape == (2, 84, 84, 1) and obs["obs"].any()
        assert env.get_attr("spec")[0].id == "PongNoFrameskip-v4"
        same = make_flicker_atari_env("PongNoFrameskip-v4", n_envs=2, flicker_prob=0.0, seed=0)
        np.testing.assert_array_equal(same.reset()["obs"], obs["obs"])  # the same seeded games as in-process envs
    finally:
        env.close()
