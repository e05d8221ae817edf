"""Run directories stand alone: every writer's run reopens with `broil evaluate`; roll-outs
are seeded; metric names say what they are."""

import importlib
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from broil import RewardPosterior
from broil.app.cli import main
from broil.app.pipeline import PipelineConfig, rollouts, run_pipeline, train_pointbot
from broil.envs.posteriors import (
    CARTPOLE,
    FEATURES,
    POINTBOT,
    PosteriorSpec,
    pointbot_brex_spec,
    register_features,
)
from pg import Config, evaluate, load_run, train
from pg.runs import read_metrics
from pg.sweep import SweepSpec, sweep

FIGURES = Path(__file__).resolve().parents[1] / "paper_figures"
TINY = dict(epochs=1, steps_per_epoch=200, n_envs=2, train_pi_iters=2, train_v_iters=2,
            hidden=(8, 8))


def _figure_module(name, monkeypatch):
    monkeypatch.syspath_prepend(str(FIGURES))
    module = importlib.import_module(name)
    monkeypatch.setattr(module, "settings", lambda quick, *algo: dict(epochs=1,
                                                                     steps_per_epoch=200))
    return module


def _runs_of_every_writer(root: Path, monkeypatch) -> dict[str, Path]:
    """One tiny run directory from each place the project writes runs."""
    runs = {}
    runs["broil pg"] = root / "pg"
    assert main(["pg", "--epochs", "1", "--steps-per-epoch", "200", "--no-progress",
                 "--out", str(runs["broil pg"])]) == 0
    run_pipeline(root / "pipeline", PipelineConfig(
        brex_steps=1_000, brex_chains=2, lp_lams=2, pg_epochs=1, pg_steps_per_epoch=200,
        eval_episodes=1), log=lambda *a: None, progress=False)
    runs["pipeline (B-REX posterior made in code)"] = root / "pipeline" / "ppo"
    sweep(SweepSpec(env="CartPole-v1", posterior="cartpole", alphas=(0.9,), lams=(0.5,),
                    seeds=1, config=TINY, eval_episodes=1), root / "sweep", workers=1,
          log=lambda *a: None)
    runs["broil sweep / Figures 12-13"] = root / "sweep" / "a0.9-l0.5-s0"
    monkeypatch.chdir(root)
    cartpole = _figure_module("cartpole_runs", monkeypatch)
    runs["Figures 1-2"] = root / cartpole._train_one((0.95, 0.5, 0, True))
    pointbot = _figure_module("pointbot_runs", monkeypatch)
    runs["Figures 7-11"] = root / pointbot._train_one(
        ("handcrafted", POINTBOT, "PointBotTwoObstacles-v0", "vpg", 0.95, 0.2, 0, True))
    return runs


@pytest.mark.slow
def test_broil_evaluate_reopens_the_run_of_every_writer(tmp_path, monkeypatch, capsys):
    runs = _runs_of_every_writer(tmp_path, monkeypatch)
    for writer, run_dir in runs.items():
        capsys.readouterr()
        assert main(["evaluate", str(run_dir), "--episodes", "1"]) == 0, writer
        saved = json.loads((run_dir / "evaluation.json").read_text())
        assert np.isfinite(saved["episode_cvar"]) and np.isfinite(saved["true_return"]), writer
        assert "episode_cvar" in capsys.readouterr().out, writer


def test_a_run_keeps_its_posterior_not_just_its_name(tmp_path):
    brex = RewardPosterior([[-0.9, -0.1], [-0.6, -0.8]], [0.3, 0.7])
    spec = pointbot_brex_spec(brex, 50.0, name="made-in-code")
    run = train_pointbot(spec, tmp_path / "run", epochs=1, steps_per_epoch=200)
    _, config, saved = load_run(run)
    assert config.posterior == "made-in-code" and saved.feature_fn is spec.feature_fn
    np.testing.assert_array_equal(saved.posterior.weights, spec.posterior.weights)
    np.testing.assert_array_equal(saved.posterior.probs, spec.posterior.probs)
    record = json.loads((run / "config.json").read_text())["posterior_spec"]
    assert record["weights"] == spec.posterior.weights.tolist()


def test_an_unregistered_feature_function_is_named_in_the_error(tmp_path):
    spec = PosteriorSpec("mine", lambda *a: np.array([1.0, 0.0]), CARTPOLE.posterior, ("a", "b"))
    train(Config(**TINY), run_dir=tmp_path, spec=spec, progress=False)
    with pytest.raises(ValueError, match="not registered"):
        evaluate(tmp_path, episodes=1)
    assert evaluate(tmp_path, episodes=1, spec=spec)["episodes"] == 1  # the way out


