"""The audit of the learned HalfCheetah chain (``broil pipeline --env HalfCheetah-v5``).

From a finished pipeline folder it commits what a reader needs to check the chain, and
computes what explains BROIL's failure there:

* ``OUT/audit.npz``: the posterior (weights (m, k), probabilities (m,)), the MAP weights
  (k,), and each trained policy's evaluation roll-outs: their learned feature sums
  (runs, modes, episodes, k) and true returns (runs, modes, episodes), modes stochastic and
  deterministic;
* ``OUT/audit.json``: the cosine between the posterior mean and the MAP weights and the
  mean's norm; every trained policy scored under the MAP weights and under every
  hypothesis (posterior mean, CVaR, the fraction of hypotheses that rate it above the
  anchor, PPO on the true reward); with ``--train``, PPO on single rewards (the
  normalised posterior mean, the MAP weights and ``--draws`` other posterior draws) at each
  of ``--seeds``, evaluated stochastically and deterministically.

    python paper_figures/learned_audit.py --pipeline results/pipeline-halfcheetah \\
        --out docs/learned/audit                       # the scores: about 3 minutes
    python paper_figures/learned_audit.py ... --train --seeds 0 --draws 2   # + 4 PPO runs
    python paper_figures/learned_audit.py --report docs/learned/audit       # the tables

The PPO runs go under ``--work`` (resumable: a finished run is reused, a killed one resumes
from its checkpoint).
"""

from __future__ import annotations

import argparse
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np

from broil.app.learned_pipeline import _train_ppo
from broil.app.pipeline_settings import LearnedPipelineConfig
from broil.envs.posteriors import LEARNED_ENCODER, LEARNED_POSTERIOR, learned_spec
from broil.io import read_json, save_npz, write_json
from broil.posterior import RewardPosterior
from broil.risk import cvar
from pg.evaluation import run_policy

RECORD, ARRAYS = "audit.json", "audit.npz"
#: the pipeline's trained policies: (name, run directory under the pipeline folder)
TRAINED = (("BROIL lam 0", "pg/lam0"), ("BROIL lam 0.5", "pg/lam0.5"),
           ("BROIL lam 1", "pg/lam1"), ("PPO, MAP reward", "pg/map"),
           ("PPO, true reward (anchor)", "anchor"))
MODES = ("stochastic", "deterministic")


def roll_out(run_dir: Path, spec, episodes: int, deterministic: bool):
    """Learned feature sums (episodes, k) and true returns (episodes,) of a run's policy."""
    eps, _, _ = run_policy(run_dir, episodes, spec=spec, deterministic=deterministic,
                           threads=1)
    return (np.stack([e["features"] for e in eps]),
            np.array([e["true_return"] for e in eps]))


def scores(features: np.ndarray, anchor: np.ndarray, posterior: RewardPosterior,
           map_w: np.ndarray, alpha: float) -> dict:
    """A policy's roll-outs (episodes, k) judged by the posterior and the MAP weights,
    against the anchor's roll-outs (episodes', k)."""
    psi = posterior.returns(features).mean(axis=0)          # (m,) per hypothesis
    psi_anchor = posterior.returns(anchor).mean(axis=0)
    return {"posterior_mean": float(posterior.probs @ psi),
            "cvar": float(cvar(psi, posterior.probs, alpha)),
            "above_anchor": float(posterior.probs @ (psi > psi_anchor)),
            "map_return": float(np.mean(features @ map_w)),
            "map_above_anchor": bool(np.mean(features @ map_w) > np.mean(anchor @ map_w))}


def reward_folders(pipeline: Path, work: Path, posterior: RewardPosterior, map_w: np.ndarray,
                   draws: int) -> dict[str, Path]:
    """One folder per single reward (the encoder and a one-hypothesis posterior): the
    normalised posterior mean, the MAP weights and ``draws`` draws evenly spread over the
    posterior's order (its chains' thinned draws)."""
    mean = posterior.mean_weights / np.linalg.norm(posterior.mean_weights)
    rewards = {"mean": mean, "map": map_w}
    picks = np.linspace(0, posterior.m - 1, draws + 2)[1:-1].round().astype(int)
    rewards |= {f"draw{i}": posterior.weights[i] for i in picks}
    folders = {}
    for name, w in rewards.items():
        folder = work / "rewards" / name
        folder.mkdir(parents=True, exist_ok=True)
        shutil.copy2(pipeline / "learned" / LEARNED_ENCODER, folder / LEARNED_ENCODER)
        RewardPosterior(np.asarray(w)[None]).save(folder / LEARNED_POSTERIOR)
        folders[name] = folder
    return folders


def pipeline_config(pipeline: Path) -> LearnedPipelineConfig:
    """The settings the pipeline ran with, from its latest stage marker (the BROIL-PPO
    stage's, or while that runs the B-REX stage's: enough to train the single rewards)."""
    marker = next(m for m in (pipeline / "stages" / "pg.json", pipeline / "stages" / "brex.json")
                  if m.exists())
    settings = read_json(marker, "pipeline stage marker")["settings"]
    return LearnedPipelineConfig(**{k: tuple(v) if isinstance(v, list) else v
                                    for k, v in settings.items()})


