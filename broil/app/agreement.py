"""LP versus policy gradient: how close each estimator gets to the exact BROIL optimum.

The relative gap of a policy pi is

    (LP optimum - objective of pi, evaluated exactly) / (LP optimum - objective of uniform)

so 0 is optimal and 1 is no better than acting at random. Part of the front end
(``broil.app``): it composes ``lp`` (the optimum) and ``pg`` (the estimators).

    python -m broil.app.agreement results/validate    # docs/lp-vs-pg.md's table, saved runs
"""

from __future__ import annotations

import json
import multiprocessing
import time
from functools import cache
from pathlib import Path

import numpy as np

from broil.choices import MDP_NAMES
from broil.io import atomic_write, exclusive_directory, write_json
from broil.processes import worker_pool
from pg.tabular_settings import ESTIMATOR_DEFAULTS, SAMPLED_DEFAULTS, general_budget

# The MDPs, the LP and the trainers (scipy, cvxpy, torch) are imported in the functions
# that run them: ``broil validate --help`` reads this module's settings without them.

ALPHAS = (0.0, 0.5, 0.9, 0.95, 0.99)
LAMS = (0.0, 0.25, 0.5, 0.75, 1.0)
ENVS = MDP_NAMES


def relative_gap(best: float, uniform: float, value: float) -> float:
    """``(best - value) / (best - uniform)``: 0 at the optimum, 1 at the uniform policy."""
    return (best - value) / max(best - uniform, 1e-12)


def uniform_objective(mdp, posterior, alpha: float, lam: float, risk: str = "cvar",
                      beta: float = 1.0) -> float:
    """The exact BROIL objective of the uniform policy (the gap's reference point)."""
    from broil.evaluation import evaluate_policy

    uniform = np.full((mdp.n_states, mdp.n_actions), 1.0 / mdp.n_actions)
    return evaluate_policy(mdp, posterior, uniform, alpha, lam, risk, beta).objective


def policy_gap(mdp, posterior, policy, alpha: float, lam: float) -> float:
    """The relative gap of ``policy`` (S, A) to the LP optimum (``lp.solve_broil``)."""
    from broil.evaluation import evaluate_policy
    from lp import solve_broil

    return relative_gap(solve_broil(mdp, posterior, alpha, lam).objective,
                        uniform_objective(mdp, posterior, alpha, lam),
                        evaluate_policy(mdp, posterior, policy, alpha, lam).objective)


def sampled_epochs(method: str, epochs: int | None = None) -> int | None:
    """``epochs``, or when None the method's default (``pg.tabular.SAMPLED_DEFAULTS``;
    None for ``exact``, which counts iterations)."""

    if epochs is not None or method == "exact":
        return epochs
    return SAMPLED_DEFAULTS[method]["epochs"]


def measure_setting(mdp, post, env_name: str, method: str, alpha: float, lam: float,
                    seed: int = 0, epochs: int | None = None, risk: str = "cvar",
                    beta: float = 1.0, **options) -> dict:
    """Train ``method`` at (alpha, lam) and compare with the LP: the row of one setting
    (LP optimum, uniform policy, the method's policy, the gap, the gap after every
    iteration / epoch in ``gap_history``, to 4 significant digits). ``epochs`` None: the
    method's default (``sampled_epochs``). ``risk="erm"``: the entropic risk at ``beta``
    in place of the CVaR (the LP is then the exponential-cone program), the row with
    ``risk``, ``beta`` and the entropic risk ``erm``."""
    from broil.evaluation import evaluate_policy
    from lp import solve_broil
    from pg import tabular

    best = solve_broil(mdp, post, alpha, lam, risk=risk, beta=beta)
    base = uniform_objective(mdp, post, alpha, lam, risk, beta)
    history: list[float] = []
    start = time.perf_counter()
    epochs = sampled_epochs(method, epochs)
    kwargs = dict(options) if method == "exact" else dict(options, epochs=epochs)
    policy = tabular.train(mdp, post, alpha, lam, method=method, seed=seed, history=history,
                           risk=risk, beta=beta, **kwargs)
    seconds = time.perf_counter() - start
    ev = evaluate_policy(mdp, post, policy, alpha, lam, risk, beta)
    erm = {"risk": risk, "beta": beta, "erm": ev.erm} if risk == "erm" else {}
    return erm | {
        "env": env_name, "method": method, "alpha": alpha, "lam": lam, "seed": seed,
        "lp_objective": best.objective, "uniform_objective": base,
        "objective": ev.objective, "expected_return": ev.expected_return, "cvar": ev.cvar,
        "gap": relative_gap(best.objective, base, ev.objective), "seconds": seconds,
        # 4 significant digits: a curve to plot, not a result (the gap above is exact);
        # (full precision makes a table's rows megabytes)
        "gap_history": [float(f"{relative_gap(best.objective, base, v):.4g}")
                        for v in history],
        "epochs": epochs,
        "configuration": options.get("configuration", "tabular"),
    }


