"""Approximating chains (broil.chain), the continuous models (broil.envs.continuous) and
the exact references built from them (lp.reference, broil reference)."""

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from broil import RewardPosterior
from broil.app.cli import main
from broil.app.commands.reference import gap_summary
from broil.chain import (
    ChainPolicy,
    FiberGrid,
    Grid,
    build_chain,
    gauss_hermite,
    grid_arrays,
    grid_from_arrays,
    read_grids,
    save_grids,
)
from broil.envs.continuous import ContinuousModel, get_model
from broil.envs.pointbot import PointBotEnv
from broil.evaluation import monte_carlo_summary
from lp import BroilColumnGeneration
from lp.reference import Reference, policy_actor, solve_references


class Drift(ContinuousModel):
    """x' = c x + u + sigma z on [-3, 3]: features (x'^2, x') of the successor, the start
    at x0 exactly, never ending. With the one action u = 0 the value of reward -x'^2 has
    the closed form of ``drift_value``."""

    name, posterior, state_names, reward_dims = "drift", "", ("x",), (0,)
    discrete_actions = False

    def __init__(self, c=0.9, sigma=0.2, x0=1.3, bound=3.0):
        self.c, self.noise, self.x0 = c, np.array([sigma]), x0
        self.lower, self.upper = np.array([-bound]), np.array([bound])
        self.initial_points, self.initial_weights = np.array([[x0]]), np.ones(1)

    def step_mean(self, states, action):
        return self.c * states + np.broadcast_to(action, states.shape)

    def features(self, states):
        return np.column_stack([states[:, 0] ** 2, states[:, 0]])

    def ends(self, states):
        return np.zeros(states.shape[0])

    def sample_initial(self, n, rng):
        return np.full((n, 1), self.x0)


def drift_value(c, sigma, x0, gamma):
    """sum_t gamma^t E[x_{t+1}^2] for x' = c x + sigma z from x0."""
    c2 = c * c
    return c2 * x0 ** 2 / (1 - gamma * c2) + sigma ** 2 / (1 - c2) * (
        1 / (1 - gamma) - c2 / (1 - gamma * c2))


def test_gauss_hermite_matches_the_normal_moments():
    z, w = gauss_hermite(3)
    assert w.sum() == pytest.approx(1.0)
    for power, moment in ((1, 0.0), (2, 1.0), (3, 0.0), (4, 3.0)):
        assert np.sum(w * z ** power) == pytest.approx(moment, abs=1e-12)


def test_interpolation_rows_are_distributions_that_reproduce_the_mean():
    rng = np.random.default_rng(0)
    grid = Grid((np.linspace(-2, 2, 9), np.array([-1.0, -0.2, 0.5, 1.0]), np.linspace(0, 3, 7)))
    points = rng.uniform([-1.4, -0.7, 1.3], [1.4, 0.7, 1.7], (500, 3))  # 6 sd inside the box
    noise = np.array([0.1, 0.05, 0.2])
    weights = grid.interpolation(points, noise)
    assert weights.data.min() > 0
    np.testing.assert_allclose(np.asarray(weights.sum(axis=1)).ravel(), 1.0, atol=1e-12)
    # multilinear interpolation reproduces linear functions, so the mean successor (up to
    # the noise's tails beyond 4.5 standard deviations, which are left out)
    np.testing.assert_allclose(weights @ grid.nodes(), points, atol=1e-6)
    # and the noise's variance, plus the interpolation's own spread, at most h^2 / 4 per
    # coordinate
    second = weights @ grid.nodes() ** 2 - points ** 2
    spacing = np.array([0.5, 0.8, 0.5])
    assert np.all(second >= noise ** 2 - 1e-6)
    assert np.all(second <= noise ** 2 + spacing ** 2 / 4 + 1e-6)
    # each coordinate's weights are the hat function's Gaussian expectation: check one
    # by brute-force quadrature
    v, sd = 0.13, 0.05
    (w,) = grid.interpolation(np.array([[0.0, v, 1.0]]), [0.0, sd, 0.0]).toarray()
    z = np.linspace(-8, 8, 200_001)
    density = np.exp(-z * z / 2) / np.sqrt(2 * np.pi) * (z[1] - z[0])
    hat = np.interp(np.clip(v + sd * z, -1, 1), [-0.2, 0.5, 1.0], [0, 1, 0])
    on_node = w.reshape(grid.shape)[4, 2, 2]
    assert on_node == pytest.approx(np.sum(hat * density), abs=1e-6)


def test_points_outside_the_box_are_projected_and_nodes_sampled_by_their_weights():
    grid = Grid.regular([0.0, 0.0], [1.0, 2.0], [3, 5])
    w = grid.interpolation(np.array([[5.0, -1.0]])).toarray()[0]
    assert w[np.ravel_multi_index((2, 0), grid.shape)] == pytest.approx(1.0)
    point = np.array([[0.25, 1.2]])
    expected = grid.interpolation(point).toarray()[0]
    drawn = grid.sample_nodes(np.repeat(point, 40_000, axis=0), np.random.default_rng(1))
    frequency = np.bincount(drawn, minlength=grid.n_nodes) / drawn.size
    np.testing.assert_allclose(frequency, expected, atol=0.01)


def test_chain_value_converges_to_the_closed_form_at_second_order():
    model, gamma = Drift(), 0.9
    exact = drift_value(model.c, model.noise[0], model.x0, gamma)
    errors = []
    for nodes in (25, 49, 97, 193):  # x0 = 1.3 lies on none of them
        chain = build_chain(model, Grid.regular(model.lower, model.upper, [nodes]),
                            np.zeros((1, 1)), gamma)
        values = chain.mdp.evaluate(np.zeros(chain.mdp.n_states, dtype=int),
                                    chain.mdp.reward([1.0, 0.0]))
        errors.append(abs(chain.mdp.initial @ values - exact))
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    # interpolation adds at most h^2 / 4 of variance a step: the error is O(h^2); the box
    # at +-3 clips a little of the noise's tail, which the exact value does not
    assert errors[-1] < 1e-3 * exact
    assert np.all(orders > 1.7) and np.all(orders < 2.3), (errors, orders)


