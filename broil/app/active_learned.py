"""Active B-REX on HalfCheetah with learned features: ask about the policies' own behaviour.

``broil pipeline --env HalfCheetah-v5 --active`` adds rounds after the BROIL-PPO stage,
whose policies (on the demonstrations-only posterior) reward a hack: at low lam the cheetah
flips onto its back and lies still, which the posterior rates above running. The
demonstrations never show that, so no posterior built from them alone can rule it out.
Each round (``run_active``):

  1. sample the B-REX posterior over the encoder's last layer on the demonstrations'
     preferences and every answer so far (``broil.active.ActiveBrex``, warm-started);
  2. continue BROIL-PPO at every lam for ``round_epochs`` epochs under that posterior
     (``pg.train_batch(warm_start=...)``, from the last round's policies, the first round
     from the BROIL-PPO stage's);
  3. roll each policy out (``rollouts`` episodes, stochastic) and cut the roll-outs into
     segments of ``segment_steps`` steps, whose learned feature sums and true returns
     (the environment's reward, which only the oracle sees) become new trajectories;
  4. choose ``queries_per_round`` pairs of a new segment and any earlier one (the anchor's
     segments, the demonstrator's own behaviour, among them: the demonstration file keeps
     no per-step reward to cut its trajectories by) by the acquisition, and ask the
     synthetic oracle, which prefers the higher true return.

Each round's row (``rounds.json``): the queries so far, every lam's true return, and the
posterior mass that rates the BROIL-PPO stage's lam = 0 policy (the hack, when it hacks)
above the anchor (PPO on the true reward), both by their evaluation roll-outs' learned
feature sums. A killed run resumes: the answers are saved as they come, each round's
policies in their own run directories.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from broil.active import ActiveBrex
from broil.envs.posteriors import LEARNED_ENCODER, LEARNED_POSTERIOR, learned_spec
from broil.io import read_json, write_json
from broil.plots import save_figure, subplots
from broil.posterior import RewardPosterior
from pg.evaluation import run_policy
from pg.trainer import train_batch

ROUNDS, FIGURE = "rounds.json", "active.png"
#: what the stage keeps of the run's folder for its marker
OUTPUTS = ("active.json", "chains.npz", ROUNDS, FIGURE)


def segments(step_features: np.ndarray, step_rewards: np.ndarray, length: int):
    """An episode's steps (T, k) and (T,) cut into consecutive segments of ``length`` (the
    remainder dropped): their feature sums (n, k) and true returns (n,)."""
    n = len(step_rewards) // int(length)
    cut = n * int(length)
    return (step_features[:cut].reshape(n, int(length), -1).sum(axis=1),
            step_rewards[:cut].reshape(n, int(length)).sum(axis=1))


def _segments_of(run_dir: Path, spec, episodes: int, length: int, seed: int):
    """Roll-outs of a run's policy: (segment features (n, k), segment true returns (n,),
    each episode's true return (episodes,))."""
    eps, _, _ = run_policy(run_dir, episodes, seed=seed, spec=spec, record_steps=True,
                           threads=1)
    cut = [segments(e["step_features"], e["step_true_rewards"], length) for e in eps]
    return (np.concatenate([c[0] for c in cut]), np.concatenate([c[1] for c in cut]),
            np.array([e["true_return"] for e in eps]))


def _episode_features(run_dir: Path, spec, episodes: int):
    """Evaluation roll-outs of a run's policy: learned feature sums (episodes, k) and true
    returns (episodes,)."""
    eps, _, _ = run_policy(run_dir, episodes, spec=spec, threads=1)
    return (np.stack([e["features"] for e in eps]),
            np.array([e["true_return"] for e in eps]))


def thinned(result, size: int) -> RewardPosterior:
    """The chains' draws, evenly thinned to ``size`` equally likely hypotheses."""
    samples = result.samples
    keep = np.linspace(0, len(samples) - 1, min(size, len(samples))).round().astype(int)
    return RewardPosterior(samples[keep])


def mass_above(posterior: RewardPosterior, hack: np.ndarray, anchor: np.ndarray) -> float:
    """The posterior mass whose return for the mean of ``hack``'s episode feature sums
    (n, k) is above its return for the mean of ``anchor``'s."""
    gain = posterior.weights @ (hack.mean(axis=0) - anchor.mean(axis=0))
    return float(posterior.probs @ (gain > 0))


