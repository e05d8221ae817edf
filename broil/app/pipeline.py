"""PointBot end to end: ranked demonstrations -> B-REX -> exact BROIL -> BROIL-PPO -> report.

``run_pipeline(out)`` (``broil pipeline``, ``make demo``) runs five stages on the stage
mechanism of ``broil.app.stages``, each saving its output under ``out`` and reused by a
later run with the same settings (a stage whose settings changed, or one of whose outputs
is damaged or missing by its recorded size and sha256, runs again, and so does every stage
after it):

  1. ``demos``: scripted demonstrations through / around the obstacle, ranked by their true
     return (collision cost -100): ``demos.npz``, ``preferences.json``;
  2. ``brex``: the B-REX posterior over the (inside, outside) weights: ``brex_chain.npz``,
     ``posterior.npz``, ``brex.png``;
  3. ``lp``: the exact BROIL frontier over lam on the discretised arena for the Eq. 21
     reward built from that posterior: ``lp_frontier.json`` (one row per lam),
     ``lp_frontier.png`` (its line through the optima and every vertex between them,
     ``lp.exact_frontier``);
  4. ``pg``: a short BROIL-PPO run on the continuous ``PointBot-v0`` with the same reward
     posterior: run directory ``ppo/`` (resumable), ``pg_summary.json``,
     ``pg_trajectories.png``;
  5. ``report``: ``report.md``, one page with the figures, every lam's row and this run's
     wall time beside the compute time of the stages it ran and of those it reused.

Like ``broil.app.agreement`` it composes ``lp`` and ``pg``. The helpers (``rollouts``,
``summarize_rollouts``, ``lp_switch_lam``, ``train_pointbot``, ``plot_trajectories``) are
shared with ``paper_figures/`` (Figures 7-11). Its numbers of the PPO policy are of
undiscounted episode sums (``episode_*``), the LP's of discounted returns.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch, Rectangle

from broil.app.active_pointbot import FIGURE as ACTIVE_FIGURE
from broil.app.active_pointbot import OUTPUTS as ACTIVE_OUTPUTS
from broil.app.active_pointbot import POSTERIOR as ACTIVE_POSTERIOR
from broil.app.active_pointbot import (
    ROUNDS,
    TRUE_WEIGHTS,
    active_spec,
    arena_demonstrations,
    run_active,
)
from broil.app.pipeline_settings import PipelineConfig
from broil.app.stages import Stages, timing_text
from broil.brex import BrexResult, sample_posterior
from broil.envs import pointbot_geometry as geo
from broil.envs import pointbot_grid
from broil.envs.pointbot_demos import demo_set, rank_by_return
from broil.envs.posteriors import BREX_POINTBOT_FEATURES, pointbot_brex_spec
from broil.io import (
    exclusive_directory,
    read_json,
    read_npz,
    reading,
    save_npz,
    write_json,
)
from broil.plots import plot_brex, plot_frontier, save_figure, snap, subplots
from broil.posterior import RewardPosterior
from lp import exact_frontier, frontier
from pg import Config, run_policy, train
from pg.evaluation import summarize_episodes

#: an episode "goes through" the obstacle when it spends at least this many steps inside
#: (crossing the 30-unit square at top speed 5 takes 6; grazing a corner takes 1 or 2)
THROUGH_STEPS = 3
#: the active stage's folder under ``out``; a regret below ``ACTIVE_REGRET_TOL``
#: (discounted; the arena's returns are about -1,300) counts as the true optimum's route
ACTIVE_FOLDER, ACTIVE_REGRET_TOL = "active", 0.5


# ----------------------------------------------------------------- shared helpers
def rollouts(run_dir, spec=None, episodes: int = 5, seed: int = 12345,
             env_id: str | None = None, deterministic: bool = False) -> list[dict]:
    """Run a trained PointBot policy (``pg.run_policy``, seeded): per episode the positions
    (T + 1, 2), the steps inside an obstacle (``inside``), the true return and the
    undiscounted and discounted feature sums (k,). ``spec`` defaults to the run's own."""
    episodes, _, _ = run_policy(run_dir, episodes, seed, spec=spec, env_id=env_id,
                                deterministic=deterministic, record_info=("position",))
    inside = geo.FEATURE_NAMES.index("inside_obstacle")
    for e in episodes:
        e["positions"] = e.pop("position")
        e["inside"] = float(e["features"][inside])
    return episodes


