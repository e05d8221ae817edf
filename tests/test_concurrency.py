"""Threads chosen deliberately, and one writer per run / results directory."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from helpers import process_running

from broil.io import HOLDER_NAME, DirectoryBusy, exclusive_directory
from pg import Config, train
from pg.threads import check_threads, torch_threads

BROIL = [sys.executable, "-m", "broil.app.cli"]


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "two"])
def test_threads_must_be_a_positive_integer(bad):
    with pytest.raises((ValueError, TypeError)):
        check_threads(bad)


@pytest.mark.slow
def test_training_runs_on_the_threads_asked_for_and_restores_them():
    before = torch.get_num_threads()
    seen = []
    config = Config(env="CartPole-v1", epochs=1, steps_per_epoch=100)
    for threads, expected in ((1, 1), (2, 2), (None, before)):
        train(config, progress=False, threads=threads,
              epoch_callback=lambda actor, epoch: seen.append(torch.get_num_threads()))
        assert seen[-1] == expected
        assert torch.get_num_threads() == before
    with torch_threads(1):
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == before


def wait_for(path: Path, proc: subprocess.Popen, seconds: float = 60.0) -> None:
    deadline = time.monotonic() + seconds
    while not path.exists():
        if proc.poll() is not None:
            raise AssertionError(f"writer exited early: {proc.communicate()}")
        if time.monotonic() > deadline:
            raise AssertionError(f"{path} never appeared")
        time.sleep(0.05)


def test_a_second_writer_is_refused_with_the_holders_name(tmp_path):
    holder = subprocess.Popen([sys.executable, "-c", (
        "import sys, time; from broil.io import exclusive_directory\n"
        f"with exclusive_directory({str(tmp_path)!r}):\n    time.sleep(30)")])
    try:
        wait_for(tmp_path / HOLDER_NAME, holder)
        with pytest.raises(DirectoryBusy, match=f"pid {holder.pid}"):
            with exclusive_directory(tmp_path):
                pass
    finally:
        holder.kill()
        holder.wait()
    with exclusive_directory(tmp_path):  # a killed holder leaves the lock free
        assert json.loads((tmp_path / HOLDER_NAME).read_text())["pid"] != holder.pid
    assert not (tmp_path / HOLDER_NAME).exists()


def test_a_lock_outliving_its_holder_says_so(tmp_path):
    """A lock held after its recorded holder died (a process that inherited the
    descriptor holds it): the refusal says the named holder has exited (its record names
    a pid that no longer runs) rather than blaming it."""
    from filelock import FileLock

    from broil.io import LOCK_NAME, write_json

    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    dead_pid = int(gone.stdout)
    workers_lock = FileLock(tmp_path / LOCK_NAME)  # another open file: conflicts like a child's
    with workers_lock:
        write_json(tmp_path / HOLDER_NAME, {"pid": dead_pid, "host": socket.gethostname(),
                                            "command": ["broil", "sweep"],
                                            "started": "2026-12-17 10:00:00"})
        with pytest.raises(DirectoryBusy, match=f"pid {dead_pid} .*has exited, but "
                                                "another one that inherited its lock"):
            with exclusive_directory(tmp_path):
                pass
        write_json(tmp_path / HOLDER_NAME, {"pid": os.getpid(), "host": socket.gethostname(),
                                            "command": ["broil", "sweep"],
                                            "started": "2026-12-17 10:00:00"})
        with pytest.raises(DirectoryBusy) as refused:  # a live holder: no such remark
            with exclusive_directory(tmp_path):
                pass
        assert "has exited" not in str(refused.value)


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
@pytest.mark.parametrize("start_method", ["fork", "spawn", "forkserver"])
def test_pool_workers_exit_when_their_parent_is_killed(start_method):
    """A plain ProcessPoolExecutor's workers wait forever once their parent is killed;
    broil.processes.worker_pool's end, under every start method."""
    parent = subprocess.Popen([sys.executable, "-c", (
        "import multiprocessing, os, sys, time\n"
        "from broil.processes import worker_pool\n"
        f"pool = worker_pool(1, multiprocessing.get_context({start_method!r}))\n"
        "assert pool.submit(sum, [1, 2]).result() == 3\n"
        "print(pool.submit(os.getpid).result(), flush=True)\n"
        "pool.submit(time.sleep, 120)\n"
        "time.sleep(120)\n")], stdout=subprocess.PIPE, text=True)
    try:
        worker = int(parent.stdout.readline())
        assert process_running(worker)
        parent.kill()  # SIGKILL to the parent alone: no cleanup of its own runs
        parent.wait()
        deadline = time.monotonic() + 20
        while process_running(worker) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not process_running(worker), "the orphaned worker is still running"
    finally:
        parent.kill()
        parent.wait()
        parent.stdout.close()


