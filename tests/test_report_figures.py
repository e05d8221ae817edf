"""The pipeline's report and the figures say what is true at a glance (issue 14): every lam
row, honest timings, no round-off drawn as a zigzag or printed as 8.8e-10, an exact
frontier that no policy lies above, labelled trajectories, visible coinciding markers."""

import io
import re
from dataclasses import asdict
from types import SimpleNamespace

import numpy as np
import pytest

import broil.plots as plots
from broil.app.cli import build_parser
from broil.app.commands.common import print_table
from broil.app.pipeline import PipelineConfig, _report, plot_trajectories
from broil.envs import make_tabular, mdp_and_posterior
from broil.evaluation import evaluate_policy
from lp import DENSE_LAMS, Frontier, exact_frontier, frontier

ALPHA = 0.95


@pytest.fixture
def figures(monkeypatch):
    """The Figures the plotting functions would save, kept instead of written."""
    kept = []

    def keep(fig, path):
        fig.draw_without_rendering()  # lays out ticks, offsets and legends
        kept.append(fig)
        return path

    monkeypatch.setattr(plots, "save_figure", keep)
    return kept


def _front(lams, cvars, returns, note=""):
    """A ``Frontier`` of stand-in solutions with the given values."""
    sols = [SimpleNamespace(lam=lam, cvar=c, expected_return=e, objective=lam * e + (1 - lam) * c)
            for lam, c, e in zip(lams, cvars, returns, strict=True)]
    return Frontier(alpha=ALPHA, lams=np.asarray(lams, float), solutions=sols, note=note)


def _summary(lp_rows, ran=None, reused=(), seconds=16.0, compute_seconds=14.0):
    config = asdict(PipelineConfig(lp_lams=len(lp_rows)))
    return {
        "config": config,
        "demos": {"n": 10, "through": 5, "preferences": 45},
        "brex": {"accept_rate": 0.3, "boxes": 89, "mean_weights": [-0.9, -0.2],
                 "map_weights": [-0.9, -0.2], "rhat_max": 1.001},
        "lp": lp_rows,
        "pg": {"episodes": 3, "true_return": -9000.0, "episode_expected_return": -1.1e4,
               "episode_cvar": -1.3e4, "through": 1 / 3, "steps_inside": 4.3},
        "seconds": seconds, "compute_seconds": compute_seconds,
        "ran": {"demos": 0.1, "brex": 1.5, "lp": 0.8, "pg": 3.1} if ran is None else ran,
        "reused": list(reused),
    }


def _rows(lams, e=-1600.015, c=-1875.193, inside=8.8e-10):
    return [{"lam": float(lam), "expected_return": e + 1e-10 * i, "cvar": c - 1e-10 * i,
             "objective": lam * e + (1 - lam) * c, "time_in_obstacle": inside}
            for i, lam in enumerate(lams)]


def _table_lams(report: str) -> list[float]:
    return [float(m) for m in re.findall(r"^\| ([0-9.e-]+) \|", report, re.MULTILINE)]


# ----------------------------------------------------------------- report.md
@pytest.mark.parametrize("n", [3, 21])
def test_report_lists_every_lam_row(n):
    lams = np.linspace(0, 1, n)
    report = _report(_summary(_rows(lams)))
    assert _table_lams(report) == pytest.approx(list(lams))


def test_report_says_which_rows_it_shows_when_there_are_many():
    lams = np.linspace(0, 1, 201)
    report = _report(_summary(_rows(lams)))
    shown = _table_lams(report)
    assert shown[0] == 0 and shown[-1] == 1 and 21 <= len(shown) <= 41
    assert "lp_frontier.json has them all" in report and "of the 201" in report


def test_report_rounds_values_within_tolerance():
    report = _report(_summary(_rows([0, 0.5, 1])))
    assert "e-10" not in report and "-0.000" not in report
    assert "| 0 | -1600.0 | -1875.2 |" in report and report.count("| 0.000 |") == 3


def test_report_timing_on_a_fresh_run_claims_no_reuse():
    report = _report(_summary(_rows([0, 1]), seconds=6.0, compute_seconds=5.5))
    line = next(x for x in report.splitlines() if x.startswith("Seed"))
    assert "Wall time of this run: 6.0 s, of which 5.5 s computing" in line
    assert "No stage was reused" in line and "Reused from" not in line
    assert "the others reused" not in report


def test_report_timing_names_the_reused_stages():
    s = _summary(_rows([0, 1]), ran={"pg": 3.0}, reused=["demos", "brex", "lp"],
                 seconds=4.0, compute_seconds=12.0)
    line = next(x for x in _report(s).splitlines() if x.startswith("Seed"))
    assert "4.0 s, of which 3.0 s computing the stages it ran (pg)" in line
    assert "Reused from an earlier run: demos, brex, lp (9.0 s of computing" in line
    assert "all stages together: 12.0 s" in line


# ----------------------------------------------------------------- round-off
def test_snap_shows_values_within_tolerance_as_equal_and_zero():
    x = plots.snap([8.8e-10, -3e-10, 12.0, -1600.015, -1600.015 + 1e-4, np.nan])
    assert x[0] == 0 and x[1] == 0 and x[2] == 12.0 and np.isnan(x[5])
    assert x[3] == x[4] and np.signbit(x[1]) == 0


