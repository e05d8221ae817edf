"""The command line: tables printed, files written, help and errors a user can read."""

import json
import subprocess
import sys

import pytest

from broil.app.cli import main


def test_lp_prints_table_and_writes_files(tmp_path, capsys):
    assert main(["lp", "--env", "lava", "--alpha", "0.9", "--lam", "0.0",
                 "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "expected_return" in out and "time_in_risk" in out
    data = json.loads((tmp_path / "solution.json").read_text())
    assert data["lam"] == 0.0 and data["time_in_risk"] < 1e-4
    assert (tmp_path / "policy.png").stat().st_size > 1000


def test_frontier_writes_plot(tmp_path, capsys):
    assert main(["frontier", "--env", "pointbot-grid", "--lams", "0,0.5,1",
                 "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "time_in_obstacle" in out and "maxmin" in out
    rows = json.loads((tmp_path / "frontier.json").read_text())["rows"]
    assert [r["lam"] for r in rows] == [0.0, 0.5, 1.0]
    # risk-neutral goes through the obstacle, pure CVaR does not
    assert rows[-1]["time_in_obstacle"] > 1 and rows[0]["time_in_obstacle"] < 1e-3
    assert (tmp_path / "frontier.png").stat().st_size > 1000


def test_help_explains_alpha_and_lam():
    out = subprocess.run([sys.executable, "-m", "broil.app.cli", "lp", "--help"],
                         capture_output=True, text=True, check=True).stdout
    assert "risk-neutral" in out and "risk-averse" in out and "CVaR" in out


@pytest.mark.parametrize("argv, match", [
    (["lp", "--env", "lava", "--alpha", "1.5"], "alpha"),
    (["lp", "--env", "lava", "--lam", "2"], "lam"),
    (["frontier", "--env", "lava", "--lams", "0,x"], "--lams"),
])
def test_bad_input_exits_with_message(argv, match, capsys, tmp_path):
    with pytest.raises(SystemExit) as info:
        main(argv + ["--out", str(tmp_path)])
    assert info.value.code == 2
    assert match in capsys.readouterr().err


def test_brex_pointbot_writes_chain_posterior_and_plots(tmp_path, capsys):
    assert main(["brex", "--pointbot", "--steps", "4000", "--burn-in", "200", "--thin", "5",
                 "--chains", "2", "--no-progress", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "acceptance rate" in out and "rhat" in out and "ess" in out
    for name in ("chain.npz", "posterior.npz", "trace.png", "posterior.png", "summary.json"):
        assert (tmp_path / name).stat().st_size > 0
    from broil import RewardPosterior

    post = RewardPosterior.load(tmp_path / "posterior.npz")
    assert post.k == 2 and post.probs.sum() == pytest.approx(1.0)
    # the demonstrator disliked the obstacle: the inside weight is the more negative
    assert post.mean_weights[0] < post.mean_weights[1]


def test_brex_from_files(tmp_path, capsys):
    import numpy as np

    np.save(tmp_path / "demos.npy", np.array([[3.0, 1.0], [1.0, 2.0], [0.5, 4.0]]))
    (tmp_path / "prefs.csv").write_text("0,1\n1,2\n")
    assert main(["brex", "--demos", str(tmp_path / "demos.npy"), "--prefs",
                 str(tmp_path / "prefs.csv"), "--steps", "2000", "--burn-in", "100",
                 "--no-progress", "--out", str(tmp_path / "out")]) == 0
    assert (tmp_path / "out" / "posterior.npz").exists()
    (tmp_path / "bad.csv").write_text("0,7\n")
    with pytest.raises(SystemExit) as info:
        main(["brex", "--demos", str(tmp_path / "demos.npy"), "--prefs",
              str(tmp_path / "bad.csv"), "--no-progress", "--out", str(tmp_path / "x")])
    assert info.value.code == 2 and "out of range" in capsys.readouterr().err


def test_pg_and_evaluate(tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["pg", "--epochs", "2", "--steps-per-epoch", "400", "--no-progress",
                 "--out", str(run)]) == 0
    assert "evaluation over 10 episodes" in capsys.readouterr().out
    for name in ("config.json", "metrics.csv", "checkpoint.pt", "policy.pt"):
        assert (run / name).exists()
    assert main(["evaluate", str(run), "--episodes", "3"]) == 0
    assert "cvar" in capsys.readouterr().out and (run / "evaluation.json").exists()
    with pytest.raises(SystemExit):  # refuses to overwrite without --resume
        main(["pg", "--epochs", "2", "--steps-per-epoch", "400", "--no-progress",
              "--out", str(run)])
    assert "--resume" in capsys.readouterr().err


def test_validate_exact_on_lava(tmp_path, capsys):
    assert main(["validate", "--env", "lava", "--method", "exact", "--alphas", "0.9",
                 "--lams", "0,1", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "2 of 2 settings within the target" in out
    for name in ("agreement.json", "frontier.png", "gap_history.png"):
        assert (tmp_path / name).stat().st_size > 0


def test_pipeline_quick_writes_the_report(tmp_path, capsys):
    assert main(["pipeline", "--quick", "--no-progress", "--out", str(tmp_path)]) == 0
    assert "PPO policy: true return" in capsys.readouterr().out
    assert "## 3. BROIL-PPO" in (tmp_path / "report.md").read_text()


def test_lp_colgen_method_reports_the_same_optimum(tmp_path):
    for method in ("lp", "colgen"):
        assert main(["lp", "--env", "lava", "--alpha", "0.9", "--lam", "0.5", "--method",
                     method, "--out", str(tmp_path / method)]) == 0
    lp, cg = (json.loads((tmp_path / m / "solution.json").read_text()) for m in ("lp", "colgen"))
    assert cg["objective"] == pytest.approx(lp["objective"], rel=1e-5, abs=1e-6)


def test_sweep_command_runs_and_resumes(tmp_path, capsys):
    args = ["sweep", "--env", "CartPole-v1", "--posterior", "cartpole", "--alphas", "0.5",
            "--lams", "0,1", "--seeds", "1", "--epochs", "1", "--steps-per-epoch", "200",
            "--eval-episodes", "1", "--workers", "1", "--no-normalize-obs",
            "--out", str(tmp_path)]
    assert main(args) == 0
    assert len(json.loads((tmp_path / "results.json").read_text())) == 2
    assert main(args) == 0
    assert "2 done, 0 to run" in capsys.readouterr().out