def test_moment_matched_weights_by_hand():
    """Nodes 5 apart. On a node, a noise of 0.255 puts 0.255^2 / (2 * 25) on each
    neighbour; at 21 (a fifth of the cell) a noise of 3 needs eps = (9 - 0.2 * 0.8 * 25) /
    50 = 0.1 beyond the hat weights (0.8, 0.2): weights 0.08, 0.66, 0.24, 0.02 on nodes 15,
    20, 25, 30 (mean 21, variance 450 - 441 = 9); at the cell's middle a noise of 1 is
    narrower than the hat weights' spread (6.25): the hat weights alone."""
    grid = Grid((np.linspace(0.0, 50.0, 11),))

    def weights(v, noise):
        return grid.interpolation(np.array([[v]]), np.array([noise]), moments=True).toarray()[0]

    q = 0.255 ** 2 / 50
    np.testing.assert_allclose(weights(20.0, 0.255)[3:6], [q, 1 - 2 * q, q], atol=1e-12)
    np.testing.assert_allclose(weights(21.0, 3.0)[3:7], [0.08, 0.66, 0.24, 0.02], atol=1e-12)
    np.testing.assert_allclose(weights(22.5, 1.0)[4:6], [0.5, 0.5], atol=1e-12)
    # a noise wider than the spacing: the exact expectation, as without moments
    np.testing.assert_allclose(weights(21.0, 6.0), grid.interpolation(
        np.array([[21.0]]), np.array([6.0])).toarray()[0], atol=1e-12)


def test_matched_moments_keep_a_random_walks_variance_where_exact_weights_spread_it():
    """x' = x + 0.2 z on nodes 1 apart: after 20 steps from a node the system's variance
    is 20 * 0.04 = 0.8. The chain with matched moments has exactly that; the expected hat
    weights of a noise much narrower than the spacing spread it by about 0.8 h sigma a
    step, so their chain's variance is about 4 times too large (what PointBot's resting
    positions accumulate, docs/references.md)."""
    model = Drift(c=1.0, sigma=0.2, x0=0.0, bound=20.0)
    x = np.linspace(-20.0, 20.0, 41)
    variances = {}
    for moments in (False, True):
        chain = build_chain(model, Grid((x,)), np.zeros((1, 1)), 0.99, noise_moments=moments)
        step = chain.mdp.transition_matrix[:41, :41].toarray()
        p = np.zeros(41)
        p[20] = 1.0
        for _ in range(20):
            p = p @ step
        assert p @ x == pytest.approx(0.0, abs=1e-12)
        variances[moments] = p @ x ** 2
    assert variances[True] == pytest.approx(0.8, abs=1e-9)
    assert variances[False] > 3 * 0.8


def test_chain_rows_are_distributions_and_the_episode_end_goes_to_the_absorbing_state():
    chain = get_model("PointBot-v0").chain(1)
    T = chain.mdp.transition_matrix
    np.testing.assert_allclose(np.asarray(T.sum(axis=1)).ravel(), 1.0, atol=1e-12)
    assert T.data.min() >= 0
    # a node next to the goal, at rest: every action ends the episode there
    node = np.argmin(np.linalg.norm(chain.grid.nodes() - np.array([0, 0, 0, 0]), axis=1))
    A = chain.mdp.n_actions
    rows = T[node * A:(node + 1) * A].toarray()
    np.testing.assert_allclose(rows[:, chain.absorbing], 1.0)
    absorbing = T[chain.absorbing * A:].toarray()
    np.testing.assert_allclose(absorbing[:, chain.absorbing], 1.0)
    assert np.all(chain.mdp.features[chain.absorbing] == 0)


def test_cartpole_model_steps_as_the_gymnasium_environment():
    model, env = get_model("CartPole-v1"), gym.make("CartPole-v1").unwrapped
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(200):
        state = rng.uniform(-1, 1, 4) * np.array([2.4, 2, 0.2, 2])
        action = int(rng.integers(2))
        env.state, env.steps_beyond_terminated = state.copy(), None
        obs, _, terminated, _, _ = env.step(action)
        ours = model.step_mean(state[None], np.array([action]))[0]
        np.testing.assert_allclose(ours, env.state, rtol=1e-12, atol=1e-12)
        assert bool(model.ends(ours[None])[0]) == terminated
        left = float(obs[0] < 0)
        np.testing.assert_array_equal(model.features(ours[None])[0], [left, 1 - left])


def test_pointbot_model_steps_as_the_gymnasium_environment():
    model, env = get_model("PointBotTwoObstacles-v0"), PointBotEnv(second_obstacle=True)
    env.reset(seed=3)
    rng = np.random.default_rng(3)
    for _ in range(100):
        state = rng.uniform([-120, -5, -20, -5], [20, 5, 70, 5])
        force = rng.uniform(-1.5, 1.5, 2)
        env.state = state.copy()
        env.np_random = np.random.default_rng(7)
        _, _, terminated, _, info = env.step(force)
        ours = model.step(state[None], force[None], np.random.default_rng(7))[0]
        np.testing.assert_allclose(ours, env.state, rtol=1e-12)
        np.testing.assert_allclose(model.features(ours[None])[0], info["phi"])
        assert bool(model.ends(ours[None])[0]) == terminated


