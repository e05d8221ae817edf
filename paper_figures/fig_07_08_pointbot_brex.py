"""Figures 7 and 8 of the paper: B-REX to BROIL on PointBot. The B-REX posterior of
Figure 6 (10 demonstrations, 5 through the obstacle and 5 around) gives the Eq. 21 reward
``-distance + 100 * (w_in * inside + w_out * outside)``; BROIL-PPO (7) and BROIL-VPG (8)
at alpha = 0.95 and lam in (0, 0.5, 1): 5 trajectories each.

    python paper_figures/fig_07_08_pointbot_brex.py [--quick] [--seeds 0,1,2]
    python paper_figures/fig_07_08_pointbot_brex.py --claims docs   # the claims table
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path

import numpy as np
from claims import verdict
from pointbot_runs import figure
from scipy import stats

from broil.app.pipeline import lp_switch_lam
from broil.brex import sample_posterior
from broil.envs.pointbot_demos import demo_set, rank_by_return
from broil.envs.posteriors import pointbot_brex_spec
from broil.evaluation import seed_interval
from broil.io import read_json, write_json

LAMS, QUICK_LAMS = (0.0, 0.5, 1.0), (0.0, 1.0)
#: the rows' files, as ``pointbot_runs.figure`` names them, {figure: (algorithm, stem)}
RUNS = {7: ("ppo", "fig07_pointbot_brex_ppo"), 8: ("vpg", "fig08_pointbot_brex_vpg")}


def _p_differ(a, b) -> float:
    """Two-sided Welch p-value of mean(a) != mean(b); nan with fewer than 2 of either, 1
    where both are constant and equal."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.size < 2 or b.size < 2:
        return float("nan")
    if np.ptp(a) == 0 and np.ptp(b) == 0:
        return 1.0 if a[0] == b[0] else 0.0
    return float(stats.ttest_ind(a, b, equal_var=False).pvalue)


def claims(rows_by_figure: dict) -> list[dict]:
    """The paper's two claims on Figures 7-8 (section 6.3.2, qualitative), checked on the
    runs' rows {figure: rows of ``pointbot_runs.figure``}: the PointBot avoids the obstacle
    at every lam for either algorithm (a run avoids it when under half its episodes go
    through: at least 3 steps inside); and the risk parameter has no effect (for each
    algorithm and pair of lams, the true returns over the seeds do not differ at p < 0.05,
    two-sided Welch). ``{"claim", "ours", "verdict"}``."""
    runs = [(number, r) for number, rows in sorted(rows_by_figure.items()) for r in rows]
    avoiding = [(n, r) for n, r in runs if r["through"] < 0.5]
    parts = []
    for number, rows in sorted(rows_by_figure.items()):
        inside = [r["steps_inside"] for r in rows]
        parts.append(f"{RUNS[number][0].upper()} {sum(r['through'] < 0.5 for r in rows)} of "
                     f"{len(rows)} runs, {min(inside):.1f}-{max(inside):.1f} steps inside")
    out = [{"claim": "the PointBot avoids the obstacle at every alpha and lam, PPO and VPG",
            "ours": "; ".join(parts), "verdict": verdict(len(avoiding), len(runs))}]
    alike, parts = 0, []
    pairs = 0
    for number, rows in sorted(rows_by_figure.items()):
        lams = sorted({r["lam"] for r in rows})
        returns = {lam: [r["true_return"] for r in rows if r["lam"] == lam] for lam in lams}
        means = " / ".join(f"{seed_interval(returns[lam])['mean']:,.0f}" for lam in lams)
        ps = []
        for a, b in itertools.combinations(lams, 2):
            p = _p_differ(returns[a], returns[b])
            pairs += 1
            alike += not p < 0.05
            ps.append(f"{a:g}-{b:g} p = {p:.2f}")
        parts.append(f"{RUNS[number][0].upper()} true return at lam "
                     f"{' / '.join(f'{lam:g}' for lam in lams)}: {means} ({', '.join(ps)})")
    out.append({"claim": "BROIL's risk parameters have no visible effect (inconclusive)",
                "ours": "; ".join(parts) + f": {alike} of {pairs} pairs alike",
                "verdict": verdict(alike, pairs)})
    return out


def claims_table(folder: Path, seeds_tag: str = "_s0-1-2") -> str:
    """The claims table (markdown) from the rows committed in ``folder``."""
    rows = {number: read_json(Path(folder) / f"{stem}{seeds_tag}.json", f"Figure {number}'s rows")
            for number, (_, stem) in RUNS.items()}
    seeds = sorted({r["seed"] for rs in rows.values() for r in rs})
    lines = [f"The paper's claims on Figures 7-8 (section 6.3.2, qualitative: it gives no "
             f"numbers) against the runs (seeds {', '.join(map(str, seeds))}, 20 episodes "
             "each):", "", "| the paper says | here | verdict |", "|---|---|---|"]
    lines += [f"| {c['claim']} | {c['ours']} | {c['verdict']} |" for c in claims(rows)]
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="2 lams, short runs")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of the demonstrations and B-REX (default 0)")
    parser.add_argument("--seeds", default=None,
                        help="training seeds, comma-separated (default: --seed); with "
                             "several the curves are means with 95%% intervals")
    parser.add_argument("--out", type=Path, default=Path("results/figures"),
                        help="where the figures and their rows go (default results/figures)")
    parser.add_argument("--claims", type=Path, metavar="FOLDER", default=None,
                        help="print the claims table from the 3-seed rows in FOLDER "
                             "(fig07_..._s0-1-2.json, fig08_...) and train nothing")
    args = parser.parse_args(argv)
    if args.claims is not None:
        print(claims_table(args.claims))
        return
    demos = demo_set(5, 5, seed=args.seed)
    steps = 20_000 if args.quick else 200_000
    res = sample_posterior([d.features for d in demos], rank_by_return(demos), n_steps=steps,
                           burn_in=steps // 40, thin=20, chains=4, seed=args.seed)
    spec = pointbot_brex_spec(res.to_posterior(bins=50))
    print(f"B-REX posterior: {spec.posterior.m} boxes, mean (inside, outside) weights "
          f"{res.mean_weights.round(3)}")
    lp, _, _ = lp_switch_lam(spec.posterior, 0.95, lams=(0, 0.25, 0.5, 0.75, 1))
    print(f"exact (LP, discretised arena): enters the obstacle from lam = {lp['enters']}, "
          f"goes through from {lp['through']}")
    lams = QUICK_LAMS if args.quick else LAMS
    seeds = ((args.seed,) if args.seeds is None
             else tuple(int(x) for x in args.seeds.split(",") if x.strip()))
    common = dict(lams=lams, seeds=seeds, quick=args.quick, out=args.out)
    summary = {"lp_switch_lam": lp,
               "ppo": figure(7, "brex", spec, "ppo", **common),
               "vpg": figure(8, "brex", spec, "vpg", **common)}
    tag = ("_quick" if args.quick else "") + ("" if len(seeds) == 1 else
                                              "_s" + "-".join(map(str, seeds)))
    write_json(args.out / f"fig07_08_summary{tag}.json", summary)


if __name__ == "__main__":
    main()