@pytest.mark.parametrize("spread", [1e-10, 1e-4])
def test_frontier_plot_of_one_policy_is_flat_without_offset(figures, spread):
    wobble = spread * np.array([0.0, 1.0, -1.0])
    front = _front([0, 0.5, 1], -1875.193 + wobble, -1600.015 - wobble)
    plots.plot_frontier(front, "unused.png")
    (fig,) = figures
    ax = fig.axes[0]
    assert ax.yaxis.get_offset_text().get_text() == ""
    assert ax.xaxis.get_offset_text().get_text() == ""
    for line in ax.get_lines()[:2]:  # the frontier's line and its points
        assert np.ptp(line.get_ydata()) == 0 and np.ptp(line.get_xdata()) == 0
    low, high = ax.get_ylim()
    assert high - low > 1 and low < -1600.015 < high
    assert all("e-" not in t.get_text() for t in ax.get_yticklabels() + ax.get_xticklabels())


def test_cli_table_prints_no_round_off():
    rows = [{"lam": 0.0, "expected_return": -1600.015, "time_in_obstacle": 8.8e-10},
            {"lam": 1.0, "expected_return": -1600.015 + 1e-10, "time_in_obstacle": 12.5}]
    out = io.StringIO()
    print_table(rows, list(rows[0]), file=out)
    text = out.getvalue()
    assert "e-10" not in text and "e-" not in text
    assert text.count("-1600") == 2 and re.search(r"\b0\s*$", text.splitlines()[1])


# ----------------------------------------------------------------- the exact frontier
def _polyline_at(front, c):
    """The drawn polyline's expected return at CVaR ``c`` (its points sorted by CVaR)."""
    order = np.argsort(front.cvars)
    return np.interp(c, front.cvars[order], front.expected_returns[order])


