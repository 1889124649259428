"""Checkpoints that survive crashes: atomic writes, verified replay buffers, resume from the newest good checkpoint."""

import errno
import io
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from stable_baselines3.common.callbacks import CheckpointCallback
from stable_baselines3.common.logger import configure
from stable_baselines3.common.save_util import save_to_pkl

from sb3_adrqn import ADRQN
from sb3_adrqn.common import atomic
from sb3_adrqn.common.atomic import atomic_write, write_bytes_atomic, write_text_atomic
from sb3_adrqn.common.sum_tree import SumTree
from sb3_adrqn.envs import make_flicker_env
from sb3_adrqn.experiments import latest_checkpoint

SMALL = dict(lstm_hidden_size=8, action_embedding_dim=4)
FAST = dict(
    learning_starts=50,
    buffer_size=1000,
    target_update_interval=100,
    batch_size=8,
    gradient_steps=1,
    train_freq=4,
    device="cpu",
)
CRASH_WORKER = Path(__file__).with_name("crash_worker.py")


def small_model(**kwargs):
    return ADRQN("MlpLstmPolicy", make_flicker_env("CartPole-v1", seed=0), policy_kwargs=SMALL, seed=0, **{**FAST, **kwargs})


def test_saves_killed_at_random_moments_leave_the_previous_files(tmp_path):
    trials = 24
    out = subprocess.run(
        [sys.executable, str(CRASH_WORKER), str(tmp_path), str(trials), "0"],
        check=True,
        capture_output=True,
        text=True,
        timeout=600,
    )
    results = json.loads(out.stdout.splitlines()[-1])
    assert len(results) == trials
    previous = dict(model=0, buffer=0)
    for entry in results:
        assert "model_error" not in entry and "buffer_error" not in entry, entry
        # Each file holds a complete version: the one it held before this saver, or one this saver finished.
        for name in ("model", "buffer"):
            assert entry[name] == previous[name] or entry[name] >= entry["first_version"], entry
            previous[name] = entry[name]
    # Most kills land in the middle of a write (the saver does nothing else), and none of them ever showed.
    assert sum(bool(entry["temp_files"]) for entry in results) >= trials // 4
    assert len({entry["model"] for entry in results}) > trials // 2  # the savers did replace the files


def test_atomic_write_replaces_only_when_complete(tmp_path):
    path = tmp_path / "file.txt"
    write_text_atomic(path, "old")
    with pytest.raises(RuntimeError, match="stop"), atomic_write(path, "w") as file:
        file.write("half of the new")
        raise RuntimeError("stop")
    assert path.read_text() == "old" and os.listdir(tmp_path) == ["file.txt"]
    write_text_atomic(path, "new")
    assert path.read_text() == "new" and os.listdir(tmp_path) == ["file.txt"]
    assert oct(path.stat().st_mode & 0o777) == oct(0o666 & ~_umask())


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


class _FullDisk(io.FileIO):
    """A file on a disk that is full after ``limit`` bytes."""

    limit = 2000

    def write(self, data):
        if self.tell() + len(data) > self.limit:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return super().write(data)


def _full_disk_fdopen(fd, mode, **kwargs):
    raw = _FullDisk(fd, "r+" if "+" in mode else "w")
    buffered = io.BufferedRandom(raw) if "+" in mode else io.BufferedWriter(raw)
    return io.TextIOWrapper(buffered, **kwargs) if "b" not in mode else buffered


def _fsync_fails(fd):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


@pytest.mark.parametrize("failure", ["write", "fsync"])
def test_full_disk_keeps_the_old_files_and_names_them(tmp_path, monkeypatch, failure):
    model = small_model()
    model.learn(100)
    files = {"model.zip": model.save, "buffer.pkl": model.save_replay_buffer, "results.json": None}
    for name, save in files.items():
        (save or (lambda path: write_text_atomic(path, "{}" * 5000)))(tmp_path / name)
    before = {name: (tmp_path / name).read_bytes() for name in files}
    model.learn(100, reset_num_timesteps=False)  # the new files would differ
    with monkeypatch.context() as patch:
        if failure == "write":
            patch.setattr(atomic.os, "fdopen", _full_disk_fdopen)
        else:
            patch.setattr(atomic.os, "fsync", _fsync_fails)
        for name, save in files.items():
            with pytest.raises(OSError, match=f"cannot write .*{name}.*No space left") as info:
                (save or (lambda path: write_text_atomic(path, "[]" * 5000)))(tmp_path / name)
            assert info.value.errno == errno.ENOSPC and info.value.filename == str(tmp_path / name)
    assert {name: (tmp_path / name).read_bytes() for name in files} == before
    assert sorted(os.listdir(tmp_path)) == sorted(files)  # no temporary file left
    ADRQN.load(tmp_path / "model.zip")
    model.load_replay_buffer(tmp_path / "buffer.pkl")


