"""PointBot end to end: ranked demonstrations -> B-REX -> exact BROIL -> BROIL-PPO -> report.

``run_pipeline(out)`` (``broil pipeline``, ``make demo``) runs five stages, each saving its
output under ``out`` and reused by a later run with the same settings (a stage whose
settings changed, or one of whose outputs is damaged or missing by its recorded size and
sha256, runs again, and so does every stage after it):

  1. ``demos``: scripted demonstrations through / around the obstacle, ranked by their true
     return (collision cost -100): ``demos.npz``, ``preferences.json``;
  2. ``brex``: the B-REX posterior over the (inside, outside) weights: ``brex_chain.npz``,
     ``posterior.npz``, ``brex.png``;
  3. ``lp``: the exact BROIL frontier over lam on the discretised arena for the Eq. 21
     reward built from that posterior: ``lp_frontier.json`` (one row per lam),
     ``lp_frontier.png`` (its line through the optima and every vertex between them,
     ``lp.exact_frontier``);
  4. ``pg``: a short BROIL-PPO run on the continuous ``PointBot-v0`` with the same reward
     posterior: run directory ``ppo/`` (resumable), ``pg_rollouts.json``,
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
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch, Rectangle

from broil._validation import check_alpha, check_int, check_lam, check_positive
from broil.brex import BrexResult, sample_posterior
from broil.envs import pointbot_geometry as geo
from broil.envs import pointbot_grid
from broil.envs.pointbot_demos import demo_set, rank_by_return
from broil.envs.posteriors import pointbot_brex_spec
from broil.io import (
    exclusive_directory,
    read_json,
    read_npz,
    reading,
    save_npz,
    sha256_of,
    write_json,
)
from broil.plots import plot_brex, plot_frontier, save_figure, snap, subplots
from broil.posterior import RewardPosterior
from lp import exact_frontier, frontier
from pg import Config, run_policy, train
from pg.evaluation import summarize_episodes
from pg.threads import check_threads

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
    threads: int = 1
    """torch threads of the PPO stage (more only help on an idle machine with big networks;
    on a busy one extra threads spin: benchmarks/threads_under_load.py)"""

    def __post_init__(self):
        self.alpha, self.lam = check_alpha(self.alpha), check_lam(self.lam)
        self.threads = check_threads(self.threads)
        for name in ("n_through", "n_around", "brex_steps", "brex_chains", "lp_lams",
                     "pg_epochs", "pg_steps_per_epoch", "eval_episodes"):
            setattr(self, name, check_int(getattr(self, name), name, minimum=1))
        self.seed = check_int(self.seed, "seed", minimum=0)
        if self.n_through + self.n_around < 2:
            raise ValueError("need at least two demonstrations to rank")
        self.cost_scale = check_positive(self.cost_scale, "cost_scale")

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


#: the files each stage writes under ``out``: its marker records their sizes and hashes
OUTPUTS = {"demos": ("demos.npz", "preferences.json"),
           "brex": ("brex_chain.npz", "posterior.npz", "brex.png"),
           "lp": ("lp_frontier.json", "lp_frontier.png"),
           "pg": ("ppo/policy.pt", "pg_summary.json", "pg_trajectories.png"),
           "report": ("summary.json", "report.md")}


def _file_record(path: Path) -> dict | None:
    """{"size", "sha256"} of a file, None when there is none."""
    if not path.is_file():
        return None
    return {"size": path.stat().st_size, "sha256": sha256_of(path)}


class Stages:
    """Bookkeeping of a staged pipeline. A stage's marker ``stages/STAGE.json`` holds its
    settings (``config.stage_settings(stage)``) and the size and sha256 of each of its
    ``outputs[stage]``; ``done(stage)`` is true when the settings are the same, every
    output is still the file it recorded and no earlier stage ran in this run (a stage that
    runs again makes every later one run, as a settings change does). ``outputs`` defaults
    to the PointBot pipeline's ``OUTPUTS``, in stage order."""

    def __init__(self, out: Path, config, log, outputs: dict | None = None):
        self.out, self.config, self.log = out, config, log
        self.outputs = OUTPUTS if outputs is None else outputs
        self.ran = False
        self.damaged: set[str] = set()  # outputs found damaged or missing

    def marker(self, stage: str) -> Path:
        """The marker file of ``stage``: ``OUT/stages/STAGE.json``."""
        return self.out / "stages" / f"{stage}.json"

    def done(self, stage: str) -> bool:
        """Whether ``stage``'s saved output can be reused (see the class)."""
        path = self.marker(stage)
        if self.ran or not path.exists():
            return False
        try:
            saved = read_json(path, "pipeline stage marker")
        except ValueError:
            self.log(f"[{stage}] {path} is damaged: running the stage again")
            return False
        recorded = saved.get("outputs", {})
        if (saved.get("settings") != json.loads(json.dumps(self.config.stage_settings(stage)))
                or set(recorded) != set(self.outputs[stage])):  # a marker of an older broil
            return False
        for name in self.outputs[stage]:
            if recorded[name] is None or _file_record(self.out / name) != recorded[name]:
                self.damaged.add(name)
                self.log(f"[{stage}] {self.out / name} is damaged or missing: running the "
                         "stage again")
                return False
        return True

    def finish(self, stage: str, seconds: float) -> None:
        """Write ``stage``'s marker: its settings, compute ``seconds`` and outputs."""
        self.ran = True
        write_json(self.marker(stage), {
            "settings": self.config.stage_settings(stage), "seconds": seconds,
            "outputs": {name: _file_record(self.out / name) for name in self.outputs[stage]}})
        self.log(f"[{stage}] done in {seconds:.1f} s")

    def seconds(self) -> float:
        """Compute time of every stage, whenever it ran."""
        return sum(json.loads(self.marker(s).read_text()).get("seconds", 0.0)
                   for s in self.outputs if self.marker(s).exists())