def run_active(out: Path, config, demo_features: np.ndarray, demo_returns: np.ndarray,
               preferences, log=print) -> list:
    """The rounds of ``config`` (a ``LearnedPipelineConfig`` with ``active``) in
    ``out/active``, after the pipeline's ``pg`` stage: ``demo_features`` (n, k) are the
    training demonstrations' learned feature sums, ``demo_returns`` (n,) their true
    returns, ``preferences`` their ranking. Returns the rows (one per round) and writes
    ``rounds.json`` and ``active.png``."""
    folder = Path(out) / "active"
    folder.mkdir(parents=True, exist_ok=True)
    base = learned_spec(Path(out) / "learned")
    sampler = {"n_steps": config.active_brex_steps, "burn_in": config.active_brex_steps // 5,
               "thin": max(1, config.active_brex_steps // 2000), "chains": config.brex_chains,
               "adapt": True, "beta": config.active_beta}
    run = ActiveBrex.open(folder, demo_features, [tuple(p) for p in preferences],
                          sampler=sampler, shown=np.asarray(demo_returns, float)[:, None],
                          labels=["demo"] * len(demo_features))
    rows = read_json(folder / ROUNDS, "active rounds") if (folder / ROUNDS).exists() else []
    rows = [r for r in rows if r["round"] < run.rounds]
    # the hack and the anchor, by their evaluation roll-outs under the learned features
    hack, _ = _episode_features(Path(out) / "pg" / f"lam{min(config.lams):g}", base,
                                config.eval_episodes)
    anchor, anchor_true = _episode_features(Path(out) / "anchor", base, config.eval_episodes)
    if "anchor" not in run.labels:  # the demonstrator's segments: candidates from the start
        feats, true, _ = _segments_of(Path(out) / "anchor", base, config.rollouts,
                                      config.segment_steps, seed=777)
        run.add_trajectories(feats, true[:, None], "anchor")
    previous = {lam: Path(out) / "pg" / f"lam{lam:g}" for lam in config.lams}
    while True:
        r = run.rounds
        result = run.posterior(config.seed)
        posterior = thinned(result, config.posterior_size)
        reward_dir = folder / f"round{r}"
        reward_dir.mkdir(parents=True, exist_ok=True)
        shutil.copy2(Path(out) / "learned" / LEARNED_ENCODER, reward_dir / LEARNED_ENCODER)
        posterior.save(reward_dir / LEARNED_POSTERIOR)
        spec = learned_spec(reward_dir)
        dirs = {lam: reward_dir / f"lam{lam:g}" for lam in config.lams}
        todo = [lam for lam in config.lams if not (dirs[lam] / "policy.pt").exists()]
        if todo:
            log(f"[active] round {r}: BROIL-PPO, {config.round_epochs} epochs at lam "
                + ", ".join(f"{lam:g}" for lam in todo))
            train_batch([config.ppo(config.round_epochs, spec.name, config.alpha, lam)
                         for lam in todo], [dirs[lam] for lam in todo], spec=spec,
                        resume=True, threads=config.threads,
                        warm_start=[previous[lam] for lam in todo])
        policies, new = [], []
        for lam in config.lams:
            feats, true, episode_returns = _segments_of(
                dirs[lam], spec, config.rollouts, config.segment_steps, seed=1000 * r)
            policies.append({"lam": lam, "true_return": float(episode_returns.mean())})
            label = f"round {r} lam {lam:g}"
            if label not in run.labels:
                run.add_trajectories(feats, true[:, None], label)
            new += [i for i, x in enumerate(run.labels) if x == label]
        row = {"round": r, "queries": len(run.asked),
               "mass_on_hack": mass_above(posterior, hack, anchor),
               "accept_rate": float(result.accept_rate), "brex_seconds": float(result.seconds),
               "policies": policies}
        log(f"[active] round {r}: {row['queries']} queries, mass rating the hack above the "
            f"anchor {row['mass_on_hack']:.3f}, true return "
            + ", ".join(f"lam {p['lam']:g} {p['true_return']:.0f}" for p in policies))
        remaining = config.queries - len(run.asked)
        if remaining <= 0:
            rows.append(row | {"asked": []})
            break
        candidates = [(i, j) for j in new for i in range(len(run.labels))
                      if i < j and run.labels[i] != "demo"]
        asked = run.ask_synthetic(lambda shown: float(shown[0]), config.acquisition,
                                  min(config.queries_per_round, remaining), candidates,
                                  config.seed, result.samples, config.oracle_rationality,
                                  config.oracle_mistakes)
        rows.append(row | {"asked": asked})
        write_json(folder / ROUNDS, rows)
        previous = dirs
        if not asked:
            break
    write_json(folder / ROUNDS, rows)
    plot_rounds(rows, folder / FIGURE, anchor_true_return=float(anchor_true.mean()))
    return rows


def plot_rounds(rows: list[dict], path, anchor_true_return: float) -> None:
    """Each lam's true return and the posterior mass on the hack against the queries."""
    fig, (left, right) = subplots(1, 2, figsize=(9, 3.4))
    queries = [r["queries"] for r in rows]
    for i, lam in enumerate(p["lam"] for p in rows[0]["policies"]):
        left.plot(queries, [r["policies"][i]["true_return"] for r in rows], marker="o",
                  ms=3, label=f"BROIL lam {lam:g}")
    left.axhline(anchor_true_return, color="k", lw=0.8, ls="--", label="anchor (true reward)")
    left.set_xlabel("queries answered")
    left.set_ylabel("true return")
    left.legend(fontsize=7)
    right.plot(queries, [r["mass_on_hack"] for r in rows], marker="o", ms=3, color="C3")
    right.set_ylim(-0.02, 1.02)
    right.set_xlabel("queries answered")
    right.set_ylabel("posterior mass rating the lam 0\npolicy above the anchor")
    fig.suptitle("active B-REX on HalfCheetah", fontsize=10)
    save_figure(fig, path)