def summarize_rollouts(episodes: list[dict], posterior: RewardPosterior, alpha: float,
                       lam: float) -> dict:
    """``pg.evaluation.summarize_episodes`` (true return; posterior expected return, CVaR,
    VaR and objective of undiscounted and discounted feature sums), and ``through``: the
    fraction of episodes that spend at least ``THROUGH_STEPS`` steps inside an obstacle."""
    out = summarize_episodes(episodes, posterior, alpha, lam)
    del out["episode_psi"], out["discounted_psi"]  # the report's JSON keeps scalars
    return out | {"through": float(np.mean([e["inside"] >= THROUGH_STEPS for e in episodes])),
                  "steps_inside": float(np.mean([e["inside"] for e in episodes]))}


def lp_switch_lam(posterior: RewardPosterior | None = None, alpha: float = 0.95,
                  lams=None, obstacles=(geo.OBSTACLE,)):
    """Exact BROIL on the discretised PointBot over ``lams`` (default 0, 0.01, ..., 1).

    Returns ({"enters": the smallest lam whose optimal policy spends any time (> 1e-3
    discounted steps) in an obstacle, "through": the smallest lam whose policy spends at
    least ``THROUGH_STEPS`` discounted steps there; None where no lam does}, the
    frontier's rows with ``time_in_obstacle``, the ``lp.Frontier``).
    """
    env = pointbot_grid(obstacles=obstacles, posterior=posterior)
    lams = np.round(np.linspace(0, 1, 101), 2) if lams is None else np.asarray(lams, float)
    front = frontier(env.mdp, env.posterior, alpha, lams)
    rows = [s.summary() | {"time_in_obstacle": float(s.feature_expectations[1])}
            for s in front.solutions]
    return switch_lams(rows), rows, front


def switch_lams(rows: list[dict]) -> dict:
    """{"enters", "through"} of ``lp_switch_lam`` from its frontier rows."""
    def first(threshold):
        return next((r["lam"] for r in rows if r["time_in_obstacle"] > threshold), None)

    return {"enters": first(1e-3), "through": first(THROUGH_STEPS - 1e-9)}


#: path colours: matplotlib's cycle without its green and red (the goal's and obstacle's)
PATH_COLORS = ("C0", "C1", "C4", "C5", "C6", "C7", "C8", "C9")


def plot_trajectories(ax, episodes: list[dict], obstacles=(geo.OBSTACLE,), title=None,
                      legend: bool = True):
    """The arena with its obstacle(s), start, goal and each episode's path, axis labels and
    a legend; ``title`` defaults to the number of episodes drawn."""
    for box in obstacles:
        ax.add_patch(Rectangle((box.x_min, box.y_min), box.x_max - box.x_min,
                               box.y_max - box.y_min, color="red", alpha=0.3, lw=0))
    for i, e in enumerate(episodes):
        ax.plot(*e["positions"].T, lw=1.2, color=PATH_COLORS[i % len(PATH_COLORS)])
    ax.add_patch(Circle(geo.GOAL, geo.GOAL_RADIUS, color="green", alpha=0.4))
    ax.plot(*geo.START, "ks", ms=5)
    x0, x1, y0, y1 = geo.ARENA
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.tick_params(labelsize=7)
    ax.set_xlabel("x", fontsize=8)
    ax.set_ylabel("y", fontsize=8)
    if legend:
        handles = [Line2D([], [], ls="none", marker="s", color="k", ms=5, label="start"),
                   Line2D([], [], ls="none", marker="o", color="green", alpha=0.4, ms=9,
                          label=f"goal (radius {geo.GOAL_RADIUS:g})"),
                   Patch(color="red", alpha=0.3, lw=0,
                         label="obstacle" if len(obstacles) == 1 else "obstacles"),
                   Line2D([], [], color=PATH_COLORS[0], lw=1.2, label="episode path")]
        ax.legend(handles=handles, loc="lower left", fontsize=6)
    n = len(episodes)
    ax.set_title(title or f"{n} episode{'s' * (n != 1)}", fontsize=9)


