"""Untrusted and damaged files (issue 14): opening a run directory never runs code from
it, a damaged, empty or foreign file is one ValueError naming it, and the pipeline redoes
a stage whose output was damaged."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from broil import RewardPosterior
from broil.app.pipeline import PipelineConfig, run_pipeline
from broil.brex import BrexResult, sample_posterior
from pg import Config, load_run, train
from pg.runs import load_torch, read_config, save_torch

ROOT = Path(__file__).resolve().parents[1]
TINY = dict(epochs=1, steps_per_epoch=200, n_envs=2, train_pi_iters=2, train_v_iters=2,
            hidden=(8, 8))
TINY_FLAGS = ["--epochs", "1", "--steps-per-epoch", "200", "--n-envs", "2",
              "--train-pi-iters", "2", "--train-v-iters", "2", "--hidden", "8,8"]


class _CreatesAFile:
    """Unpickling this calls ``open(path, "w")``: a stand-in for any code a file could run."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return open, (self.path, "w")


def _broil(*args, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "broil.app.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=120, cwd=cwd)


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """One of each saved file: a tiny CartPole run, a B-REX result and its posterior."""
    root = tmp_path_factory.mktemp("saved")
    train(Config(**TINY), run_dir=root / "run", progress=False)
    res = sample_posterior(np.eye(2), [(0, 1)], n_steps=200, burn_in=0, chains=1,
                           progress=False)
    res.save(root / "chain.npz")
    res.to_posterior(bins=5).save(root / "posterior.npz")
    return root


# ----------------------------------------------------------------- (a) code is not run
@pytest.mark.slow
@pytest.mark.parametrize("name", ["policy.pt", "checkpoint.pt"])
def test_a_crafted_pickle_is_refused_and_not_run(tmp_path, name):
    run, marker = tmp_path / "run", tmp_path / "pwned"
    run.mkdir()
    torch.save({"config": {}, "evil": _CreatesAFile(marker)}, run / name)
    if name == "policy.pt":
        out = _broil("evaluate", run, "--episodes", "1")
    else:
        out = _broil("pg", *TINY_FLAGS, "--no-progress", "--resume", "--out", run)
    assert out.returncode == 2, out.stderr
    assert not marker.exists()
    assert str(run / name) in out.stderr and "is not a plain broil" in out.stderr
    assert "nothing in it was run" in out.stderr and "Traceback" not in out.stderr


def test_resuming_in_code_refuses_a_crafted_checkpoint(tmp_path):
    marker = tmp_path / "pwned"
    torch.save({"evil": _CreatesAFile(marker)}, tmp_path / "checkpoint.pt")
    with pytest.raises(ValueError, match="not a plain broil checkpoint"):
        train(Config(**TINY), run_dir=tmp_path, progress=False, resume=True)
    assert not marker.exists()


def test_a_policy_of_an_older_broil_is_refused_saying_so(saved, tmp_path):
    import gymnasium as gym

    state = torch.load(saved / "run" / "policy.pt", weights_only=True)
    torch.save(state | {"action_space": gym.spaces.Discrete(2)}, tmp_path / "policy.pt")
    with pytest.raises(ValueError, match=r"not a plain broil policy.*Discrete.*older broil"):
        load_run(tmp_path)


def test_saved_runs_hold_plain_data_and_reload(saved):
    for name in ("policy.pt", "checkpoint.pt"):
        state = torch.load(saved / "run" / name, weights_only=True)  # raises if not plain
        assert isinstance(state, dict)
    actor, config, spec = load_run(saved / "run")
    assert config.hidden == (8, 8) and spec.posterior.k >= 1
    assert read_config(saved / "run")["hidden"] == [8, 8]


def test_save_torch_refuses_what_would_not_load(tmp_path):
    with pytest.raises(TypeError, match=r"\['history'\]\[0\]\['x'\] is a float64"):
        save_torch(tmp_path / "x.pt", {"history": [{"x": np.float64(1.0)}]})
    assert not (tmp_path / "x.pt").exists()


def test_np_load_never_allows_pickle():
    sources = [p for d in ("broil", "pg", "lp", "paper_figures", "benchmarks")
               for p in (ROOT / d).rglob("*.py")]
    assert not [p for p in sources if "allow_pickle=True" in p.read_text()]


def test_an_npz_with_object_arrays_is_refused(tmp_path):
    np.savez(tmp_path / "posterior.npz", weights=np.array([[1.0]], dtype=object),
             probs=np.array([1.0]))
    with pytest.raises(ValueError, match="posterior.npz is not a plain saved RewardPosterior"):
        RewardPosterior.load(tmp_path / "posterior.npz")


# ----------------------------------------------------------------- (b) damaged files
LOADERS = {
    "run/checkpoint.pt": lambda p: train(Config(**TINY), run_dir=p.parent, progress=False,
                                         resume=True),
    "run/policy.pt": load_run,
    "posterior.npz": RewardPosterior.load,
    "chain.npz": BrexResult.load,
    "run/config.json": lambda p: read_config(p.parent),
}


def _truncate(path):
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _empty(path):
    path.write_bytes(b"")


def _foreign(path):
    path.write_text("not what you think\n")


@pytest.mark.parametrize("damage", [_truncate, _empty, _foreign], ids=lambda f: f.__name__)
@pytest.mark.parametrize("name", list(LOADERS))
def test_a_damaged_file_is_one_error_naming_it(saved, tmp_path, name, damage):
    # a copy of the saved files, so that every case damages a fresh one
    for src in saved.rglob("*"):
        if src.is_file():
            dst = tmp_path / src.relative_to(saved)
            dst.parent.mkdir(parents=True, exist_ok=True)
            dst.write_bytes(src.read_bytes())
    path = tmp_path / name
    damage(path)
    with pytest.raises(ValueError) as err:
        LOADERS[name](path)
    message = str(err.value)
    assert message.startswith(str(path)), message
    assert any(w in message for w in ("is damaged", "is empty", "is not a plain")), message
    assert ": delete it" in message or ": retrain" in message, message


@pytest.mark.slow
def test_broil_brex_names_a_damaged_demos_file(tmp_path):
    (tmp_path / "demos.npz").write_bytes(b"PK\x03\x04 cut short")
    (tmp_path / "prefs.json").write_text("[[0, 1]]")
    out = _broil("brex", "--demos", tmp_path / "demos.npz", "--prefs",
                 tmp_path / "prefs.json")
    assert out.returncode == 2 and f"{tmp_path / 'demos.npz'} is damaged" in out.stderr


def test_load_torch_says_a_missing_file_is_missing(tmp_path):
    with pytest.raises(ValueError, match="is missing"):
        load_torch(tmp_path / "nothing.pt")


# ----------------------------------------------------------------- (c) the pipeline
@pytest.mark.slow
def test_the_pipeline_redoes_a_stage_whose_output_was_damaged(tmp_path):
    settings = PipelineConfig(brex_steps=1_000, brex_chains=2, lp_lams=2, pg_epochs=1,
                              pg_steps_per_epoch=200, eval_episodes=1)
    logs = []
    run_pipeline(tmp_path, settings, log=logs.append, progress=False)

    _truncate(tmp_path / "posterior.npz")
    logs.clear()
    run_pipeline(tmp_path, settings, log=logs.append, progress=False)
    assert (f"[brex] {tmp_path / 'posterior.npz'} is damaged or missing: running the stage "
            "again") in logs
    assert "[demos] reused" in logs
    assert not {"[brex] reused", "[lp] reused", "[pg] reused"} & set(logs)  # and after it
    assert RewardPosterior.load(tmp_path / "posterior.npz").m >= 1

    _truncate(tmp_path / "ppo" / "policy.pt")  # reused as is, it would break the roll-outs
    logs.clear()
    run_pipeline(tmp_path, settings, log=logs.append, progress=False)
    assert any("ppo/policy.pt is damaged or missing" in line for line in logs), logs
    assert "[lp] reused" in logs and "[pg] reused" not in logs
    load_run(tmp_path / "ppo")


def test_write_json_compact_is_one_line_that_reads_back(tmp_path):
    from broil.io import read_json, write_json

    rows = [{"lam": 0.5, "seed": np.int64(2), "returns": np.array([1.0, -2.5])}]
    expected = [{"lam": 0.5, "seed": 2, "returns": [1.0, -2.5]}]
    for compact in (False, True):
        path = write_json(tmp_path / f"rows-{compact}.json", rows, compact=compact)
        assert read_json(path, "rows") == expected
    text = (tmp_path / "rows-True.json").read_text()
    assert text == '[{"lam":0.5,"seed":2,"returns":[1.0,-2.5]}]'
    assert "\n" in (tmp_path / "rows-False.json").read_text()