def _same_buffer(a, b):
    assert type(a) is type(b) and vars(a).keys() == vars(b).keys()
    for name, x in vars(a).items():
        y = getattr(b, name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and np.array_equal(x, y) and y.flags.writeable, name
        elif isinstance(x, dict) and name != "obs_shape":
            for key in x:
                assert x[key].dtype == y[key].dtype and np.array_equal(x[key], y[key]), (name, key)
        elif isinstance(x, SumTree):
            assert vars(x).keys() == vars(y).keys() and np.array_equal(x._tree, y._tree) and x.capacity == y.capacity
        else:
            assert x == y and type(x) is type(y), name


def test_replay_buffer_file_holds_no_pickle_and_restores_exactly(tmp_path):
    kwargs = dict(prioritized=True, stored_state=True, burn_in=2, buffer_size=300, sequence_length=4)
    model = small_model(**kwargs)
    model.learn(400)  # the buffer has wrapped around
    model.save_replay_buffer(tmp_path / "buffer.pkl")  # SB3's CheckpointCallback passes a .pkl name: kept
    assert (tmp_path / "buffer.pkl").read_bytes()[:4] == b"PK\x03\x04"
    with np.load(tmp_path / "buffer.pkl", allow_pickle=False) as archive:  # a plain .npz
        assert "meta" in archive.files and all(archive[key].dtype != object for key in archive.files)
    other = small_model(**kwargs)
    other.load_replay_buffer(tmp_path / "buffer.pkl")
    _same_buffer(model.replay_buffer, other.replay_buffer)
    other.learn(50, reset_num_timesteps=False)  # and it trains


def test_damaged_replay_buffer_files_raise_naming_the_file(tmp_path):
    model = small_model()
    model.learn(300)
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    data = (tmp_path / "buffer.pkl").read_bytes()
    rng = np.random.default_rng(0)
    damaged = []
    for bit in rng.choice(8 * len(data), size=40, replace=False):
        flipped = bytearray(data)
        flipped[bit // 8] ^= 1 << (bit % 8)
        damaged.append(bytes(flipped))
    damaged += [data[:n] for n in (0, 3, 100, len(data) // 2, len(data) - 83, len(data) - 1)]
    other = small_model()
    kept = other.replay_buffer
    for i, content in enumerate(damaged):
        path = tmp_path / f"damaged_{i}.pkl"
        path.write_bytes(content)
        with pytest.raises(ValueError, match=f"damaged_{i}.pkl"):
            other.load_replay_buffer(path)
        assert other.replay_buffer is kept
    other.load_replay_buffer(tmp_path / "buffer.pkl")  # the intact file loads
    _same_buffer(model.replay_buffer, other.replay_buffer)


def test_pickled_replay_buffer_loads_with_a_warning(tmp_path):
    model = small_model()
    model.learn(200)
    save_to_pkl(tmp_path / "old.pkl", model.replay_buffer)
    other = small_model()
    with pytest.warns(UserWarning, match="old.pkl is a pickled replay buffer: loading it runs code from the file"):
        other.load_replay_buffer(tmp_path / "old.pkl")
    _same_buffer(model.replay_buffer, other.replay_buffer)
    (tmp_path / "cut.pkl").write_bytes((tmp_path / "old.pkl").read_bytes()[:5000])
    with pytest.raises(ValueError, match="cut.pkl is not a complete pickle"):
        other.load_replay_buffer(tmp_path / "cut.pkl")


def test_checkpoint_at_the_end_of_a_rollout_continues_without_its_replay_buffer(tmp_path, capsys):
    model = small_model()
    model.learn(200, callback=CheckpointCallback(100, str(tmp_path), name_prefix="ck"))  # train_freq 4: a rollout end
    loaded = ADRQN.load(tmp_path / "ck_100_steps.zip", env=make_flicker_env("CartPole-v1", seed=1), device="cpu")
    loaded.set_logger(configure(None, ["stdout"]))
    updates = loaded._n_updates
    loaded.learn(40, reset_num_timesteps=False)  # was: "Cannot sample from an empty replay buffer"
    assert loaded._n_updates == updates  # 40 < learning_starts=50 new transitions: no update yet
    loaded.learn(100, reset_num_timesteps=False)
    assert loaded._n_updates > updates and loaded.num_timesteps == 240
    out = capsys.readouterr().out
    assert out.count("learning waits until it holds 50 (learning_starts)") == 1


def _checkpoints(tmp_path):
    """A run folder with checkpoints at 100, 200, 300 and 400 steps, each with its replay buffer."""
    run = tmp_path / "run"
    model = small_model()
    model.learn(400, callback=CheckpointCallback(100, str(run / "checkpoints"), name_prefix="model", save_replay_buffer=True))
    return run, run / "checkpoints"


def test_latest_checkpoint_skips_damaged_checkpoints_and_names_them(tmp_path):
    run, folder = _checkpoints(tmp_path)
    assert latest_checkpoint(run) == (folder / "model_400_steps.zip", folder / "model_replay_buffer_400_steps.pkl")
    (folder / "model_replay_buffer_400_steps.pkl").unlink()  # killed between the model and its buffer
    data = bytearray((folder / "model_replay_buffer_300_steps.pkl").read_bytes())
    data[len(data) // 2] ^= 4
    (folder / "model_replay_buffer_300_steps.pkl").write_bytes(bytes(data))  # a bit flip on disk
    data = (folder / "model_200_steps.zip").read_bytes()
    (folder / "model_200_steps.zip").write_bytes(data[: len(data) // 2])  # truncated
    with pytest.warns(UserWarning) as record:
        assert latest_checkpoint(run) == (folder / "model_100_steps.zip", folder / "model_replay_buffer_100_steps.pkl")
    messages = [str(w.message) for w in record]
    assert len(messages) == 3
    assert "model_400_steps.zip: its replay buffer model_replay_buffer_400_steps.pkl is missing" in messages[0]
    assert "model_300_steps.zip: its replay buffer is damaged" in messages[1] and "checksum" in messages[1]
    assert "model_200_steps.zip: it is damaged or incomplete" in messages[2]
    # No buffer verifies any more: the newest good zip, without a buffer, said clearly.
    (folder / "model_replay_buffer_100_steps.pkl").write_bytes(b"")
    with pytest.warns(UserWarning, match="continuing from .*model_400_steps.zip WITHOUT a replay buffer"):
        assert latest_checkpoint(run) == (folder / "model_400_steps.zip", None)
    for path in folder.glob("model_*_steps.zip"):
        path.write_bytes(b"PK\x03\x04 not a zip")
    with pytest.warns(UserWarning, match="damaged or incomplete"):
        assert latest_checkpoint(run) is None


def test_the_next_write_removes_what_a_killed_writer_left(tmp_path):
    import socket
    import subprocess
    import sys

    from sb3_adrqn.common.atomic import remove_stale_temporaries

    path = tmp_path / "model.zip"
    host = socket.gethostname().replace(".", "-")
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()  # its pid now names no running process
    dead = tmp_path / f".model.zip.{host}.{child.pid}.0badc0de.tmp"
    live = tmp_path / f".model.zip.{host}.{os.getppid()}.00000001.tmp"  # a writer that still runs
    foreign = tmp_path / f".model.zip.otherhost.{child.pid}.00000002.tmp"  # a shared folder's other host
    other_file = tmp_path / f".buffer.pkl.{host}.{child.pid}.00000003.tmp"  # another target's
    for temp in (dead, live, foreign, other_file):
        temp.write_bytes(b"half-written")
    write_bytes_atomic(path, b"complete")
    assert path.read_bytes() == b"complete"
    assert not dead.exists() and live.exists() and foreign.exists() and other_file.exists()
    assert remove_stale_temporaries(tmp_path / "buffer.pkl") == [other_file] and not other_file.exists()
