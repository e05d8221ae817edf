"""PointBot end to end: ranked demonstrations -> B-REX -> exact BROIL -> BROIL-PPO -> report.

``run_pipeline(out)`` (``broil pipeline``, ``make demo``) runs five stages, each saving its
output under ``out`` and reused by a later run with the same settings (a stage whose
settings changed runs again, and so does every stage after it):

  1. ``demos``: scripted demonstrations through / around the obstacle, ranked by their true
     return (collision cost -100): ``demos.npz``, ``preferences.json``;
  2. ``brex``: the B-REX posterior over the (inside, outside) weights: ``brex_chain.npz``,
     ``posterior.npz``, ``brex.png``;
  3. ``lp``: the exact BROIL frontier over lam on the discretised arena for the Eq. 21
     reward built from that posterior: ``lp_frontier.json``, ``lp_frontier.png``;
  4. ``pg``: a short BROIL-PPO run on the continuous ``PointBot-v0`` with the same reward
     posterior: run directory ``ppo/`` (resumable), ``pg_rollouts.json``,
     ``pg_trajectories.png``;
  5. ``report``: ``report.md``, one page with the figures and a table.

Like ``broil.app.agreement`` it composes ``lp`` and ``pg``. The helpers (``rollouts``,
``summarize_rollouts``, ``lp_switch_lam``, ``train_pointbot``, ``plot_trajectories``) are
shared with ``paper_figures/`` (Figures 7-11). Its numbers of the PPO policy are of
undiscounted episode sums (``episode_*``), the LP's of discounted returns.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from matplotlib.patches import Circle, Rectangle

from broil._validation import check_alpha, check_lam
from broil.brex import BrexResult, sample_posterior
from broil.envs import pointbot_geometry as geo
from broil.envs import pointbot_grid
from broil.envs.pointbot_demos import demo_set, rank_by_return
from broil.envs.wrappers import pointbot_brex_spec
from broil.io import save_npz, write_json
from broil.plots import plot_brex, plot_frontier, save_figure, subplots
from broil.posterior import RewardPosterior
from lp import frontier
from pg import Config, run_policy, train
from pg.evaluation import summarize_episodes

STAGES = ("demos", "brex", "lp", "pg", "report")
#: an episode "goes through" the obstacle when it spends at least this many steps inside
#: (crossing the 30-unit square at top speed 5 takes 6; grazing a corner takes 1 or 2)
THROUGH_STEPS = 3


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


def plot_trajectories(ax, episodes: list[dict], obstacles=(geo.OBSTACLE,), title=None):
    """The arena with its obstacle(s), start, goal and each episode's path."""
    for box in obstacles:
        ax.add_patch(Rectangle((box.x_min, box.y_min), box.x_max - box.x_min,
                               box.y_max - box.y_min, color="red", alpha=0.3, lw=0))
    for i, e in enumerate(episodes):
        ax.plot(*e["positions"].T, lw=1.2, color=f"C{i % 10}")
    ax.add_patch(Circle(geo.GOAL, geo.GOAL_RADIUS, color="green", alpha=0.4))
    ax.plot(*geo.START, "ks", ms=5)
    x0, x1, y0, y1 = geo.ARENA
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.tick_params(labelsize=7)
    if title:
        ax.set_title(title, fontsize=9)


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
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:  # leave the caller's thread count as it was (oversubscribed threads crawl)
        train(config, run_dir=run_dir, spec=spec, progress=progress,
              resume=(run_dir / "checkpoint.pt").exists())
    finally:
        torch.set_num_threads(before)
    return run_dir