def test_register_features_refuses_to_rebind_a_name():
    with pytest.raises(ValueError, match="already registered"):
        register_features("cartpole", lambda *a: np.zeros(2))
    assert FEATURES["cartpole"] is CARTPOLE.feature_fn


def test_posterior_record_round_trips():
    again = PosteriorSpec.from_record(json.loads(json.dumps(POINTBOT.to_record())))
    assert again.feature_fn is POINTBOT.feature_fn and again.name == POINTBOT.name
    np.testing.assert_array_equal(again.posterior.weights, POINTBOT.posterior.weights)
    with pytest.raises(ValueError, match="no posterior record"):
        PosteriorSpec.from_record({"name": "x"})


@pytest.fixture(scope="module")
def pendulum_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("pendulum")
    train(Config(**TINY, env="Pendulum-v1", posterior="env", lam=1.0), run_dir=run,
          progress=False)
    return run


def test_same_seed_same_numbers_action_sampling_included(pendulum_run):
    first, again = (evaluate(pendulum_run, episodes=2, seed=7) for _ in range(2))
    other = evaluate(pendulum_run, episodes=2, seed=8)
    assert first["true_return"] == again["true_return"]
    np.testing.assert_array_equal(first["episode_psi"], again["episode_psi"])
    assert other["true_return"] != first["true_return"]


def test_the_pipeline_and_evaluate_share_one_roll_out(tmp_path):
    """The pipeline's PointBot roll-outs and `evaluate` are one loop: same seed, same
    episodes (true returns and feature sums)."""
    run = train_pointbot(POINTBOT, tmp_path / "pb", epochs=1, steps_per_epoch=200)
    eps = rollouts(run, episodes=2, seed=3)
    ev = evaluate(run, episodes=2, seed=3)
    assert np.mean([e["true_return"] for e in eps]) == pytest.approx(ev["true_return"])
    psi = POINTBOT.posterior.returns(np.mean([e["features"] for e in eps], axis=0))
    np.testing.assert_allclose(psi, ev["episode_psi"])
    assert eps[0]["positions"].shape == (eps[0]["length"] + 1, 2)


def test_metric_names_say_discounted_or_episode(pendulum_run):
    header = set(read_metrics(pendulum_run / "metrics.csv")[0])
    assert {"discounted_expected_return", "discounted_cvar", "discounted_var",
            "discounted_objective", "true_return"} <= header
    assert not {"expected_return", "cvar", "var"} & header
    ev = evaluate(pendulum_run, episodes=1)
    for kind in ("episode", "discounted"):
        assert {f"{kind}_{k}" for k in ("expected_return", "cvar", "var", "objective")} <= set(ev)
    # Pendulum's cost is the only feature: undiscounted and discounted sums differ
    assert ev["discounted_expected_return"] > ev["episode_expected_return"]


def test_plots_leave_the_backend_alone(tmp_path):
    import subprocess

    png = str(tmp_path / "x.png")
    script = ("import matplotlib; matplotlib.use('pdf'); import broil.plots as p; "
              f"fig, ax = p.subplots(); ax.plot([0, 1]); p.save_figure(fig, {png!r}); "
              "print(matplotlib.get_backend())")
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "pdf" and (tmp_path / "x.png").stat().st_size > 0


def test_cartpole_alphas_of_one_objective_share_one_run(tmp_path, monkeypatch):
    """CartPole's posterior puts 0.05 on its worse hypothesis, so CVaR at alpha 0.99 is
    CVaR at 0.95 for every policy (the worse hypothesis's return): Figures 1-2 train such
    alphas once, at 0.95, and a different alpha on its own."""
    from broil.risk import cvar

    cartpole = _figure_module("cartpole_runs", monkeypatch)
    monkeypatch.setattr(cartpole, "ROOT", tmp_path / "runs")
    probs = CARTPOLE.posterior.probs
    for returns in np.random.default_rng(0).normal(scale=100.0, size=(20, 2)):
        assert cvar(returns, probs, 0.99) == pytest.approx(cvar(returns, probs, 0.95))
    dirs = cartpole.train_all([(0.95, 0.0, 0, True), (0.99, 0.0, 0, True),
                               (0.9, 0.0, 0, True)], workers=1)
    assert dirs[0] == dirs[1] != dirs[2]
    assert sorted(p.name for p in (tmp_path / "runs" / "quick").iterdir()) == [
        "a0.9-l0-s0", "a0.95-l0-s0"]
    assert json.loads((dirs[1] / "config.json").read_text())["alpha"] == 0.95
