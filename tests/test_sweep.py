"""MuJoCo reward posteriors, and resumable alpha x lam sweeps (local and Ray)."""

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from helpers import group_processes

from broil.envs.posteriors import ANT, CHEETAH, locomotion_features
from broil.envs.wrappers import FeatureReward
from broil.risk import cvar
from pg.sweep import SweepSpec, aggregate, sweep

TINY = {"epochs": 2, "steps_per_epoch": 200, "n_envs": 2, "train_pi_iters": 2,
        "train_v_iters": 2, "checkpoint_every": 1}


@pytest.mark.parametrize("env_id", ["HalfCheetah-v5", "Ant-v5"])
def test_unit_weights_give_back_the_environment_reward(env_id):
    env = FeatureReward(gym.make(env_id), locomotion_features)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(30):
        _, _, terminated, truncated, info = env.step(rng.uniform(-1, 1, env.action_space.shape))
        phi = info["features"]
        assert phi @ [1.0, 1.0, 1.0] == pytest.approx(info["true_reward"], rel=1e-6, abs=1e-6)
        v = info["x_velocity"]
        assert phi[0] == max(v, 0) and phi[1] == min(v, 0)
        if terminated or truncated:
            env.reset()


def test_features_times_weights_is_the_piecewise_reward():
    info = {"x_velocity": -2.0, "reward_ctrl": -0.3}
    phi = locomotion_features(None, None, None, 0.0, info)
    for fw, bw in [(1.0, -3.0), (1.0, 5.0), (0.5, 2.0)]:
        assert phi @ [fw, bw, 1.0] == pytest.approx(bw * -2.0 - 0.3)
    info = {"x_velocity": 1.5, "reward_ctrl": -0.1, "reward_contact": -0.2,
            "reward_survive": 1.0}
    phi = locomotion_features(None, None, None, 0.0, info)
    assert phi @ [2.0, -7.0, 1.0] == pytest.approx(2.0 * 1.5 - 0.1 - 0.2 + 1.0)


def test_posterior_mean_prefers_backwards_and_cvar_forwards():
    for spec in (CHEETAH, ANT):
        W, p = spec.posterior.weights, spec.posterior.probs
        forward, backward = W @ [1.0, 0, 0], W @ [0, -1.0, 0]  # speed 1 either way
        assert backward @ p > forward @ p  # the mean prefers running backwards
        assert cvar(forward, p, 0.9) > cvar(backward, p, 0.9)  # CVaR prefers forwards


def spec(**kw):
    return SweepSpec(**{"env": "CartPole-v1", "posterior": "cartpole", "alphas": (0.5, 0.95),
                        "lams": (0.0, 1.0), "seeds": 1, "config": TINY, "eval_episodes": 2}
                     | kw)


def test_local_sweep_runs_the_grid_and_skips_finished_runs(tmp_path):
    logs = []
    rows = sweep(spec(), tmp_path, workers=2, log=logs.append)
    assert len(rows) == 4 and {(r["alpha"], r["lam"]) for r in rows} == {
        (0.5, 0.0), (0.5, 1.0), (0.95, 0.0), (0.95, 1.0)}
    assert all((Path(r["run_dir"]) / "result.json").exists() for r in rows)
    assert any("done 4 / running 0 / left 0" in line for line in logs)
    assert json.loads((tmp_path / "results.json").read_text()) == rows
    agg = aggregate(rows)
    assert len(agg) == 4 and all(r["episode_cvar"] <= r["episode_expected_return"] + 1e-9
                                 for r in agg)
    # best.json: at each (alpha, lam) the seed's run whose lam * E + (1 - lam) * CVaR is
    # the largest of its alpha's runs
    best = json.loads((tmp_path / "best.json").read_text())
    assert len(best) == 4
    for row in best:
        group = [r for r in rows if r["alpha"] == row["alpha"]]
        values = [row["lam"] * r["episode_expected_return"] + (1 - row["lam"])
                  * r["episode_cvar"] for r in group]
        assert row["episode_objective"] == pytest.approx(max(values))
        assert row["run_dir"] == group[int(np.argmax(values))]["run_dir"]
    logs.clear()
    again = sweep(spec(), tmp_path, log=logs.append)
    assert again == rows and "4 done, 0 to run" in logs[0]
    with pytest.raises(ValueError, match="other settings"):
        sweep(spec(eval_episodes=3), tmp_path)


