"""Bad input that used to slip through (issue 14), one row per case.

Each row is (what to call, the expected exception or warning, a fragment of its message).
What to call is a function of no arguments, or a list: the argv of ``broil`` run
in-process (``main(argv)``), which must exit with status 2 and print the fragment on
stderr. Every row is fast: the checks run before any work (no MCMC chain, no training).
"""

import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest

from broil import brex as brex_module
from broil.app import cli
from broil.app import pipeline as pipeline_module
from broil.app.commands import pipeline as pipeline_command
from broil.app.commands import sweep as sweep_command
from broil.app.pipeline import PipelineConfig
from broil.brex import check_preferences, sample_posterior, to_posterior
from broil.envs import pointbot_demos
from broil.envs.posteriors import CARTPOLE, POINTBOT, info_phi_features
from broil.envs.wrappers import FeatureReward
from broil.posterior import RewardPosterior
from pg import Config, train, trainer
from pg.sweep import SweepSpec

FEATURES = np.array([[0.0, 1.0], [1.0, 0.0], [2.0, 2.0]])
PREFS = [(0, 1), (1, 2)]
TINY = dict(epochs=1, steps_per_epoch=20, n_envs=1, hidden=(4,))


def brex(**kwargs):
    """``sample_posterior`` on three demonstrations, a short chain unless overridden."""
    return lambda: sample_posterior(FEATURES, PREFS, **({"n_steps": 50, "burn_in": 0} | kwargs))


def first_step(env_id, feature_fn, posterior, name=None):
    def run():
        env = FeatureReward(gym.make(env_id), feature_fn, posterior, name)
        env.reset(seed=0)
        env.step(env.action_space.sample())
    return run


