"""Figures 7-8's claims table: verdicts on rows built to hold or break each claim, and the
docs page holds what ``--claims docs`` makes of the committed rows."""

import importlib
from pathlib import Path

import pytest

FIGURES = Path(__file__).resolve().parents[1] / "paper_figures"


@pytest.fixture
def figure(monkeypatch):
    monkeypatch.syspath_prepend(str(FIGURES))
    return importlib.import_module("fig_07_08_pointbot_brex")


def rows(offsets=None, through=None):
    """Three seeds at lam 0 / 0.5 / 1 whose true returns are -1,800 +- 10 plus
    ``offsets[lam]``, no episode through the obstacle but where ``through`` says."""
    offsets, through = offsets or {}, through or {}
    return [{"lam": lam, "seed": seed, "true_return": -1800.0 + noise + offsets.get(lam, 0.0),
             "through": through.get(lam, 0.0), "steps_inside": 0.5}
            for lam in (0.0, 0.5, 1.0) for seed, noise in enumerate((-10.0, 0.0, 10.0))]


def test_claims_hold_on_runs_built_to_hold_them(figure):
    out = figure.claims({7: rows(), 8: rows()})
    assert [c["verdict"] for c in out] == ["reproduced", "reproduced"]
    assert "18 of 18" not in out[0]["ours"] and "PPO 9 of 9 runs" in out[0]["ours"]
    assert out[1]["ours"].endswith("6 of 6 pairs alike")


def test_a_lam_that_goes_through_and_returns_more_breaks_both_claims(figure):
    # lam 1 of PPO goes through at every seed and gains 500: 3 runs do not avoid the
    # obstacle, and the pairs (0, 1) and (0.5, 1) differ (Welch p far below 0.05)
    out = figure.claims({7: rows({1.0: 500.0}, {1.0: 0.9}), 8: rows()})
    assert [c["verdict"] for c in out] == ["partly", "partly"]
    assert "PPO 6 of 9 runs" in out[0]["ours"] and out[1]["ours"].endswith("4 of 6 pairs alike")
    # every run of either algorithm through: the first claim holds nowhere
    everywhere = {lam: 1.0 for lam in (0.0, 0.5, 1.0)}
    assert figure.claims({7: rows(through=everywhere)})[0]["verdict"] == "not reproduced"


def test_welch_p_by_hand(figure):
    assert figure._p_differ([1.0, 1.0], [1.0, 1.0]) == 1.0
    assert figure._p_differ([1.0, 1.0], [2.0, 2.0]) == 0.0
    # equal sizes and variances: Welch's t = (3 - 1) / sqrt(1/3 + 1/3) = sqrt(6), df = 4;
    # Student's t with 4 df: P(|T| > t) = 1 - 3/2 (s - s^3 / 3), s = t / sqrt(t^2 + 4)
    s = 6**0.5 / 10**0.5
    p = 1 - 1.5 * (s - s**3 / 3)
    assert p == pytest.approx(0.0705, abs=1e-4)
    assert figure._p_differ([0.0, 1.0, 2.0], [2.0, 3.0, 4.0]) == pytest.approx(p, rel=1e-9)
    assert figure._p_differ([1.0], [2.0, 3.0]) != figure._p_differ([1.0], [2.0, 3.0])  # nan


def test_the_pointbot_page_holds_the_claims_of_the_committed_rows(figure):
    table = figure.claims_table(FIGURES.parent / "docs")
    page = (FIGURES.parent / "docs" / "pointbot.md").read_text()
    assert f"<!-- BEGIN fig7-8 claims -->\n{table}\n<!-- END fig7-8 claims -->" in page