@pytest.mark.slow
def test_ray_backend_on_a_local_ray(tmp_path):
    pytest.importorskip("ray")
    rows = sweep(spec(), tmp_path, backend="ray")
    assert len(rows) == 4 and all(np.isfinite(r["episode_cvar"]) for r in rows)


@pytest.mark.slow
def test_killed_sweep_restarts_without_losing_or_repeating_runs(tmp_path):
    slow = dict(TINY, epochs=6)
    script = (
        "import sys; from pg.sweep import SweepSpec, sweep\n"
        f"s = SweepSpec(env='CartPole-v1', posterior='cartpole', alphas=(0.5, 0.9, 0.95),"
        f" lams=(0.0, 1.0), seeds=1, config={slow!r}, eval_episodes=2)\n"
        f"sweep(s, {str(tmp_path)!r}, workers=1)\n")
    proc = subprocess.Popen([sys.executable, "-c", script], start_new_session=True)
    deadline = time.time() + 240
    while time.time() < deadline and len(list(tmp_path.glob("*/result.json"))) < 2:
        time.sleep(0.2)
    proc.kill()  # the parent alone (as `kill -9 PID` would), mid-sweep, probably mid-run
    proc.wait()
    try:  # its orphaned workers end themselves (broil.processes.worker_pool)
        deadline = time.time() + 60
        while group_processes(proc.pid) and time.time() < deadline:
            time.sleep(0.1)
        assert not group_processes(proc.pid), "the killed sweep's workers are still running"
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)  # whatever is left, if the test failed
    finished = {p.parent.name: p.stat().st_mtime_ns for p in tmp_path.glob("*/result.json")}
    assert 2 <= len(finished) < 6
    metrics = {name: (tmp_path / name / "metrics.csv").read_bytes() for name in finished}
    s = SweepSpec(env="CartPole-v1", posterior="cartpole", alphas=(0.5, 0.9, 0.95),
                  lams=(0.0, 1.0), seeds=1, config=slow, eval_episodes=2)
    logs = []
    rows = sweep(s, tmp_path, workers=1, log=logs.append)
    assert len(rows) == 6 and f"{len(finished)} done" in logs[0]
    for name, mtime in finished.items():  # finished runs were neither rerun nor rewritten
        assert (tmp_path / name / "result.json").stat().st_mtime_ns == mtime
        assert (tmp_path / name / "metrics.csv").read_bytes() == metrics[name]
    for r in rows:
        history = (Path(r["run_dir"]) / "metrics.csv").read_text().strip().splitlines()
        assert len(history) == 1 + 6  # header + every epoch exactly once


def test_bad_sweep_specs():
    with pytest.raises(ValueError, match="alpha"):
        SweepSpec(alphas=(1.0,))
    with pytest.raises(ValueError, match="unknown"):
        SweepSpec(config={"epoch": 3})
    with pytest.raises(ValueError, match="must not set"):
        SweepSpec(config={"lam": 0.3})
    with pytest.raises(ValueError, match="backend"):
        sweep(spec(), "/tmp/nowhere", backend="slurm")


def test_a_sweep_resumes_under_an_equivalent_spec(tmp_path):
    """A spec that leaves a training field at its default and one that states it are the
    same sweep (the command line states every field)."""
    sweep(spec(), tmp_path, workers=1, log=lambda *a: None)
    stated = spec(config=dict(TINY, gamma=0.99, hidden=(64, 64)))
    logs = []
    assert len(sweep(stated, tmp_path, log=logs.append)) == 4 and "4 done" in logs[0]
    with pytest.raises(ValueError, match="other settings"):
        sweep(spec(config=dict(TINY, gamma=0.9)), tmp_path)


def test_batches_split_the_runs_left_as_evenly_as_can_be():
    from pg.sweep import batches

    assert batches(list(range(7)), 3) == [[0, 1, 2], [3, 4], [5, 6]]
    assert batches(list(range(8)), 4) == [[0, 1, 2, 3], [4, 5, 6, 7]]
    assert batches([0], 4) == [[0]] and batches([], 4) == []
    with pytest.raises(ValueError, match="agents_per_process must be at least 1"):
        sweep(spec(), "/tmp/nowhere", agents_per_process=0)


