"""Figures 12-13 regenerate from committed results: --export keeps what is small of a
sweep, --from-results draws the figure from it without training."""

import importlib
import json
from pathlib import Path

import pytest

from pg.sweep import SweepSpec, aggregate, sweep

FIGURES = Path(__file__).resolve().parents[1] / "paper_figures"
TINY = dict(epochs=1, steps_per_epoch=200, n_envs=2, train_pi_iters=2, train_v_iters=2,
            hidden=(8, 8))


def test_exported_results_redraw_the_figure_without_training(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(FIGURES))
    figure = importlib.import_module("fig_12_13_mujoco")
    root = tmp_path / "sweep"
    rows = sweep(SweepSpec(env="CartPole-v1", posterior="cartpole", alphas=(0.5, 0.9),
                           lams=(0.0,), seeds=1, config=TINY, eval_episodes=1), root,
                 workers=1, log=lambda *a: None)
    (root / "a0.7-l0-s0").mkdir()  # a run still training: not exported yet
    (root / "a0.7-l0-s0" / "metrics.csv").write_text("epoch\n0\n")
    figure.export(root, tmp_path / "export" / "fig12")
    kept = sorted(str(p.relative_to(tmp_path / "export" / "fig12"))
                  for p in (tmp_path / "export" / "fig12").rglob("*") if p.is_file())
    assert kept == ["a0.5-l0-s0/metrics.csv", "a0.5-l0-s0/result.json",
                    "a0.9-l0-s0/metrics.csv", "a0.9-l0-s0/result.json", "sweep.json"]
    monkeypatch.setattr(figure, "sweep", lambda *a, **k: pytest.fail("it trained"))
    figure.main(["--figures", "12", "--from-results", str(tmp_path / "export"),
                 "--out", str(tmp_path / "figures")])
    [drawn] = (tmp_path / "figures").glob("fig12_*_from_results.json")
    assert json.loads(drawn.read_text()) == json.loads(json.dumps(aggregate(rows)))
    assert drawn.with_suffix(".png").stat().st_size > 0


def test_from_results_of_an_empty_folder_says_so(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(FIGURES))
    figure = importlib.import_module("fig_12_13_mujoco")
    (tmp_path / "fig12").mkdir()
    with pytest.raises(ValueError, match="sweep.json"):
        figure.from_results(12, tmp_path / "fig12", tmp_path)


@pytest.mark.parametrize("number", [12, 13])
def test_the_docs_tables_and_claims_are_recomputed_from_the_committed_runs(number, monkeypatch,
                                                                          tmp_path):
    """docs/mujoco.md's tables and claims of Figure 12 / 13 are what ``--tables`` makes of
    the committed runs (paper_figures/sweeps/), to the character; the learning curves draw."""
    monkeypatch.syspath_prepend(str(FIGURES))
    figure = importlib.import_module("fig_12_13_mujoco")
    folder = FIGURES / "sweeps" / f"fig{number}"
    text = figure.tables(number, folder)
    assert text in (FIGURES.parent / "docs" / "mujoco.md").read_text()
    assert text.count("| reproduced |") + text.count("| partly |") + text.count(
        "| not reproduced |") == 4
    assert figure.learning_curves(number, folder, tmp_path).exists()


def test_claims_verdicts_on_runs_built_to_hold_them(monkeypatch):
    """Runs made to satisfy every claim get four "reproduced"; moving one setting breaks
    the claim it concerns and no other."""
    monkeypatch.syspath_prepend(str(FIGURES))
    figure = importlib.import_module("fig_12_13_mujoco")
    lams = (0.0, 0.2, 0.5)
    level = {0.0: -500, 0.3: -400, 0.5: -300, 0.8: 900, 0.9: 1000, 0.95: 800, 0.99: 100}

    def rows(shift=None):
        out = []
        for alpha, base in level.items():
            for i, lam in enumerate(lams):
                for seed, noise in enumerate((-5.0, 0.0, 5.0)):
                    value = base - 50 * i + noise
                    if shift and shift[:2] == (alpha, lam):
                        value += shift[2]
                    out.append({"alpha": alpha, "lam": lam, "seed": seed,
                                "true_return": value})
        return out

    assert [c["verdict"] for c in figure.claims(rows(), lams)] == ["reproduced"] * 4
    backwards = [c["verdict"] for c in figure.claims(rows((0.3, 0.2, 1000.0)), lams)]
    assert backwards == ["partly", "reproduced", "reproduced", "reproduced"]
    rising = [c["verdict"] for c in figure.claims(rows((0.95, 0.5, 500.0)), lams)]
    assert rising == ["reproduced", "partly", "reproduced", "partly"]