def measure(env_name: str, method: str, alphas=ALPHAS, lams=LAMS, seed: int = 0,
            epochs: int | None = None, progress=None, **options) -> list[dict]:
    """One row per (alpha, lam) (``measure_setting``); ``random-mdp`` is the one of
    ``seed``."""
    from broil.envs import mdp_and_posterior

    mdp, post = mdp_and_posterior(env_name, seed)
    rows = []
    for alpha in alphas:
        for lam in lams:
            rows.append(measure_setting(mdp, post, env_name, method, alpha, lam, seed,
                                        epochs, **options))
            if progress is not None:
                progress(rows[-1])
    return rows


# ----------------------------------------------------------------- the whole table
SAMPLED_METHODS = ("ppo", "vpg", "rtg")


@cache
def _instance(env_name: str):
    from broil.envs import mdp_and_posterior

    return mdp_and_posterior(env_name, 0)


def _setting_job(job) -> dict:
    path, env_name, method, alpha, lam, seed, epochs, options, beta_scaled = job
    mdp, post = _instance(env_name)
    row = measure_setting(mdp, post, env_name, method, alpha, lam, seed, epochs, **options)
    row["defaults"] = _defaults_record(method, options)
    if beta_scaled is not None:
        row["beta_scaled"] = beta_scaled
    write_json(path, row)
    return row


def _defaults_record(method: str, options: dict) -> dict:
    """The settings a row was trained with, as JSON reads them back (tuples as lists):
    ``pg.tabular.SAMPLED_DEFAULTS[method]`` and ``ESTIMATOR_DEFAULTS[method]`` with
    ``options`` over them; with ``options["configuration"] == "general"``,
    ``pg.tabular.general_budget(method)`` and ``options`` (every other field is
    ``pg.Config``'s default)."""

    if options.get("configuration") == "general":
        return json.loads(json.dumps(general_budget(method) | options))
    return json.loads(json.dumps(SAMPLED_DEFAULTS.get(method, {})
                                 | ESTIMATOR_DEFAULTS.get(method, {}) | options))


def _row_is_current(path: Path, method: str, epochs: int | None, options: dict) -> bool:
    """Whether ``path`` holds a row measured with this budget and these settings."""
    if not path.exists():
        return False
    row = json.loads(path.read_text())
    return (row.get("epochs") == sampled_epochs(method, epochs)
            and row.get("defaults") == _defaults_record(method, options))


def table_folder(root, env_name: str, method: str, seed: int, risk: str = "cvar") -> Path:
    """``ROOT/ENV-METHOD-sSEED`` (``ENV-METHOD-erm-sSEED`` for the entropic risk's table):
    the folder of one (env, method, seed) of the agreement table (its per-setting rows and
    ``agreement.json``)."""
    return Path(root) / f"{env_name}-{method}{'' if risk == 'cvar' else '-' + risk}-s{seed}"


#: the entropic risk's table: beta times the return spread (``return_spread``), so that
#: the same betas mean as much risk aversion on every MDP
BETAS = (0.1, 1.0, 10.0)
#: the alpha an entropic risk's row reports its CVaR at (the objective does not use it)
ERM_ALPHA = 0.95


@cache
def return_spread(env_name: str) -> float:
    """The spread (max - min over the hypotheses) of the returns of the risk-neutral
    optimum of the table's MDP ``env_name``: the scale the entropic risk's betas are
    given against (``beta = beta_scaled / return_spread``)."""
    from lp import solve_broil

    mdp, post = _instance(env_name)
    return float(np.ptp(solve_broil(mdp, post, ERM_ALPHA, 1.0).returns))


