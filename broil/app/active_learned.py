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

With ``refit_every`` = n > 0 the encoder is not kept fixed: before every n-th round it is
trained afresh (``broil.learned.train_features``, the pipeline's settings) on the
demonstrations and every segment so far, ranked by the demonstrations' preferences and
every answer, so its features can tell apart the states the learner reaches that the
demonstrations never showed (the hack's); every trajectory's features are then recomputed
(from the segments' observations, kept in ``segments/``) and the chains start afresh.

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
from broil.demos import Demonstrations
from broil.envs.posteriors import LEARNED_ENCODER, LEARNED_POSTERIOR, learned_spec
from broil.io import read_json, read_npz, reading, save_npz, write_json
from broil.learned import FeatureConfig, LearnedFeatures, load_features, train_features
from broil.plots import save_figure, subplots
from broil.posterior import RewardPosterior
from pg.evaluation import run_policy
from pg.trainer import train_batch

ROUNDS, FIGURE, SEGMENTS = "rounds.json", "active.png", "segments"
#: what the stage keeps of the run's folder for its marker
OUTPUTS = ("active.json", "chains.npz", ROUNDS, FIGURE)


def segments(step_features: np.ndarray, step_rewards: np.ndarray, length: int):
    """An episode's steps (T, k) and (T,) cut into consecutive segments of ``length`` (the
    remainder dropped): their feature sums (n, k) and true returns (n,)."""
    n = len(step_rewards) // int(length)
    cut = n * int(length)
    return (step_features[:cut].reshape(n, int(length), -1).sum(axis=1),
            step_rewards[:cut].reshape(n, int(length)).sum(axis=1))


def segment_transitions(step_observations: np.ndarray, step_actions: np.ndarray,
                        length: int):
    """An episode's observations (T + 1, d) and actions (T, a) cut as ``segments`` cuts its
    steps: each segment's observations (n, length + 1, d), from the one before its first
    step to the one after its last, and actions (n, length, a)."""
    length = int(length)
    n = len(step_actions) // length
    starts = np.arange(n) * length
    return (step_observations[starts[:, None] + np.arange(length + 1)],
            step_actions[starts[:, None] + np.arange(length)])


def _segments_of(run_dir: Path, spec, episodes: int, length: int, seed: int):
    """Roll-outs of a run's policy: (segment features (n, k), segment true returns (n,),
    each episode's true return (episodes,), segment observations (n, length + 1, d),
    segment actions (n, length, a))."""
    eps, _, _ = run_policy(run_dir, episodes, seed=seed, spec=spec, record_steps=True,
                           threads=1)
    cut = [segments(e["step_features"], e["step_true_rewards"], length) for e in eps]
    steps = [segment_transitions(e["step_observations"], e["step_actions"], length)
             for e in eps]
    return (np.concatenate([c[0] for c in cut]), np.concatenate([c[1] for c in cut]),
            np.array([e["true_return"] for e in eps]),
            np.concatenate([c[0] for c in steps]), np.concatenate([c[1] for c in steps]))


def _episodes(run_dir: Path, spec, episodes: int):
    """Evaluation roll-outs of a run's policy: the states its steps lead to, (T, d) each,
    and the true returns (episodes,)."""
    eps, _, _ = run_policy(run_dir, episodes, spec=spec, threads=1, record_obs=True)
    return [e["observations"] for e in eps], np.array([e["true_return"] for e in eps])


def feature_sums(encoder: LearnedFeatures, observations) -> np.ndarray:
    """The learned feature sums (n, k) of n trajectories from the states their steps lead
    to (n arrays (T_i, d), or one (n, T, d)), as ``FeatureReward`` adds them up."""
    return np.stack([encoder.encode(np.asarray(o)).sum(axis=0) for o in observations])


def refit_encoder(demos: Demonstrations, segment_observations, segment_actions,
                  preferences, config: FeatureConfig) -> LearnedFeatures:
    """An encoder trained afresh on the demonstrations and the segments (observations (n,
    L + 1, d), actions (n, L, a)) as one set of trajectories, the demonstrations first:
    ``preferences`` ((worse, better) pairs) index that set, as ``ActiveBrex``'s trajectories
    are indexed. Its ranking snippets are at most L steps long (``train_features`` clips
    them to the shortest trajectory)."""
    n = len(segment_observations)
    both = Demonstrations(list(demos.observations) + list(segment_observations),
                          list(demos.actions) + list(segment_actions),
                          np.r_[demos.noise, np.full(n, np.nan)],
                          np.r_[demos.true_returns, np.full(n, np.nan)],
                          np.asarray(preferences, dtype=np.int64).reshape(-1, 2))
    return train_features(both, config)


class _SegmentStore:
    """The segments' observations (n, L + 1, d) and actions (n, L, a) of each policy's
    roll-outs, by its label: one ``.npz`` a label in ``folder/segments/``, written
    atomically once, for refitting the encoder."""

    def __init__(self, folder: Path):
        self.folder = Path(folder) / SEGMENTS

    def _path(self, label: str) -> Path:
        return self.folder / f"{label.replace(' ', '_')}.npz"

    def put(self, label: str, observations: np.ndarray, actions: np.ndarray) -> None:
        """Keep ``label``'s segments (replacing any it had)."""
        save_npz(self._path(label), observations=observations, actions=actions)

    def in_order(self, labels: list[str]):
        """Every stored segment in the order of ``labels`` (one per trajectory of the run;
        "demo" ones have none): (observations, actions); ``ValueError`` when a label's
        segments are missing or are not as many as it names."""
        kept = [x for x in labels if x != "demo"]
        observations, actions = [], []
        for label in dict.fromkeys(kept):
            path = self._path(label)
            saved = {}
            if path.exists():
                with reading(path, "active segments (.npz)"):
                    saved = read_npz(path, ("observations", "actions"))
            if len(saved.get("observations", ())) != kept.count(label):
                raise ValueError(f"{self.folder} holds {len(saved.get('observations', ()))} "
                                 f"segments of {label!r}, the run {kept.count(label)}: remove "
                                 "the active folder to start the rounds afresh")
            observations.append(saved["observations"])
            actions.append(saved["actions"])
        return np.concatenate(observations), np.concatenate(actions)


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


def run_active(out: Path, config, demos: Demonstrations, log=print) -> list:
    """The rounds of ``config`` (a ``LearnedPipelineConfig`` with ``active``) in
    ``out/active``, after the pipeline's ``pg`` stage; ``demos`` are the training
    demonstrations (their true returns are what the oracle is shown of them, their
    preferences the ranking). Returns the rows (one per round) and writes ``rounds.json``
    and ``active.png``."""
    folder = Path(out) / "active"
    folder.mkdir(parents=True, exist_ok=True)
    learned = Path(out) / "learned"
    base = learned_spec(learned)
    encoder = load_features(learned / LEARNED_ENCODER)
    sampler = {"n_steps": config.active_brex_steps, "burn_in": config.active_brex_steps // 5,
               "thin": max(1, config.active_brex_steps // 2000), "chains": config.brex_chains,
               "adapt": True, "beta": config.active_beta}
    run = ActiveBrex.open(folder, encoder.trajectory_features(demos),
                          [tuple(p) for p in demos.preferences], sampler=sampler,
                          shown=np.asarray(demos.true_returns, float)[:, None],
                          labels=["demo"] * demos.n)
    store = _SegmentStore(folder) if config.refit_every else None
    rows = read_json(folder / ROUNDS, "active rounds") if (folder / ROUNDS).exists() else []
    rows = [r for r in rows if r["round"] < run.rounds]
    # the hack and the anchor: the states of their evaluation roll-outs, summed by the
    # encoder of the round
    hack, _ = _episodes(Path(out) / "pg" / f"lam{min(config.lams):g}", base,
                        config.eval_episodes)
    anchor, anchor_true = _episodes(Path(out) / "anchor", base, config.eval_episodes)
    if "anchor" not in run.labels:  # the demonstrator's segments: candidates from the start
        feats, true, _, seg_obs, seg_act = _segments_of(
            Path(out) / "anchor", base, config.rollouts, config.segment_steps, seed=777)
        if store is not None:
            store.put("anchor", seg_obs, seg_act)
        run.add_trajectories(feats, true[:, None], "anchor")
    previous = {lam: Path(out) / "pg" / f"lam{lam:g}" for lam in config.lams}
    while True:
        r = run.rounds
        reward_dir = folder / f"round{r}"
        reward_dir.mkdir(parents=True, exist_ok=True)
        if not (reward_dir / LEARNED_ENCODER).exists():
            if config.refit_every and r > 0 and r % config.refit_every == 0:
                log(f"[active] round {r}: refitting the encoder on {demos.n} demonstrations, "
                    f"{len(run.labels) - demos.n} segments and {len(run.preferences)} "
                    "preferences")
                seg_obs, seg_act = store.in_order(run.labels)
                refit = refit_encoder(demos, seg_obs, seg_act, run.preferences, FeatureConfig(
                    k=config.k, steps=config.feature_steps, seed=config.seed + r))
                # the state first: a run killed before the encoder is saved refits alike
                run.set_features(np.vstack([refit.trajectory_features(demos),
                                            feature_sums(refit, seg_obs[:, 1:])]))
                refit.save(reward_dir / LEARNED_ENCODER)
            else:  # the last round's encoder (the learned one before the first round)
                shutil.copy2((folder / f"round{r - 1}" if r else learned) / LEARNED_ENCODER,
                             reward_dir / LEARNED_ENCODER)
        encoder = load_features(reward_dir / LEARNED_ENCODER)
        result = run.posterior(config.seed)
        posterior = thinned(result, config.posterior_size)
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
            feats, true, episode_returns, seg_obs, seg_act = _segments_of(
                dirs[lam], spec, config.rollouts, config.segment_steps, seed=1000 * r)
            policies.append({"lam": lam, "true_return": float(episode_returns.mean())})
            label = f"round {r} lam {lam:g}"
            if label not in run.labels:
                if store is not None:
                    store.put(label, seg_obs, seg_act)
                run.add_trajectories(feats, true[:, None], label)
            new += [i for i, x in enumerate(run.labels) if x == label]
        row = {"round": r, "queries": len(run.asked),
               "mass_on_hack": mass_above(posterior, feature_sums(encoder, hack),
                                          feature_sums(encoder, anchor)),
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
