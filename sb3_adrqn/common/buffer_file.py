"""
Replay buffer files without pickle: the buffer's arrays in an ``.npz`` archive (``np.savez``, no object arrays) and
its other attributes as JSON, with a SHA-256 checksum over the whole file. Loading runs no code from the file
(``allow_pickle=False``), and a damaged file (bit flips, truncation) is a ``ValueError`` that names it.

Layout: a plain, uncompressed ``.npz`` (a zip, as ``np.load`` reads it) with

- ``meta.npy``: the UTF-8 JSON metadata (format and version, buffer class, a description of the spaces, ``n_envs``,
  and every attribute of the buffer, arrays given by the name of their ``.npz`` member);
- ``a0.npy``, ``a1.npy``, ...: the arrays;

and, as the zip comment (the last bytes of the file), ``sb3-adrqn-sha256:<hex digest>`` of every byte before the
comment's length field, so that any change to the file, the zip structure included, is detected.
"""

import hashlib
import io
import json
import pickletools
from pathlib import Path
from typing import IO, Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.preprocessing import get_action_dim, get_obs_shape
from stable_baselines3.common.utils import get_device

from sb3_adrqn.common.sum_tree import SumTree

FORMAT = "sb3-adrqn-replay-buffer"
#: Version 2: ``sequence_length`` counts the trained steps only and the stored state is ``stored_state``; version 1
#: (``sequence_length`` = burn-in + trained steps, ``store_lstm_states``) is read and translated by
#: :func:`~sb3_adrqn.common.buffers.upgrade_saved_attributes`.
VERSION = 2
READABLE_VERSIONS = (1, 2)
ZIP_MAGIC = b"PK\x03\x04"
_EOCD_MAGIC = b"PK\x05\x06"
_TRAILER_PREFIX = b"sb3-adrqn-sha256:"
_TRAILER = len(_TRAILER_PREFIX) + 64  # the zip comment
_TAIL = _TRAILER + 2  # with the comment length before it
#: Attributes rebuilt from the model at load time (the spaces are checked against their description instead).
_REBUILT = ("observation_space", "action_space", "device", "obs_shape", "action_dim")
#: Classes whose instances are saved by their attributes.
_OBJECTS: dict[str, type[object]] = {"SumTree": SumTree}


def describe_space(space: spaces.Space) -> dict[str, Any]:
    """
    A JSON description of ``space``, equal for two spaces exactly when a buffer of one can serve the other (bounds
    compared by a hash of their bytes).
    """
    description: dict[str, Any] = {"class": type(space).__name__}
    if isinstance(space, spaces.Dict):
        description["spaces"] = {key: describe_space(sub) for key, sub in space.spaces.items()}
        return description
    if isinstance(space, spaces.Discrete):
        return {**description, "n": int(space.n), "start": int(space.start)}
    description.update(shape=list(space.shape or ()), dtype=str(space.dtype))
    if isinstance(space, spaces.Box):
        low, high = np.ascontiguousarray(space.low), np.ascontiguousarray(space.high)
        description["bounds_sha256"] = hashlib.sha256(low.tobytes() + high.tobytes()).hexdigest()
    elif isinstance(space, spaces.MultiDiscrete):
        description["nvec"] = np.asarray(space.nvec).tolist()
    elif not isinstance(space, spaces.MultiBinary):
        description["repr"] = repr(space)
    return description


def class_name(cls: type) -> str:
    return f"{cls.__module__}.{cls.__qualname__}"


class _Encoder:
    def __init__(self) -> None:
        self.arrays: dict[str, np.ndarray] = {}

    def __call__(self, value: Any, where: str) -> Any:
        if value is None or isinstance(value, (bool, str)):
            return value
        if type(value) in (int, float):  # JSON keeps both exactly (NaN and infinities as Python writes them)
            return value
        if isinstance(value, np.ndarray):
            if value.dtype.hasobject:
                raise ValueError(f"{where} is an array of Python objects, which cannot be saved without pickle")
            key = f"a{len(self.arrays)}"
            self.arrays[key] = value
            return {"array": key}
        if isinstance(value, np.generic) and not value.dtype.hasobject:
            return {"scalar": self(np.asarray(value), where)}
        if isinstance(value, (list, tuple)):
            return {"tuple" if isinstance(value, tuple) else "list": [self(v, f"{where}[{i}]") for i, v in enumerate(value)]}
        if isinstance(value, dict) and all(isinstance(k, str) for k in value):
            return {"dict": [[k, self(v, f"{where}[{k!r}]")] for k, v in value.items()]}
        if type(value).__name__ in _OBJECTS and type(value) is _OBJECTS[type(value).__name__]:
            return {"object": type(value).__name__, "attributes": self(vars(value), where)}
        raise ValueError(f"{where} is a {type(value).__qualname__}, which a replay buffer file cannot hold")