ROWS = {
    # ---------------------------------------------------------------- pg.Config
    "pi_lr negative": (lambda: Config(pi_lr=-1e-3), ValueError, "pi_lr must be positive"),
    "pi_lr zero": (lambda: Config(pi_lr=0), ValueError, "pi_lr must be positive, got 0.0"),
    "pi_lr nan": (lambda: Config(pi_lr=float("nan")), ValueError, "pi_lr must be finite"),
    "vf_lr zero": (lambda: Config(vf_lr=0.0), ValueError, "vf_lr must be positive"),
    "vf_lr nan": (lambda: Config(vf_lr=np.float64("nan")), ValueError,
                  "vf_lr must be finite, got nan"),
    "clip_ratio zero": (lambda: Config(clip_ratio=0.0), ValueError,
                        "clip_ratio must be positive, got 0.0"),
    "target_kl negative": (lambda: Config(target_kl=-0.01), ValueError,
                           "target_kl must be positive, got -0.01"),
    "ent_coef negative": (lambda: Config(ent_coef=-0.01), ValueError,
                          "ent_coef must be at least 0, got -0.01"),
    "ent_coef nan": (lambda: Config(ent_coef=float("nan")), ValueError, "ent_coef"),
    "hidden zero width": (lambda: Config(hidden=(64, 0)), ValueError,
                          "hidden[1] (a layer width) must be at least 1, got 0"),
    "hidden negative width": (lambda: Config(hidden=(-8,)), ValueError,
                              "hidden[0] (a layer width) must be at least 1, got -8"),
    "hidden fractional width": (lambda: Config(hidden=(2.5,)), ValueError,
                                "hidden[0] (a layer width) must be an integer, got 2.5"),
    "seed negative": (lambda: Config(seed=-1), ValueError, "seed must be at least 0, got -1"),
    "epochs fractional": (lambda: Config(epochs=2.5), ValueError,
                          "epochs must be an integer, got 2.5"),
    "gamma out of range": (lambda: Config(gamma=1.5), ValueError,
                           "gamma must be in [0, 1], got 1.5"),
    "env empty": (lambda: Config(env=""), ValueError, "env must be a non-empty string"),
    "numpy value printed plainly": (lambda: Config(pi_lr=np.float64(-0.5)), ValueError,
                                    "pi_lr must be positive, got -0.5"),
    "train: unknown env": (lambda: train(Config(env="Nope-v0", **TINY), progress=False),
                           ValueError, "env must be a registered gymnasium environment id, "
                                       "got 'Nope-v0'"),
    "train: unknown posterior": (lambda: train(Config(posterior="nope", **TINY),
                                               progress=False),
                                 ValueError, "posterior must be one of"),
    "train: posterior the env cannot feed": (
        lambda: train(Config(posterior="pointbot", **TINY), progress=False), ValueError,
        "posterior 'pointbot' (feature function 'info_phi') needs info['phi'], which "
        "environment CartPole-v1 does not provide"),
    "FeatureReward: missing info key": (
        first_step("CartPole-v1", info_phi_features, POINTBOT.posterior, "pointbot"),
        ValueError, "needs info['phi'], which environment CartPole-v1 does not provide"),
    "FeatureReward: features of the wrong length": (
        first_step("CartPole-v1", CARTPOLE.feature_fn, RewardPosterior([[1.0, 2.0, 3.0]])),
        ValueError, "feature function 'cartpole' gives 2 features on environment "
                    "CartPole-v1, the posterior's weights have 3"),
    "SweepSpec: unknown env": (lambda: SweepSpec(env="Nope-v0"), ValueError,
                               "env must be a registered gymnasium environment id"),
    "SweepSpec: unknown posterior": (lambda: SweepSpec(posterior="nope"), ValueError,
                                     "posterior must be one of"),
    # ---------------------------------------------------------------- B-REX
    "beta non-numeric": (brex(beta="high"), ValueError,
                         "beta (the demonstrator's confidence) must be a number, got 'high'"),
    "beta None": (brex(beta=None), ValueError, "beta (the demonstrator's confidence) must "
                                               "be a number, got None"),
    "step_size non-numeric": (brex(step_size="wide"), ValueError,
                              "step_size must be a number, got 'wide'"),
    "step_size nan": (brex(step_size=np.nan), ValueError, "step_size must be finite"),
    "seed non-numeric": (brex(seed="abc"), ValueError, "seed (an integer or a numpy "
                                                       "Generator) must be an integer"),
    "seed fractional": (brex(seed=1.5), ValueError, "must be an integer, got 1.5"),
    "init of the wrong length": (brex(init=[1.0, 0.0, 0.0]), ValueError,
                                 "init must have shape (2,) or (chains=1, 2) for 2 features, "
                                 "got shape (3,)"),
    "n_steps fractional": (brex(n_steps=2.5), ValueError, "n_steps must be an integer, got 2.5"),
    "thin fractional": (brex(thin=1.5), ValueError, "thin must be an integer, got 1.5"),
    "chains fractional": (brex(chains=np.float64(1.5)), ValueError,
                          "chains must be an integer, got 1.5"),
    "bins fractional": (lambda: to_posterior(np.ones((4, 2)), bins=2.5), ValueError,
                        "bins must be an integer, got 2.5"),
    "bins zero": (lambda: to_posterior(np.ones((4, 2)), bins=0), ValueError,
                  "bins must be at least 1, got 0"),
    "preference indices printed plainly": (
        lambda: check_preferences(np.array([[0, 12]]), 3), ValueError,
        "preference 0 = (0, 12) has an index out of range [0, 3)"),
    "uninformative preferences warn": (
        lambda: sample_posterior(np.ones((3, 2)), PREFS, n_steps=50, burn_in=0), UserWarning,
        "the preferences carry no information"),
    # ---------------------------------------------------------------- the command line
    "cli pg: unknown env": (["pg", "--env", "Nope-v0"], SystemExit,
                            "broil pg: error: env must be a registered gymnasium environment "
                            "id, got 'Nope-v0'"),
    "cli pg: unknown posterior": (["pg", "--posterior", "nope"], SystemExit,
                                  "broil pg: error: posterior must be one of"),
    "cli pg: zero learning rate": (["pg", "--pi-lr", "0"], SystemExit,
                                   "broil pg: error: pi_lr must be positive, got 0.0"),
    "cli pg: zero layer width": (["pg", "--hidden", "64,0"], SystemExit,
                                 "hidden[1] (a layer width) must be at least 1, got 0"),
    "cli pg: negative seed": (["pg", "--seed", "-2"], SystemExit,
                              "broil pg: error: seed must be at least 0, got -2"),
    "cli brex: target acceptance above 1": (
        ["brex", "--pointbot", "--adapt", "--target-accept", "1.5"], SystemExit,
        "broil brex: error: target_accept"),
    "cli pg: learned posterior that is not a folder": (
        ["pg", "--posterior", "learned:/nowhere"], SystemExit,
        "broil pg: error: learned posterior '/nowhere' is not a folder"),
    "cli pipeline: a HalfCheetah flag for PointBot": (
        ["pipeline", "--k", "3"], SystemExit, "--k do(es) not apply to --env PointBot-v0"),
    "cli pipeline: one noise level": (
        ["pipeline", "--env", "HalfCheetah-v5", "--noise-levels", "0.5"], SystemExit,
        "noise_levels must hold at least two different levels in [0, 1]"),
    "cli brex: zero bins": (["brex", "--pointbot", "--bins", "0", "--steps", "100000000"],
                            SystemExit, "broil brex: error: --bins must be at least 1, got 0"),
    "cli brex: zero beta": (["brex", "--pointbot", "--beta", "0"], SystemExit,
                            "broil brex: error: beta (the demonstrator's confidence) must be "
                            "positive, got 0.0"),
    "cli sweep: unknown env": (["sweep", "--env", "Nope-v0"], SystemExit,
                               "broil sweep: error: env must be a registered gymnasium"),
    "cli pipeline: zero epochs": (["pipeline", "--quick", "--pg-epochs", "0"], SystemExit,
                                  "broil pipeline: error: pg_epochs must be at least 1, got 0"),
    "cli pipeline: negative seed": (["pipeline", "--seed", "-1"], SystemExit,
                                    "broil pipeline: error: seed must be at least 0, got -1"),
    "cli pipeline: zero cost scale": (["pipeline", "--cost-scale", "0"], SystemExit,
                                      "cost_scale must be positive, got 0.0"),
}


