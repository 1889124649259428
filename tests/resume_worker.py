"""Runs of tests/test_resume.py, each in a fresh process: ``python resume_worker.py MODE FOLDER [STEPS]``.

- ``uninterrupted``: TOTAL transitions with a decaying ε, checkpointing every 50 VecEnv steps, result ``full``;
- ``constant``: TOTAL transitions with a constant ε, result ``constant``;
- ``first``: TOTAL // 2 transitions with a constant ε, then ``model.zip`` and ``buffer.pkl``;
- ``second``: load ``model.zip`` and ``buffer.pkl``, learn to TOTAL, result ``second``;
- ``checkpoint STEPS``: load the checkpoint of STEPS, learn to TOTAL, result ``checkpoint_STEPS``;
- ``twice``: load the checkpoint of 300 (mid-rollout), save again from a callback on the next step (inside the
  rollout the resume is finishing), learn to TOTAL; then load that second checkpoint, learn to TOTAL, result ``twice``.

A result is ``<name>.npz`` (the weights) and ``<name>.json`` (step, episode, update counts, ε, Monitor episodes: those
since the resume, and how many the checkpoint counted before).
"""

import json
import sys
import warnings
from pathlib import Path

import numpy as np
import torch as th

from sb3_adrqn import ADRQN
from sb3_adrqn.envs import make_flicker_env

ENV = dict(env_id="CartPole-v1", n_envs=2, flicker_prob=0.5)
KWARGS = dict(
    policy_kwargs=dict(lstm_hidden_size=16, action_embedding_dim=8),
    learning_starts=100,
    buffer_size=3000,
    target_update_interval=100,
    batch_size=8,
    train_freq=4,
    gradient_steps=1,
    exploration_fraction=0.5,
    average_tau=0.01,  # the weight average is part of the run: resumed, it must continue exactly too
    seed=3,
    device="cpu",
)
# learn(N) then learn(M) anneals ε over N, then over N + M (SB3's schedules follow each call's total), and so does
# the importance-sampling exponent β of prioritised replay (the default): a constant ε and β (β from 1 to 1) make the
# two-call run comparable with a single learn(N + M). A checkpoint of one call continues its schedules.
CONSTANT_EPS = dict(KWARGS, exploration_initial_eps=0.1, exploration_final_eps=0.1, priority_beta=1.0)
TOTAL = 1200  # transitions (600 steps of the 2-env VecEnv)


def write_result(model: ADRQN, folder: Path, name: str, monitor_offset: list[int] | None = None) -> None:
    np.savez(folder / f"{name}.npz", **{k: v.numpy() for k, v in model.policy.state_dict().items()})
    # A resumed Monitor's lists hold the episodes since the resume; the checkpoint counts those before (offset).
    monitors = model.get_env().env_method("get_wrapper_attr", "episode_returns")
    (folder / f"{name}.json").write_text(
        json.dumps(
            dict(
                num_timesteps=model.num_timesteps,
                episodes=model._episode_num,
                n_updates=model._n_updates,
                n_calls=model._n_calls,
                exploration_rate=model.exploration_rate,
                monitor_episodes=[[float(r) for r in returns] for returns in monitors],
                monitor_offset=monitor_offset or [0] * len(monitors),
                buffer_size=int(model.replay_buffer.size()),
            )
        )
    )


def load(path: Path, buffer: Path) -> ADRQN:
    # Another seed for the new env: its running episodes come from the checkpoint.
    model = ADRQN.load(path, env=make_flicker_env(seed=99, **ENV), device="cpu")
    model.load_replay_buffer(buffer)
    return model


def offset(model: ADRQN) -> list[int]:
    """The Monitors' finished episodes counted in the loaded checkpoint (not saved themselves)."""
    return model._resume_state["monitor_episodes"]


def main(mode: str, folder: Path, steps: int = 0) -> None:
    from stable_baselines3.common.callbacks import CheckpointCallback

    th.set_num_threads(1)
    warnings.filterwarnings("error", message="The saved env state")  # a resume that resets its envs fails the test
    if mode == "uninterrupted":
        model = ADRQN("MlpLstmPolicy", make_flicker_env(seed=3, **ENV), **KWARGS)
        model.learn(TOTAL, callback=CheckpointCallback(50, str(folder), name_prefix="ck", save_replay_buffer=True))
        write_result(model, folder, "full")
    elif mode == "constant":
        model = ADRQN("MlpLstmPolicy", make_flicker_env(seed=3, **ENV), **CONSTANT_EPS)
        write_result(model.learn(TOTAL), folder, "constant")
    elif mode == "first":
        model = ADRQN("MlpLstmPolicy", make_flicker_env(seed=3, **ENV), **CONSTANT_EPS)
        model.learn(TOTAL // 2)
        model.save(folder / "model.zip")
        model.save_replay_buffer(folder / "buffer.pkl")
    elif mode == "second":
        model = load(folder / "model.zip", folder / "buffer.pkl")
        start = offset(model)
        write_result(model.learn(TOTAL - model.num_timesteps, reset_num_timesteps=False), folder, "second", start)
    elif mode == "checkpoint":
        model = load(folder / f"ck_{steps}_steps.zip", folder / f"ck_replay_buffer_{steps}_steps.pkl")
        (folder / f"loaded_{steps}.json").write_text(
            json.dumps(dict(num_timesteps=model.num_timesteps, buffer_size=int(model.replay_buffer.size())))
        )
        start = offset(model)
        model.learn(TOTAL - model.num_timesteps, reset_num_timesteps=False)
        write_result(model, folder, f"checkpoint_{steps}", start)
    elif mode == "twice":
        from stable_baselines3.common.callbacks import BaseCallback

        class SaveOnFirstStep(BaseCallback):
            def _on_step(self) -> bool:
                if self.n_calls == 1:
                    self.model.save(folder / "again.zip")
                    self.model.save_replay_buffer(folder / "again.pkl")
                return True

        model = load(folder / "ck_300_steps.zip", folder / "ck_replay_buffer_300_steps.pkl")
        model.learn(TOTAL - model.num_timesteps, reset_num_timesteps=False, callback=SaveOnFirstStep())
        model = load(folder / "again.zip", folder / "again.pkl")
        assert model.num_timesteps == 302
        start = offset(model)
        write_result(model.learn(TOTAL - model.num_timesteps, reset_num_timesteps=False), folder, "twice", start)
    else:
        raise ValueError(f"unknown mode {mode!r}")


if __name__ == "__main__":
    main(sys.argv[1], Path(sys.argv[2]), *(int(a) for a in sys.argv[3:]))