def _decode(data: Any, arrays: Any) -> Any:
    if not isinstance(data, dict):
        return data
    (kind,) = data.keys() - {"attributes"}
    value = data[kind]
    if kind == "array":
        return arrays[value]
    if kind == "scalar":
        return _decode(value, arrays)[()]
    if kind == "tuple":
        return tuple(_decode(v, arrays) for v in value)
    if kind == "list":
        return [_decode(v, arrays) for v in value]
    if kind == "dict":
        return {k: _decode(v, arrays) for k, v in value}
    if kind == "object":
        obj = _OBJECTS[value].__new__(_OBJECTS[value])
        vars(obj).update(_decode(data["attributes"], arrays))
        return obj
    raise ValueError(f"unknown entry {kind!r}")


def write_buffer(buffer: Any, file: IO[bytes]) -> None:
    """
    Write ``buffer`` (any :class:`~sb3_adrqn.common.buffers.RecurrentSequenceReplayBuffer`) to ``file``, a binary
    file open for reading and writing at its start (or any writable file: the content is built in memory then).

    :raises ValueError: if an attribute of the buffer is not plain data (arrays, numbers, strings, lists, dicts).
    """
    if not (file.readable() and file.seekable()):
        memory = io.BytesIO()
        write_buffer(buffer, memory)
        file.write(memory.getvalue())
        return
    encoder = _Encoder()
    attributes = {name: value for name, value in vars(buffer).items() if name not in _REBUILT}
    meta = dict(
        format=FORMAT,
        version=VERSION,
        buffer_class=class_name(type(buffer)),
        observation_space=describe_space(buffer.observation_space),
        action_space=describe_space(buffer.action_space),
        attributes=encoder(attributes, f"the {type(buffer).__name__} attribute"),
    )
    meta_bytes = np.frombuffer(json.dumps(meta).encode("utf-8"), dtype=np.uint8)
    start = file.tell()
    np.savez(file, allow_pickle=False, meta=meta_bytes, **encoder.arrays)
    end = file.tell()
    file.seek(end - 22)
    if file.read(22)[:4] != _EOCD_MAGIC:  # np.savez always ends with an end record without comment
        raise RuntimeError("unexpected end of the .npz archive: cannot add its checksum")
    digest = _sha256(file, start, end - 2)
    file.seek(end - 2)
    file.write(_TRAILER.to_bytes(2, "little") + _TRAILER_PREFIX + digest.encode("ascii"))
    file.truncate()


def _sha256(file: IO[bytes], start: int, stop: int) -> str:
    file.seek(start)
    digest = hashlib.sha256()
    left = stop - start
    while left > 0:
        chunk = file.read(min(left, 1 << 22))
        if not chunk:
            break
        digest.update(chunk)
        left -= len(chunk)
    return digest.hexdigest()


def is_buffer_file(head: bytes, tail: bytes) -> bool:
    """Whether a file that starts with ``head`` (4 bytes) and ends with ``tail`` is in this format (or damaged)."""
    return head == ZIP_MAGIC or _TRAILER_PREFIX in tail


