"""HalfCheetah end to end with learned features: ranked demonstrations -> robust policy.

``run_learned_pipeline(out)`` (``broil pipeline --env HalfCheetah-v5``) runs six stages on
the stage mechanism of ``broil.app.stages``, as the PointBot pipeline does (a stage reruns
when its settings changed or an output is damaged or missing, and so does every stage
after it):

  1. ``policies``: PPO on the environment's own reward (lam = 1; the quality anchor whose
     roll-outs become the demonstrations) and PPO on the reversed speed reward (``-v`` +
     the costs; a policy that runs backwards, only for evaluation): ``anchor/``,
     ``backward/`` run directories (resumable);
  2. ``demos``: noise injection (``broil.demos``): the anchor rolled out at
     ``noise_levels``, ranked by noise only (``demos.npz``); held out for evaluation, the
     anchor at other noise levels (``heldout.npz``) and the backward runner
     (``backward.npz``);
  3. ``features``: the encoder (``broil.learned``): ``learned/encoder.npz``,
     ``features.png`` (each head's loss);
  4. ``brex``: B-REX over the last layer with an adapted proposal: ``brex_chain.npz``,
     ``learned/posterior.npz`` (``posterior_size`` draws, evenly thinned: what
     ``--posterior learned:OUT/learned`` trains on), ``map/`` (the same encoder with the
     MAP weights alone), ``brex.json`` (acceptance, R-hat, ESS, the reward's correlation
     with the true return on training and held-out trajectories, the hypotheses' returns
     of forward and backward running), ``reward_fit.png``;
  5. ``pg``: BROIL-PPO on the learned posterior at ``alpha`` for every lam of ``lams``
     (one batch, ``pg.train_batch``) and PPO on the MAP reward: ``pg/``, ``pg_summary.json``;
  6. ``report``: ``summary.json``, ``report.md``, ``pg.png``.

Like ``broil.app.pipeline`` it composes ``broil`` and ``pg``.
"""

from __future__ import annotations

import shutil
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from broil.app.active_learned import FIGURE as ACTIVE_FIGURE
from broil.app.active_learned import OUTPUTS as ACTIVE_OUTPUTS
from broil.app.active_learned import ROUNDS as ACTIVE_ROUNDS
from broil.app.active_learned import run_active
from broil.app.pipeline_settings import LEARNED_STAGE_SETTINGS, LearnedPipelineConfig
from broil.app.stages import Stages, file_record, timing_text
from broil.brex import sample_posterior
from broil.demos import Demonstrations, checkpoint_demos, noise_injection
from broil.envs.posteriors import (
    LEARNED_ENCODER,
    LEARNED_POSTERIOR,
    PosteriorSpec,
    learned_spec,
    locomotion_features,
)
from broil.io import exclusive_directory, read_json, write_json
from broil.learned import HEADS, FeatureConfig, FeatureEnsemble, load_features, train_features
from broil.plots import save_figure, subplots
from broil.posterior import RewardPosterior
from broil.risk import cvar
from pg import Config, train
from pg.evaluation import run_policy, summarize_episodes
from pg.runs import load_torch, save_torch
from pg.threads import torch_threads
from pg.trainer import load_run, train_batch

#: the reward of the backward runner: -v + costs on ``locomotion_features``
BACKWARD = PosteriorSpec(name="backward", feature_fn=locomotion_features,
                         posterior=RewardPosterior([[-1.0, -1.0, 1.0]]),
                         feature_names=("forward_speed", "backward_speed", "costs"),
                         description="running backwards: -x_velocity + control cost")


def stage_outputs(config: LearnedPipelineConfig) -> dict[str, tuple[str, ...]]:
    """The files each stage writes under the output folder (its marker records their
    sizes and hashes), in stage order."""
    return {"policies": ("anchor/policy.pt", "backward/policy.pt",
                         *(snapshot_path(e) for e in config.snapshot_epochs)),
            "demos": ("demos.npz", "heldout.npz", "backward.npz"),
            "features": (f"learned/{LEARNED_ENCODER}", "features.png"),
            "brex": (*(f"brex_chain{e}.npz" for e in range(config.encoders)),
                     f"learned/{LEARNED_POSTERIOR}",
                     f"map/{LEARNED_ENCODER}", f"map/{LEARNED_POSTERIOR}", "brex.json",
                     "reward_fit.png"),
            "pg": ("pg_summary.json",),
            **({"active": tuple(f"active/{name}" for name in ACTIVE_OUTPUTS)}
               if config.active else {}),
            "report": ("summary.json", "report.md", "pg.png")}