def run_pipeline(out="results/pipeline", config: PipelineConfig | None = None,
                 log=print, progress: bool = True) -> dict:
    """Run (or finish) the five stages; returns the summary written into the report.

    ``out`` is held exclusively while the pipeline runs: a second pipeline on it raises
    ``broil.io.DirectoryBusy`` (naming the first) before touching anything."""
    config = config or PipelineConfig()
    with exclusive_directory(out):
        return _run_pipeline(Path(out), config, log, progress)


def _run_pipeline(out: Path, config: PipelineConfig, log, progress: bool) -> dict:
    stages = Stages(out, config, log)
    t_all = time.perf_counter()
    ran: dict[str, float] = {}  # compute seconds of each stage this run ran
    reused: list[str] = []  # the stages this run took from the saved outputs

    def finish(stage: str, t0: float) -> None:
        ran[stage] = time.perf_counter() - t0
        stages.finish(stage, ran[stage])

    def reuse(stage: str) -> None:
        reused.append(stage)
        log(f"[{stage}] reused")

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
        finish("demos", t0)
    else:
        reuse("demos")
    with reading(out / "demos.npz", "demonstration file (.npz)"):
        data = read_npz(out / "demos.npz", ("features", "routes"))
    demo_features, routes = data["features"], data["routes"]
    prefs = [tuple(p) for p in read_json(out / "preferences.json", "preference list")]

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
        finish("brex", t0)
    else:
        reuse("brex")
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
        grid = pointbot_grid(posterior=spec.posterior)  # the arena lp_switch_lam solved
        # the line through the optima at these lams and at every vertex between them
        drawn = exact_frontier(grid.mdp, grid.posterior, config.alpha, lams, solved=front)
        plot_frontier(front, out / "lp_frontier.png", exact=drawn,
                      title=f"exact BROIL, discretised PointBot, alpha = {config.alpha}")
        finish("lp", t0)
    else:
        reuse("lp")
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
        # (a damaged policy would be reused, not retrained: start the run afresh)
        if run_dir.exists() and (not made_with.exists() or "ppo/policy.pt" in stages.damaged
                                 or read_json(made_with, "settings record") != settings):
            shutil.rmtree(run_dir)
        write_json(made_with, settings)
        train_pointbot(spec, run_dir, "ppo", config.alpha, config.lam, config.seed,
                       config.pg_epochs, config.pg_steps_per_epoch, progress=progress,
                       threads=config.threads)
        episodes = rollouts(run_dir, spec, config.eval_episodes)
        summary = summarize_rollouts(episodes, spec.posterior, config.alpha, config.lam)
        write_json(out / "pg_summary.json", summary)
        fig, ax = subplots(figsize=(6, 4))
        drawn = episodes[:5]
        plot_trajectories(ax, drawn, title=f"BROIL-PPO, alpha = {config.alpha}, lam = "
                          f"{config.lam}: {len(drawn)} of {len(episodes)} evaluation episodes")
        save_figure(fig, out / "pg_trajectories.png")
        finish("pg", t0)
    else:
        reuse("pg")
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
        "lp": lp_rows, "pg": pg,
        # wall time of this run (to the report), the compute time of the stages it ran,
        # and of every stage whenever it ran (from the markers)
        "seconds": time.perf_counter() - t_all, "ran": ran, "reused": reused,
        "compute_seconds": stages.seconds(),
    }
    write_json(out / "summary.json", summary)
    (out / "report.md").write_text(_report(summary))
    stages.finish("report", 0.0)
    log(f"wrote {out / 'report.md'}")
    return summary


#: the report's LP table lists every lam up to this many; beyond, an even subset
REPORT_MAX_ROWS = 41


def _timing(s: dict) -> str:
    """The report's sentence on time: this run's wall time, the compute time of the stages
    it ran, and which stages it reused (with their compute time when they ran)."""
    ran = {k: v for k, v in s.get("ran", {}).items() if k != "report"}
    reused = [k for k in s.get("reused", []) if k != "report"]
    ran_s = sum(ran.values())
    text = (f"Wall time of this run: {s['seconds']:.1f} s, of which {ran_s:.1f} s computing "
            f"the stages it ran ({', '.join(ran) or 'none'}).")
    if not reused:
        return text + " No stage was reused from an earlier run."
    earlier = max(0.0, s["compute_seconds"] - ran_s)
    return text + (f" Reused from an earlier run: {', '.join(reused)} ({earlier:.1f} s of "
                   f"computing when they ran); all stages together: "
                   f"{s['compute_seconds']:.1f} s of computing.")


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


def _report(s: dict) -> str:
    c, b, pg = s["config"], s["brex"], s["pg"]
    lp_at = min(s["lp"], key=lambda r: abs(r["lam"] - c["lam"]))
    switch = switch_lams(s["lp"])["enters"]
    w_in, w_out = (c["cost_scale"] * w for w in b["mean_weights"])
    lines = [
        "# broil pipeline: PointBot from ranked demonstrations to a robust policy", "",
        f"Seed {c['seed']}. {_timing(s)}", "",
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
