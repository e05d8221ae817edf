"""alpha x lam x seed sweeps of policy-gradient BROIL, locally or on a Ray cluster.

    sweep(SweepSpec(env="HalfCheetah-v5", posterior="cheetah", alphas=..., lams=...,
                    seeds=3), root="results/sweeps/cheetah")

Each run has its own run directory ``ROOT/a{alpha}-l{lam}-s{seed}`` (``pg.runs``); when it
finishes, its evaluation is written atomically to ``result.json`` there. Restarting a
killed sweep skips every run with a ``result.json``, resumes the others from their
checkpoints, and starts the rest; so no finished run is repeated and none is
half-written. ``sweep.json`` in ROOT holds the sweep's settings (a restart with other
settings is refused), ``results.json`` the collected rows and ``best.json``, at each
(alpha, lam, seed), the run of that seed's lam sweep with the best objective at lam
(``best_of_lam_sweeps``).

Backends: ``"local"`` runs a process pool sized to the machine (one torch thread per
process); ``"ray"`` submits one Ray task per run (``ray.init(address=...)``, or a local
Ray when no address is given; the optional extra ``broil[ray]``). On a cluster, ROOT must
be on storage every node sees for checkpoints to be resumable on another node; results
come back to the driver either way.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from concurrent.futures import FIRST_COMPLETED, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

from broil._validation import check_alpha, check_env_id, check_int, check_lam
from broil.io import exclusive_directory, write_json
from broil.processes import worker_pool
from pg.config import ALGOS, Config

# The environments, the posteriors and the trainer (scipy, gymnasium, torch) are imported
# where a sweep runs: ``broil sweep --help`` reads ``SweepSpec`` without them.

#: where a sweep's processes run (``sweep(..., backend=...)``)
SWEEP_BACKENDS = ("local", "ray")


@dataclass
class SweepSpec:
    """The grid and the training settings shared by every run (see ``pg.Config``).

    ``config`` holds the ``pg.Config`` fields of every run except the ones the sweep sets
    itself (``SET_BY_SWEEP``); the fields it leaves out take ``pg.Config``'s defaults. A
    ``config`` given replaces the default one (the paper's MuJoCo settings), it is not
    merged into it. ``alphas`` and ``lams`` are tuples (n_alpha,), (n_lam,). ``ValueError``
    when they are empty or out of range, or when a run's ``pg.Config``, the environment id
    or the posterior's name is bad (checked here, not in a worker)."""

    SET_BY_SWEEP: ClassVar[tuple[str, ...]] = ("env", "posterior", "algo", "alpha", "lam",
                                               "seed")
    """the ``pg.Config`` fields the sweep sets for each run, so not ``config``'s"""

    env: str = "HalfCheetah-v5"
    """gymnasium environment id"""
    posterior: str = "cheetah"
    """reward posterior, by registered name (cheetah, ant, cartpole, pointbot, env)"""
    algo: str = field(default="ppo", metadata={"choices": ALGOS})
    """policy-gradient method: rtg, vpg or ppo"""
    alphas: tuple = (0.0, 0.3, 0.5, 0.8, 0.9, 0.95, 0.99)
    """CVaR tail levels in [0, 1) of the grid; higher alpha = more risk-averse"""
    lams: tuple = (0.0, 0.12, 0.2)
    """weights on the expected return in [0, 1] of the grid: lam * E + (1 - lam) * CVaR;
    lam = 1 is risk-neutral"""
    seeds: int = 3
    """runs per (alpha, lam), with seeds 0 .. seeds - 1"""
    config: dict = field(default_factory=lambda: {"epochs": 200, "normalize_obs": True})
    """further ``pg.Config`` fields of every run; by default the paper's MuJoCo settings
    (200 epochs of 4,000 steps, normalised observations)"""
    eval_episodes: int = 10
    """episodes to evaluate each trained policy"""

    def __post_init__(self):
        self.alphas = tuple(check_alpha(a) for a in self.alphas)
        self.lams = tuple(check_lam(x) for x in self.lams)
        if not self.alphas or not self.lams:
            raise ValueError("alphas and lams must not be empty")
        if int(self.seeds) < 1:
            raise ValueError(f"seeds must be at least 1, got {self.seeds}")
        if int(self.eval_episodes) < 1:
            raise ValueError(f"eval_episodes must be at least 1, got {self.eval_episodes}")
        known = {f.name for f in dataclasses.fields(Config)}
        unknown = set(self.config) - known
        if unknown:
            raise ValueError(f"config has unknown fields {sorted(unknown)}")
        fixed = set(self.SET_BY_SWEEP) & set(self.config)
        if fixed:
            raise ValueError(f"config must not set {sorted(fixed)}: the sweep does")
        self.config_for(self.alphas[0], self.lams[0], 0)  # fail now, not in a worker
        from broil.envs.posteriors import get_posterior

        check_env_id(self.env)  # every run makes it with gym.make and the posterior by name
        get_posterior(self.posterior)

    def resolved(self) -> dict:
        """The settings as JSON data, ``config`` with every training field filled in: two
        specs whose runs would be the same resolve to the same dict."""
        run = dataclasses.asdict(self.config_for(self.alphas[0], self.lams[0], 0))
        training = {k: v for k, v in run.items() if k not in self.SET_BY_SWEEP}
        from broil.envs.posteriors import get_posterior

        # the posterior itself, not only its name: a name whose weights changed between
        # two versions is another sweep
        return json.loads(json.dumps(dataclasses.asdict(self) | {
            "config": training, "posterior_record": get_posterior(self.posterior).to_record()}))

    def runs(self) -> list[tuple[float, float, int]]:
        """Every (alpha, lam, seed) of the grid, seed slowest: a sweep stopped part way has
        covered every setting with the first seeds before it starts the later ones."""
        return [(a, lam, s) for s in range(self.seeds) for a in self.alphas for lam in self.lams]

    def config_for(self, alpha: float, lam: float, seed: int) -> Config:
        """The ``pg.Config`` of one run; ``ValueError`` as ``pg.Config``."""
        return Config(env=self.env, posterior=self.posterior, algo=self.algo, alpha=alpha,
                      lam=lam, seed=seed, **self.config)


def run_name(alpha: float, lam: float, seed: int) -> str:
    """A run's folder name under the sweep's root: ``a0.9-l0.2-s1``."""
    return f"a{alpha:g}-l{lam:g}-s{seed}"


#: what a sweep keeps of each run's evaluation (``pg.evaluate``): episode returns
RESULT_KEYS = ("true_return", "true_return_std", "episode_expected_return", "episode_cvar",
               "episode_var", "episode_objective")


def run_runs(spec: SweepSpec, root: str, keys: list[tuple[float, float, int]]
             ) -> list[dict]:
    """Train (or resume) the runs ``keys`` as one batch of agents in this process
    (``pg.train_batch``: one vector environment and stacked networks for all; one run is
    K = 1) and evaluate each; returns their result rows in order. A run's directory,
    checkpoints and policy are the same whatever batch trained it, so any batch resumes
    any other's."""
    from pg.evaluation import evaluate
    from pg.trainer import train_batch

    run_dirs = [Path(root) / run_name(*key) for key in keys]
    start = time.perf_counter()
    todo = [i for i, run_dir in enumerate(run_dirs) if not (run_dir / "policy.pt").exists()]
    if todo:
        train_batch([spec.config_for(*keys[i]) for i in todo], [run_dirs[i] for i in todo],
                    resume=True, threads=1)
    seconds = (time.perf_counter() - start) / len(keys)  # the batch's time, shared out
    rows = []
    for key, run_dir in zip(keys, run_dirs, strict=True):
        t0 = time.perf_counter()
        ev = evaluate(run_dir, episodes=spec.eval_episodes, threads=1)
        rows.append({"alpha": key[0], "lam": key[1], "seed": key[2], "run_dir": str(run_dir)}
                    | {k: ev[k] for k in result_keys(spec)}
                    | {"seconds": seconds + time.perf_counter() - t0})
    return rows


def result_keys(spec: SweepSpec) -> tuple[str, ...]:
    """``RESULT_KEYS``, and the episodes' entropic risk where the runs train on it."""
    return RESULT_KEYS + (("episode_erm",) if spec.config.get("risk") == "erm" else ())


def best_of_lam_sweeps(rows: list[dict], risk: str = "cvar") -> list[dict]:
    """At each (alpha, lam, seed) of a sweep's result rows, the run of the same alpha and
    seed (one lam sweep) whose evaluation has the best BROIL objective at that lam
    (``broil.evaluation.best_of_sweep`` of its ``episode_expected_return`` and its risk
    term, ``episode_cvar`` or with ``risk="erm"`` ``episode_erm``): a run that stopped at a
    worse local optimum than another lam's run is replaced by that one. Rows ``alpha``,
    ``lam``, ``seed``, ``chosen_lam``, ``run_dir`` (the chosen run's) and
    ``episode_objective`` (its objective at lam, from the same episodes that chose it, so
    optimistic by their noise: evaluate the chosen run afresh for a figure's number).
    ``ValueError`` for an unknown ``risk``."""
    from broil.evaluation import best_of_sweep
    from broil.risk import broil_mixture, check_risk

    term = {"cvar": "episode_cvar", "erm": "episode_erm"}[check_risk(risk)]
    groups: dict = {}
    for row in rows:
        groups.setdefault((row["alpha"], row["seed"]), []).append(row)
    out = []
    for (alpha, seed), group in sorted(groups.items()):
        group = sorted(group, key=lambda r: r["lam"])
        lams = [r["lam"] for r in group]
        picks = best_of_sweep([r["episode_expected_return"] for r in group],
                              [r[term] for r in group], lams)
        for lam, pick in zip(lams, picks, strict=True):
            chosen = group[pick]
            out.append({"alpha": alpha, "lam": lam, "seed": seed, "chosen_lam": chosen["lam"],
                        "run_dir": chosen["run_dir"],
                        "episode_objective": float(broil_mixture(
                            chosen["episode_expected_return"], chosen[term], lam))})
    return sorted(out, key=lambda r: (r["seed"], r["alpha"], r["lam"]))


def batches(todo: list, agents_per_process: int) -> list[list]:
    """``todo`` in consecutive groups of at most ``agents_per_process``, as even as can be
    (7 runs, 3 per process: 3, 2, 2; not 3, 3, 1)."""
    n = -(-len(todo) // agents_per_process)  # ceil
    size, extra = divmod(len(todo), n) if n else (0, 0)
    out, i = [], 0
    for b in range(n):
        step = size + (b < extra)
        out.append(todo[i:i + step])
        i += step
    return out


def run_one(spec: SweepSpec, root: str, alpha: float, lam: float, seed: int) -> dict:
    """``run_runs`` of the one run (alpha, lam, seed): its result row."""
    return run_runs(spec, root, [(alpha, lam, seed)])[0]


#: runs trained as one batch per process by default (``pg.train_batch``): HalfCheetah and
#: CartPole epochs gain 1.2-1.4x at K = 4-8 (benchmarks/batched_speed.py); 4 keeps a kill
#: from costing more than 4 runs' last ``checkpoint_every`` epochs
AGENTS_PER_PROCESS = 4


def sweep(spec: SweepSpec, root, backend: str = "local", workers: int | None = None,
          address: str | None = None, log=print,
          agents_per_process: int = AGENTS_PER_PROCESS) -> list[dict]:
    """Run every (alpha, lam, seed) not finished yet; returns all result rows. The runs
    left are split into batches of at most ``agents_per_process`` (as even as can be),
    each trained in one process as one batch of agents (``pg.train_batch``; 1:
    one ``pg.train`` per run); the results are the same runs either way. ``root`` is held
    exclusively (a second sweep on it raises ``broil.io.DirectoryBusy``, a
    ``ValueError``). ``ValueError`` also for an unknown ``backend`` or
    ``agents_per_process`` < 1."""
    if backend not in SWEEP_BACKENDS:
        raise ValueError(f"backend must be one of {SWEEP_BACKENDS}, got {backend!r}")
    agents_per_process = check_int(agents_per_process, "agents_per_process", minimum=1)
    with exclusive_directory(root):
        return _sweep(spec, Path(root), backend, workers, address, log, agents_per_process)


def _sweep(spec, root, backend, workers, address, log, agents_per_process):
    settings = spec.resolved()
    marker = root / "sweep.json"
    if marker.exists():
        try:
            saved = json.loads(marker.read_text())
            record = saved.pop("posterior_record", None)  # absent: written before it was kept
            saved = SweepSpec(**saved).resolved() | {"posterior_record": record}
        except (TypeError, ValueError, AttributeError):
            saved = None
        if saved != settings:
            raise ValueError(f"{root} holds a sweep with other settings (or another "
                             "definition of its posterior); use another root")
    else:
        write_json(marker, settings)

    results = {}
    todo = []
    for alpha, lam, seed in spec.runs():
        path = root / run_name(alpha, lam, seed) / "result.json"
        row = json.loads(path.read_text()) if path.exists() else {}
        if set(result_keys(spec)) <= set(row):
            results[(alpha, lam, seed)] = row
        else:  # not run, or a row from before the episode_* names: (re)evaluate it
            todo.append((alpha, lam, seed))
    total = len(spec.runs())
    log(f"sweep {root}: {total} runs, {total - len(todo)} done, {len(todo)} to run "
        f"({backend})")

    def finished(row):
        key = (row["alpha"], row["lam"], row["seed"])
        write_json(root / run_name(*key) / "result.json", row)
        results[key] = row

    if backend == "local":
        workers = max(1, min(workers or os.cpu_count() or 1, len(todo) or 1))
        # no more runs per process than keeps every worker busy
        per_process = min(agents_per_process, -(-len(todo) // workers)) if todo else 1
        _run_local(spec, root, batches(todo, per_process), workers, finished, log, total)
    else:
        _run_ray(spec, root, batches(todo, agents_per_process), address, finished, log,
                 total)
    rows = [results[key] for key in spec.runs()]
    write_json(root / "results.json", rows)
    write_json(root / "best.json", best_of_lam_sweeps(rows, spec.config.get("risk", "cvar")))
    return rows


def _progress(log, results_done, running, left, row):
    log(f"  done {results_done} / running {running} / left {left}: "
        f"{run_name(row['alpha'], row['lam'], row['seed'])} true return "
        f"{row['true_return']:.1f}, E {row['episode_expected_return']:.1f}, CVaR "
        f"{row['episode_cvar']:.1f} "
        f"({row['seconds']:.0f} s)")


def _run_local(spec, root, groups, workers, finished, log, total):
    if not groups:
        return
    left = sum(len(g) for g in groups)
    done = total - left
    pending = list(groups)
    with worker_pool(min(workers, len(groups))) as pool:
        running = {}
        while pending or running:
            while pending and len(running) < workers:
                keys = pending.pop(0)
                running[pool.submit(run_runs, spec, str(root), keys)] = keys
            complete, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in complete:
                running.pop(future)
                for row in future.result():
                    finished(row)
                    done += 1
                    _progress(log, done, sum(map(len, running.values())),
                              sum(map(len, pending)), row)


def _run_ray(spec, root, todo, address, finished, log, total):
    try:
        import ray
    except ImportError as exc:
        raise ValueError("backend='ray' needs Ray: pip install 'broil[ray]'") from exc
    started_here = not ray.is_initialized()
    if started_here:
        ray.init(address=address, include_dashboard=False, log_to_driver=False,
                 ignore_reinit_error=True)
    try:
        task = ray.remote(num_cpus=1)(run_runs)
        refs = [task.remote(spec, str(Path(root).resolve()), keys) for keys in todo]
        size = {ref: len(keys) for ref, keys in zip(refs, todo, strict=True)}
        cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))  # tasks running at once
        done = total - sum(size.values())
        while refs:
            [ref], refs = ray.wait(refs, num_returns=1)
            for row in ray.get(ref):
                finished(row)
                done += 1
                queued = sum(size[r] for r in refs)
                _progress(log, done, min(queued, cpus), max(0, queued - cpus), row)
    finally:
        if started_here:
            ray.shutdown()


def aggregate(rows: list[dict]) -> list[dict]:
    """Over the seeds of every (alpha, lam), for each of the true return, the episode
    expected return and CVaR: the mean ``KEY``, the sample standard deviation ``KEY_std``
    (n - 1; 0.0 for one seed) and ``KEY_ci95``, the half width of the 95% t-interval
    (None for one seed) (``broil.evaluation.seed_interval``)."""
    from broil.evaluation import seed_interval

    groups: dict = {}
    for r in rows:
        groups.setdefault((r["alpha"], r["lam"]), []).append(r)
    out = []
    for (alpha, lam), group in sorted(groups.items()):
        row = {"alpha": alpha, "lam": lam, "seeds": len(group)}
        for key in ("true_return", "episode_expected_return", "episode_cvar"):
            spread = seed_interval([g[key] for g in group])
            row[key], row[key + "_std"] = spread["mean"], spread["sd"] or 0.0
            row[key + "_ci95"] = spread["ci95"]
        out.append(row)
    return out