def snapshot_path(epoch: int) -> str:
    """Where the anchor's policy after ``epoch`` epochs is kept (under the output folder)."""
    return f"anchor/snapshots/epoch{epoch}.pt"


# ----------------------------------------------------------------- helpers
def policy_function(run_dir, snapshot=None):
    """The deterministic policy of a saved run as ``obs (n, d) -> actions (n, a)`` (the
    Gaussian's mean, after the run's own observation normaliser); ``snapshot``: a file
    of that run's actor at an earlier epoch (``snapshot_path``) instead of the final one."""
    actor, _, _ = load_run(run_dir)
    if snapshot is not None:
        actor.load_state_dict(load_torch(snapshot, "policy snapshot")["actor"])

    def act(obs):
        with torch.no_grad():
            return actor.distribution(torch.as_tensor(obs, dtype=torch.float32)).mean.numpy()

    return act


def _train_ppo(run_dir: Path, config: Config, spec=None, progress=True, threads=1,
               snapshots=()) -> Path:
    """Train (or finish, or reuse) one PPO run; the actor after each epoch of
    ``snapshots`` is kept in ``run_dir/snapshots/epochN.pt``."""
    def keep(actor, epoch):
        if epoch in snapshots:
            save_torch(run_dir / "snapshots" / f"epoch{epoch}.pt",
                       {"actor": actor.state_dict(), "epoch": epoch})

    if not (run_dir / "policy.pt").exists():
        train(config, run_dir=run_dir, spec=spec, progress=progress, threads=threads,
              resume=(run_dir / "checkpoint.pt").exists(), epoch_callback=keep)
    return run_dir


def _correlation(x, y) -> float:
    x, y = np.asarray(x, float), np.asarray(y, float)
    if len(x) < 2 or x.std() == 0 or y.std() == 0:
        return float("nan")
    return float(np.corrcoef(x, y)[0, 1])


def hypothesis_returns(features: np.ndarray, posterior: RewardPosterior, alpha: float) -> dict:
    """How the posterior's hypotheses judge a set of trajectories (feature counts (n, k)):
    per trajectory the returns under each hypothesis (n, m); summarised over the
    trajectories' mean return per hypothesis: expected value, spread (std over
    hypotheses), CVaR_alpha, and the fraction of hypotheses that rate it below zero."""
    psi = posterior.returns(features).mean(axis=0)  # (m,) one number per hypothesis
    return {"expected": float(posterior.probs @ psi),
            "std": float(np.sqrt(posterior.probs @ (psi - posterior.probs @ psi) ** 2)),
            "cvar": float(cvar(psi, posterior.probs, alpha)),
            "min": float(psi.min()), "max": float(psi.max()),
            "below_zero": float(posterior.probs @ (psi < 0))}


def _by_snapshot(demos: Demonstrations, config: LearnedPipelineConfig) -> dict:
    """Mean true return of the checkpoint roll-outs (the trajectories without a noise
    level, ``checkpoint_episodes`` per snapshot in epoch order, the final policy last)."""
    if not config.checkpoint_episodes:
        return {}
    returns = demos.true_returns[np.isnan(demos.noise)].reshape(
        -1, config.checkpoint_episodes).mean(axis=1)
    epochs = [*config.snapshot_epochs, config.anchor_epochs]
    return {str(e): float(r) for e, r in zip(epochs, returns, strict=True)}


def _distance(episodes) -> float:
    """Mean distance along x an episode travels (< 0: backwards)."""
    return float(np.mean([e["x_position"][-1] - e["x_position"][0] for e in episodes]))


