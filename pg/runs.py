"""Run directories: config, metrics CSV, checkpoints, the saved policy, evaluation.

    RUN_DIR/config.json      the flat training config
    RUN_DIR/metrics.csv      one row per epoch (rewritten atomically every epoch)
    RUN_DIR/checkpoint.pt    networks, optimisers, random states and history (every N epochs)
    RUN_DIR/policy.pt        the trained actor and what is needed to rebuild it
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import torch

from broil.io import atomic_write, write_json


def save_torch(path, obj) -> Path:
    return atomic_write(path, lambda fh: torch.save(obj, fh), ".pt")


def load_torch(path):
    return torch.load(path, map_location="cpu", weights_only=False)


def write_metrics(path, history: list[dict]) -> Path:
    if not history:
        return Path(path)
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(history[0]))
    writer.writeheader()
    writer.writerows(history)
    data = buffer.getvalue().encode()
    return atomic_write(path, lambda fh: fh.write(data), ".csv")


def read_metrics(path) -> list[dict]:
    with open(path, newline="") as fh:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(fh)]


def write_config(run_dir: Path, config: dict) -> Path:
    return write_json(Path(run_dir) / "config.json", config)