def _row_name(risk: str, alpha: float, lam: float, beta_scaled: float | None) -> str:
    return (f"a{alpha:g}-l{lam:g}.json" if risk == "cvar"
            else f"b{beta_scaled:g}-l{lam:g}.json")


def agreement_table(root, envs=ENVS, methods=SAMPLED_METHODS, alphas=ALPHAS, lams=LAMS,
                    seeds=(0,), epochs: int | None = None, workers: int = 2,
                    log=print, options: dict | None = None, risk: str = "cvar",
                    betas=BETAS) -> list[Path]:
    """Every (env, method, alpha, lam, seed) of the agreement table, on ``workers``
    processes, resumable: each setting's row is written to
    ``ROOT/ENV-METHOD-sSEED/a{alpha}-l{lam}.json`` when it finishes and skipped by a rerun
    (unless it was measured with other epochs or other settings: each row records
    ``pg.tabular.SAMPLED_DEFAULTS`` with ``options``, ``pg.Config`` fields, over them);
    each folder then gets its ``agreement.json`` (``markdown_summary`` reads them). The MDP
    is the same for every seed (the random MDP is ``broil.envs.random_mdp(seed=0)``); the
    seed is the training seed. ``root`` is held exclusively while the table runs (a second
    table on it raises ``broil.io.DirectoryBusy``, a ``ValueError``, before any work).

    ``risk="erm"``: the entropic risk's table, (beta, lam) for (alpha, lam): each of
    ``betas`` is scaled to the MDP (``beta = beta_scaled / return_spread(env)``), the rows
    in ``ENV-METHOD-erm-sSEED/b{beta_scaled}-l{lam}.json``, each with ``beta_scaled``."""
    from broil.risk import check_risk

    check_risk(risk)
    with exclusive_directory(root):
        return _agreement_table(Path(root), envs, methods, alphas, lams, seeds, epochs,
                                workers, log, dict(options or {}), risk, betas)


def _agreement_table(root, envs, methods, alphas, lams, seeds, epochs, workers, log,
                     options, risk, betas):
    jobs, folders = [], []
    settings = ([(alpha, lam, None) for alpha in alphas for lam in lams] if risk == "cvar"
                else [(ERM_ALPHA, lam, b) for b in betas for lam in lams])
    for env_name in envs:
        for method in methods:
            for seed in seeds:
                folder = table_folder(root, env_name, method, seed, risk)
                folders.append(folder)
                for alpha, lam, beta_scaled in settings:
                    path = folder / _row_name(risk, alpha, lam, beta_scaled)
                    setting_options = options if risk == "cvar" else options | {
                        "risk": risk, "beta": beta_scaled / return_spread(env_name)}
                    if not _row_is_current(path, method, epochs, setting_options):
                        # a row of another budget or other settings is redone
                        jobs.append((path, env_name, method, alpha, lam, seed, epochs,
                                     setting_options, beta_scaled))
    total = len(folders) * len(settings)
    log(f"agreement table: {total} settings, {total - len(jobs)} done, {len(jobs)} to run "
        f"on {workers} processes")
    start = time.perf_counter()
    # spawn, not fork: a child forked while torch's or BLAS's threads hold a lock hangs
    # (seen in the test suite)
    with worker_pool(max(1, workers), multiprocessing.get_context("spawn")) as pool:
        for i, row in enumerate(pool.map(_setting_job, jobs), 1):
            elapsed = time.perf_counter() - start
            setting = (f"alpha={row['alpha']:g}" if risk == "cvar"
                       else f"beta={row['beta_scaled']:g}/spread")
            log(f"  [{i}/{len(jobs)}] {row['env']} {row['method']} seed {row['seed']} "
                f"{setting} lam={row['lam']:g}: gap {row['gap']:.2e} "
                f"({row['seconds']:.0f} s; {elapsed / 60:.1f} min, about "
                f"{elapsed / i * (len(jobs) - i) / 60:.0f} min left)")
    for folder in folders:
        rows = [json.loads((folder / _row_name(risk, a, x, b)).read_text())
                for a, x, b in settings]
        write_json(folder / "agreement.json", rows)
    return folders


