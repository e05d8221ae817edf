"""Atomic file writes: a result is either fully written or not there at all."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np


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


def save_npz(path, **arrays) -> Path:
    """``np.savez`` written atomically (temporary file, then rename)."""
    return atomic_write(path, lambda fh: np.savez(fh, **arrays), ".npz")


def write_json(path, data) -> Path:
    """JSON written atomically; numpy arrays and scalars become lists and numbers."""
    text = json.dumps(data, indent=2, default=_json_default).encode()
    return atomic_write(path, lambda fh: fh.write(text), ".json")


def _json_default(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return str(obj)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