# ----------------------------------------------------------------- the job
def run_learned_pipeline(out="results/pipeline-halfcheetah",
                         config: LearnedPipelineConfig | None = None, log=print,
                         progress: bool = True) -> dict:
    """Run (or finish) the six stages; returns the summary written into the report.
    ``out`` is held exclusively while it runs (``broil.io.DirectoryBusy`` for a second
    pipeline on it). ``ValueError`` from ``LearnedPipelineConfig`` or a damaged input."""
    config = config or LearnedPipelineConfig()
    with exclusive_directory(out), torch_threads(config.threads):
        stages = Stages(Path(out), config, log, stage_outputs(config), progress)
        stages.run("policies", _policies_stage)
        stages.run("demos", _demos_stage)
        trajectories = TrajectorySets.load(stages.out)
        stages.run("features", _features_stage, trajectories.train)
        encoder = load_features(stages.out / "learned" / LEARNED_ENCODER)
        stages.run("brex", _brex_stage, encoder, trajectories)
        spec = learned_spec(stages.out / "learned")
        stages.run("pg", _pg_stage, spec)
        if config.active:
            stages.run("active", _active_stage, trajectories)
        summary = _summary(stages, trajectories, _members(encoder))
        stages.run_always("report", _report_stage, summary)
        log(f"wrote {stages.out / 'report.md'}")
        return summary


def _policies_stage(stages: Stages) -> None:
    """1. The anchor (PPO on the true reward, with its snapshots) and the backward runner."""
    out, config = stages.out, stages.config
    for name in ("anchor", "backward"):
        stages.keep_run_directory(out / name, config.stage_settings("policies"))
    stages.log(f"[policies] PPO on the true reward, {config.anchor_epochs} epochs x "
               f"{config.steps_per_epoch} steps")
    _train_ppo(out / "anchor", config.ppo(config.anchor_epochs, "env"),
               progress=stages.progress, threads=config.threads,
               snapshots=config.snapshot_epochs)
    stages.log(f"[policies] PPO running backwards, {config.backward_epochs} epochs")
    _train_ppo(out / "backward", config.ppo(config.backward_epochs, "backward"),
               spec=BACKWARD, progress=stages.progress, threads=config.threads)


def _demos_stage(stages: Stages) -> None:
    """2. Noise-injection demonstrations (and the anchor's snapshots, ranked by training
    time), and the held-out trajectories."""
    out, config = stages.out, stages.config
    anchor, backward = (policy_function(out / n) for n in ("anchor", "backward"))
    stages.log(f"[demos] noise injection at {config.noise_levels}, {config.demo_episodes} "
               "episodes each")
    kwargs = {"max_episode_steps": config.max_episode_steps, "progress": stages.progress}
    demos = noise_injection(config.env, anchor, config.noise_levels,
                            config.demo_episodes, seed=config.seed, **kwargs)
    if config.checkpoint_episodes:
        stages.log(f"[demos] anchor snapshots after {config.snapshot_epochs} epochs and the "
                   f"final policy, {config.checkpoint_episodes} noiseless episodes each, "
                   "ranked by training time")
        snapshots = [policy_function(out / "anchor", out / snapshot_path(e))
                     for e in config.snapshot_epochs] + [anchor]
        demos = demos.join(checkpoint_demos(config.env, snapshots, config.checkpoint_episodes,
                                            seed=config.seed + 30_000, **kwargs))
    demos.save(out / "demos.npz")
    noise_injection(config.env, anchor, config.heldout_noise_levels,
                    config.heldout_episodes, seed=config.seed + 10_000,
                    **kwargs).save(out / "heldout.npz")
    noise_injection(config.env, backward, (0.0, 0.5), config.heldout_episodes,
                    seed=config.seed + 20_000, **kwargs).save(out / "backward.npz")


@dataclass
class TrajectorySets:
    """The ``demos`` stage's trajectories: the ranked demonstrations B-REX trains on, the
    anchor at the held-out noise levels, and the backward runner."""

    train: Demonstrations
    """the ranked demonstrations (``demos.npz``)"""
    heldout: Demonstrations
    """the anchor at ``heldout_noise_levels`` (``heldout.npz``)"""
    backward: Demonstrations
    """the backward runner, noiseless and at noise 0.5 (``backward.npz``)"""

    @classmethod
    def load(cls, out: Path) -> TrajectorySets:
        """The three sets the ``demos`` stage wrote under ``out``; ``ValueError`` naming a
        damaged or missing file."""
        return cls(*(Demonstrations.load(out / f"{name}.npz")
                     for name in ("demos", "heldout", "backward")))

    def named(self) -> dict[str, Demonstrations]:
        """``{"train", "heldout", "backward"}``: the sets by the names the reports use."""
        return {"train": self.train, "heldout": self.heldout, "backward": self.backward}