TARGETS = {"exact": 1e-3, "ppo": 0.02, "vpg": 0.02, "rtg": 0.05}

# ----------------------------------------------------------------- the gradient check
#: (estimator, discount_states) of ``pg.tabular.estimate_gradients``, with their labels
GRADIENT_VARIANTS = {("rtg", True): "rtg", ("gae", True): "gae", ("paper", True): "paper",
                     ("gae", False): "gae, no gamma^t", ("all-actions", True): "all-actions"}
GRADIENT_POLICIES = ("uniform", "random", "near-optimum")
GRADIENT_EPISODES = (10, 100, 1_000, 10_000, 100_000)


def gradient_policy(name: str, mdp, posterior, alpha: float, lam: float, seed: int = 0,
                    risk: str = "cvar", beta: float = 1.0):
    """Logits (S, A) of a policy the gradient is checked at: ``uniform``; ``random``
    (standard normal logits); ``near-optimum``: 0.9 x the LP's optimal policy + 0.1 x
    uniform (interior, so the gradient is not zero). ``ValueError`` for a name not in
    ``GRADIENT_POLICIES``."""
    from lp import solve_broil

    S, A = mdp.n_states, mdp.n_actions
    if name == "uniform":
        return np.zeros((S, A))
    if name == "random":
        return np.random.default_rng(seed).normal(size=(S, A))
    if name == "near-optimum":
        optimum = solve_broil(mdp, posterior, alpha, lam, risk=risk, beta=beta).policy
        return np.log(0.9 * optimum + 0.1 / A)
    raise ValueError(f"policy must be one of {GRADIENT_POLICIES}, got {name!r}")


def gradient_errors(env_name: str, alpha: float = 0.9, lam: float = 0.5,
                    policies=GRADIENT_POLICIES, episodes=GRADIENT_EPISODES, seeds=(0, 1, 2),
                    progress=None, skip=(), risk: str = "cvar", beta: float = 1.0) -> list[dict]:
    """Relative error ``|g_hat - g| / |g|`` and cosine of every estimator variant against
    ``pg.tabular.exact_gradient``, one row per (policy, variant, episodes, seed). The
    variants share their sampled episodes (``estimate_gradients``); ``progress(rows)`` is
    called after each (policy, episodes, seed), and the ones in ``skip`` are not run.
    ``risk="erm"``: the entropic risk's gradient at ``beta`` (without the paper's CVaR
    weights, ``"paper"``); its rows carry ``risk`` and ``beta``."""
    from broil.envs import mdp_and_posterior
    from pg import tabular

    mdp, post = mdp_and_posterior(env_name)
    variants = [v for v in GRADIENT_VARIANTS if risk == "cvar" or v[0] != "paper"]
    setting = {} if risk == "cvar" else {"risk": risk, "beta": beta}
    rows = []
    for policy in policies:
        logits = gradient_policy(policy, mdp, post, alpha, lam, risk=risk, beta=beta)
        exact = tabular.exact_gradient(mdp, post, alpha, lam, logits, risk=risk, beta=beta)
        norm = float(np.linalg.norm(exact))
        for n in episodes:
            for seed in seeds:
                if (policy, int(n), seed) in skip:
                    continue
                start = time.perf_counter()
                estimates = tabular.estimate_gradients(mdp, post, alpha, lam, logits,
                                                       variants, int(n), seed=seed,
                                                       risk=risk, beta=beta)
                seconds = time.perf_counter() - start
                for variant, g_hat in estimates.items():
                    rows.append(setting | {
                        "env": env_name, "alpha": alpha, "lam": lam, "policy": policy,
                        "estimator": GRADIENT_VARIANTS[variant], "episodes": int(n),
                        "seed": seed, "rel_error": float(np.linalg.norm(g_hat - exact) / norm),
                        "cosine": float(np.sum(g_hat * exact) / max(
                            np.linalg.norm(g_hat) * norm, 1e-300)),
                        "gradient_norm": norm, "seconds": seconds})
                if progress is not None:
                    progress(rows[-len(estimates):])
    return rows