def test_a_second_agreement_table_on_one_folder_is_refused(tmp_path):
    from broil.app.agreement import agreement_table

    with exclusive_directory(tmp_path):  # the first table's lock
        with pytest.raises(DirectoryBusy, match="in use by another writer"):
            agreement_table(tmp_path, envs=("lava",), methods=("ppo",), alphas=(0.5,),
                            lams=(1.0,), log=lambda *a: None)
    assert not list(tmp_path.glob("lava-*"))  # refused before any work


@pytest.mark.slow
def test_two_broil_pg_on_one_directory(tmp_path):
    out = tmp_path / "run"
    first = subprocess.Popen(BROIL + ["pg", "--env", "CartPole-v1", "--epochs", "200",
                                      "--steps-per-epoch", "400", "--checkpoint-every",
                                      "1000", "--no-progress", "--out", str(out)],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wait_for(out / HOLDER_NAME, first)
        second = subprocess.run(BROIL + ["pg", "--env", "CartPole-v1", "--lam", "0.1",
                                         "--epochs", "1", "--steps-per-epoch", "100",
                                         "--no-progress", "--out", str(out)],
                                capture_output=True, text=True, timeout=120)
        assert first.poll() is None, "the first run must still be running"
        assert second.returncode == 2
        assert "in use by another writer" in second.stderr
        assert f"pid {first.pid}" in second.stderr
        assert "Traceback" not in second.stderr
        # the second writer changed nothing: the config is the first run's
        assert json.loads((out / "config.json").read_text())["lam"] == 0.5
    finally:
        first.kill()
        first.wait()


@pytest.mark.slow
def test_two_pipelines_with_different_settings_on_one_directory(tmp_path):
    quick = ["--brex-steps", "1000", "--brex-chains", "2", "--lp-lams", "3",
             "--eval-episodes", "2", "--no-progress", "--out", str(tmp_path)]
    first = subprocess.Popen(BROIL + ["pipeline", "--lam", "0.5", "--pg-epochs", "12",
                                      "--pg-steps-per-epoch", "1000"] + quick,
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    wait_for(tmp_path / HOLDER_NAME, first)
    second = subprocess.run(BROIL + ["pipeline", "--lam", "0.2", "--pg-epochs", "2",
                                     "--pg-steps-per-epoch", "200"] + quick,
                            capture_output=True, text=True, timeout=120)
    log, _ = first.communicate(timeout=300)
    assert first.returncode == 0, log
    assert second.returncode == 2, second.stdout + second.stderr
    assert "in use by another writer" in second.stderr
    assert "Traceback" not in second.stderr
    # what is on disk is the first pipeline's, complete and consistent
    settings = json.loads((tmp_path / "ppo" / "pipeline_settings.json").read_text())
    assert settings["lam"] == 0.5 and settings["pg_epochs"] == 12
    assert json.loads((tmp_path / "ppo" / "config.json").read_text())["lam"] == 0.5
    assert json.loads((tmp_path / "summary.json").read_text())["config"]["lam"] == 0.5
    assert not (tmp_path / HOLDER_NAME).exists()