def _members(encoder) -> list:
    """The encoders of a ``FeatureEnsemble``, or the one encoder."""
    return encoder.members if isinstance(encoder, FeatureEnsemble) else [encoder]


def _features_stage(stages: Stages, train_set: Demonstrations) -> None:
    """3. The encoder(s), and ``features.png``: each head's loss over training."""
    out, config = stages.out, stages.config
    stages.log(f"[features] k = {config.k}, {config.feature_steps} steps on "
               f"{train_set.lengths.sum():,} transitions, {len(train_set.preferences)} "
               "preferences")
    members = [train_features(train_set, FeatureConfig(k=config.k, steps=config.feature_steps,
                                                       seed=config.seed + e),
                              progress=stages.progress) for e in range(config.encoders)]
    encoder = members[0] if len(members) == 1 else FeatureEnsemble(members)
    encoder.save(out / "learned" / LEARNED_ENCODER)
    fig, ax = subplots(figsize=(6, 3.5))
    for e, member in enumerate(members):
        for i, head in enumerate(HEADS):
            values = np.asarray(member.history[head])
            ax.plot(member.history["step"], values / values[0], "o-", color=f"C{i}",
                    alpha=1.0 if e == 0 else 0.35, label=head if e == 0 else None)
    ax.set_yscale("log")
    ax.set_xlabel("gradient step")
    ax.set_ylabel("loss / loss before training")
    ax.set_title(f"feature learning (k = {config.k}, {config.encoders} encoder(s)): "
                 "held-fixed evaluation batch")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save_figure(fig, out / "features.png")