def gradient_summary(rows: list[dict]) -> list[dict]:
    """Per (policy, estimator, episodes): median relative error and mean cosine over seeds,
    and per (policy, estimator) the slope of log error against log episodes from 1,000 on
    (-0.5: an unbiased estimator's 1/sqrt(N); near 0: a bias floor)."""
    out = []
    keys = sorted({(r["policy"], r["estimator"]) for r in rows},
                  key=lambda k: (GRADIENT_POLICIES.index(k[0]) if k[0] in GRADIENT_POLICIES
                                 else 99, k[1]))
    for policy, estimator in keys:
        sel = [r for r in rows if r["policy"] == policy and r["estimator"] == estimator]
        ns = sorted({r["episodes"] for r in sel})
        medians = [float(np.median([r["rel_error"] for r in sel if r["episodes"] == n]))
                   for n in ns]
        tail = [(n, e) for n, e in zip(ns, medians, strict=True) if n >= 1_000]
        slope = (float(np.polyfit(np.log10([n for n, _ in tail]),
                                  np.log10([e for _, e in tail]), 1)[0])
                 if len(tail) >= 2 else float("nan"))
        for n, median in zip(ns, medians, strict=True):
            out.append({"policy": policy, "estimator": estimator, "episodes": n,
                        "rel_error": median, "cosine": float(np.mean(
                            [r["cosine"] for r in sel if r["episodes"] == n])),
                        "slope": slope})
    return out


def markdown_summary(tables) -> str:
    """One table row per table of rows (a list of ``broil validate``'s row dicts, one
    environment, method and seed; ``read_tables`` gives them): settings within the target,
    worst and median gap, seconds per setting, failing settings."""
    erm = any(rows[0].get("risk") == "erm" for rows in tables)
    lines = ["| env | method | seed | target | settings within | worst gap | median gap | "
             f"s / setting | failing ({'alpha or beta x spread' if erm else 'alpha'}, lam) |",
             "|---|---|---:|---:|---:|---:|---:|---:|---|"]
    for rows in tables:
        method, target = rows[0]["method"], TARGETS[rows[0]["method"]]
        gaps = np.array([r["gap"] for r in rows])
        failing = [f"({r.get('beta_scaled', r['alpha']):g}, {r['lam']:g})" for r in rows
                   if r["gap"] >= target]
        if len(failing) == len(rows):
            failing = ["all"]
        if rows[0].get("configuration", "tabular") == "general":
            method = f"{method} (general)"
        if rows[0].get("risk", "cvar") != "cvar":
            method = f"{method}, {rows[0]['risk']}"
        lines.append(
            f"| {rows[0]['env']} | {method} | {rows[0].get('seed', 0)} | {target:g} | "
            f"{int(np.sum(gaps < target))} / "
            f"{len(rows)} | {gaps.max():.1e} | {np.median(gaps):.1e} | "
            f"{np.mean([r['seconds'] for r in rows]):.0f} | {', '.join(failing) or '-'} |")
    return "\n".join(lines)


def beta_summary(tables) -> str:
    """The entropic risk's table by beta (times the return spread): the settings within
    the target over every environment, method and seed, the worst gap and where it is."""
    rows = [r for t in tables for r in t if r.get("risk") == "erm"]
    lines = ["| beta x return spread | within target | worst gap | at (env, method, seed, lam) |",
             "|---:|---:|---:|---|"]
    for beta in sorted({r["beta_scaled"] for r in rows}):
        mine = [r for r in rows if r["beta_scaled"] == beta]
        worst = max(mine, key=lambda r: r["gap"])
        within = sum(r["gap"] < TARGETS[r["method"]] for r in mine)
        lines.append(f"| {beta:g} | {within} / {len(mine)} | {worst['gap']:.1e} | "
                     f"{worst['env']}, {worst['method']}, {worst['seed']}, "
                     f"{worst['lam']:g} |")
    return "\n".join(lines)


