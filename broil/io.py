"""Atomic file writes (a result is either fully written or not there at all), and
reading saved files back with one clear error for a missing, damaged or foreign one."""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import re
import socket
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
from filelock import FileLock, Timeout


def atomic_write(path, write, suffix: str = "") -> Path:
    """Call ``write(binary_file)`` on a temporary file beside ``path``, then rename it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix)
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the usual mode
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return path


def sha256_of(path) -> str:
    """The hex sha256 of a file's bytes, read in 1 MiB blocks."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def save_npz(path, **arrays) -> Path:
    """``np.savez`` written atomically (temporary file, then rename)."""
    return atomic_write(path, lambda fh: np.savez(fh, **arrays), ".npz")


def write_json(path, data, compact: bool = False) -> Path:
    """JSON written atomically; numpy arrays and scalars become lists and numbers.
    ``compact``: on one line without spaces (rows committed beside a figure), else indented."""
    layout = dict(separators=(",", ":")) if compact else dict(indent=2)
    text = json.dumps(data, default=_json_default, **layout).encode()
    return atomic_write(path, lambda fh: fh.write(text), ".json")


def _json_default(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return str(obj)


# ----------------------------------------------------------------- reading saved files
@contextmanager
def reading(path, what: str, fix: str = "delete it and rerun what wrote it"):
    """Turn whatever decoding ``path`` raises into one ``ValueError`` that names the file,
    says what is wrong with it (missing, empty, refused as not plain data, or damaged)
    and ends with ``fix``, what to do about it.

    Wrap only the decoding (``torch.load``, ``np.load``, ``json.loads`` and rebuilding the
    object from what was read): everything raised inside is blamed on the file.
    """
    path = Path(path)
    try:
        yield path
    except Exception as exc:  # damaged bytes can make a decoder raise almost anything
        raise ValueError(_what_is_wrong(path, what, fix, exc)) from exc


def _what_is_wrong(path: Path, what: str, fix: str, exc: Exception) -> str:
    if isinstance(exc, FileNotFoundError):
        return f"{path} is missing (no {what} there)"
    if path.is_file() and path.stat().st_size == 0:
        return f"{path} is empty, not a {what}: {fix}"
    if _refused_as_not_plain(path, exc):
        wanted = re.search(r"GLOBAL (\S+) was not", str(exc))  # what torch was asked to build
        return (f"{path} is not a plain {what}: it holds objects other than tensors, arrays, "
                "numbers, strings and lists or dicts of them"
                + (f" ({wanted.group(1)})" if wanted else "") + ", which could run code when "
                "loaded, so it was refused and nothing in it was run (it was written by an "
                f"older broil, or by something else): {fix}")
    unsupported = re.search(r"Unsupported [^.\n]*", str(exc))  # torch's telling line
    reason = (unsupported.group(0) if unsupported
              else (str(exc).strip().splitlines() or [""])[0].split(". ")[0][:160])
    return (f"{path} is damaged (truncated or overwritten) or not a {what} "
            f"({type(exc).__name__}{': ' + reason if reason else ''}): {fix}")


def _refused_as_not_plain(path: Path, exc: Exception) -> bool:
    """Whether ``torch.load(weights_only=True)`` or ``np.load(allow_pickle=False)``
    refused to unpickle an object. Both refuse before building it (so "nothing in it was
    run" is true); numpy also says "pickled" of any file it cannot place, which is
    foreign, not pickled, unless it starts like a pickle, an .npz or an .npy."""
    if isinstance(exc, pickle.UnpicklingError):
        return "Unsupported global" in str(exc)  # not a bad opcode: that is damage
    if isinstance(exc, ValueError) and "pickle" in str(exc):
        with open(path, "rb") as fh:
            head = fh.read(2)
        return head[:1] == b"\x80" or head in (b"PK", b"\x93N")  # pickle, .npz, .npy
    return False


def read_json(path, what: str, fix: str = "delete it and rerun what wrote it"):
    """The JSON in ``path``; ``ValueError`` naming it if it cannot be read (``reading``)."""
    with reading(path, what, fix):
        return json.loads(Path(path).read_text())


def read_npz(path, keys, optional=()) -> dict[str, np.ndarray]:
    """The arrays ``keys`` of the ``.npz`` archive ``path``, and those of ``optional`` that
    it holds, read in full so that a damaged member fails here. ``np.load`` keeps
    ``allow_pickle=False``: object arrays are refused, never unpickled. Call it inside
    ``reading``, which names the file in the error. ``ValueError`` when the file is a
    single ``.npy`` array or lacks one of ``keys``."""
    data = np.load(path)
    if isinstance(data, np.ndarray):
        raise ValueError("it holds a single .npy array, not an .npz archive")
    with data:
        missing = [key for key in keys if key not in data.files]
        if missing:
            raise ValueError(f"it has no array named {', '.join(missing)}")
        return {key: data[key] for key in [*keys, *(k for k in optional if k in data.files)]}


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


class DirectoryBusy(ValueError):
    """Another process is writing to the directory (``exclusive_directory``)."""


LOCK_NAME = ".broil.lock"
HOLDER_NAME = ".broil.lock.json"


@contextmanager
def exclusive_directory(path, timeout: float = 0.0):
    """Hold the write lock of a run / results directory for the block.

    One writer at a time: a second one waits up to ``timeout`` seconds (0: not at all)
    and then raises ``DirectoryBusy`` naming the holder (pid, host, command, start time),
    which ``HOLDER_NAME`` records. The lock is an OS file lock (``filelock``), so a killed
    holder releases it; its stale record is simply overwritten. Files inside are written
    atomically (``atomic_write``), so readers see a complete old or new file, never a mix.
    """
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    lock = FileLock(path / LOCK_NAME)
    try:
        lock.acquire(timeout=timeout)
    except Timeout:
        raise DirectoryBusy(f"{path} is in use by another writer ({_holder(path)}): wait "
                            "for it to finish, or write to another directory") from None
    try:
        write_json(path / HOLDER_NAME, {
            "pid": os.getpid(), "host": socket.gethostname(), "command": sys.argv,
            "started": time.strftime("%Y-%m-%d %H:%M:%S")})
        yield path
    finally:
        (path / HOLDER_NAME).unlink(missing_ok=True)
        lock.release()


def _holder(path: Path) -> str:
    try:
        h = json.loads((path / HOLDER_NAME).read_text())
        text = (f"pid {h['pid']} on {h['host']}, since {h['started']}: "
                f"{' '.join(map(str, h['command']))}")
    except (OSError, ValueError, KeyError, TypeError):
        return "holder unknown"
    if h["host"] == socket.gethostname() and not _alive(h["pid"]):
        # the lock outlived its recorder: a process that inherited the descriptor (a child
        # forked by code that bypasses filelock's fork hooks, or an older filelock) holds it
        text += ("; that process has exited, but another one that inherited its lock "
                 "still holds it and may still be writing")
    return text


def _alive(pid) -> bool:
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except (PermissionError, ValueError, TypeError, OverflowError):
        return True  # someone else's process, or not a pid we can judge: assume alive
    return True
