"""The command line: tables printed, files written, help and errors a user can read."""

import ast
import dataclasses
import inspect
import json
import re
import subprocess
import sys

import numpy as np
import pytest

from broil.app.cli import build_parser, main
from broil.app.commands.sweep import sweep_spec
from pg import Config
from pg.sweep import SweepSpec


def test_lp_prints_table_and_writes_files(tmp_path, capsys):
    assert main(["lp", "--env", "lava", "--alpha", "0.9", "--lam", "0.0",
                 "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "expected_return" in out and "time_in_risk" in out
    data = json.loads((tmp_path / "solution.json").read_text())
    assert data["lam"] == 0.0 and data["time_in_risk"] < 1e-4
    assert (tmp_path / "policy.png").stat().st_size > 1000


@pytest.mark.slow
def test_frontier_writes_plot(tmp_path, capsys):
    assert main(["frontier", "--env", "pointbot-grid", "--lams", "0,0.5,1",
                 "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "time_in_risk" in out and "maxmin" in out
    rows = json.loads((tmp_path / "frontier.json").read_text())["rows"]
    assert [r["lam"] for r in rows] == [0.0, 0.5, 1.0]
    # risk-neutral goes through the obstacle, pure CVaR does not
    assert rows[-1]["time_in_risk"] > 1 and rows[0]["time_in_risk"] < 1e-3
    assert (tmp_path / "frontier.png").stat().st_size > 1000


@pytest.mark.slow
def test_help_explains_alpha_and_lam():
    out = subprocess.run([sys.executable, "-m", "broil.app.cli", "lp", "--help"],
                         capture_output=True, text=True, check=True).stdout
    assert "risk-neutral" in out and "risk-averse" in out and "CVaR" in out


@pytest.mark.parametrize("argv, match", [
    (["lp", "--env", "lava", "--alpha", "1.5"], "alpha"),
    (["lp", "--env", "lava", "--lam", "2"], "lam"),
    (["frontier", "--env", "lava", "--lams", "0,x"], "--lams"),
    (["pg", "--hidden", "6,x"], "--hidden"),
    (["pg", "--algo", "sac"], "--algo"),
    (["pg", "--max-episode-steps", "x"], "--max-episode-steps"),
    (["pg", "--alpha", "1.5"], "alpha"),
    (["sweep", "--alphas", "0,x"], "--alphas"),
    (["sweep", "--hidden", "6,x"], "--hidden"),
    (["sweep", "--algo", "sac"], "--algo"),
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


def test_brex_adapt_reaches_its_target_acceptance(tmp_path, capsys):
    assert main(["brex", "--pointbot", "--steps", "20000", "--burn-in", "5000", "--adapt",
                 "--target-accept", "0.3", "--no-progress", "--out", str(tmp_path)]) == 0
    assert "after burn-in (adapted steps" in capsys.readouterr().out
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["config"]["adapt"] is True
    assert all(abs(rate - 0.3) < 0.08 for rate in summary["accept_rates"])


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
    printed = capsys.readouterr().out  # training and evaluation, each quantity by its name
    assert "evaluation of the saved policy" in printed
    assert "discounted_cvar" in printed and "episode_cvar" in printed
    for name in ("config.json", "metrics.csv", "checkpoint.pt", "policy.pt"):
        assert (run / name).exists()
    assert main(["evaluate", str(run), "--episodes", "3"]) == 0
    out = capsys.readouterr().out
    assert "cvar" in out and f"wrote {run / 'evaluation.json'}" in out
    first = (run / "evaluation.json").read_text()
    # a second evaluation keeps the first unless asked to replace it
    assert main(["evaluate", str(run), "--episodes", "2"]) == 0
    assert f"wrote {run / 'evaluation-2.json'}" in capsys.readouterr().out
    assert (run / "evaluation.json").read_text() == first
    assert json.loads((run / "evaluation-2.json").read_text())["episodes"] == 2
    assert main(["evaluate", str(run), "--episodes", "2", "--overwrite"]) == 0
    assert json.loads((run / "evaluation.json").read_text())["episodes"] == 2
    with pytest.raises(SystemExit):  # refuses to overwrite without --resume
        main(["pg", "--epochs", "2", "--steps-per-epoch", "400", "--no-progress",
              "--out", str(run)])
    assert "--resume" in capsys.readouterr().err


@pytest.mark.slow
def test_validate_exact_on_lava(tmp_path, capsys):
    assert main(["validate", "--env", "lava", "--method", "exact", "--alphas", "0.9",
                 "--lams", "0,1", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "2 of 2 settings within the target" in out
    for name in ("agreement.json", "frontier.png", "gap_history.png"):
        assert (tmp_path / name).stat().st_size > 0


@pytest.mark.slow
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


# ------------------------------------------------ pg and sweep flags: the dataclass fields
SET_BY_THE_SWEEP = {"env", "posterior", "algo", "alpha", "lam", "seed"}


def _written(value) -> str:
    """A default as the command line writes it, without spaces."""
    text = ",".join(str(v) for v in value) if isinstance(value, tuple) else str(value)
    return "".join(text.split())


def _help_entries(command, capsys) -> dict[str, str]:
    """``--flag`` -> its help entry with all whitespace removed (immune to line wrapping)."""
    with pytest.raises(SystemExit) as info:
        main([command, "--help"])
    assert info.value.code == 0
    entries, current = {}, None
    for line in capsys.readouterr().out.splitlines():
        match = re.match(r"^  (-[-\w]+)", line)
        if match:
            current = match.group(1)
            entries[current] = line
        elif current and line.startswith("   "):
            entries[current] += line
        else:
            current = None
    return {flag: "".join(text.split()) for flag, text in entries.items()}


def _expected_defaults(command) -> dict[str, object]:
    config = Config()
    defaults = {f.name: getattr(config, f.name) for f in dataclasses.fields(Config)}
    if command == "pg":
        return defaults
    spec = SweepSpec()
    training = {k: v for k, v in defaults.items() if k not in SET_BY_THE_SWEEP} | spec.config
    grid = {f.name: getattr(spec, f.name) for f in dataclasses.fields(SweepSpec)
            if f.name != "config"}
    return training | grid


@pytest.mark.parametrize("command", ["pg", "sweep"])
def test_help_lists_every_config_field_with_its_default(command, capsys):
    entries = _help_entries(command, capsys)
    expected = _expected_defaults(command)
    assert {f.name for f in dataclasses.fields(Config)} - SET_BY_THE_SWEEP <= set(expected)
    for name, default in expected.items():
        flag = "--" + name.replace("_", "-")
        assert flag in entries, f"{command} --help lacks {flag}"
        entry = entries[flag]
        assert f"(default:{_written(default)})" in entry, (flag, entry)
        text = entry.split(f"(default:{_written(default)})")[0]
        assert len(text) > len(flag) + len(name) + 5, f"{flag} has no help text: {entry}"
        if isinstance(default, bool):
            assert entry.startswith(f"{flag},--no-{flag[2:]}"), entry
    old_flags = {
        "pg": "--env --posterior --algo --alpha --lam --epochs --steps-per-epoch --n-envs "
              "--gamma --pi-lr --vf-lr --seed --checkpoint-every --resume --normalize-obs "
              "--tensorboard --no-progress --out",
        "sweep": "--env --posterior --algo --alphas --lams --seeds --epochs "
                 "--steps-per-epoch --eval-episodes --backend --workers --address --out"}
    assert set(old_flags[command].split()) <= set(entries)
    if command == "sweep":  # --no-normalize-obs is the negative of --normalize-obs
        assert entries["--normalize-obs"].startswith("--normalize-obs,--no-normalize-obs")


def _attribute_docstrings(cls) -> set[str]:
    body = ast.parse(inspect.getsource(cls)).body[0].body
    return {a.target.id for a, b in zip(body, body[1:], strict=False)
            if isinstance(a, ast.AnnAssign) and isinstance(b, ast.Expr)
            and isinstance(b.value, ast.Constant) and isinstance(b.value.value, str)}


def test_every_config_and_sweep_field_has_a_docstring():
    for cls in (Config, SweepSpec):
        missing = {f.name for f in dataclasses.fields(cls)} - _attribute_docstrings(cls)
        assert not missing, f"{cls.__name__} fields without a docstring: {sorted(missing)}"


def test_pg_flags_reach_the_config(tmp_path, capsys):
    assert main(["pg", "--epochs", "1", "--steps-per-epoch", "200", "--hidden", "16,16",
                 "--gae-lambda", "0.9", "--max-episode-steps", "50", "--no-progress",
                 "--out", str(tmp_path)]) == 0
    saved = json.loads((tmp_path / "config.json").read_text())
    assert saved["hidden"] == [16, 16] and saved["gae_lambda"] == 0.9
    assert saved["epochs"] == 1 and saved["steps_per_epoch"] == 200
    assert saved["max_episode_steps"] == 50
    defaults = dataclasses.asdict(Config())
    untouched = set(defaults) - {"epochs", "steps_per_epoch", "hidden", "gae_lambda",
                                 "max_episode_steps"}
    assert {k: saved[k] for k in untouched} == {k: defaults[k] for k in untouched}


def test_sweep_defaults_are_the_sweep_specs():
    spec, default = sweep_spec(build_parser().parse_args(["sweep"])), SweepSpec()
    for f in dataclasses.fields(SweepSpec):
        if f.name != "config":
            assert getattr(spec, f.name) == getattr(default, f.name), f.name
    assert spec.config_for(0.9, 0.2, 1) == default.config_for(0.9, 0.2, 1)
    # the paper's MuJoCo settings
    assert spec.config["epochs"] == 200 and spec.config["steps_per_epoch"] == 4000
    assert spec.config["normalize_obs"] is True
    changed = sweep_spec(build_parser().parse_args(
        ["sweep", "--no-normalize-obs", "--hidden", "8", "--train-v-iters", "5",
         "--alphas", "0,0.5", "--seeds", "2"]))
    assert changed.config["normalize_obs"] is False and changed.config["hidden"] == (8,)
    assert changed.config["train_v_iters"] == 5 and changed.config["epochs"] == 200
    assert changed.alphas == (0.0, 0.5) and changed.seeds == 2


@pytest.mark.slow
def test_validate_gradient_writes_the_check_and_resumes(tmp_path, capsys):
    args = ["validate", "--gradient", "--env", "random-mdp", "--episodes", "10,1000",
            "--seeds", "2", "--policies", "uniform,random", "--out", str(tmp_path)]
    assert main(args) == 0
    data = json.loads((tmp_path / "gradient.json").read_text())
    assert len(data["rows"]) == 2 * 2 * 2 * 5  # policies x episodes x seeds x estimators
    big = [r for r in data["rows"] if r["episodes"] == 1000 and r["estimator"] == "gae"]
    assert all(r["rel_error"] < 0.2 and r["cosine"] > 0.98 for r in big)
    assert (tmp_path / "gradient.png").stat().st_size > 1000
    capsys.readouterr()
    assert main(args) == 0
    assert "40 estimates kept" in capsys.readouterr().out
    # rows saved before an estimator existed are redone with every estimator
    saved = tmp_path / "gradient_rows.json"
    old = [r for r in json.loads(saved.read_text()) if r["estimator"] != "all-actions"]
    saved.write_text(json.dumps(old))
    assert main(args) == 0
    assert "0 estimates kept" in capsys.readouterr().out
    assert len(json.loads(saved.read_text())) == 40
    with pytest.raises(SystemExit):
        main(args[:-2] + ["--policies", "optimal", "--out", str(tmp_path)])


@pytest.mark.slow
def test_validate_all_runs_the_table_and_resumes(tmp_path, capsys):
    args = ["validate", "--all", "--envs", "lava", "--methods", "rtg", "--alphas", "0.9",
            "--lams", "0,1", "--epochs", "1", "--workers", "1", "--out", str(tmp_path)]
    assert main(args) == 0
    rows = json.loads((tmp_path / "lava-rtg-s0" / "agreement.json").read_text())
    assert [(r["alpha"], r["lam"], r["seed"]) for r in rows] == [(0.9, 0.0, 0), (0.9, 1.0, 0)]
    assert "| lava | rtg | 0 |" in (tmp_path / "table.md").read_text()
    capsys.readouterr()
    assert main(args) == 0
    assert "2 done, 0 to run" in capsys.readouterr().out
    # a row measured with other defaults (an older SAMPLED_DEFAULTS) is measured again
    path = tmp_path / "lava-rtg-s0" / "a0.9-l0.json"
    row = json.loads(path.read_text())
    path.write_text(json.dumps(row | {"defaults": row["defaults"] | {"pi_lr": 1.0}}))
    assert main(args) == 0
    assert "1 done, 1 to run" in capsys.readouterr().out
    assert json.loads(path.read_text())["defaults"] == row["defaults"]
    # an option over the defaults is a different setting: measured again and recorded
    capsys.readouterr()
    assert main(args + ["--advantage-scaling", "center"]) == 0
    assert "0 done, 2 to run" in capsys.readouterr().out
    assert json.loads(path.read_text())["defaults"]["advantage_scaling"] == "center"


def test_validate_sampled_options_are_checked(tmp_path, capsys):
    base = ["validate", "--env", "lava", "--alphas", "0.9", "--lams", "1", "--epochs", "1",
            "--out", str(tmp_path)]
    with pytest.raises(SystemExit) as info:
        main(base + ["--method", "exact", "--advantage-scaling", "none"])
    assert info.value.code == 2 and "not of --method exact" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(base + ["--advantage-scaling", "whiten"])
    with pytest.raises(SystemExit) as info:
        main(base + ["--method", "exact", "--all-actions"])
    assert info.value.code == 2 and "not of --method exact" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        main(["validate", "--all", "--methods", "vpg,rtg", "--all-actions", "--out",
              str(tmp_path)])
    assert info.value.code == 2 and "leave rtg out" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        main(base + ["--configuration", "general", "--all-actions"])
    assert info.value.code == 2 and "not of --configuration general" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        main(base + ["--method", "exact", "--configuration", "general"])
    assert info.value.code == 2 and "not of --method exact" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        main(base + ["--method", "vpg", "--surrogate-weights"])
    assert info.value.code == 2 and "for ppo" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        main(base + ["--configuration", "general", "--average-last", "1"])
    assert info.value.code == 2 and "--average-last must be in [0, 1)" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        main(base + ["--mu-smoothing", "0.5"])
    assert info.value.code == 2 and "of --configuration general" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        main(base + ["--configuration", "general", "--mu-smoothing", "1"])
    assert info.value.code == 2 and "--mu-smoothing must be in [0, 1)" in capsys.readouterr().err


def test_agreement_rows_know_their_configuration(tmp_path):
    """A row of the tabular configuration is not taken for one of the general
    configuration (a table run with --configuration general redoes it), and back."""
    from broil.app import agreement
    from broil.app.agreement import _row_is_current, measure_setting
    from broil.envs import mdp_and_posterior
    from broil.io import write_json

    mdp, post = mdp_and_posterior("lava", 0)
    general = {"configuration": "general", "steps_per_epoch": 64}
    row = measure_setting(mdp, post, "lava", "ppo", 0.9, 1.0, epochs=1, **general)
    assert row["configuration"] == "general" and np.isfinite(row["gap"])
    row["defaults"] = agreement._defaults_record("ppo", general)
    write_json(tmp_path / "row.json", row)
    assert _row_is_current(tmp_path / "row.json", "ppo", 1, general)
    assert not _row_is_current(tmp_path / "row.json", "ppo", 1, {"steps_per_epoch": 64})


def test_general_rows_export_and_sit_beside_the_tabular_ones(tmp_path, capsys):
    """A table folder's rows so far merge into one compact table file (a row measured again
    replaces its old one; the gap history stays behind), and the side-by-side counts each
    configuration's settings within the target (PPO 0.02) by hand."""
    from broil.app import agreement
    from broil.io import write_json

    def row(alpha, lam, gap, configuration):
        return {"env": "lava", "method": "ppo", "seed": 0, "alpha": alpha, "lam": lam,
                "gap": gap, "seconds": 1.0, "configuration": configuration,
                "gap_history": [1.0, gap]}

    folder = tmp_path / "table" / "lava-ppo-s0"
    write_json(folder / "a0.5-l1.json", row(0.5, 1.0, 0.5, "general"))
    general = agreement.export_rows(tmp_path / "table", tmp_path / "general.json")
    write_json(folder / "a0.5-l1.json", row(0.5, 1.0, 0.03, "general"))
    write_json(folder / "a0.5-l0.json", row(0.5, 0.0, 0.001, "general"))
    assert agreement.export_rows(tmp_path / "table", general) == general
    rows = json.loads(general.read_text())
    assert [(r["lam"], r["gap"]) for r in rows] == [(0.0, 0.001), (1.0, 0.03)]
    assert "gap_history" not in rows[0] and len(general.read_text().splitlines()) == 4
    tabular = tmp_path / "tabular.json"
    write_json(tabular, [row(0.5, 0.0, 0.01, "tabular"), row(0.5, 1.0, 0.01, "tabular"),
                         row(0.9, 0.0, 0.5, "tabular")])
    text = agreement.configurations_side_by_side(general, tabular)
    assert "tabular 2 / 2, general 1 / 2" in text
    assert "| lava | ppo | 0 | 0.5 | 1 | 1.0e-02 | 3.0e-02 |" in text
    agreement.main([str(general)])
    assert "ppo (general) | 0 | 0.02 | 1 / 2" in capsys.readouterr().out
    # the same settings with other options: (0.5, 0) 0.001 -> 0.04, (0.5, 1) 0.03 -> 0.002
    after = tmp_path / "after.json"
    write_json(after, [row(0.5, 0.0, 0.04, "general"), row(0.5, 1.0, 0.002, "general")])
    text = agreement.before_and_after(general, after)
    assert "| 0.5 | 0.001 -> 0.040 | 0.030 -> 0.002 |" in text
    assert "before 1 / 2, after 1 / 2" in text
    with pytest.raises(SystemExit) as info:
        agreement.main(["--export", str(tmp_path / "table")])
    assert info.value.code == 2 and "expected 2 arguments" in capsys.readouterr().err


@pytest.mark.slow
def test_the_commands_compose_from_demonstrations_to_an_evaluated_policy(tmp_path, capsys):
    """As a user would: B-REX on demonstrations, then its posterior file in the exact
    frontier and in the policy gradient, then the evaluation. The frontier's lam = 1 row is
    the exact optimum under Eq. 21 of the file's weights (computed here by hand: -1 on the
    distance, 100 x the B-REX weights), the run stores that posterior, and a file over
    other features than an environment's is refused with the names of both."""
    from broil import RewardPosterior
    from broil.envs import make_tabular
    from lp import solve_broil

    brex, post_file = tmp_path / "brex", tmp_path / "brex" / "posterior.npz"
    assert main(["brex", "--pointbot", "--steps", "4000", "--burn-in", "500", "--no-progress",
                 "--out", str(brex)]) == 0
    assert main(["frontier", "--env", "pointbot-grid", "--posterior", str(post_file),
                 "--lams", "0,1", "--out", str(tmp_path / "front")]) == 0
    rows = json.loads((tmp_path / "front" / "frontier.json").read_text())["rows"]
    brex_post = RewardPosterior.load(post_file)
    by_hand = RewardPosterior(np.column_stack([-np.ones(brex_post.m), 100 * brex_post.weights]),
                              brex_post.probs)
    grid = make_tabular("pointbot-grid")
    assert rows[-1]["objective"] == pytest.approx(
        solve_broil(grid.mdp, by_hand, alpha=0.95, lam=1.0).objective, rel=1e-6)
    assert rows[-1]["objective"] != pytest.approx(
        solve_broil(grid.mdp, grid.posterior, alpha=0.95, lam=1.0).objective, rel=1e-3)

    run = tmp_path / "run"
    assert main(["pg", "--env", "PointBot-v0", "--posterior", str(post_file), "--epochs", "1",
                 "--steps-per-epoch", "400", "--no-progress", "--out", str(run)]) == 0
    stored = json.loads((run / "config.json").read_text())["posterior_spec"]
    np.testing.assert_allclose(stored["weights"], by_hand.weights)
    assert main(["evaluate", str(run), "--episodes", "3"]) == 0
    assert (run / "evaluation.json").exists()
    capsys.readouterr()

    with pytest.raises(SystemExit) as info:
        main(["lp", "--env", "lava", "--posterior", str(post_file), "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert info.value.code == 2 and "inside_obstacle, outside_obstacle" in err
    assert "lava has 2: white, red" in err
    with pytest.raises(SystemExit) as info:
        main(["pg", "--env", "CartPole-v1", "--posterior", str(post_file), "--epochs", "1",
              "--no-progress", "--out", str(tmp_path / "cartpole")])
    assert info.value.code == 2 and "CartPole-v1 does not provide" in capsys.readouterr().err


def test_a_posterior_file_of_unnamed_features_is_taken_by_their_number(tmp_path):
    """A file without feature names (demonstrations of one's own features) fits an
    environment with as many features; on PointBot's three a 2-feature file is B-REX's
    (inside, outside) and gets Eq. 21; any other number is refused, naming both; a file
    with names must match the environment's."""
    from broil import RewardPosterior
    from broil.envs.posteriors import get_posterior, load_posterior_file
    from broil.posterior import saved_feature_names

    two, three = tmp_path / "two.npz", tmp_path / "three.npz"
    RewardPosterior([[0.6, -0.8], [-1.0, 0.0]], [0.25, 0.75]).save(two)
    RewardPosterior([[1.0, 2.0, 3.0]]).save(three)
    assert saved_feature_names(two) is None
    lava = ("white", "red")
    pointbot = ("distance_to_goal", "inside_obstacle", "outside_obstacle")
    assert load_posterior_file(two, lava, env="lava").weights.tolist() == [[0.6, -0.8],
                                                                           [-1.0, 0.0]]
    np.testing.assert_allclose(load_posterior_file(two, pointbot).weights,
                               [[-1.0, 60.0, -80.0], [-1.0, -100.0, 0.0]])
    assert load_posterior_file(three, pointbot).weights.tolist() == [[1.0, 2.0, 3.0]]
    with pytest.raises(ValueError, match="over 3 unnamed features; lava has 2: white, red"):
        load_posterior_file(three, lava, env="lava")
    named = tmp_path / "named.npz"
    RewardPosterior([[1.0, 0.0]]).save(named, feature_names=("white", "red"))
    assert saved_feature_names(named) == ("white", "red")
    assert load_posterior_file(named, lava).weights.tolist() == [[1.0, 0.0]]
    with pytest.raises(ValueError, match="the features white, red; PointBot has 3"):
        load_posterior_file(named, pointbot, env="PointBot")
    with pytest.raises(ValueError, match="feature_names must name the posterior's 2"):
        RewardPosterior([[1.0, 0.0]]).save(named, feature_names=("white",))
    # the policy gradient takes a file by its path, PointBot's features only
    assert get_posterior(str(two)).posterior.k == 3
    with pytest.raises(ValueError, match="knows its features only for PointBot"):
        get_posterior(str(named))


def test_flags_are_spelled_out_and_unknown_ones_named_by_their_command(capsys):
    """``--lam`` is not read as ``--lams`` (no abbreviations), and a misspelt flag is
    reported by its subcommand, with the subcommand's usage and the nearest flag."""
    with pytest.raises(SystemExit) as info:
        main(["frontier", "--env", "lava", "--lam", "0.5"])
    err = capsys.readouterr().err
    assert info.value.code == 2 and "usage: broil frontier" in err
    assert "broil frontier: error: unrecognized arguments: --lam 0.5" in err
    assert "did you mean --lams?" in err
    with pytest.raises(SystemExit) as info:
        main(["lp", "--alpah", "0.9"])
    err = capsys.readouterr().err
    assert "usage: broil lp" in err and "did you mean --alpha?" in err
    with pytest.raises(SystemExit):
        main(["lp", "--al", "0.9"])  # a prefix of --alpha is not --alpha
    assert "unrecognized arguments: --al 0.9" in capsys.readouterr().err


def test_broil_help_imports_no_command():
    """``broil --help`` lists every command without importing any command's module, so
    it needs none of torch, cvxpy, scipy or matplotlib (about 0.1 s instead of 5-9 s);
    a command imports its own module only."""
    probe = ("import contextlib, io, sys\n"
             "from broil.app.cli import main\n"
             "out = io.StringIO()\n"
             "with contextlib.redirect_stdout(out), contextlib.suppress(SystemExit):\n"
             "    main(['--help'])\n"
             "heavy = [m for m in ('torch', 'cvxpy', 'scipy', 'matplotlib', 'numba',\n"
             "                     'broil.app.commands.lp') if m in sys.modules]\n"
             "print(heavy, out.getvalue())\n")
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                            check=True)
    assert result.stdout.startswith("[] usage: broil")
    from broil.app.commands import SUMMARIES
    for name, summary in SUMMARIES.items():
        assert name in result.stdout and summary.split()[0] in result.stdout


#: one bad value per command, each caught where it enters (the parser or the config)
BAD_VALUES = {
    "lp": ["--alpha", "1.5"], "frontier": ["--lams", "0.5,2"], "reference":
    ["--env", "CartPole-v1", "--lam", "5"], "brex": ["--pointbot", "--steps", "0"],
    "pg": ["--epochs", "0"], "evaluate": ["/nowhere"], "validate": ["--alphas", "1"],
    "sweep": ["--seeds", "0"], "pipeline": ["--lam", "3"],
}


@pytest.mark.parametrize("command", sorted(BAD_VALUES))
def test_a_command_answers_help_and_bad_values_without_heavy_imports(command, tmp_path):
    """Every subcommand's ``--help`` and a bad value of its (exit status 2, one error line
    naming the setting) import none of torch, cvxpy, scipy, matplotlib, numba, gymnasium or
    MuJoCo: the commands load those inside ``run``, after their settings are checked (5-9 s
    before, under 0.5 s after on 2 busy cores)."""
    from broil.app.commands import SUMMARIES

    assert set(BAD_VALUES) == set(SUMMARIES)
    probe = ("import contextlib, io, sys\n"
             "from broil.app.cli import main\n"
             "out, err = io.StringIO(), io.StringIO()\n"
             "with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):\n"
             "    try:\n"
             "        main(sys.argv[1:])\n"
             "    except SystemExit as exit:\n"
             "        print('exit', exit.code, file=sys.__stdout__)\n"
             "heavy = [m for m in ('torch', 'cvxpy', 'scipy', 'matplotlib', 'numba',\n"
             "                     'gymnasium', 'mujoco') if m in sys.modules]\n"
             "print('heavy', heavy)\n"
             "print(out.getvalue() + err.getvalue())\n")
    for argv, status in (([command, "--help"], 0), ([command, *BAD_VALUES[command]], 2)):
        result = subprocess.run([sys.executable, "-c", probe, *argv], capture_output=True,
                                text=True, check=True, cwd=tmp_path)
        lines = result.stdout.splitlines()
        assert lines[0] == f"exit {status}" and lines[1] == "heavy []", result.stdout
        if status == 0:
            assert f"usage: broil {command}" in result.stdout
        else:
            [error] = [line for line in lines if line.startswith(f"broil {command}: error:")]
            assert any(word in error for word in ("must", "no saved policy")), error


def test_the_exact_commands_run_without_torch(tmp_path):
    """broil lp, frontier and brex (with a posterior file) run without importing torch or
    MuJoCo, which ``pip install -e .`` leaves out (the ``pg`` extra); a command that needs
    them says which extra to install."""
    probe = ("import sys\n"
             "from broil.app.cli import main\n"
             "out = sys.argv[1]\n"
             "main(['brex', '--pointbot', '--steps', '3000', '--burn-in', '500', '--chains',\n"
             "      '1', '--no-progress', '--out', out + '/brex'])\n"
             "main(['lp', '--env', 'pointbot-grid', '--posterior', out + '/brex/posterior.npz',\n"
             "      '--out', out + '/lp'])\n"
             "main(['frontier', '--env', 'lava', '--lams', '0,1', '--out', out + '/front'])\n"
             "print('heavy', [m for m in ('torch', 'mujoco') if m in sys.modules])\n")
    result = subprocess.run([sys.executable, "-c", probe, str(tmp_path)], capture_output=True,
                            text=True, cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.strip().endswith("heavy []"), result.stdout[-500:]
    assert (tmp_path / "lp" / "solution.json").exists()
    message = subprocess.run(
        [sys.executable, "-c", "import sys; sys.modules['torch'] = None\n"
         "from broil.app.cli import main; main(['pg', '--epochs', '1'])"],
        capture_output=True, text=True, cwd=tmp_path)
    assert message.returncode == 2 and 'pip install -e ".[pg]"' in message.stderr, message.stderr


def test_the_names_the_parsers_offer_are_those_of_the_tables():
    """``broil.choices`` (what the parsers read) keys the environments' tables."""
    from broil import choices
    from broil.envs.continuous import MODELS
    from broil.envs.direct_mujoco import BATCHES
    from broil.envs.tabular import TABULAR_ENVS

    assert tuple(TABULAR_ENVS) == choices.TABULAR_ENV_NAMES
    assert set(choices.TABULAR_ENV_NAMES) < set(choices.MDP_NAMES)
    assert tuple(MODELS) == choices.CONTINUOUS_ENVS
    assert all(model.name == name for name, model in MODELS.items())
    assert all(batch.ENV_ID == name for name, batch in BATCHES.items())
    assert choices.DEFAULT_LAMS == tuple(np.round(np.linspace(0.0, 1.0, 21), 4))


def test_colgen_shows_its_certificate_and_json_has_no_nan(tmp_path, capsys):
    """``broil lp --method colgen`` prints and saves the certified gap, iterations and
    columns (the solver's own, re-solved here); where the environment has no risky region
    ``time_in_risk`` is null in the JSON (valid JSON: no NaN) and the output says why."""
    from broil.envs import make_tabular
    from lp import solve_broil

    assert main(["lp", "--env", "gridworld", "--method", "colgen", "--alpha", "0.9",
                 "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    text = (tmp_path / "solution.json").read_text()
    assert "NaN" not in text
    data = json.loads(text)
    sol = solve_broil(make_tabular("gridworld").mdp, make_tabular("gridworld").posterior,
                      alpha=0.9, lam=0.5, method="colgen")
    assert data["time_in_risk"] is None and "has no risky region" in out
    assert (data["iterations"], data["columns"]) == (sol.iterations, sol.columns)
    assert 0 <= data["certified_gap"] <= 1e-6
    assert f"column generation: certified relative gap at most {data['certified_gap']:.2g}" in out