def _brex_stage(stages: Stages, encoder, trajectories: TrajectorySets) -> None:
    """4. B-REX over each encoder's last layer: the posterior BROIL trains on, the MAP
    reward, ``brex.json`` and ``reward_fit.png``."""
    out, config = stages.out, stages.config
    sets = trajectories.named()
    phi = {name: encoder.trajectory_features(d) for name, d in sets.items()}
    results = _sample_last_layers(stages, encoder, phi["train"], trajectories.train)
    members = _members(encoder)
    # equal shares of the posterior per encoder, each draw in its encoder's block
    per_member = max(1, config.posterior_size // len(members))
    weights = []
    for e, res in enumerate(results):
        keep = np.linspace(0, len(res.samples) - 1, min(per_member, len(res.samples)))
        draws = res.samples[np.round(keep).astype(int)]
        weights.append(draws if len(members) == 1 else encoder.block_weights(e, draws))
    post = RewardPosterior(np.concatenate(weights))
    post.save(out / "learned" / LEARNED_POSTERIOR)
    (out / "map").mkdir(parents=True, exist_ok=True)
    shutil.copy2(out / "learned" / LEARNED_ENCODER, out / "map" / LEARNED_ENCODER)
    best = int(np.argmax([np.max(r.log_likelihoods) for r in results]))
    map_w = results[best].map_weights
    RewardPosterior(map_w if len(members) == 1 else encoder.block_weights(best, map_w)
                    ).save(out / "map" / LEARNED_POSTERIOR)
    diags = [r.diagnostics() for r in results]
    fit = _reward_fit(phi, trajectories, post.mean_weights)
    write_json(out / "brex.json", {
        "accept_rate": float(np.mean([r.accept_rate for r in results])),
        "accept_rates": [r.accept_rates for r in results],
        "step_sizes": [r.step_sizes for r in results],
        "seconds": float(sum(r.seconds for r in results)),
        "rhat_max": float(max(np.max(d["rhat"]) for d in diags)),
        "ess_min": float(min(np.min(d["ess"]) for d in diags)),
        "encoders": len(members), "map_encoder": best,
        "pairs": len(trajectories.train.preferences), "k": config.k, "fit": fit,
        "silence": _silence(phi, trajectories, post, config.alpha), "posterior_size": post.m})
    _plot_reward_fit(out / "reward_fit.png", phi, trajectories, post.mean_weights, fit)


def _sample_last_layers(stages: Stages, encoder, phi_train: np.ndarray,
                        train_set: Demonstrations) -> list:
    """Each encoder's own B-REX chains over its block of ``phi_train`` (n, k * encoders),
    saved as ``brex_chainE.npz``: the ``BrexResult`` of each encoder."""
    out, config = stages.out, stages.config
    stages.log(f"[brex] {config.brex_steps:,} steps x {config.brex_chains} chains, k = "
               f"{config.k}, {len(train_set.preferences)} preferences (adapted proposal)")
    blocks = encoder.blocks if isinstance(encoder, FeatureEnsemble) else [slice(None)]
    results = []
    for e, block in enumerate(blocks):
        res = sample_posterior(phi_train[:, block], train_set.preferences,
                               beta=config.brex_beta, n_steps=config.brex_steps,
                               burn_in=min(20_000, config.brex_steps // 5),
                               thin=20 if config.brex_steps >= 20_000 else 1,
                               chains=config.brex_chains, seed=config.seed + e,
                               adapt=True, progress=stages.progress)
        res.save(out / f"brex_chain{e}.npz")
        results.append(res)
    return results


def _reward_fit(phi: dict, trajectories: TrajectorySets, mean_w: np.ndarray) -> dict:
    """The correlation of the posterior-mean reward's return with the true return, per
    set of trajectories (``phi``: their learned feature counts by name) and for the
    held-out and backward ones together."""
    sets = trajectories.named()
    fit = {name: {"correlation": _correlation(phi[name] @ mean_w, d.true_returns), "n": d.n}
           for name, d in sets.items()}
    both = np.concatenate([phi["heldout"], phi["backward"]])
    fit["heldout_and_backward"] = {
        "correlation": _correlation(both @ mean_w, np.concatenate(
            [trajectories.heldout.true_returns, trajectories.backward.true_returns])),
        "n": len(both)}
    return fit


def _silence(phi: dict, trajectories: TrajectorySets, post: RewardPosterior,
             alpha: float) -> dict:
    """How the hypotheses judge what the demonstrations never showed: the anchor's least
    noisy held-out running forward, and the noiseless backward runner."""
    heldout, backward = trajectories.heldout, trajectories.backward
    forward = heldout.noise == min(heldout.noise)
    still = backward.noise == 0.0
    return {"forward": hypothesis_returns(phi["heldout"][forward], post, alpha),
            "backward": hypothesis_returns(phi["backward"][still], post, alpha),
            "forward_true_return": float(np.mean(heldout.true_returns[forward])),
            "backward_true_return": float(np.mean(backward.true_returns[still]))}


def _plot_reward_fit(path: Path, phi: dict, trajectories: TrajectorySets,
                     mean_w: np.ndarray, fit: dict) -> None:
    """The learned reward's return against the true return, one colour per set."""
    fig, ax = subplots(figsize=(6, 4.5))
    labels = {"train": "training demonstrations", "heldout": "held-out noise levels",
              "backward": "backward runner"}
    for (key, d), color in zip(trajectories.named().items(), ("C0", "C1", "C3"), strict=True):
        ax.scatter(d.true_returns, phi[key] @ mean_w, s=14, color=color,
                   label=f"{labels[key]} (r = {fit[key]['correlation']:.2f})")
    ax.set_xlabel("true return")
    ax.set_ylabel("predicted return (posterior mean reward)")
    ax.set_title("learned reward against the true return")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    save_figure(fig, path)


def _pg_stage(stages: Stages, spec: PosteriorSpec) -> None:
    """5. BROIL-PPO on the learned posterior at every lam (one batch) and PPO on the MAP
    reward, each evaluated with the anchor: ``pg/``, ``pg_summary.json``."""
    out, config = stages.out, stages.config
    root = out / "pg"
    # the settings and the posterior itself (the encoder's hash is in its feature name):
    # runs trained on another posterior are not resumed
    stages.keep_run_directory(root, config.stage_settings("pg") | {
        "features": spec.to_record()["features"],
        "posterior": file_record(out / "learned" / LEARNED_POSTERIOR)})
    todo = [lam for lam in config.lams if not (root / f"lam{lam:g}" / "policy.pt").exists()]
    if todo:
        stages.log(f"[pg] BROIL-PPO on the learned posterior, alpha = {config.alpha}, lam in "
                   f"{todo}: one batch, {config.pg_epochs} epochs")
        train_batch([config.ppo(config.pg_epochs, spec.name, config.alpha, lam)
                     for lam in todo], [root / f"lam{lam:g}" for lam in todo], spec=spec,
                    progress=stages.progress, threads=config.threads, resume=True)
    stages.log("[pg] PPO on the MAP reward")
    _train_ppo(root / "map", config.ppo(config.pg_epochs, f"learned:{out / 'map'}"),
               spec=learned_spec(out / "map"), progress=stages.progress,
               threads=config.threads)
    runs = [(f"BROIL lam = {lam:g}", root / f"lam{lam:g}", lam) for lam in config.lams]
    runs += [("PPO, MAP reward", root / "map", 1.0),
             ("PPO, true reward (anchor)", out / "anchor", 1.0)]
    rows = []
    for label, run_dir, lam in runs:
        eps, _, _ = run_policy(run_dir, config.eval_episodes, spec=spec,
                               record_info=("x_position",), threads=config.threads)
        row = summarize_episodes(eps, spec.posterior, config.alpha, lam)
        rows.append({"run": label, "lam": lam, "true_return": row["true_return"],
                     "true_return_std": row["true_return_std"],
                     "expected_return": row["episode_expected_return"],
                     "cvar": row["episode_cvar"], "distance": _distance(eps)})
    write_json(out / "pg_summary.json", rows)


def _active_stage(stages: Stages, trajectories: TrajectorySets) -> None:
    """6. Active B-REX rounds on the BROIL-PPO policies' own segments
    (``broil.app.active_learned``); a killed run resumes in ``active/`` (kept only if the
    same settings made it; more --queries continue it)."""
    config = stages.config
    stages.log(f"[active] {config.queries} queries, {config.queries_per_round} a round, by "
               f"{config.acquisition}; {config.round_epochs} BROIL-PPO epochs a round")
    stages.keep_run_directory(stages.out / "active", config.stage_settings("active"),
                              extendable=("queries",))
    run_active(stages.out, config, trajectories.train, log=stages.log)


def _summary(stages: Stages, trajectories: TrajectorySets, members: list) -> dict:
    """What ``summary.json`` holds and the report shows, from the stages' saved outputs."""
    out, config = stages.out, stages.config
    train_set = trajectories.train
    return {
        "config": asdict(config),
        "demos": {"train": train_set.n, "pairs": len(train_set.preferences),
                  "heldout": trajectories.heldout.n, "backward": trajectories.backward.n,
                  "true_return_by_noise": {f"{lv:g}": float(np.mean(
                      train_set.true_returns[train_set.noise == lv]))
                      for lv in config.noise_levels},
                  "true_return_by_snapshot": _by_snapshot(train_set, config)},
        # each head's loss before and after, the mean over the encoders
        "features": {h: [float(np.mean([m.history[h][0] for m in members])),
                         float(np.mean([m.history[h][-1] for m in members]))] for h in HEADS}
        | {"seconds": float(sum(m.history.get("seconds", 0.0) for m in members))},
        "brex": read_json(out / "brex.json", "B-REX summary"),
        "pg": read_json(out / "pg_summary.json", "BROIL-PPO summary"),
        **({"active": read_json(out / "active" / ACTIVE_ROUNDS, "active rounds")}
           if config.active else {}),
        **stages.timing(),
        "stage_seconds": {s: read_json(stages.marker(s), "stage marker").get("seconds")
                          for s in list(LEARNED_STAGE_SETTINGS)[:-1] if stages.marker(s).exists()}}


def _report_stage(stages: Stages, summary: dict) -> None:
    """6. ``pg.png`` (each run's true return and distance), ``summary.json``, ``report.md``."""
    out, config, pg_rows = stages.out, stages.config, summary["pg"]
    fig, axes = subplots(1, 2, figsize=(11, 4))
    labels = [r["run"] for r in pg_rows]
    axes[0].barh(labels, [r["true_return"] for r in pg_rows],
                 xerr=[r["true_return_std"] for r in pg_rows], color="C0")
    axes[0].set_xlabel("true return (environment reward)")
    axes[1].barh(labels, [r["distance"] for r in pg_rows], color="C2")
    axes[1].axvline(0, color="k", lw=0.8)
    axes[1].set_xlabel("distance travelled along x per episode (< 0: backwards)")
    for ax in axes:
        ax.grid(alpha=0.3, axis="x")
    axes[1].set_yticklabels([])
    fig.suptitle(f"{config.env}: BROIL-PPO on the learned posterior (alpha = "
                 f"{config.alpha:g}), {config.pg_epochs} epochs")
    save_figure(fig, out / "pg.png")
    write_json(out / "summary.json", summary)
    (out / "report.md").write_text(_report(summary))


def _report(s: dict) -> str:
    """``report.md`` of a summary (``_summary``): a header with the timing, then one
    section per stage that computes results."""
    c = s["config"]
    lines = [
        f"# broil pipeline: {c['env']} from ranked demonstrations to a robust policy", "",
        f"Seed {c['seed']}. {timing_text(s)}", "",
        "Stage compute times (s): " + ", ".join(
            f"{k} {v:.1f}" for k, v in s["stage_seconds"].items()) + ".", "",
        *_demos_section(c, s["demos"]), *_features_section(c, s["features"]),
        *_brex_section(c, s["brex"]), *_pg_section(c, s["pg"]),
        *(_active_section(c, s["active"]) if c.get("active") else [])]
    return "\n".join(lines)


def _active_section(c: dict, rows: list[dict]) -> list[str]:
    """The report's lines on the active rounds (``active/rounds.json``)."""
    lams = [p["lam"] for p in rows[0]["policies"]]
    return [
        "## 5. Active B-REX: queries on the policies' own segments", "",
        f"{rows[-1]['queries']} queries, at most {c['queries_per_round']} a round, chosen by "
        f"{c['acquisition'].replace('_', ' ')} among pairs of a new {c['segment_steps']}-step "
        f"segment of the policies' roll-outs ({c['rollouts']} a lam each round) and any "
        "earlier segment (the anchor's among them); the synthetic oracle prefers the higher "
        f"true return. Each round continues BROIL-PPO for {c['round_epochs']} epochs "
        f"under the updated posterior (B-REX confidence {c['active_beta']:g}, "
        f"{c['active_brex_steps']:,} steps x {c['brex_chains']} chains, warm-started). "
        + ("The encoder stays fixed. " if not c.get("refit_every") else
           f"The encoder is refitted before rounds {c['refit_every']}, "
           f"{2 * c['refit_every']}, ... on the demonstrations, every segment so far and "
           "every answer, and the chains start afresh. ") +
        "Mass: the posterior probability that the BROIL-PPO stage's lam "
        f"{min(lams):g} policy beats the anchor.", "",
        "| queries | mass on the hack | " + " | ".join(f"true return, lam {lam:g}"
                                                     for lam in lams) + " |",
        "|---:|---:|" + "---:|" * len(lams),
        *[f"| {r['queries']} | {r['mass_on_hack']:.3f} | " + " | ".join(
            f"{p['true_return']:.0f}" for p in r["policies"]) + " |" for r in rows],
        "", f"![active B-REX](active/{ACTIVE_FIGURE})", ""]


def _demos_section(c: dict, d: dict) -> list[str]:
    """The report's lines on the demonstrations (``c``: the config, ``d``: the summary's
    ``demos``)."""
    return [
        "## 1. Demonstrations (noise injection)", "",
        f"The PPO anchor ({c['anchor_epochs']} epochs on the true reward) rolled out with "
        f"epsilon-greedy noise at {', '.join(f'{v:g}' for v in c['noise_levels'])}, "
        f"{c['demo_episodes']} episodes each: {d['train']} demonstrations, {d['pairs']} "
        "preferences (noisier = worse; the true return is not used to rank).", "",
        "| noise | mean true return |", "|---:|---:|",
        *[f"| {k} | {v:.1f} |" for k, v in d["true_return_by_noise"].items()], "",
        *([f"And the anchor's snapshots, {c['checkpoint_episodes']} noiseless episodes "
           "each, a later snapshot preferred to an earlier one (training time ranks them, "
           "not the return):", "", "| snapshot after epoch | mean true return |",
           "|---:|---:|", *[f"| {k} | {v:.1f} |"
                            for k, v in d["true_return_by_snapshot"].items()], ""]
          if d["true_return_by_snapshot"] else [])]


def _features_section(c: dict, features: dict) -> list[str]:
    """The report's lines on feature learning (``features``: the summary's)."""
    return [
        "## 2. Learned features", "",
        f"k = {c['k']}, {c['encoders']} encoder(s) ({c['encoders'] * c['k']} features), "
        f"{c['feature_steps']} gradient steps, {features['seconds']:.0f} s: each head's "
        "loss on a fixed evaluation batch, before -> after (mean over the encoders):", "",
        "| head | before | after |", "|---|---:|---:|",
        *[f"| {h} | {features[h][0]:.4g} | {features[h][1]:.4g} |" for h in HEADS],
        "", "![feature learning](features.png)", ""]


def _brex_section(c: dict, b: dict) -> list[str]:
    """The report's lines on B-REX (``b``: ``brex.json``): the chains, the reward's fit and
    the hypotheses' returns where the demonstrations are silent."""
    fit, silence = b["fit"], b["silence"]
    return [
        "## 3. B-REX over the last layer", "",
        f"{c['brex_steps']:,} steps x {c['brex_chains']} chains"
        + (f" per encoder ({b['encoders']}; the posterior mixes them equally)"
           if b.get("encoders", 1) > 1 else "") + ", adapted proposal: "
        f"acceptance {b['accept_rate']:.2f} after burn-in, max split R-hat "
        f"{b['rhat_max']:.4f}, min bulk ESS {b['ess_min']:.0f}, {b['seconds']:.1f} s. "
        f"{b['posterior_size']} draws kept for BROIL.", "",
        "Correlation of the posterior-mean reward's return with the true return:", "",
        "| trajectories | n | Pearson r |", "|---|---:|---:|",
        *[f"| {name} | {v['n']} | {v['correlation']:.3f} |" for name, v in fit.items()],
        "", "![reward fit](reward_fit.png)", "",
        "### Where the demonstrations are silent", "",
        "The demonstrations only ran forward. The hypotheses' returns (per episode, mean "
        "over the episodes) for the anchor's forward running and the backward runner:", "",
        "| trajectories | true return | E over hypotheses | std over hypotheses | "
        f"CVaR_{c['alpha']:g} | min | max | hypotheses rating it < 0 |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
        *[f"| {name} | {silence[name + '_true_return']:.1f} | {v['expected']:.2f} | "
          f"{v['std']:.2f} | {v['cvar']:.2f} | {v['min']:.2f} | {v['max']:.2f} | "
          f"{v['below_zero']:.0%} |"
          for name, v in (("forward", silence["forward"]),
                          ("backward", silence["backward"]))], ""]


def _pg_section(c: dict, pg_rows: list[dict]) -> list[str]:
    """The report's lines on the BROIL-PPO runs (``pg_rows``: ``pg_summary.json``)."""
    return [
        "## 4. BROIL-PPO on the learned posterior", "",
        f"alpha = {c['alpha']:g}, {c['pg_epochs']} epochs x {c['steps_per_epoch']} steps; "
        f"{c['eval_episodes']} evaluation episodes each; posterior E and CVaR under the "
        "learned posterior (undiscounted episode sums).", "",
        "| run | true return | posterior E | CVaR | distance travelled |",
        "|---|---:|---:|---:|---:|",
        *[f"| {r['run']} | {r['true_return']:.1f} +- {r['true_return_std']:.1f} | "
          f"{r['expected_return']:.2f} | {r['cvar']:.2f} | {r['distance']:.1f} |"
          for r in pg_rows], "", "![BROIL-PPO](pg.png)", ""]