def train_pointbot(spec, run_dir, algo: str = "ppo", alpha: float = 0.95, lam: float = 0.5,
                   seed: int = 0, epochs: int = 60, steps_per_epoch: int = 4000,
                   env_id: str = "PointBot-v0", progress: bool = False, threads: int = 1,
                   pi_lr: float | None = None):
    """Train (or finish, or reuse) one BROIL policy on the continuous PointBot.

    ``pi_lr`` defaults to 3e-4 for PPO and 3e-3 for VPG / RTG, which take one policy step
    per epoch (lam = 1, 40 epochs: true return -2,200 at 3e-3, -3,750 at 1e-2; at 3e-4
    VPG was still near -4,000 after 60 epochs)."""
    run_dir = Path(run_dir)
    if (run_dir / "policy.pt").exists():
        return run_dir
    if pi_lr is None:
        pi_lr = 3e-4 if algo == "ppo" else 3e-3
    config = Config(env=env_id, posterior=spec.name, algo=algo, alpha=alpha, lam=lam,
                    epochs=epochs, steps_per_epoch=steps_per_epoch, seed=seed,
                    normalize_obs=True, pi_lr=pi_lr)
    train(config, run_dir=run_dir, spec=spec, progress=progress,
          resume=(run_dir / "checkpoint.pt").exists(), threads=threads)
    return run_dir


# ----------------------------------------------------------------- the main job
#: the files each stage writes under ``out``: its marker records their sizes and hashes
OUTPUTS = {"demos": ("demos.npz", "preferences.json"),
           "brex": ("brex_chain.npz", "posterior.npz", "brex.png"),
           "active": tuple(f"{ACTIVE_FOLDER}/{name}" for name in ACTIVE_OUTPUTS),
           "lp": ("lp_frontier.json", "lp_frontier.png"),
           "pg": ("ppo/policy.pt", "pg_summary.json", "pg_trajectories.png"),
           "report": ("summary.json", "report.md")}


def run_pipeline(out="results/pipeline", config: PipelineConfig | None = None,
                 log=print, progress: bool = True) -> dict:
    """Run (or finish) the five stages; returns the summary written into the report.

    ``out`` is held exclusively while the pipeline runs: a second pipeline on it raises
    ``broil.io.DirectoryBusy`` (naming the first) before touching anything."""
    config = config or PipelineConfig()
    with exclusive_directory(out):
        stages = Stages(Path(out), config, log, OUTPUTS, progress)
        stages.run("demos", _demos_stage)
        demo_features, routes, prefs = _read_demos(stages.out)
        if config.active:
            stages.run("active", _active_stage, demo_features, prefs)
            spec = active_spec(RewardPosterior.load(stages.out / ACTIVE_FOLDER / ACTIVE_POSTERIOR))
            brex_post = None
        else:
            stages.run("brex", _brex_stage, demo_features, prefs)
            brex_post = RewardPosterior.load(stages.out / "posterior.npz")
            spec = pointbot_brex_spec(brex_post, config.cost_scale)
        stages.run("lp", _lp_stage, spec)
        # a summary of an older broil lacks the episode_* numbers: the stage runs again
        stages.run("pg", _pg_stage, spec,
                   reusable=lambda: "episode_cvar" in _read_pg_summary(stages.out))
        summary = _summary(stages, routes, prefs, brex_post)
        stages.run_always("report", _report_stage, summary)
        log(f"wrote {stages.out / 'report.md'}")
        return summary