def test_a_batched_sweep_gives_the_runs_of_one_run_per_process(tmp_path):
    """4 CartPole runs as one batch of agents in one process, against one pg.train per
    run: the same episodes (discrete actions; weights agree to float32 round-off)."""
    one = sweep(spec(), tmp_path / "one", workers=1, agents_per_process=1,
                log=lambda *a: None)
    logs = []
    batched = sweep(spec(), tmp_path / "batched", workers=1, agents_per_process=4,
                    log=logs.append)
    assert "done 4 / running 0 / left 0" in logs[-1]
    for a, b in zip(one, batched, strict=True):
        assert (a["alpha"], a["lam"], a["seed"]) == (b["alpha"], b["lam"], b["seed"])
        for key in ("true_return", "episode_expected_return", "episode_cvar"):
            assert b[key] == pytest.approx(a[key], rel=1e-6), key
        assert (Path(b["run_dir"]) / "checkpoint.pt").exists()


def test_every_alpha_of_the_mujoco_grid_is_a_different_objective():
    """The locomotion posterior: forward is safe by construction (every hypothesis weighs
    forward speed 1), and running backward has a different CVaR at each alpha of Figures
    12-13 (three atoms made alpha >= 0.9 one objective), hand-checked against the normal
    N(3, 2^2) the atoms discretise: CVaR_alpha = 3 - 2 pdf(z) / (1 - alpha) at the
    (1 - alpha) quantile z, to the discretisation's error (at alpha 0.99 the tail is one
    atom: its value)."""
    from statistics import NormalDist

    ALPHAS_OF_THE_GRID = SweepSpec.__dataclass_fields__["alphas"].default  # Figures 12-13
    assert ALPHAS_OF_THE_GRID == (0.0, 0.3, 0.5, 0.8, 0.9, 0.95, 0.99)
    for spec in (CHEETAH, ANT):
        W, p = spec.posterior.weights, spec.posterior.probs
        assert np.all(W[:, 0] == 1.0) and np.all(W[:, 2] == 1.0)
        backward = W @ [0, -1.0, 0]  # the return of unit speed backwards, per hypothesis
        values = [cvar(backward, p, a) for a in ALPHAS_OF_THE_GRID]
        assert np.all(np.diff(values) < -0.05)  # each alpha strictly more pessimistic
        normal = NormalDist()
        for alpha, value in zip(ALPHAS_OF_THE_GRID, values, strict=True):
            z = normal.inv_cdf(1 - alpha) if alpha > 0 else None
            expected = 3.0 if z is None else 3.0 - 2.0 * normal.pdf(z) / (1 - alpha)
            if alpha == 0.99:  # the tail is the worst atom alone, at the 0.005 quantile
                expected = 3.0 + 2.0 * normal.inv_cdf(0.005)
            assert value == pytest.approx(expected, abs=0.06), alpha


def test_a_sweep_made_under_another_definition_of_its_posterior_is_refused(tmp_path):
    """The three-atom locomotion posterior of before and today's 100 atoms share a name:
    a sweep folder remembers the weights, so runs of both never mix in one table."""
    sweep(spec(), tmp_path, workers=1, log=lambda *a: None)
    marker = json.loads((tmp_path / "sweep.json").read_text())
    marker["posterior_record"]["weights"][0][0] += 1.0
    (tmp_path / "sweep.json").write_text(json.dumps(marker))
    with pytest.raises(ValueError, match="another definition of its posterior"):
        sweep(spec(), tmp_path, log=lambda *a: None)


def test_best_of_lam_sweeps_by_hand():
    """Rows written by hand: at lam 0 the risk term decides (CVaR 5 against -10 keeps lam
    0's run; the entropic risk 0 against 3 takes lam 1's), at lam 1 the mean (10 > 1)."""
    from pg.sweep import best_of_lam_sweeps

    rows = [{"alpha": 0.5, "lam": 0.0, "seed": 0, "run_dir": "l0", "episode_expected_return":
             1.0, "episode_cvar": 5.0, "episode_erm": 0.0},
            {"alpha": 0.5, "lam": 1.0, "seed": 0, "run_dir": "l1", "episode_expected_return":
             10.0, "episode_cvar": -10.0, "episode_erm": 3.0}]
    cvar = best_of_lam_sweeps(rows)
    assert [(r["lam"], r["run_dir"], r["episode_objective"]) for r in cvar] == [
        (0.0, "l0", 5.0), (1.0, "l1", 10.0)]
    erm = best_of_lam_sweeps(rows, risk="erm")
    assert [(r["lam"], r["run_dir"], r["episode_objective"]) for r in erm] == [
        (0.0, "l1", 3.0), (1.0, "l1", 10.0)]
    with pytest.raises(ValueError, match="risk"):
        best_of_lam_sweeps(rows, risk="var")