def _never(*args, **kwargs):
    raise AssertionError("work started before the options were checked")


@pytest.mark.parametrize("call, expected, fragment", list(ROWS.values()), ids=list(ROWS))
def test_bad_input(call, expected, fragment, monkeypatch, capsys, tmp_path):
    if isinstance(call, list):  # the command line, in-process; no stage may start
        # where the commands look them up when they run (inside ``run``)
        for module, name in ((brex_module, "sample_posterior"), (pointbot_demos, "demo_set"),
                             (pipeline_module, "run_pipeline"), (sweep_command, "sweep")):
            monkeypatch.setattr(module, name, _never)
        # pg.train looks its names up first, then hands over to _train, which does the work
        monkeypatch.setattr(trainer, "_train", _never)
        with pytest.raises(SystemExit) as info:
            cli.main(call + ["--out", str(tmp_path / "out")])
        message = capsys.readouterr().err
        assert info.value.code == 2, message
        assert not (tmp_path / "out").exists()
    elif expected is UserWarning:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            call()
        message = " ".join(str(w.message) for w in caught if w.category is UserWarning)
    else:
        with pytest.raises(expected) as info:
            call()
        message = str(info.value)
    assert fragment in message, message
    assert "np." not in message and "\n" not in message.rstrip("\n"), message


@pytest.mark.slow
def test_cli_unknown_env_is_one_line_without_traceback(tmp_path):
    """The real program: one error line on stderr, exit status 2, nothing written."""
    proc = subprocess.run([sys.executable, "-m", "broil.app.cli", "pg", "--env", "Nope-v0",
                           "--out", str(tmp_path / "run")], capture_output=True, text=True,
                          cwd=tmp_path, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("broil pg: error: env must be a registered gymnasium")
    assert "Nope-v0" in lines[0] and not (tmp_path / "run").exists()


def test_pipeline_quick_gives_way_to_explicit_options(monkeypatch, tmp_path):
    seen = {}

    def fake_run_pipeline(out, config, progress=True):
        seen["config"] = config
        return {"pg": {"true_return": 0.0, "episode_expected_return": 0.0,
                       "episode_cvar": 0.0, "through": 0.0}}

    monkeypatch.setattr(pipeline_module, "run_pipeline", fake_run_pipeline)
    assert cli.main(["pipeline", "--quick", "--pg-epochs", "7", "--brex-steps", "3000",
                     "--out", str(tmp_path)]) == 0
    config = seen["config"]
    assert config.pg_epochs == 7 and config.brex_steps == 3000  # explicit beats --quick
    quick = pipeline_command.QUICK["PointBot-v0"]
    assert config.lp_lams == quick["lp_lams"]  # the rest stays quick
    assert cli.main(["pipeline", "--out", str(tmp_path)]) == 0
    assert seen["config"] == PipelineConfig()  # no flags: PipelineConfig's defaults


def test_internal_names_still_build_a_config():
    """pg.tabular passes env="tabular" with its own environments: Config accepts any name,
    train looks the gymnasium id up only when it makes the environments itself."""
    assert Config(env="tabular", posterior="tabular").env == "tabular"
    assert Config(n_envs=2, steps_per_epoch=4.0).steps_per_epoch == 4  # 4.0 is an integer