def _demos_stage(stages: Stages) -> None:
    """1. Scripted demonstrations, ranked by their true return (with ``active``: noisy
    roll-outs of the arena's optimum that stay outside the obstacle, their features the
    three of ``geo.FEATURE_NAMES``)."""
    out, config = stages.out, stages.config
    if config.active:
        stages.log(f"[demos] {config.active_demos} arena demonstrations outside the obstacle")
        features, prefs = arena_demonstrations(config.active_demos, config.seed)
        save_npz(out / "demos.npz", features=features,
                 routes=np.array(["around"] * len(features)),
                 true_returns=features @ TRUE_WEIGHTS)
        write_json(out / "preferences.json", [list(map(int, p)) for p in prefs])
        return
    stages.log(f"[demos] {config.n_through} through, {config.n_around} around the obstacle")
    demos = demo_set(config.n_through, config.n_around, seed=config.seed)
    prefs = rank_by_return(demos)
    save_npz(out / "demos.npz", features=np.stack([d.features for d in demos]),
             routes=np.array([d.route for d in demos]),
             true_returns=np.array([d.true_return(geo.TRUE_COLLISION_COST) for d in demos]))
    write_json(out / "preferences.json", [list(map(int, p)) for p in prefs])


def _read_demos(out: Path) -> tuple[np.ndarray, np.ndarray, list[tuple]]:
    """The demonstrations' feature counts (n, 2) and routes (n,), and the preferences."""
    with reading(out / "demos.npz", "demonstration file (.npz)"):
        data = read_npz(out / "demos.npz", ("features", "routes"))
    prefs = [tuple(p) for p in read_json(out / "preferences.json", "preference list")]
    return data["features"], data["routes"], prefs