def test_a_reference_policy_reproduces_its_objective_on_the_continuous_system():
    """On a fine 1-D chain the discretisation error is far below the Monte Carlo error,
    so the chain's BROIL optimum, rolled out on the continuous system, must match it; and
    its gap to itself is zero within the interval."""
    model, gamma, alpha, lam = Drift(sigma=0.3, x0=1.0), 0.9, 0.9, 0.3
    # reward -x'^2 - b x' with b = 0 or 3 (p 0.8 / 0.2): the tail wants x' pushed positive
    posterior = RewardPosterior([[-1.0, 0.0], [-1.0, -3.0]], [0.8, 0.2])
    actions = np.linspace(-0.5, 0.5, 5)[:, None]
    chain = build_chain(model, Grid.regular([-3.0], [3.0], [301]), actions, gamma)
    solver = BroilColumnGeneration(chain.mdp, posterior, alpha, tol=1e-8)
    solution = solver.solve(lam)
    tables, mixture = solver.mixture()
    policy = ChainPolicy(chain.grid, actions, tables[:, :chain.grid.n_nodes], mixture)
    act, start = policy_actor(policy)
    sums = model.simulate(act, episodes=4000, gamma=gamma, seed=5, start=start)
    gap = gap_summary(sums, posterior, alpha, lam, solution.objective)
    assert abs(gap["gap"]) <= gap["objective_half_width"], gap
    assert gap["objective_half_width"] < 0.02 * abs(solution.objective)
    # a worse policy (always push left) is seen to be worse
    worse = model.simulate(lambda s, alive, rng: np.full((s.shape[0], 1), -0.5),
                           episodes=4000, gamma=gamma, seed=5)
    bad = gap_summary(worse, posterior, alpha, lam, solution.objective)
    assert bad["gap"] > 3 * bad["objective_half_width"]


def test_monte_carlo_summary_interval_covers_a_known_mean():
    posterior = RewardPosterior([[1.0], [-1.0]], [0.5, 0.5])
    covered = 0
    for seed in range(200):
        sums = np.random.default_rng(seed).normal(2.0, 1.0, (400, 1))
        mc = monte_carlo_summary(sums, posterior, alpha=0.5, lam=1.0)
        covered += abs(mc["objective"] - 0.0) <= mc["objective_half_width"] + 1e-12
        cvar = monte_carlo_summary(sums, posterior, alpha=0.5, lam=0.0)
        assert cvar["objective"] == pytest.approx(-sums.mean())
    # lam = 1: the objective is exactly 0 for every sample, interval width 0
    assert covered == 200
    with pytest.raises(ValueError, match="feature_sums"):
        monte_carlo_summary(np.zeros((1, 1)), posterior, 0.5, 0.5)


def test_seed_interval_by_hand():
    from broil.evaluation import seed_interval

    # mean 2, sample sd 1 (the population formula gives 0.816), t_{0.975, 2} = 4.3027
    out = seed_interval([1.0, 2.0, 3.0])
    assert out["mean"] == 2.0 and out["sd"] == pytest.approx(1.0)
    assert out["ci95"] == pytest.approx(4.302652729911275 / np.sqrt(3))
    assert seed_interval([5.0]) == {"mean": 5.0, "sd": None, "ci95": None}
    with pytest.raises(ValueError, match="values"):
        seed_interval([1.0, float("nan")])


def test_best_of_sweep_by_hand_and_against_exact_evaluation():
    """The policy a sweep keeps at each lam: by hand on three (E, CVaR) pairs, and on a
    random MDP against ``evaluate_policy``'s own objective at every lam."""
    from helpers import random_instance, random_policy

    from broil.evaluation import best_of_sweep, evaluate_policy

    # objectives at lam 0 / 0.25 / 0.5 / 1: A -10 / -5 / 0 / 10, B 2 / 3 / 4 / 6,
    # C 4 / 3 / 2 / 0 (B and C tie at 0.25: the lower index)
    chosen = best_of_sweep([10.0, 6.0, 0.0], [-10.0, 2.0, 4.0], [0.0, 0.25, 0.5, 1.0])
    assert chosen.tolist() == [2, 1, 1, 0]
    mdp, posterior = random_instance(S=6, A=3, k=3, m=8, seed=3)
    lams = np.linspace(0.0, 1.0, 11)
    policies = [evaluate_policy(mdp, posterior, random_policy(mdp, seed=s), 0.8, 0.5)
                for s in range(6)]
    picks = best_of_sweep([p.expected_return for p in policies],
                          [p.cvar for p in policies], lams)
    for lam, pick in zip(lams, picks, strict=True):
        exact = [evaluate_policy(mdp, posterior, p.policy, 0.8, lam).objective
                 for p in policies]
        assert exact[pick] == pytest.approx(max(exact), abs=1e-12)
    for bad in (dict(expected_returns=[], risks=[], lams=[0.5]),
                dict(expected_returns=[1.0, 2.0], risks=[1.0], lams=[0.5]),
                dict(expected_returns=[float("nan")], risks=[1.0], lams=[0.5])):
        with pytest.raises(ValueError, match="expected_returns"):
            best_of_sweep(**bad)
    with pytest.raises(ValueError, match="lam"):
        best_of_sweep([1.0], [1.0], [1.5])