def audit(pipeline: Path, out: Path, work: Path, train: bool, seeds, draws: int,
          episodes: int, log=print) -> dict:
    """Score the pipeline's policies (and train the single-reward PPO runs with
    ``train``); writes ``OUT/audit.npz`` and ``OUT/audit.json``, returns the record."""
    config = pipeline_config(pipeline)
    spec = learned_spec(pipeline / "learned")
    posterior = spec.posterior
    map_w = RewardPosterior.load(pipeline / "map" / LEARNED_POSTERIOR).weights[0]
    mean = posterior.mean_weights
    record = {"pipeline": str(pipeline), "alpha": config.alpha, "episodes": episodes,
              "k": int(posterior.k), "hypotheses": int(posterior.m),
              "mean_norm": float(np.linalg.norm(mean)),
              "cosine_mean_map": float(mean @ map_w / np.linalg.norm(mean)
                                       / np.linalg.norm(map_w))}
    if train:
        record["single_rewards"] = []
        for name, folder in reward_folders(pipeline, work, posterior, map_w, draws).items():
            for seed in seeds:
                run_dir = work / "ppo" / f"{name}-s{seed}"
                ppo = replace(config.ppo(config.pg_epochs, f"learned:{folder}"), seed=seed)
                _train_ppo(run_dir, ppo, spec=learned_spec(folder), progress=False)
                row = {"reward": name, "seed": int(seed)}
                for mode in MODES:
                    _, true = roll_out(run_dir, spec, episodes, mode == "deterministic")
                    row[mode] = float(true.mean())
                log(f"PPO on {name}, seed {seed}: true return {row['stochastic']:.0f} "
                    f"(stochastic), {row['deterministic']:.0f} (deterministic)")
                record["single_rewards"].append(row)
                write_json(out / RECORD, record)  # each finished run kept at once
    features = np.zeros((len(TRAINED), len(MODES), episodes, posterior.k))
    returns = np.zeros((len(TRAINED), len(MODES), episodes))
    for r, (name, run) in enumerate(TRAINED):
        for m, mode in enumerate(MODES):
            features[r, m], returns[r, m] = roll_out(pipeline / run, spec, episodes,
                                                     mode == "deterministic")
        log(f"{name}: true return {returns[r, 0].mean():.0f} (stochastic), "
            f"{returns[r, 1].mean():.0f} (deterministic)")
    anchor = len(TRAINED) - 1
    record["trained"] = [
        {"run": name, **{mode: {"true_return": float(returns[r, m].mean()),
                                "true_return_std": float(returns[r, m].std(ddof=1)),
                                **scores(features[r, m], features[anchor, m], posterior,
                                         map_w, config.alpha)}
                         for m, mode in enumerate(MODES)}}
        for r, (name, _) in enumerate(TRAINED)]
    save_npz(out / ARRAYS, posterior_weights=posterior.weights,
             posterior_probs=posterior.probs, map_weights=map_w, features=features,
             true_returns=returns, runs=np.array([name for name, _ in TRAINED]),
             modes=np.array(MODES))
    write_json(out / RECORD, record)
    return record


def report(record: dict) -> str:
    """The audit's tables in markdown."""
    lines = [f"Posterior mean's norm {record['mean_norm']:.3f} (unit draws, k = "
             f"{record['k']}); cosine between the posterior mean and the MAP weights "
             f"{record['cosine_mean_map']:.3f}.", "",
             "| policy | mode | true return | posterior mean | CVaR | hypotheses rating it "
             "above the anchor | MAP return | MAP rates it above the anchor |",
             "|---|---|---:|---:|---:|---:|---:|---|"]
    for row in record["trained"]:
        for mode in MODES:
            s = row[mode]
            lines.append(f"| {row['run']} | {mode} | {s['true_return']:.0f} +- "
                         f"{s['true_return_std']:.0f} | {s['posterior_mean']:.1f} | "
                         f"{s['cvar']:.1f} | {s['above_anchor']:.2f} | {s['map_return']:.1f} | "
                         f"{'yes' if s['map_above_anchor'] else 'no'} |")
    if record.get("single_rewards"):
        lines += ["", "| PPO on | seed | true return (stochastic) | true return "
                  "(deterministic) |", "|---|---:|---:|---:|"]
        lines += [f"| {r['reward']} | {r['seed']} | {r['stochastic']:.0f} | "
                  f"{r['deterministic']:.0f} |" for r in record["single_rewards"]]
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--pipeline", type=Path, default=Path("results/pipeline-halfcheetah"),
                        help="a finished pipeline folder (default results/pipeline-halfcheetah)")
    parser.add_argument("--out", type=Path, default=Path("docs/learned/audit"),
                        help="where audit.json and audit.npz go (default docs/learned/audit)")
    parser.add_argument("--work", type=Path, default=Path("results/learned-audit"),
                        help="the single-reward PPO runs (default results/learned-audit)")
    parser.add_argument("--train", action="store_true",
                        help="also train PPO on single rewards (1M steps each by default)")
    parser.add_argument("--seeds", default="0,1,2", help="training seeds (default 0,1,2)")
    parser.add_argument("--draws", type=int, default=2,
                        help="posterior draws besides the mean and the MAP (default 2)")
    parser.add_argument("--episodes", type=int, default=10,
                        help="evaluation episodes per policy and mode (default 10)")
    parser.add_argument("--report", type=Path, default=None,
                        help="print the tables of DIR/audit.json instead of running")
    args = parser.parse_args(argv)
    if args.report is not None:
        print(report(read_json(args.report / RECORD, "learned audit")))
        return 0
    args.out.mkdir(parents=True, exist_ok=True)
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    record = audit(args.pipeline, args.out, args.work, args.train, seeds, args.draws,
                   args.episodes)
    print(report(record))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