def _random_policies(mdp, n, seed=0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        pi = rng.dirichlet(np.full(mdp.n_actions, 0.3), size=mdp.n_states)
        yield pi


@pytest.fixture(scope="module")
def random_mdp():
    # the agreement grid's random MDP: its PPO point sat above 3 lams
    return mdp_and_posterior("random-mdp", 0)


def test_exact_frontier_is_drawn_from_the_dense_lams(random_mdp):
    mdp, post = random_mdp
    front = exact_frontier(mdp, post, ALPHA)
    assert len(DENSE_LAMS) == 101
    assert all(np.any(np.isclose(front.lams, lam, atol=1e-9)) for lam in DENSE_LAMS)
    assert np.all(np.diff(front.lams) > 0) and "0, 0.01, ..., 1 (101 lams)" in front.note


@pytest.mark.parametrize("start", [DENSE_LAMS, (0.0, 0.5, 1.0)])
def test_no_policy_lies_above_the_exact_frontier(random_mdp, start):
    mdp, post = random_mdp
    drawn = exact_frontier(mdp, post, ALPHA, lams=start)
    scale = max(1.0, np.abs(drawn.expected_returns).max(), np.abs(drawn.cvars).max())
    others = np.r_[np.random.default_rng(1).uniform(0, 1, 40), 0.82, 0.843, 0.848, 0.87]
    probe = frontier(mdp, post, ALPHA, others)  # optima at lams the drawing did not use
    points = list(zip(probe.cvars, probe.expected_returns, strict=True))
    points += [(ev.cvar, ev.expected_return) for ev in
               (evaluate_policy(mdp, post, pi, ALPHA, 0.5) for pi in _random_policies(mdp, 30))]
    for c, e in points:
        assert c <= drawn.cvars.max() + 1e-6 * scale
        assert e <= _polyline_at(drawn, c) + 1e-6 * scale

    # the old drawing, a polyline through the optima at three lams, has policies above it
    coarse = frontier(mdp, post, ALPHA, [0.0, 0.5, 1.0])
    assert max(e - _polyline_at(coarse, c) for c, e in points) > 0.1


def test_frontier_plot_draws_the_exact_line_and_says_from_which_lams(figures, random_mdp):
    mdp, post = random_mdp
    front = frontier(mdp, post, ALPHA, [0.0, 0.5, 1.0])
    exact = exact_frontier(mdp, post, ALPHA, [0.0, 0.5, 1.0], solved=front)
    assert len(exact.lams) > 3  # vertices between the lams were found
    plots.plot_frontier(front, "unused.png", exact=exact)
    ax = figures[0].axes[0]
    line = ax.get_lines()[0]
    assert len(line.get_xdata()) == len(exact.lams)
    legend = " ".join(t.get_text() for t in ax.get_legend().get_texts()).replace("\n", " ")
    assert "exact LP frontier" in legend and "more between them" in legend


def test_agreement_frontier_keeps_coinciding_points_visible(figures):
    front = _front([0, 1], [-2.0, -5.0], [0.0, 1.0], note="optima at lam = 0, 1")
    rows = [{"method": m, "alpha": ALPHA, "lam": 1.0, "cvar": -5.0, "expected_return": 1.0}
            for m in ("exact", "ppo")]
    plots.plot_agreement_frontier(front, rows, "unused.png")
    ax = figures[0].axes[0]
    marks = [ln for ln in ax.get_lines() if ln.get_label() in ("exact", "ppo")]
    assert len({ln.get_markersize() for ln in marks}) == 2
    assert all(ln.get_markerfacecolor() == "none" for ln in marks)


# ----------------------------------------------------------------- other figures
def test_baselines_at_one_point_are_all_visible(figures):
    front = _front([0, 1], [-2.0, -5.0], [0.0, 1.0])
    ev = SimpleNamespace(cvar=-5.0, expected_return=1.0)
    plots.plot_frontier(front, "unused.png", baselines={"mean": ev, "map": ev})
    ax = figures[0].axes[0]
    marks = {ln.get_label(): ln for ln in ax.get_lines() if ln.get_label() in ("mean", "map")}
    assert marks["mean"].get_markersize() > marks["map"].get_markersize()
    assert marks["mean"].get_markerfacecolor() == "none"  # hollow: the one below shows
    assert marks["map"].get_zorder() > marks["mean"].get_zorder()


def test_trajectories_figure_has_labels_legend_and_episode_count():
    fig, ax = plots.subplots()
    t = np.linspace(0, 1, 20)[:, None]
    episodes = [{"positions": np.hstack([-100 + 100 * t, 50 - 50 * t + i])} for i in range(3)]
    plot_trajectories(ax, episodes)
    assert ax.get_xlabel() and ax.get_ylabel()
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any("start" in x for x in legend) and any("goal" in x for x in legend)
    assert any("obstacle" in x for x in legend)
    assert "3 episodes" in ax.get_title()


def flat_solution(env):
    """A stand-in LP solution: every occupancy 0.1, the uniform policy."""
    shape = (env.mdp.n_states, env.mdp.n_actions)
    return SimpleNamespace(occupancy=np.full(shape, 0.1), policy=np.full(shape, 0.25),
                           alpha=ALPHA, lam=0.5)


def test_lava_policy_plot_has_cell_ticks_and_says_there_is_no_goal(figures):
    env = make_tabular("lava")
    sol = flat_solution(env)
    plots.plot_occupancy(env, sol, "unused.png")
    ax = figures[0].axes[0]
    ticks = {t.get_text(): y for t, y in zip(ax.get_yticklabels(), ax.get_yticks(), strict=True)}
    assert sorted(ticks) == ["0", "1", "2"] and ticks["0"] > ticks["2"]  # row 0 at the top
    assert [t.get_text() for t in ax.get_xticklabels()] == ["0", "1", "2", "3", "4"]
    assert ax.get_ylabel() == "row" and ax.get_xlabel() == "column"
    assert any("no goal" in t.get_text() for t in ax.get_legend().get_texts())


def test_policy_plot_marks_the_goal(figures):
    env = make_tabular("gridworld")
    sol = flat_solution(env)
    plots.plot_occupancy(env, sol, "unused.png")
    ax = figures[0].axes[0]
    assert "goal" in [t.get_text() for t in ax.get_legend().get_texts()]


# ----------------------------------------------------------------- help texts
def test_every_option_help_shows_its_default():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.choices and isinstance(a.choices, dict))
    missing = []
    for name, p in sub.choices.items():
        text = p.format_help()
        for action in p._actions:
            if (not action.option_strings or action.help is None or action.nargs == 0
                    or action.default is None):
                continue
            if "default" not in action.help:
                missing.append(f"{name} {action.option_strings[0]}")
        assert "usage" in text
    assert not missing, missing


def test_pipeline_quick_help_names_its_folder():
    sub = next(a for a in build_parser()._actions if a.choices and isinstance(a.choices, dict))
    assert "results/pipeline-quick" in sub.choices["pipeline"].format_help()


def test_a_saved_png_is_a_small_palette_image_of_the_same_picture(tmp_path):
    """save_figure writes PNGs as 256-colour palette images: the same size in pixels, a
    plot's colours kept to within the palette's rounding, a fraction of the bytes."""
    import io

    from matplotlib.figure import Figure
    from PIL import Image

    from broil.plots import save_figure

    fig = Figure(figsize=(4, 3))
    ax = fig.add_subplot()
    ax.plot([0, 1, 2], [0, 1, 0], color="tab:blue", lw=3)
    ax.fill_between([0, 1, 2], [0, 0.5, 0], color="tab:red", alpha=0.3)
    raw = io.BytesIO()
    fig.savefig(raw, format="png", dpi=120, bbox_inches="tight")
    path = save_figure(fig, tmp_path / "plot.png")
    small, full = Image.open(path), Image.open(io.BytesIO(raw.getvalue()))
    assert small.mode == "P" and small.size == full.size
    difference = np.abs(np.asarray(small.convert("RGBA"), float)
                        - np.asarray(full.convert("RGBA"), float))
    assert difference.mean() < 2.0 and path.stat().st_size < len(raw.getvalue())
