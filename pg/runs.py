"""Run directories: config, metrics CSV, checkpoints, the saved policy, evaluation.

    RUN_DIR/config.json      the flat training config
    RUN_DIR/metrics.csv      one row per epoch (rewritten atomically every epoch)
    RUN_DIR/checkpoint.pt    networks, optimisers, random states and history (every N epochs)
    RUN_DIR/policy.pt        the trained actor and what is needed to rebuild it
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np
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


def read_config(run_dir) -> dict:
    path = Path(run_dir) / "config.json"
    if not path.exists():
        raise ValueError(f"{run_dir} is not a run directory (no config.json)")
    return json.loads(path.read_text())


def to_numpy_state(rng: np.random.Generator) -> dict:
    return rng.bit_generator.state


def from_numpy_state(state: dict) -> np.random.Generator:
    rng = np.random.default_rng()
    rng.bit_generator.state = state
    return rng