def read_meta(file: IO[bytes], name: str) -> tuple[dict[str, Any], Any]:
    """
    Verify the checksum of a buffer file and read its metadata; the arrays are read lazily from the returned
    ``NpzFile`` (loaded with ``allow_pickle=False``).

    :param file: The file, open for binary reading.
    :param name: The file's name, for the messages.
    :raises ValueError: naming the file and what failed (no checksum: truncated?; checksum mismatch; unreadable).
    """
    size = file.seek(0, io.SEEK_END)
    if size < _TAIL + 22:
        raise ValueError(f"{name} is not a complete replay buffer file ({size} bytes: truncated?)")
    file.seek(size - _TAIL)
    tail = file.read(_TAIL)
    length, trailer = int.from_bytes(tail[:2], "little"), tail[2:]
    if length != _TRAILER or not trailer.startswith(_TRAILER_PREFIX):
        raise ValueError(
            f"{name} is not a complete replay buffer file: its checksum is missing (truncated, or not completely written?)"
        )
    expected = trailer[len(_TRAILER_PREFIX) :].decode("ascii", errors="replace")
    actual = _sha256(file, 0, size - _TAIL)
    if actual != expected:
        raise ValueError(
            f"{name} is damaged: its SHA-256 checksum does not match its content (changed or corrupted "
            f"after it was written; {actual} != {expected})"
        )
    try:
        file.seek(0)
        archive = np.load(file, allow_pickle=False)
        meta = json.loads(bytes(archive["meta"]).decode("utf-8"))
    except Exception as exc:  # verified but unreadable: written by something else
        raise ValueError(f"{name} cannot be read as a replay buffer file: {exc!r}") from exc
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ValueError(f"{name} is not a {FORMAT} file")
    if meta.get("version") not in READABLE_VERSIONS:
        raise ValueError(
            f"{name} is a {FORMAT} file of version {meta.get('version')}; this version reads "
            + " and ".join(map(str, READABLE_VERSIONS))
        )
    return meta, archive


def restore_buffer(
    cls: type[object],
    meta: dict[str, Any],
    archive: Any,
    observation_space: spaces.Space,
    action_space: spaces.Space,
    device: Any,
    name: str,
) -> Any:
    """
    The buffer of a verified file, as a ``cls`` (the class it was saved from) holding the given spaces and device.

    :raises ValueError: naming the file when its content does not make a buffer.
    """
    try:
        arrays = {key: archive[key] for key in archive.files if key != "meta"}
        attributes = _decode(meta["attributes"], arrays)
    except Exception as exc:
        raise ValueError(f"{name} cannot be read as a replay buffer file: {exc!r}") from exc
    buffer = cls.__new__(cls)
    vars(buffer).update(
        observation_space=observation_space,
        action_space=action_space,
        device=get_device(device),
        obs_shape=get_obs_shape(observation_space),
        action_dim=get_action_dim(action_space),
    )
    vars(buffer).update(attributes)
    return buffer


def check_pickle(file: IO[bytes], name: str) -> None:
    """
    Walk the opcodes of a pickle file without running them: a truncated or damaged pickle is a ``ValueError``
    naming the file (a complete one may still hold anything: only load pickles you trust).
    """
    file.seek(0)
    try:
        for _ in pickletools.genops(file):
            pass
    except Exception as exc:
        raise ValueError(f"{name} is not a complete pickle (truncated or corrupted?): {exc!r}") from exc


def open_for_reading(path: Any) -> tuple[IO[bytes], str, bool]:
    """``(file, name, opened)`` for a path (``.pkl`` tried after it, as SB3 does) or a binary file object."""
    if isinstance(path, (str, Path)) or hasattr(path, "__fspath__"):
        target = Path(path)
        if not target.exists() and target.suffix != ".pkl" and Path(f"{target}.pkl").exists():
            target = Path(f"{target}.pkl")
        return target.open("rb"), str(target), True
    return path, getattr(path, "name", repr(path)), False


def verify_file(path: Any) -> None:
    """
    Check a replay buffer file without loading it (nor running anything from it): the checksum of a file of this
    format, the opcodes of a pickle (a complete pickle may still hold anything).

    :param path: The file.
    :raises ValueError: naming the file and what failed.
    """
    file, name, _ = open_for_reading(path)
    with file:
        head = file.read(4)
        file.seek(max(file.seek(0, io.SEEK_END) - 128, 0))
        if is_buffer_file(head, file.read()):
            read_meta(file, name)
        elif head.startswith(b"\x80"):
            check_pickle(file, name)
        else:
            raise ValueError(f"{name} is neither a replay buffer file nor a pickle")