def seed_summary(tables) -> str:
    """One line per (env, method, configuration) over its seeds: the settings within the
    target at each seed, the worst and median gap over all of them and the mean seconds
    per setting (the results page's table; ``tables`` as ``read_tables`` gives them)."""
    groups: dict = {}
    for rows in tables:
        key = (rows[0]["env"], rows[0]["method"], rows[0].get("configuration", "tabular"))
        groups.setdefault(key, {})[rows[0].get("seed", 0)] = rows
    lines = ["| env | method | target | within target, by seed | worst gap | median gap | "
             "s / setting |", "|---|---|---:|---|---:|---:|---:|"]
    for (env, method, configuration), by_seed in groups.items():
        target = TARGETS[method]
        within = ", ".join(f"{sum(r['gap'] < target for r in rows)} / {len(rows)} "
                           f"(s{seed})" for seed, rows in sorted(by_seed.items()))
        rows = [r for seed_rows in by_seed.values() for r in seed_rows]
        gaps = np.array([r["gap"] for r in rows])
        name = method if configuration == "tabular" else f"{method} ({configuration})"
        lines.append(f"| {env} | {name} | {target:g} | {within} | {gaps.max():.1e} | "
                     f"{np.median(gaps):.1e} | {np.mean([r['seconds'] for r in rows]):.0f} |")
    return "\n".join(lines)


#: what a committed table keeps of a row (``broil validate`` writes the gap history too;
#: it stays with the run): one compact file per table, ``docs/agreement/*.json``
TABLE_FIELDS = ("env", "method", "configuration", "risk", "seed", "alpha", "beta",
                "beta_scaled", "lam", "epochs", "gap", "lp_objective", "uniform_objective",
                "objective", "expected_return", "cvar", "erm", "seconds", "defaults")


def _row_key(row: dict) -> tuple:
    """(env, method, configuration, risk, seed, alpha, lam, beta_scaled): a table's rows
    are those of one key[:5]."""
    return (row["env"], row["method"], row.get("configuration", "tabular"),
            row.get("risk", "cvar"), row.get("seed", 0), row["alpha"], row["lam"],
            row.get("beta_scaled", 0.0))


def read_tables(path) -> list[list[dict]]:
    """The rows of ``path``, one list per (env, method, configuration, seed) in the file's
    order: a committed table file (``export_rows``) or a table folder of ``broil validate
    --all`` (``ENV-METHOD-sSEED/agreement.json``)."""
    path = Path(path)
    if path.is_dir():
        rows = [r for f in sorted(path.glob("*/agreement.json"))
                for r in json.loads(f.read_text())]
    else:
        rows = json.loads(path.read_text())
    tables: dict = {}
    for row in rows:
        tables.setdefault(_row_key(row)[:5], []).append(row)
    return list(tables.values())


def configurations_side_by_side(general_file, tabular_file) -> str:
    """Per setting of the general configuration's committed rows, its gap beside the
    tabular configuration's at the same (env, method, seed, alpha, lam), and how many of
    them each gets within ``TARGETS``."""
    lines = ["| env | method | seed | alpha | lam | tabular gap | general gap |",
             "|---|---|---:|---:|---:|---:|---:|"]
    counts = {"tabular": 0, "general": 0, "settings": 0}
    tabular = {(r["env"], r["method"], r.get("seed", 0), r["alpha"], r["lam"]): r
               for rows in read_tables(tabular_file) for r in rows}
    for rows in read_tables(general_file):
        for r in sorted(rows, key=lambda r: (r["alpha"], r["lam"])):
            other = tabular[(r["env"], r["method"], r.get("seed", 0), r["alpha"], r["lam"])]
            target = TARGETS[r["method"]]
            counts["settings"] += 1
            counts["tabular"] += other["gap"] < target
            counts["general"] += r["gap"] < target
            lines.append(f"| {r['env']} | {r['method']} | {r['seed']} | {r['alpha']:g} | "
                         f"{r['lam']:g} | {other['gap']:.1e} | {r['gap']:.1e} |")
    lines.append("")
    targets = ", ".join(f"{m} {t:g}" for m, t in TARGETS.items() if m != "exact")
    lines.append(f"Within the target ({targets}): "
                 f"tabular {counts['tabular']} / {counts['settings']}, general "
                 f"{counts['general']} / {counts['settings']}.")
    return "\n".join(lines)