def _brex_stage(stages: Stages, demo_features: np.ndarray, prefs: list[tuple]) -> None:
    """2. The B-REX posterior over the (inside, outside) weights."""
    out, config = stages.out, stages.config
    stages.log(f"[brex] {config.brex_steps:,} MCMC steps x {config.brex_chains} chains, "
               f"{len(prefs)} preferences")
    res = sample_posterior(demo_features, prefs, n_steps=config.brex_steps,
                           burn_in=min(5_000, config.brex_steps // 10),
                           thin=20 if config.brex_steps >= 20_000 else 1,
                           chains=config.brex_chains, seed=config.seed,
                           progress=stages.progress)
    post = res.to_posterior(bins=50)
    res.save(out / "brex_chain.npz")
    post.save(out / "posterior.npz", feature_names=BREX_POINTBOT_FEATURES)
    plot_brex(res, post, out / "brex.png", feature_names=["inside", "outside"],
              title=f"B-REX: {len(demo_features)} demonstrations, {len(prefs)} preferences")


def _active_stage(stages: Stages, demo_features: np.ndarray, prefs: list[tuple]) -> None:
    """2. Active B-REX: rounds of BROIL on the arena, roll-outs and synthetic queries; a
    killed run resumes in ``active/`` (kept only if the same settings made it; more
    --queries continue it)."""
    config = stages.config
    stages.log(f"[active] {config.queries} queries, {config.queries_per_round} a round, "
               f"by {config.acquisition}; learner: exact BROIL on the arena at lams "
               + ", ".join(f"{lam:g}" for lam in config.active_lams))
    folder = stages.out / ACTIVE_FOLDER
    stages.keep_run_directory(folder, config.stage_settings("active"), extendable=("queries",))
    run_active(folder, config, demo_features, prefs, log=stages.log)


def _lp_stage(stages: Stages, spec) -> None:
    """3. The exact BROIL frontier on the discretised arena."""
    out, config = stages.out, stages.config
    lams = np.linspace(0, 1, config.lp_lams)
    stages.log(f"[lp] exact BROIL frontier, {len(lams)} lams, alpha = {config.alpha}")
    _, rows, front = lp_switch_lam(spec.posterior, config.alpha, lams)
    write_json(out / "lp_frontier.json", rows)
    grid = pointbot_grid(posterior=spec.posterior)  # the arena lp_switch_lam solved
    # the line through the optima at these lams and at every vertex between them
    drawn = exact_frontier(grid.mdp, grid.posterior, config.alpha, lams, solved=front)
    plot_frontier(front, out / "lp_frontier.png", exact=drawn,
                  title=f"exact BROIL, discretised PointBot, alpha = {config.alpha}")


def _pg_stage(stages: Stages, spec) -> None:
    """4. BROIL-PPO on the continuous PointBot, its evaluation and trajectories."""
    out, config = stages.out, stages.config
    stages.log(f"[pg] BROIL-PPO on PointBot-v0: {config.pg_epochs} epochs x "
               f"{config.pg_steps_per_epoch} steps, alpha = {config.alpha}, lam = {config.lam}")
    run_dir = out / "ppo"
    # the stage's settings include the posterior's: a run on another one is not resumed
    stages.keep_run_directory(run_dir, config.stage_settings("pg"))
    train_pointbot(spec, run_dir, "ppo", config.alpha, config.lam, config.seed,
                   config.pg_epochs, config.pg_steps_per_epoch, progress=stages.progress,
                   threads=config.threads)
    episodes = rollouts(run_dir, spec, config.eval_episodes)
    summary = summarize_rollouts(episodes, spec.posterior, config.alpha, config.lam)
    write_json(out / "pg_summary.json", summary)
    fig, ax = subplots(figsize=(6, 4))
    drawn = episodes[:5]
    plot_trajectories(ax, drawn, title=f"BROIL-PPO, alpha = {config.alpha}, lam = "
                      f"{config.lam}: {len(drawn)} of {len(episodes)} evaluation episodes")
    save_figure(fig, out / "pg_trajectories.png")


def _read_pg_summary(out: Path) -> dict:
    """The PPO policy's evaluation (``summarize_rollouts``) that the ``pg`` stage saved."""
    return json.loads((out / "pg_summary.json").read_text())


def _summary(stages: Stages, routes: np.ndarray, prefs: list[tuple],
             brex_post: RewardPosterior) -> dict:
    """What ``summary.json`` holds and the report shows, from the stages' saved outputs
    (``routes`` (n,): each demonstration's route; ``brex_post`` None with ``active``, whose
    rounds the summary adds as ``active``)."""
    active = stages.config.active
    res = BrexResult.load(stages.out / (f"{ACTIVE_FOLDER}/chains.npz" if active
                                      else "brex_chain.npz"))
    rounds = {"active": read_json(stages.out / ACTIVE_FOLDER / ROUNDS, "active rounds")} \
        if active else {}
    return {
        "config": asdict(stages.config),
        "demos": {"n": int(len(routes)), "through": int(np.sum(routes == "through")),
                  "preferences": len(prefs)},
        "brex": {"accept_rate": float(res.accept_rate),
                 "boxes": None if active else int(brex_post.m),
                 "mean_weights": res.mean_weights.tolist(),
                 "map_weights": res.map_weights.tolist(),
                 "rhat_max": float(np.max(res.diagnostics()["rhat"]))},
        **rounds,
        "lp": json.loads((stages.out / "lp_frontier.json").read_text()),
        "pg": _read_pg_summary(stages.out),
        **stages.timing()}


def _report_stage(stages: Stages, summary: dict) -> None:
    """5. ``summary.json`` and ``report.md``."""
    write_json(stages.out / "summary.json", summary)
    (stages.out / "report.md").write_text(_report(summary))


#: the report's LP table lists every lam up to this many; beyond, an even subset
REPORT_MAX_ROWS = 41


def _fixed(x: float, digits: int) -> str:
    """``x`` to ``digits`` decimals, without a sign on a zero (-0.000)."""
    text = f"{x:.{digits}f}"
    return text[1:] if text.startswith("-") and float(text) == 0 else text


def _lp_table(rows: list[dict]) -> list[str]:
    """The LP frontier's table: every lam (an even subset beyond ``REPORT_MAX_ROWS``, said
    so), values within ``broil.plots.SHOW_REL_TOL`` of each other shown equal."""
    keys = ("expected_return", "cvar", "objective", "time_in_obstacle")
    returns = snap([r[k] for r in rows for k in keys[:3]])  # one scale for the returns
    cols = dict(zip(keys[:3], returns.reshape(len(rows), 3).T, strict=True))
    cols["time_in_obstacle"] = snap([r["time_in_obstacle"] for r in rows])
    shown = list(range(len(rows)))
    note = []
    if len(rows) > REPORT_MAX_ROWS:
        step = -(-(len(rows) - 1) // (REPORT_MAX_ROWS - 1))
        shown = sorted(set(shown[::step]) | {len(rows) - 1})
        note = ["", f"Shown: one lam in {step} of the {len(rows)} (and the last), "
                    f"{len(shown)} rows; lp_frontier.json has them all."]
    return ["| lam | E[return] | CVaR | objective | time in obstacle |",
            "|---:|---:|---:|---:|---:|",
            *[f"| {rows[i]['lam']:g} | {_fixed(cols['expected_return'][i], 1)} | "
              f"{_fixed(cols['cvar'][i], 1)} | {_fixed(cols['objective'][i], 1)} | "
              f"{_fixed(cols['time_in_obstacle'][i], 3)} |" for i in shown], *note]


def _brex_section(s: dict) -> list[str]:
    """The report's first section without ``active``: the demonstrations and B-REX."""
    c, b = s["config"], s["brex"]
    w_in, w_out = (c["cost_scale"] * w for w in b["mean_weights"])
    return [
        "## 1. Demonstrations and B-REX", "",
        f"{s['demos']['n']} scripted demonstrations ({s['demos']['through']} through the "
        f"obstacle), ranked by their true return (collision cost "
        f"{geo.TRUE_COLLISION_COST:g}): {s['demos']['preferences']} preferences. B-REX: "
        f"{c['brex_steps']:,} steps x {c['brex_chains']} chains, acceptance "
        f"{b['accept_rate']:.2f}, max split R-hat {b['rhat_max']:.4f}, {b['boxes']} boxes of "
        f"the 50 x 50 grid. Mean (inside, outside) weights ({b['mean_weights'][0]:.3f}, "
        f"{b['mean_weights'][1]:.3f}); Eq. 21 reward: -distance {w_in:+.1f} x inside "
        f"{w_out:+.1f} x outside (mean, x {c['cost_scale']:g}).", "",
        "![B-REX](brex.png)", ""]


def _active_section(s: dict) -> list[str]:
    """The report's first section with ``active``: the demonstrations and the rounds."""
    c, b, rows = s["config"], s["brex"], s["active"]
    oracle = ("always the better one" if c["oracle_rationality"] is None else
              f"Boltzmann-rational with confidence {c['oracle_rationality']:g}")
    if c["oracle_mistakes"]:
        oracle += f", flipping {c['oracle_mistakes']:.0%} of its answers"
    lams = [p["lam"] for p in rows[0]["policies"]]
    right = next((r["queries"] for r in rows
                  if all(p["regret"] < ACTIVE_REGRET_TOL for p in r["policies"])), None)
    last = rows[-1]
    verdict = (f"After {right} queries the route at every lam is the LP's optimum under the "
               "true reward (regret below 0.5)" if right is not None else
               "After the last query the routes still differ from the LP's optimum under "
               "the true reward (regrets " + ", ".join(
                   f"{p['regret']:.1f}" for p in last["policies"]) + ")")
    head = " | ".join(f"lam {lam:g}: time inside / regret" for lam in lams)
    return [
        "## 1. Demonstrations and active B-REX", "",
        f"{s['demos']['n']} demonstrations on the discretised arena, none entering the "
        f"obstacle, ranked by their true return (collision cost {geo.TRUE_COLLISION_COST:g}): "
        f"{s['demos']['preferences']} preferences. Then {last['queries']} queries, at most "
        f"{c['queries_per_round']} a round, chosen by {c['acquisition'].replace('_', ' ')} "
        "among this round's roll-outs of the learner (exact BROIL on the arena at lam "
        + ", ".join(f"{lam:g}" for lam in lams) + f", {c['rollouts']} roll-outs each) "
        f"against every earlier trajectory; the oracle prefers the higher true return, "
        f"{oracle}. B-REX over (distance / 100, inside, outside), confidence "
        f"{c['active_beta']:g}, {c['active_brex_steps']:,} steps x {c['brex_chains']} chains "
        f"a round, warm-started; last round: acceptance {b['accept_rate']:.2f}, max split "
        f"R-hat {b['rhat_max']:.4f}.", "",
        f"**{verdict}**; the posterior mass that rates the straight route through the "
        f"obstacle above the true optimum's route went from {rows[0]['mass_on_hack']:.2f} to "
        f"{last['mass_on_hack']:.2f}. Regret: the true optimum's discounted true return "
        "minus the policy's.", "",
        f"| queries | mass on the straight route | {head} |",
        "|---:|---:|" + "---:|" * len(lams),
        *[f"| {r['queries']} | {r['mass_on_hack']:.3f} | " + " | ".join(
            f"{p['time_in_obstacle']:.2f} / {_fixed(p['regret'], 1)}" for p in r["policies"])
          + " |" for r in rows],
        "", f"![active B-REX]({ACTIVE_FOLDER}/{ACTIVE_FIGURE})", ""]


def _report(s: dict) -> str:
    c, pg = s["config"], s["pg"]
    lp_at = min(s["lp"], key=lambda r: abs(r["lam"] - c["lam"]))
    switch = switch_lams(s["lp"])["enters"]
    lines = [
        "# broil pipeline: PointBot from ranked demonstrations to a robust policy", "",
        f"Seed {c['seed']}. {timing_text(s)}", "",
        *(_active_section(s) if c.get("active") else _brex_section(s)),
        "## 2. Exact BROIL on the discretised arena", "",
        f"alpha = {c['alpha']}; discounted (gamma 0.99) returns. The optimal policy first "
        "enters the obstacle at lam = " + ("never (it avoids it for every lam)"
                                           if switch is None else f"{switch:g}") + ".", "",
        *_lp_table(s["lp"]),
        "", "![LP frontier](lp_frontier.png)", "",
        "## 3. BROIL-PPO on the continuous PointBot", "",
        f"{c['pg_epochs']} epochs x {c['pg_steps_per_epoch']} steps, alpha = {c['alpha']}, "
        f"lam = {c['lam']}; {pg['episodes']} evaluation episodes (undiscounted).", "",
        "| quantity | PPO policy (continuous) | exact optimum (discretised, discounted) |",
        "|---|---:|---:|",
        f"| true return (collision cost {geo.TRUE_COLLISION_COST:g}) | "
        f"{pg['true_return']:.1f} | - |",
        f"| posterior E[return] | {pg['episode_expected_return']:.1f} | "
        f"{lp_at['expected_return']:.1f} |",
        f"| CVaR_{c['alpha']} | {pg['episode_cvar']:.1f} | {lp_at['cvar']:.1f} |",
        f"| episodes through the obstacle (>= {THROUGH_STEPS} steps inside) | "
        f"{pg['through']:.0%} ({pg['steps_inside']:.1f} steps inside) | "
        f"{lp_at['time_in_obstacle']:.1f} discounted steps inside |",
        "", "![PPO trajectories](pg_trajectories.png)", "",
        "The continuous and discretised numbers differ in kind (undiscounted episode sums "
        "with velocity dynamics versus discounted returns on a 5-unit grid); compare "
        "their decisions, not their values.", "",
    ]
    return "\n".join(lines)