def test_references_save_load_and_refuse_damaged_files(tmp_path):
    (reference,) = solve_references("PointBot-v0", 0.95, [0.5], resolution=1)
    assert reference.states == 31 * 5 * 22 * 5 + 1 and reference.actions == 9
    reference.save(tmp_path / "ref")
    again = Reference.load(tmp_path / "ref")
    assert again.record() == json.loads((tmp_path / "ref" / "reference.json").read_text())
    np.testing.assert_array_equal(again.policy.tables, reference.policy.tables)
    np.testing.assert_array_equal(again.policy.coordinates, reference.policy.coordinates)
    # a policy saved before grids had coordinates reads as one on the state's own
    with np.load(tmp_path / "ref" / "policy.npz") as saved:
        older = {k: saved[k] for k in saved.files if k != "coordinates"}
    np.savez(tmp_path / "ref" / "policy.npz", **older)
    assert Reference.load(tmp_path / "ref").policy.coordinates is None
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "reference.json").write_text('{"env": "PointBot-v0"}')
    with pytest.raises(ValueError, match="not a reference record"):
        Reference.load(tmp_path / "bad")
    (tmp_path / "ref" / "policy.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="policy.npz"):
        Reference.load(tmp_path / "ref")
    with pytest.raises(ValueError, match="env must be one of"):
        solve_references("Pendulum-v1", 0.95, [0.5], resolution=1)
    with pytest.raises(ValueError, match="resolution"):
        solve_references("CartPole-v1", 0.95, [0.5], resolution=0)


def test_the_reference_policys_own_gap_is_zero_within_its_interval():
    """The gap of the figures' table, (reference - policy) / (reference - uniform), for the
    policy known to be optimal on its chain (the reference's own, on other episodes) is
    zero within the interval of both Monte Carlo estimates; the uniform baseline's is 1 and
    far outside it."""
    from broil.app.agreement import relative_gap
    from broil.app.commands.reference import policy_gap, uniform_gap

    (reference,) = solve_references("PointBot-v0", 0.95, [0.5], resolution=1)
    check = reference.check(episodes=1000, seed=0)
    act, start = policy_actor(reference.policy)
    own = policy_gap(act, reference, episodes=1000, seed=1, start=start)
    base = uniform_gap(reference, episodes=1000, seed=2)
    best = check["mc_objective"]
    half = np.hypot(check["mc_half_width"], own["objective_half_width"])
    assert abs(best - own["objective"]) <= half
    assert abs(relative_gap(best, base["objective"], own["objective"])) <= half / (
        best - base["objective"])
    assert best - base["objective"] > 20 * half  # the baseline is far below
    assert own["reference_objective"] == reference.objective


def test_routes_read_where_a_path_crosses_the_obstacles_centre_line():
    from broil.envs import pointbot_geometry as geo

    routes = geo.Routes(keep=1)
    # three episodes at x = -60, then at -45: above (y 50), through (25), below (0)
    before = np.array([[-60.0, 0, 50, 0], [-60.0, 0, 25, 0], [-60.0, 0, 0, 0]])
    routes(before, np.arange(3))
    routes(before + [15.0, 0, 0, 0], np.arange(3))
    routes(before[:1] + [40.0, 0, -60, 0], np.arange(1))  # a later crossing is not read
    assert routes.fractions(4) == {"above": 0.25, "through": 0.25, "below": 0.25,
                                   "never": 0.25}
    assert geo.main_route({"above": 0.2, "below": 0.7, "never": 0.1}) == "below"
    np.testing.assert_allclose(routes.paths()[0], [geo.START, (-60, 50), (-45, 50), (-20, -10)])
    two = geo.Routes((geo.OBSTACLE, geo.SECOND_OBSTACLE))
    two(np.array([[-45.0, 0, 0, 0], [-45.0, 0, -10, 0], [-45.0, 0, -30, 0]]), np.arange(3))
    assert two.fractions(3)["below"] == pytest.approx(1 / 3)
    assert two.fractions(3)["through_second"] == pytest.approx(1 / 3)
    assert two.fractions(3)["under_second"] == pytest.approx(1 / 3)


@pytest.mark.slow
def test_reference_command_and_evaluate_gap(tmp_path, capsys):
    out = tmp_path / "ref"
    assert main(["reference", "--env", "CartPole-v1", "--lam", "1", "--resolution", "1",
                 "--episodes", "100", "--out", str(out)]) == 0
    record = json.loads((out / "reference.json").read_text())
    for key in ("env", "alpha", "lam", "gamma", "resolution", "states", "objective",
                "expected_return", "cvar", "solve_seconds", "mc_objective"):
        assert key in record
    assert (out / "policy.npz").exists() and (out / "reference.png").exists()
    from pg import Config, train

    run = tmp_path / "run"
    train(Config(env="CartPole-v1", posterior="cartpole", epochs=1, steps_per_epoch=200,
                 lam=1.0), run_dir=run, progress=False)
    torch.manual_seed(0)
    assert main(["evaluate", str(run), "--reference", str(out), "--episodes", "50"]) == 0
    gap = json.loads((run / "reference_gap.json").read_text())
    assert gap["reference_objective"] == pytest.approx(record["objective"])
    assert gap["gap"] == pytest.approx(gap["reference_objective"] - gap["objective"])
    assert gap["gap_to_reference_policy"] == pytest.approx(
        record["mc_objective"] - gap["objective"])
    assert "gap" in capsys.readouterr().out


@pytest.mark.slow
def test_reference_gaps_script_scores_runs_and_resumes(tmp_path, monkeypatch, capsys):
    """paper_figures/reference_gaps.py end to end at tiny budgets: references solved and
    checked, runs trained by the figures' own code and scored, the table drawn from the
    saved scores; a rerun finds everything done and changes nothing."""
    import importlib

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "paper_figures"))
    gaps = importlib.import_module("reference_gaps")
    pointbot_runs = importlib.import_module("pointbot_runs")
    monkeypatch.setattr(pointbot_runs, "ROOT", tmp_path / "runs")
    monkeypatch.setattr(pointbot_runs, "settings",
                        lambda quick, algo: dict(epochs=1, steps_per_epoch=400))
    monkeypatch.setattr(gaps, "OUT", tmp_path / "out")
    monkeypatch.setattr(gaps, "REFERENCES", tmp_path / "ref")
    # alpha 0.99 is past the posterior's worst-case alpha (0.95): 0.95's objective
    monkeypatch.setattr(gaps, "FIGURES", {9: ("PointBot-v0", "ppo", [(0.95, 0.0),
                                                                     (0.99, 0.0),
                                                                     (0.95, 1.0)])})
    argv = ["--figure", "9", "--seeds", "0", "--resolution", "1", "--episodes", "100"]
    assert gaps.main(argv) == 0
    saved = json.loads((tmp_path / "out" / "gaps-fig09.json").read_text())
    assert len(saved["references"]) == 3 and len(saved["runs"]) == 3
    assert [p.name for p in (tmp_path / "ref").iterdir()] == ["PointBot-v0-a0.95-r1"]
    shared = {r["alpha"]: r for r in saved["references"] if r["lam"] == 0.0}
    assert shared[0.99] == shared[0.95] | {"alpha": 0.99}
    for run in saved["runs"]:
        ref = next(r for r in saved["references"] if r["lam"] == run["lam"])
        assert run["relative_gap"] == pytest.approx(
            (ref["objective"] - run["objective"])
            / (ref["objective"] - ref["uniform_objective"]))
        assert run["route"] in run["routes"] and len(run["paths"]) == gaps.PATHS_KEPT
        assert run["half_width"] <= gaps.PRECISION * (ref["objective"]
                                                      - ref["uniform_objective"])
    # the best of the seed's sweep: at each lam the run with the best lam * E + (1 - lam)
    # * CVaR on the selection episodes, scored at that lam
    assert len(saved["sweep"]) == 3
    for row in saved["sweep"]:
        group = [r for r in saved["runs"] if r["alpha"] == row["alpha"]]
        values = {r["lam"]: row["lam"] * r["select_expected_return"]
                  + (1 - row["lam"]) * r["select_cvar"] for r in group}
        assert values[row["chosen_lam"]] == max(values.values())
        if row["chosen_lam"] == row["lam"]:
            own = next(r for r in group if r["lam"] == row["lam"])
            assert row["objective"] == own["objective"]
    assert gaps.main(argv) == 0
    assert json.loads((tmp_path / "out" / "gaps-fig09.json").read_text()) == saved
    capsys.readouterr()
    assert gaps.main(["--figure", "9", "--report"]) == 0
    table = capsys.readouterr().out
    assert "| 0.95 | 1 |" in table and "Route change" in table
    assert "The best of each seed's lam sweep" in table
    assert (tmp_path / "out" / "gaps-fig09.png").exists()


