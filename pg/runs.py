"""Run directories: config, metrics CSV, checkpoints, the saved policy, evaluation.

    RUN_DIR/config.json      the flat training config
    RUN_DIR/metrics.csv      one row per epoch (rewritten atomically every epoch)
    RUN_DIR/checkpoint.pt    networks, optimisers, random states and history (every N epochs)
    RUN_DIR/policy.pt        the trained actor and what is needed to rebuild it

The ``.pt`` files hold plain data only (tensors, numbers, strings, bools, None and
dicts, lists and tuples of them) and are read with ``torch.load(weights_only=True)``:
opening a run directory never runs code from it.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np
import torch

from broil.io import atomic_write, read_json, reading, write_json

#: what ``save_torch`` lets into a file, in dicts, lists and tuples: ``torch.load(
#: weights_only=True)`` reads these back without running code (bool is an int)
PLAIN = (torch.Tensor, int, float, str, type(None))


def save_torch(path, obj) -> Path:
    """``torch.save`` atomically, after checking that ``obj`` is plain data (``PLAIN`` in
    dicts, lists and tuples): anything else would make the file refuse to load."""
    _check_plain(obj, "the object")
    return atomic_write(path, lambda fh: torch.save(obj, fh), ".pt")


def _check_plain(obj, where: str) -> None:
    if isinstance(obj, dict):
        for key, value in obj.items():
            _check_plain(key, f"a key of {where}")
            _check_plain(value, f"{where}[{key!r}]")
    elif isinstance(obj, (list, tuple)):
        for i, value in enumerate(obj):
            _check_plain(value, f"{where}[{i}]")
    elif not isinstance(obj, PLAIN) or isinstance(obj, np.generic):  # np.float64 is a float
        raise TypeError(f"{where} is a {type(obj).__name__}: a saved run holds only tensors, "
                        "numbers, strings, None and dicts, lists and tuples of them")


def load_torch(path, what: str = "broil checkpoint",
               fix: str = "delete it and train again"):
    """What ``save_torch`` wrote, unpickling plain data only (``weights_only=True``); a
    file that needs any other object, or a damaged one, is a ``ValueError`` naming it."""
    with reading(path, what, fix):
        return torch.load(path, map_location="cpu", weights_only=True)


def write_metrics(path, history: list[dict]) -> Path:
    """Write the per-epoch rows ``history`` to the CSV file ``path`` (a run's
    ``metrics.csv``; atomically, columns from the first row); nothing when it is empty.
    Returns the path."""
    if not history:
        return Path(path)
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(history[0]))
    writer.writeheader()
    writer.writerows(history)
    data = buffer.getvalue().encode()
    return atomic_write(path, lambda fh: fh.write(data), ".csv")


def read_metrics(path) -> list[dict]:
    """The rows of a ``metrics.csv``, every value a float."""
    with open(path, newline="") as fh:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(fh)]


def write_config(run_dir: Path, config: dict) -> Path:
    """Write ``config`` as the run's ``config.json`` (atomically); returns its path."""
    return write_json(Path(run_dir) / "config.json", config)


def read_config(run_dir: Path) -> dict:
    """``config.json`` of a run; ``ValueError`` naming it when it is damaged or empty."""
    return read_json(Path(run_dir) / "config.json", "run config (JSON)",
                     "delete it, or the run directory, and train again")