def before_and_after(before_file, after_file) -> str:
    """Per environment of ``after_file``'s rows, an alpha x lam matrix of each setting's
    gap in ``before_file`` and in ``after_file`` (the same method, seed and configuration
    name, other options), and how many of them each gets within ``TARGETS``."""
    before = {_row_key(r)[:2] + _row_key(r)[3:]: r
              for rows in read_tables(before_file) for r in rows}
    lines, counts = [], {"before": 0, "after": 0, "settings": 0}
    for rows in read_tables(after_file):
        first = rows[0]
        lams = sorted({r["lam"] for r in rows})
        lines += ["", f"{first['env']}, {first['method']}, seed {first.get('seed', 0)}: gap "
                  "before -> after", "",
                  "| alpha | " + " | ".join(f"lam {lam:g}" for lam in lams) + " |",
                  "|---:|" + "---:|" * len(lams)]
        cells: dict = {}
        for r in rows:
            old = before[_row_key(r)[:2] + _row_key(r)[3:]]
            target = TARGETS[r["method"]]
            counts["settings"] += 1
            counts["before"] += old["gap"] < target
            counts["after"] += r["gap"] < target
            cells[(r["alpha"], r["lam"])] = f"{old['gap']:.3f} -> {r['gap']:.3f}"
        for alpha in sorted({r["alpha"] for r in rows}):
            lines.append(f"| {alpha:g} | " + " | ".join(cells.get((alpha, lam), "")
                                                       for lam in lams) + " |")
    lines += ["", f"Within the target: before {counts['before']} / {counts['settings']}, "
              f"after {counts['after']} / {counts['settings']}."]
    return "\n".join(lines[1:])


def export_rows(table_root, target) -> Path:
    """The rows so far of every table folder of ``table_root`` (``ENV-METHOD-sSEED/``,
    finished or not) merged into the committed table file ``target``: a row of the same
    (env, method, configuration, seed, alpha, lam) is replaced, the others kept; each row
    with ``TABLE_FIELDS`` only, one per line, sorted. Returns ``target``."""
    target = Path(target)
    rows = {_row_key(r): r for rows in (read_tables(target) if target.exists() else [])
            for r in rows}
    for folder in sorted(p for p in Path(table_root).iterdir() if p.is_dir()):
        for f in [*folder.glob("a*-l*.json"), *folder.glob("b*-l*.json")]:
            row = json.loads(f.read_text())
            rows[_row_key(row)] = {k: row[k] for k in TABLE_FIELDS if k in row}
    ordered = [rows[key] for key in sorted(rows)]
    text = "[\n" + ",\n".join(json.dumps(r, separators=(",", ":")) for r in ordered) + "\n]\n"
    atomic_write(target, lambda f: f.write(text.encode()))
    return target


def main(argv=None) -> None:
    """``python -m broil.app.agreement [TABLE]``: the summary of a table's rows (a table
    folder of ``broil validate --all`` or a committed table file, ``read_tables``);
    ``--export ROOT TARGET``: ``export_rows``; ``--compare GENERAL TABULAR``:
    ``configurations_side_by_side`` of two committed table files; ``--before-after BEFORE
    AFTER``: ``before_and_after`` of two."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m broil.app.agreement",
                                     description="Summaries of the agreement table's rows.")
    parser.add_argument("root", nargs="?", type=Path, default=Path("results/validate"),
                        help="a table's folder, or a committed table file "
                             "(default %(default)s)")
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--export", nargs=2, type=Path, metavar=("ROOT", "TARGET"),
                      help="merge the rows of each table folder of ROOT into the table file "
                           "TARGET")
    mode.add_argument("--compare", nargs=2, type=Path, metavar=("GENERAL", "TABULAR"),
                      help="the general configuration's gaps beside the tabular one's")
    mode.add_argument("--before-after", nargs=2, type=Path, metavar=("BEFORE", "AFTER"),
                      help="each setting's gap in two committed table files, as matrices")
    args = parser.parse_args(argv)
    if args.before_after:
        print(before_and_after(*args.before_after))
        return
    if args.export:
        print(f"wrote {export_rows(*args.export)}")
        return
    if args.compare:
        print(configurations_side_by_side(*args.compare))
        return
    print(markdown_summary(read_tables(args.root)))


if __name__ == "__main__":
    main()