def test_precise_episodes_by_hand(monkeypatch):
    """Half widths shrink as one over the root of the episodes: twice too wide asks four
    times the episodes (and the margin); precise enough asks none more."""
    import importlib

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "paper_figures"))
    gaps = importlib.import_module("reference_gaps")
    scale = 100.0  # PRECISION * scale = 0.5
    assert gaps.precise_episodes(0.5, scale, 4000) == 4000
    assert gaps.precise_episodes(1.0, scale, 4000) == round(4000 * 4 * gaps.PRECISION_MARGIN)
    assert gaps.precise_episodes(1e6, scale, 4000) == gaps.MAX_EPISODES


def test_the_lp_against_pg_page_holds_the_committed_table():
    """docs/lp-vs-pg.md opens with what ``seed_summary`` makes of the committed rows."""
    from broil.app.agreement import read_tables, seed_summary

    root = Path(__file__).resolve().parents[1]
    page = (root / "docs" / "lp-vs-pg.md").read_text()
    table = seed_summary(read_tables(root / "docs" / "agreement" / "tabular.json"))
    assert f"<!-- BEGIN tabular -->\n{table}\n<!-- END tabular -->" in page


def test_the_pg_against_references_page_holds_the_committed_tables(monkeypatch):
    """docs/pg-vs-references.md shows what --report makes of the committed scores and what
    --compare makes of the committed general rows, to the character."""
    import importlib

    from broil.app.agreement import before_and_after, configurations_side_by_side

    root = Path(__file__).resolve().parents[1]
    monkeypatch.chdir(root)
    monkeypatch.syspath_prepend(str(root / "paper_figures"))
    gaps = importlib.import_module("reference_gaps")
    page = (root / "docs" / "pg-vs-references.md").read_text()
    for figure in (1, 2, 9, 10, 11):
        assert gaps.report(figure) in page
    assert configurations_side_by_side(root / "docs" / "agreement" / "general.json",
                                       root / "docs" / "agreement" / "tabular.json") in page
    for options in ("general-sw-mus.json", "general-anneal-sw-mus.json"):
        assert before_and_after(root / "docs" / "agreement" / "general.json",
                                root / "docs" / "agreement" / options) in page