# ----------------------------------------------------------------- the main job
@dataclass
class PipelineConfig:
    """Settings of ``broil pipeline`` (one flag per field). The defaults finish in about
    3.5 minutes on 2 idle CPU cores."""

    seed: int = 0
    """seeds the demonstrations, the chains and PPO"""
    n_through: int = 5
    """demonstrations through the obstacle (Figure 6's set)"""
    n_around: int = 5
    """demonstrations around it"""
    brex_steps: int = 200_000
    """MCMC steps per chain"""
    brex_chains: int = 4
    """MCMC chains"""
    cost_scale: float = 100.0
    """Eq. 21 costs = this x the unit B-REX weights"""
    alpha: float = 0.95
    """CVaR tail level in [0, 1): CVaR averages the worst (1 - alpha) of the posterior;
    higher alpha = more risk-averse"""
    lam: float = 0.5
    """weight on the expected return in [0, 1] of the PPO policy: lam * E + (1 - lam) *
    CVaR; lam = 1 is risk-neutral"""
    lp_lams: int = 21
    """lam values of the exact frontier"""
    pg_epochs: int = 250
    """BROIL-PPO epochs (1M steps: about 3.5 minutes on 2 idle cores)"""
    pg_steps_per_epoch: int = 4000
    """environment steps per epoch"""
    eval_episodes: int = 20
    """episodes to evaluate the PPO policy"""

    def __post_init__(self):
        self.alpha, self.lam = check_alpha(self.alpha), check_lam(self.lam)
        for name in ("n_through", "n_around", "brex_steps", "brex_chains", "lp_lams",
                     "pg_epochs", "pg_steps_per_epoch", "eval_episodes"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.n_through + self.n_around < 2:
            raise ValueError("need at least two demonstrations to rank")
        if not self.cost_scale > 0:
            raise ValueError(f"cost_scale must be positive, got {self.cost_scale}")

    def stage_settings(self, stage: str) -> dict:
        """The settings a stage's output depends on (its own and every earlier stage's)."""
        keys = {"demos": ("seed", "n_through", "n_around"),
                "brex": ("brex_steps", "brex_chains"),
                "lp": ("cost_scale", "alpha", "lp_lams"),
                "pg": ("lam", "pg_epochs", "pg_steps_per_epoch", "eval_episodes"),
                "report": ()}
        out = {}
        for name in STAGES[: STAGES.index(stage) + 1]:
            out |= {k: getattr(self, k) for k in keys[name]}
        return out


class _Stages:
    """Bookkeeping: ``done(stage)`` is true when its marker holds the same settings."""

    def __init__(self, out: Path, config: PipelineConfig, log):
        self.out, self.config, self.log = out, config, log

    def marker(self, stage: str) -> Path:
        return self.out / "stages" / f"{stage}.json"

    def done(self, stage: str) -> bool:
        path = self.marker(stage)
        if not path.exists():
            return False
        saved = json.loads(path.read_text())
        return saved.get("settings") == json.loads(json.dumps(
            self.config.stage_settings(stage)))

    def finish(self, stage: str, seconds: float) -> None:
        write_json(self.marker(stage), {"settings": self.config.stage_settings(stage),
                                        "seconds": seconds})
        self.log(f"[{stage}] done in {seconds:.1f} s")

    def seconds(self) -> float:
        """Compute time of every stage, whenever it ran."""
        return sum(json.loads(self.marker(s).read_text()).get("seconds", 0.0)
                   for s in STAGES if self.marker(s).exists())


def run_pipeline(out="results/pipeline", config: PipelineConfig | None = None,
                 log=print, progress: bool = True) -> dict:
    """Run (or finish) the five stages; returns the summary written into the report."""
    config = config or PipelineConfig()
    out = Path(out)
    stages = _Stages(out, config, log)
    t_all = time.perf_counter()

    # 1. demonstrations and preferences
    t0 = time.perf_counter()
    if not stages.done("demos"):
        log(f"[demos] {config.n_through} through, {config.n_around} around the obstacle")
        demos = demo_set(config.n_through, config.n_around, seed=config.seed)
        prefs = rank_by_return(demos)
        save_npz(out / "demos.npz", features=np.stack([d.features for d in demos]),
                 routes=np.array([d.route for d in demos]),
                 true_returns=np.array([d.true_return(geo.TRUE_COLLISION_COST)
                                        for d in demos]))
        write_json(out / "preferences.json", [list(map(int, p)) for p in prefs])
        stages.finish("demos", time.perf_counter() - t0)
    else:
        log("[demos] reused")
    with np.load(out / "demos.npz") as data:
        demo_features, routes = data["features"], data["routes"]
    prefs = [tuple(p) for p in json.loads((out / "preferences.json").read_text())]

    # 2. B-REX
    t0 = time.perf_counter()
    if not stages.done("brex"):
        log(f"[brex] {config.brex_steps:,} MCMC steps x {config.brex_chains} chains, "
            f"{len(prefs)} preferences")
        res = sample_posterior(demo_features, prefs, n_steps=config.brex_steps,
                               burn_in=min(5_000, config.brex_steps // 10),
                               thin=20 if config.brex_steps >= 20_000 else 1,
                               chains=config.brex_chains, seed=config.seed,
                               progress=progress)
        post = res.to_posterior(bins=50)
        res.save(out / "brex_chain.npz")
        post.save(out / "posterior.npz")
        plot_brex(res, post, out / "brex.png", feature_names=["inside", "outside"],
                  title=f"B-REX: {len(routes)} demonstrations, {len(prefs)} preferences")
        stages.finish("brex", time.perf_counter() - t0)
    else:
        log("[brex] reused")
    res, brex_post = BrexResult.load(out / "brex_chain.npz"), RewardPosterior.load(
        out / "posterior.npz")
    diag = res.diagnostics()
    spec = pointbot_brex_spec(brex_post, config.cost_scale)

    # 3. exact BROIL on the discretised arena
    t0 = time.perf_counter()
    if not stages.done("lp"):
        lams = np.linspace(0, 1, config.lp_lams)
        log(f"[lp] exact BROIL frontier, {len(lams)} lams, alpha = {config.alpha}")
        _, rows, front = lp_switch_lam(spec.posterior, config.alpha, lams)
        write_json(out / "lp_frontier.json", rows)
        plot_frontier(front, out / "lp_frontier.png",
                      title=f"exact BROIL, discretised PointBot, alpha = {config.alpha}")
        stages.finish("lp", time.perf_counter() - t0)
    else:
        log("[lp] reused")
    lp_rows = json.loads((out / "lp_frontier.json").read_text())

    # 4. BROIL-PPO on the continuous PointBot
    t0 = time.perf_counter()
    summary_path = out / "pg_summary.json"
    if not stages.done("pg") or "episode_cvar" not in json.loads(summary_path.read_text()):
        log(f"[pg] BROIL-PPO on PointBot-v0: {config.pg_epochs} epochs x "
            f"{config.pg_steps_per_epoch} steps, alpha = {config.alpha}, lam = {config.lam}")
        run_dir = out / "ppo"
        # the run directory may hold a finished or killed run; keep it (reuse or resume)
        # only if it was made with this stage's settings, which include the posterior's
        made_with = run_dir / "pipeline_settings.json"
        settings = json.loads(json.dumps(config.stage_settings("pg")))
        if run_dir.exists() and (not made_with.exists()
                                 or json.loads(made_with.read_text()) != settings):
            shutil.rmtree(run_dir)
        write_json(made_with, settings)
        train_pointbot(spec, run_dir, "ppo", config.alpha, config.lam, config.seed,
                       config.pg_epochs, config.pg_steps_per_epoch, progress=progress,
                       threads=os.cpu_count() or 1)
        episodes = rollouts(run_dir, spec, config.eval_episodes)
        summary = summarize_rollouts(episodes, spec.posterior, config.alpha, config.lam)
        write_json(out / "pg_summary.json", summary)
        fig, ax = subplots(figsize=(6, 4))
        plot_trajectories(ax, episodes[:5], title=f"BROIL-PPO, alpha = {config.alpha}, "
                                                  f"lam = {config.lam}: 5 episodes")
        save_figure(fig, out / "pg_trajectories.png")
        stages.finish("pg", time.perf_counter() - t0)
    else:
        log("[pg] reused")
    pg = json.loads(summary_path.read_text())

    # 5. the report
    summary = {
        "config": asdict(config),
        "demos": {"n": int(len(routes)), "through": int(np.sum(routes == "through")),
                  "preferences": len(prefs)},
        "brex": {"accept_rate": float(res.accept_rate), "boxes": int(brex_post.m),
                 "mean_weights": res.mean_weights.tolist(),
                 "map_weights": res.map_weights.tolist(),
                 "rhat_max": float(np.max(diag["rhat"]))},
        "lp": lp_rows, "pg": pg, "seconds": time.perf_counter() - t_all,
        "compute_seconds": stages.seconds(),
    }
    write_json(out / "summary.json", summary)
    (out / "report.md").write_text(_report(summary))
    stages.finish("report", 0.0)
    log(f"wrote {out / 'report.md'}")
    return summary


def _report(s: dict) -> str:
    c, b, pg = s["config"], s["brex"], s["pg"]
    lp_at = min(s["lp"], key=lambda r: abs(r["lam"] - c["lam"]))
    switch = switch_lams(s["lp"])["enters"]
    w_in, w_out = (c["cost_scale"] * w for w in b["mean_weights"])
    lines = [
        "# broil pipeline: PointBot from ranked demonstrations to a robust policy", "",
        f"Seed {c['seed']}; {s['compute_seconds']:.0f} s of computing in all stages, "
        f"{s['seconds']:.0f} s in this run (the others reused saved stages).", "",
        "## 1. Demonstrations and B-REX", "",
        f"{s['demos']['n']} scripted demonstrations ({s['demos']['through']} through the "
        f"obstacle), ranked by their true return (collision cost "
        f"{geo.TRUE_COLLISION_COST:g}): {s['demos']['preferences']} preferences. B-REX: "
        f"{c['brex_steps']:,} steps x {c['brex_chains']} chains, acceptance "
        f"{b['accept_rate']:.2f}, max split R-hat {b['rhat_max']:.4f}, {b['boxes']} boxes of "
        f"the 50 x 50 grid. Mean (inside, outside) weights ({b['mean_weights'][0]:.3f}, "
        f"{b['mean_weights'][1]:.3f}); Eq. 21 reward: -distance {w_in:+.1f} x inside "
        f"{w_out:+.1f} x outside (mean, x {c['cost_scale']:g}).", "",
        "![B-REX](brex.png)", "",
        "## 2. Exact BROIL on the discretised arena", "",
        f"alpha = {c['alpha']}; discounted (gamma 0.99) returns. The optimal policy first "
        "enters the obstacle at lam = " + ("never (it avoids it for every lam)"
                                           if switch is None else f"{switch:g}") + ".", "",
        "| lam | E[return] | CVaR | objective | time in obstacle |",
        "|---:|---:|---:|---:|---:|",
        *[f"| {r['lam']:.2f} | {r['expected_return']:.1f} | {r['cvar']:.1f} | "
          f"{r['objective']:.1f} | {r['time_in_obstacle']:.3f} |" for r in s["lp"][::5]],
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
