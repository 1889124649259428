"""Saves killed at random moments: ``python crash_worker.py FOLDER TRIALS SEED`` (run by tests/test_checkpoints.py).

The worker trains a tiny model, saves ``model.zip`` and ``buffer.pkl`` once, then for each trial forks a saver that
rewrites both files in a tight loop (each version marked in ``num_timesteps`` and in the buffer's first reward), kills
it with SIGKILL after a random 0-0.3 s, and loads both files back. It prints one JSON list: per trial, the version
each file holds (or the error loading it raised) and the temporary files the kill left.
"""

import json
import os
import random
import signal
import sys
import time
import warnings
from pathlib import Path

import torch as th

from sb3_adrqn import ADRQN
from sb3_adrqn.envs import make_flicker_env


def main(folder: Path, trials: int, seed: int) -> None:
    th.set_num_threads(1)
    warnings.simplefilter("ignore")
    rng = random.Random(seed)
    model = ADRQN(
        "MlpLstmPolicy",
        make_flicker_env("CartPole-v1", seed=0),
        policy_kwargs=dict(lstm_hidden_size=8, action_embedding_dim=4),
        buffer_size=1000,
        learning_starts=10**9,
        device="cpu",
        seed=0,
    )
    model.learn(200)
    model.num_timesteps = 0  # version 0
    model.replay_buffer.rewards[0, 0] = 0
    model_path, buffer_path = folder / "model.zip", folder / "buffer.pkl"
    model.save(model_path)
    model.save_replay_buffer(buffer_path)
    reader = ADRQN(
        "MlpLstmPolicy",
        make_flicker_env("CartPole-v1", seed=0),
        policy_kwargs=dict(lstm_hidden_size=8, action_embedding_dim=4),
        buffer_size=1000,
        device="cpu",
    )
    results = []
    version = 0
    for trial in range(trials):
        start = version + 1
        pid = os.fork()
        if pid == 0:  # the saver: rewrite both files until killed
            try:
                while True:
                    version += 1
                    model.num_timesteps = version
                    model.replay_buffer.rewards[0, 0] = version
                    model.save(model_path)
                    model.save_replay_buffer(buffer_path)
            finally:
                os._exit(1)
        time.sleep(rng.uniform(0.0, 0.3))
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        entry: dict = dict(trial=trial, first_version=start)
        try:
            entry["model"] = int(ADRQN.load(model_path, device="cpu").num_timesteps)
        except Exception as exc:  # noqa: BLE001 - reported to the test
            entry["model_error"] = repr(exc)
        try:
            reader.load_replay_buffer(buffer_path)
            entry["buffer"] = int(reader.replay_buffer.rewards[0, 0])
        except Exception as exc:  # noqa: BLE001
            entry["buffer_error"] = repr(exc)
        entry["temp_files"] = sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))
        for name in entry["temp_files"]:
            (folder / name).unlink()
        version = max(version, entry.get("model", 0), entry.get("buffer", 0)) + 1000  # the next saver's versions are new
        results.append(entry)
    print(json.dumps(results))


if __name__ == "__main__":
    main(Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]))