def test_the_claims_helpers_by_hand(monkeypatch):
    """The share of time left read back from (E, CVaR) of known discounted times, and the
    wandering test on paths drawn by hand."""
    import importlib

    from broil.envs.posteriors import CARTPOLE
    from broil.risk import cvar

    root = Path(__file__).resolve().parents[1]
    monkeypatch.syspath_prepend(str(root / "paper_figures"))
    gaps = importlib.import_module("reference_gaps")
    post = CARTPOLE.posterior
    for left, right in ((30.0, 10.0), (5.0, 60.0), (40.0, 0.0)):
        returns = post.weights @ np.array([left, right])  # (1, 2) . (L, R) per hypothesis
        for alpha in (0.5, 0.9, 0.95, 0.99):
            share = gaps.cartpole_time_left(float(returns @ post.probs),
                                            cvar(returns, post.probs, alpha), alpha)
            assert share == pytest.approx(left / (left + right), abs=1e-9)
    straight = np.array([[-100.0, 50.0], [-50.0, 25.0], [0.0, 0.0]])
    overshoot = np.array([[-100.0, 50.0], [0.0, 0.0], [30.0, 0.0]])  # right of x_max 20
    backwards = np.array([[-100.0, 50.0], [-110.0, 60.0], [0.0, 0.0]])  # farther from goal
    assert [gaps._leaves(p) for p in (straight, overshoot, backwards)] == [False, True, True]
    assert gaps._ordered([3.0, 2.0, 2.005, 1.0], tie=0.01)
    assert not gaps._ordered([3.0, 2.0, 2.5], tie=0.01)


def test_a_chain_in_resting_position_coordinates_keeps_the_successors_mean_and_noise():
    """PointBot's grid is over (x + 5 vx, vx, y + 5 vy, vy): the chain's expected successor,
    mapped back to the state's coordinates, is the dynamics' mean, and its variance is at
    least the noise's (0.05^2 per state coordinate, seen through the coordinates) and at
    most that plus h^2 / 4 of interpolation spread per grid coordinate."""
    model = get_model("PointBot-v0")
    chain = model.chain(1)
    M = chain.coordinates
    np.testing.assert_allclose(M @ np.array([1.0, 2.0, 3.0, 4.0]), [11.0, 2.0, 23.0, 4.0])
    grid, A, T = chain.grid, chain.mdp.n_actions, chain.mdp.transition_matrix
    nodes = grid.nodes() @ np.linalg.inv(M).T  # every node as a state
    rng = np.random.default_rng(0)
    # nodes far from the goal whose successors stay inside the box under every action
    inner = [s for s in rng.permutation(grid.n_nodes)
             if np.hypot(nodes[s, 0], nodes[s, 2]) > 15
             and np.all(np.abs(nodes[s, [1, 3]]) <= 2.5)
             and np.all((grid.nodes([s])[0, [0, 2]] > grid.lower[[0, 2]] + 10)
                        & (grid.nodes([s])[0, [0, 2]] < grid.upper[[0, 2]] - 10))][:40]
    assert len(inner) == 40
    spacing = np.array([5.0, 2.5, 5.0, 2.5])
    covariance = M @ np.diag(model.noise ** 2) @ M.T
    for s in inner:
        for a in range(A):
            row = T[s * A + a].toarray()[0, :grid.n_nodes]
            assert row.sum() == pytest.approx(1.0, abs=1e-12)
            successor = model.step_mean(nodes[s][None], chain.actions[a])[0]
            mean = row @ grid.nodes()
            np.testing.assert_allclose(mean, M @ successor, atol=1e-6)
            variance = row @ grid.nodes() ** 2 - mean ** 2
            assert np.all(variance >= np.diag(covariance) - 1e-6)
            assert np.all(variance <= np.diag(covariance) + spacing ** 2 / 4 + 1e-6)
    # the policy reads a continuous state through the same coordinates
    (reference,) = solve_references("PointBot-v0", 0.95, [1.0], resolution=1)
    assert reference.policy.coordinates is not None
    state = nodes[inner[0]]
    node_action = reference.policy.tables[0, inner[0]]
    acted = reference.policy.act(state[None], np.zeros(1, dtype=int), rng)
    np.testing.assert_allclose(acted[0], chain.actions[node_action])


def test_richardson_extrapolation_recovers_a_known_limit_and_order(monkeypatch):
    """Values L + C f^-p on finenesses f = 1, 2, 4 (each level halving the spacing) give
    back L and p; a sequence that does not converge monotonically falls back to p = 1."""
    import importlib

    root = Path(__file__).resolve().parents[1]
    monkeypatch.syspath_prepend(str(root / "paper_figures"))
    convergence = importlib.import_module("reference_convergence")
    fineness = [convergence.FINENESS["pointbot"](r) for r in (1, 2, 3)]
    assert fineness == [1.0, 2.0, 4.0]
    for order in (0.8, 1.0, 2.0, 2.7):
        values = [-1400.0 - 90.0 * f ** -order for f in fineness]
        limit, error, p = convergence.extrapolate(fineness, values)
        assert p == pytest.approx(order, abs=1e-6)
        assert limit == pytest.approx(-1400.0, abs=1e-6)
        assert error == pytest.approx(1.25 * abs(limit - values[-1]))
    limit, _, p = convergence.extrapolate([1, 2, 3], [-10.0, -8.0, -9.0])
    # p = 1 with r 2 -> 3: the step (f3 - f2) / (3 / 2 - 1) = -2 beyond f3
    assert p == 1.0 and limit == pytest.approx(-11.0)


def test_grid_coordinates_must_be_an_invertible_square_matrix():
    model = Drift()
    grid = Grid.regular(model.lower, model.upper, [9])
    for bad in (np.zeros((1, 1)), np.eye(2), np.array([[np.nan]])):
        model.coordinates = bad
        with pytest.raises(ValueError, match="coordinates"):
            build_chain(model, grid, np.zeros((1, 1)), 0.9)


class Drift2(Drift):
    """Two independent ``Drift`` coordinates (x1, x2) with the grid over (x1 + x2 / 2, x2):
    the second coordinate's noise is mixed into the first grid coordinate."""

    state_names, reward_dims = ("x1", "x2"), (0, 1)
    coordinates = np.array([[1.0, 0.5], [0.0, 1.0]])

    def __init__(self, c=0.9, sigma=0.2, x0=1.3):
        super().__init__(c, sigma, x0)
        self.noise = np.array([sigma, sigma])
        self.lower, self.upper = np.array([-4.5, -3.0]), np.array([4.5, 3.0])
        self.initial_points = np.array([[x0, -0.4]])  # in the state's coordinates

    def features(self, states):
        return np.column_stack([states[:, 0] ** 2, states[:, 1]])

    def sample_initial(self, n, rng):
        return np.tile([self.x0, -0.4], (n, 1))


