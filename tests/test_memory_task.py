"""A recurrent agent solves a memory task that a memoryless one cannot."""

import time

import pytest
from envs import CueMemoryEnv
from stable_baselines3 import DQN
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_adrqn import ADRQN
from sb3_adrqn.wrappers import PrevActionWrapper

STEPS = 6_000
COMMON = dict(
    learning_rate=1e-3,
    learning_starts=500,
    batch_size=32,
    buffer_size=10_000,
    train_freq=1,
    gradient_steps=1,
    target_update_interval=250,
    exploration_fraction=0.5,
    exploration_final_eps=0.05,
    gamma=0.9,
)


@pytest.mark.slow
def test_adrqn_remembers_the_cue_and_dqn_cannot():
    start = time.time()
    env = make_vec_env(lambda: PrevActionWrapper(CueMemoryEnv(delay=3)), seed=0)
    adrqn = ADRQN("MlpLstmPolicy", env, policy_kwargs=dict(lstm_hidden_size=32, action_embedding_dim=8), seed=0, **COMMON)
    adrqn.learn(STEPS)
    eval_env = make_vec_env(lambda: PrevActionWrapper(CueMemoryEnv(delay=3)), seed=123)
    adrqn_mean, _ = evaluate_policy(adrqn, eval_env, n_eval_episodes=100)

    dqn = DQN("MlpPolicy", make_vec_env(lambda: CueMemoryEnv(delay=3), seed=0), seed=0, **COMMON)
    dqn.learn(STEPS)
    dqn_mean, _ = evaluate_policy(dqn, make_vec_env(lambda: CueMemoryEnv(delay=3), seed=123), n_eval_episodes=100)
    print(f"ADRQN {adrqn_mean:.2f}  DQN {dqn_mean:.2f}  ({time.time() - start:.0f} s)")
    # Perfect memory scores +1, a memoryless policy 0 in expectation (at most ~0.3 over 100 episodes by chance).
    assert adrqn_mean >= 0.9
    assert dqn_mean <= 0.4
