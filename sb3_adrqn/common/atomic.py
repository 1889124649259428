"""
Crash-safe file writes: a file is either its old content or its complete new content, never a partial write.

The new content goes to a temporary file in the same folder, which is flushed and ``fsync``-ed, then renamed over the
target (``os.replace``, atomic on POSIX and Windows), and the folder is ``fsync``-ed so that the rename itself
survives a power loss. A process killed at any moment leaves the old file (and at worst a stray
``.<name>.<host>.<pid>.<random>.tmp`` beside it, which the next write of the same file removes once no process of
that id runs on this host); a failed write (a full disk...) removes the temporary file and keeps the old one.
"""

import errno
import os
import secrets
import socket
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

#: Suffix of the temporary files (hidden, so that globs like ``model_*_steps.zip`` never match them).
TEMP_SUFFIX = ".tmp"


def _host() -> str:
    """This host's name as it appears in temporary file names (dots replaced: they separate the fields)."""
    return socket.gethostname().replace(".", "-") or "host"


def _alive(pid: int) -> bool:
    """Whether a process with this id runs on this host (one we may not signal counts as running)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True
    return True


def remove_stale_temporaries(path: str | os.PathLike[str]) -> list[Path]:
    """
    Remove the temporary files that writers of ``path`` killed mid-write left beside it: those of this host whose
    process no longer runs. Temporary files of running writers, and of other hosts (a shared folder), stay.

    :return: The files removed.
    """
    path = Path(path)
    host, removed = _host(), []
    for temp in path.parent.glob(f".{path.name}.*{TEMP_SUFFIX}"):
        fields = temp.name[len(path.name) + 2 : -len(TEMP_SUFFIX)].split(".")
        if len(fields) != 3 or fields[0] != host or not fields[1].isdigit():
            continue
        if int(fields[1]) != os.getpid() and not _alive(int(fields[1])):
            try:
                temp.unlink()
                removed.append(temp)
            except OSError:  # another writer removed it first, or the folder is read-only: harmless
                pass
    return removed


def _fsync_dir(directory: Path) -> None:
    """Make a rename in ``directory`` durable (best effort: some platforms cannot open a folder)."""
    try:
        fd = os.open(directory, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError as exc:  # e.g. EINVAL on file systems that cannot sync a folder
        if exc.errno not in (errno.EINVAL, errno.EBADF, errno.ENOTSUP):
            raise
    finally:
        os.close(fd)


@contextmanager
def atomic_write(path: str | os.PathLike[str], mode: str = "wb") -> Iterator[IO[Any]]:
    """
    Write ``path`` atomically and durably: the block writes to the yielded file object (a temporary file in the same
    folder), which replaces ``path`` only when the block has finished without error.

    .. code-block:: python

        with atomic_write("results.json", "w") as file:
            file.write(text)

    :param path: The file to write (its folder must exist); an existing file keeps its content until the new one is
        complete. The new file gets the permissions a plain ``open(path, "w")`` would give it.
    :param mode: ``"wb"`` (default), ``"w+b"`` (to read back what was written) or ``"w"`` (text, UTF-8).
    :raises OSError: when writing, syncing or renaming fails (``ENOSPC``...): the same ``errno``, with a message and
        ``filename`` naming ``path``; the temporary file is removed and ``path`` is untouched.
    """
    if mode not in ("wb", "w+b", "w"):
        raise ValueError(f"atomic_write mode must be 'wb', 'w+b' or 'w', got {mode!r}")
    path = Path(path)
    directory = path.parent
    remove_stale_temporaries(path)
    temp = directory / f".{path.name}.{_host()}.{os.getpid()}.{secrets.token_hex(4)}{TEMP_SUFFIX}"
    try:
        # O_EXCL: never follow or reuse anything already there; 0o666 & ~umask, as open(path, "w") would create it.
        access = os.O_RDWR if "+" in mode else os.O_WRONLY
        fd = os.open(temp, access | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o666)
    except OSError as exc:
        raise OSError(exc.errno, f"cannot write {path}: {exc.strerror or exc}", str(path)) from exc
    try:
        encoding = "utf-8" if mode == "w" else None  # binary modes take no encoding (None is fdopen's default)
        with os.fdopen(fd, mode, encoding=encoding) as file:
            yield file
            file.flush()
            os.fsync(file.fileno())
        os.replace(temp, path)
    except BaseException as exc:
        try:
            os.unlink(temp)
        except OSError:
            pass
        if isinstance(exc, OSError):
            raise OSError(
                exc.errno, f"cannot write {path} (the previous file, if any, is kept): {exc.strerror or exc}", str(path)
            ) from exc
        raise
    _fsync_dir(directory)


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> None:
    """
    Write ``data`` to ``path`` with :func:`atomic_write`.

    :param path: The file to write.
    :param data: Its new content.
    """
    with atomic_write(path) as file:
        file.write(data)


def write_text_atomic(path: str | os.PathLike[str], text: str, encoding: str = "utf-8") -> None:
    """
    Write ``text`` to ``path`` with :func:`atomic_write` (a crash leaves the old file or the new one, never part).

    :param path: The file to write.
    :param text: Its new content.
    :param encoding: The text encoding.
    """
    write_bytes_atomic(path, text.encode(encoding))