def test_a_chain_in_mixed_coordinates_converges_to_the_closed_form():
    """The grid over (x1 + x2 / 2, x2): the value of -x1'^2 converges to its closed form (the
    mixed noise by quadrature, the rest in closed form), at about second order."""
    model, gamma = Drift2(), 0.9
    exact = drift_value(model.c, model.noise[0], model.x0, gamma)
    errors = []
    for nodes in (19, 37, 73):
        grid = Grid.regular(model.lower, model.upper, [2 * nodes - 1, nodes])
        chain = build_chain(model, grid, np.zeros((1, 2)), gamma)
        values = chain.mdp.evaluate(np.zeros(chain.mdp.n_states, dtype=int),
                                    chain.mdp.reward([1.0, 0.0]))
        errors.append(abs(chain.mdp.initial @ values - exact))
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert errors[-1] < 5e-3 * exact, errors
    assert np.all(orders > 1.5), (errors, orders)


def test_a_fiber_grid_of_one_fiber_is_the_tensor_grid_renumbered():
    rng = np.random.default_rng(0)
    grid = Grid((np.linspace(-2, 2, 5), np.array([-1.0, -0.2, 0.5, 1.0]),
                 np.linspace(0, 3, 4), np.linspace(-1, 1, 3)))
    fibers = FiberGrid.from_grid(grid, (0, 2))
    assert fibers.n_nodes == grid.n_nodes and fibers.fiber_dims == (1, 3)
    # the tensor grid's index of every fiber-grid node, found by its coordinates
    order = np.array([np.flatnonzero(np.all(grid.nodes() == node, axis=1))[0]
                      for node in fibers.nodes()])
    points = rng.uniform(grid.lower, grid.upper, (200, 4))
    noise = np.array([0.1, 0.05, 0.2, 0.1])
    np.testing.assert_allclose(fibers.interpolation(points, noise).toarray(),
                               grid.interpolation(points, noise).toarray()[:, order],
                               atol=1e-14)


def test_refined_fibers_keep_the_mean_and_refine_only_where_the_occupancy_is(tmp_path):
    rng = np.random.default_rng(1)
    grid = FiberGrid.from_grid(Grid.regular([0, 0, 0], [4, 1, 2], [5, 5, 9]), (0,))
    occupancy = np.zeros(grid.n_nodes)
    occupancy[grid.offsets[2] + 12] = 1.0  # base node 2 (x0 = 2), fiber node (1, 3)
    refined = grid.refine(occupancy, threshold=0.5, margin=1)
    # base nodes 1-3 (node 2 and its neighbours) have the finer fiber: the intervals
    # within one spacing of the visited coordinates (x1 = 0.25, x2 = 0.75) halved
    fine = refined.fibers[refined.fiber_of[2]]
    np.testing.assert_allclose(fine.axes[0], [0, 0.125, 0.25, 0.375, 0.5, 0.75, 1.0])
    np.testing.assert_allclose(fine.axes[1], [0, 0.25, 0.5, 0.625, 0.75, 0.875, 1.0, 1.25,
                                              1.5, 1.75, 2.0])
    assert list(refined.fiber_of) == [0, 1, 1, 1, 0]
    assert refined.n_nodes == 2 * 45 + 3 * 7 * 11
    points = rng.uniform([0.5, 0.2, 0.3], [3.5, 0.8, 1.7], (400, 3))
    noise = np.array([0.05, 0.02, 0.05])
    weights = refined.interpolation(points, noise)
    assert weights.data.min() >= 0
    np.testing.assert_allclose(np.asarray(weights.sum(axis=1)).ravel(), 1.0, atol=1e-12)
    np.testing.assert_allclose(weights @ refined.nodes(), points, atol=1e-6)
    # nodes drawn with the weights; the grid saved and read back is the same grid
    point = np.array([[1.7, 0.4, 0.8]])
    drawn = refined.sample_nodes(np.repeat(point, 40_000, axis=0), np.random.default_rng(2))
    np.testing.assert_allclose(np.bincount(drawn, minlength=refined.n_nodes) / drawn.size,
                               refined.interpolation(point).toarray()[0], atol=0.01)
    again = grid_from_arrays(grid_arrays(refined), 3)
    np.testing.assert_array_equal(again.interpolation(points).toarray(),
                                  refined.interpolation(points).toarray())
    with pytest.raises(ValueError, match="fiber_axes"):
        grid_from_arrays({k: v for k, v in grid_arrays(refined).items()
                          if k != "fiber_axes"}, 3)
    with pytest.raises(ValueError, match="occupancy"):
        refined.refine(np.ones(3), threshold=0.5)


class DriftPair(Drift2):
    """``Drift2`` on its own coordinates, the reward reading the second one: -x2'^2."""

    coordinates = None

    def features(self, states):
        return np.column_stack([states[:, 1] ** 2, states[:, 0]])


def test_refining_where_the_chain_goes_matches_refining_everywhere():
    """Fibers over x2, refined twice where the chain's occupancy is, reach the value of the
    uniformly refined grid (both against the closed form) with fewer nodes."""
    model, gamma = DriftPair(x0=-0.4), 0.9
    model.initial_points = np.array([[1.3, -0.4]])
    exact = drift_value(model.c, model.noise[1], -0.4, gamma)

    def error(grid):
        chain = build_chain(model, grid, np.zeros((1, 2)), gamma)
        values = chain.mdp.evaluate(np.zeros(chain.mdp.n_states, dtype=int),
                                    chain.mdp.reward([1.0, 0.0]))
        return abs(chain.mdp.initial @ values - exact), chain

    coarse = FiberGrid.from_grid(Grid.regular(model.lower, model.upper, [19, 13]), (0,))
    errors, grid = [], coarse
    for _ in range(2):
        e, chain = error(grid)
        errors.append(e)
        occupancy = chain.mdp.state_occupancy(np.eye(1)[np.zeros(chain.mdp.n_states, int)])
        grid = grid.refine(occupancy[: grid.n_nodes], threshold=1e-4)
    local, _ = error(grid)
    uniform, _ = error(Grid.regular(model.lower, model.upper, [19, 49]))
    assert grid.n_nodes < 19 * 49
    assert local < 1.05 * uniform + 1e-3 * exact, (local, uniform)
    assert local < errors[0] / 8, (errors, local)


def test_reference_command_solves_a_locally_refined_grid(tmp_path, capsys):
    model = get_model("CartPole-v1")
    coarse = FiberGrid.from_grid(model.grid(1), (2, 3))
    occupancy = np.zeros(coarse.n_nodes)
    occupancy[coarse.offsets[coarse.base.n_nodes // 2] + 4] = 1.0  # the upright pole
    refined = coarse.refine(occupancy, threshold=0.5)
    assert refined.n_nodes > coarse.n_nodes
    save_grids(tmp_path / "grids.npz", {2: refined})
    out = tmp_path / "ref"
    assert main(["reference", "--env", "CartPole-v1", "--lam", "1", "--resolution", "2",
                 "--grids", str(tmp_path / "grids.npz"), "--episodes", "50",
                 "--out", str(out)]) == 0
    record = json.loads((out / "reference.json").read_text())
    assert record["states"] == refined.n_nodes + 1
    loaded = Reference.load(out).policy.grid
    assert isinstance(loaded, FiberGrid) and loaded.n_nodes == refined.n_nodes
    capsys.readouterr()
    with pytest.raises(SystemExit):
        main(["reference", "--env", "CartPole-v1", "--lam", "1", "--resolution", "3",
              "--grids", str(tmp_path / "grids.npz"), "--out", str(out)])
    assert "--resolution 3 is not in --grids" in capsys.readouterr().err
    (tmp_path / "bad.npz").write_bytes(b"not an archive")
    with pytest.raises(SystemExit):
        main(["reference", "--env", "CartPole-v1", "--lam", "1", "--grids",
              str(tmp_path / "bad.npz"), "--out", str(out)])
    assert "bad.npz" in capsys.readouterr().err


def test_the_convergence_script_refines_locally_and_resumes(tmp_path, monkeypatch, capsys):
    """A task with one uniform level and one local one: the local grid is built from the
    uniform level's optimum, committed, solved and reported; a rerun solves nothing, and
    one whose chains take the noise another way solves its rows again."""
    import importlib

    root = Path(__file__).resolve().parents[1]
    monkeypatch.syspath_prepend(str(root / "paper_figures"))
    convergence = importlib.import_module("reference_convergence")
    monkeypatch.setattr(convergence, "OUT", tmp_path)
    monkeypatch.setattr(convergence, "BASE_DIMS", (2, 3))
    monkeypatch.setitem(convergence.TASKS, "tiny", dict(
        env="CartPole-v1", lams=(0.5, 1.0), runs=[(1, None)],
        local=dict(start=1, levels=None, threshold=1e-3, base_levels=(3,),
                   jump_features=())))
    monkeypatch.setitem(convergence.FINENESS, "tiny", lambda r: r)
    convergence.run("tiny", max_resolution=3, episodes=50)
    data = json.loads((tmp_path / "tiny.json").read_text())
    local = [r for r in data["rows"] if r.get("refined")]
    assert sorted({r["resolution"] for r in local}) == [2, 3]
    grids = read_grids(tmp_path / "tiny-grids.npz")
    assert sorted(grids) == [2, 3] and grids[3].n_nodes > grids[2].n_nodes
    # level 2 halves the fibers, level 3 the base (around where the pole falls)
    assert grids[2].base.n_nodes == get_model("CartPole-v1").grid(1).shape[2] * \
        get_model("CartPole-v1").grid(1).shape[3]
    assert isinstance(grids[3].base, FiberGrid)
    assert grids[3].base.n_nodes > grids[2].base.n_nodes
    assert {r["resolution"]: r["refines"] for r in local} == {2: "fibers", 3: "base"}
    uniform = FiberGrid.from_grid(get_model("CartPole-v1").grid(1), (2, 3))
    assert uniform.n_nodes < grids[2].n_nodes < get_model("CartPole-v1").grid(2).n_nodes * 4
    assert {r["states"] for r in local if r["resolution"] == 2} == {grids[2].n_nodes + 1}
    report = convergence.report("tiny")
    assert "r = 2 (local)" in report and "r = 3 (local)" in report
    capsys.readouterr()
    convergence.run("tiny", max_resolution=3, episodes=50)
    assert "solving" not in capsys.readouterr().out
    # rows of a chain built another way are not this chain's: solved again, and tagged
    assert {r["noise"] for r in data["rows"]} == {"exact"}
    monkeypatch.setattr(ContinuousModel, "noise_moments", True)
    convergence.run("tiny", max_resolution=1, episodes=50)
    assert "solving" in capsys.readouterr().out
    rows = json.loads((tmp_path / "tiny.json").read_text())["rows"]
    assert rows and {r["noise"] for r in rows} == {"moments"}
