"""A fiber grid whose base is refined where the routes meet a jump
(``FiberGrid.refine_base``, ``jump_nodes``): the grid by hand, against the tensor grid it
becomes when every node is marked, and a chain on it against a closed form."""

from pathlib import Path

import numpy as np
import pytest
from scipy.stats import norm

from broil.chain import (
    FiberGrid,
    Grid,
    build_chain,
    grid_arrays,
    grid_from_arrays,
    jump_nodes,
)


def small_grid() -> FiberGrid:
    """Base (x0, x2) on [0, 4] x [0, 3] (5 x 4 nodes), fibers over (x1, x3), 3 x 3."""
    return FiberGrid.from_grid(Grid.regular([0, 0, 0, 0], [4, 1, 3, 1], [5, 3, 4, 3]), (0, 2))


def test_the_base_is_halved_next_to_the_marked_node_only():
    grid = small_grid()
    marked = 6  # base node (x0, x2) = (1, 2): 4 nodes along x2 per column
    np.testing.assert_array_equal(grid.base.nodes([marked]), [[1.0, 2.0]])
    refined = grid.refine_base([marked])
    outer = refined.base.base.axes[0]
    # x0's two intervals beside 1 halved; the columns 0-2 (and the new ones among them)
    # have x2's two intervals beside 2 halved, columns 3 and 4 keep theirs
    np.testing.assert_array_equal(outer, [0, 0.5, 1, 1.5, 2, 3, 4])
    inner = [refined.base.fibers[k].axes[0] for k in refined.base.fiber_of]
    for x, axis in zip(outer, inner, strict=True):
        expected = [0, 1, 1.5, 2, 2.5, 3] if x <= 2 else [0, 1, 2, 3]
        np.testing.assert_array_equal(axis, expected, err_msg=f"column {x}")
    assert refined.base.n_nodes == 5 * 6 + 2 * 4
    assert refined.n_nodes == refined.base.n_nodes * 9  # every base node the one fiber
    # interpolation: distributions that reproduce linear functions, with or without noise
    # (weights below 1e-7 are dropped: the mean to 1e-6)
    rng = np.random.default_rng(0)
    points = rng.uniform([0.5, 0.2, 0.5, 0.2], [3.5, 0.8, 2.5, 0.8], (300, 4))
    for noise, tol in ((None, 1e-12), (np.array([0.05, 0.02, 0.05, 0.02]), 1e-6)):
        weights = refined.interpolation(points, noise)
        assert weights.data.min() >= 0
        np.testing.assert_allclose(np.asarray(weights.sum(axis=1)).ravel(), 1.0, atol=1e-12)
        np.testing.assert_allclose(weights @ refined.nodes(), points, atol=tol)
    # nodes drawn with the weights; saved and read back, the same grid
    point = np.array([[0.8, 0.4, 1.7, 0.6]])
    drawn = refined.sample_nodes(np.repeat(point, 40_000, axis=0), np.random.default_rng(1))
    np.testing.assert_allclose(np.bincount(drawn, minlength=refined.n_nodes) / drawn.size,
                               refined.interpolation(point).toarray()[0], atol=0.01)
    again = grid_from_arrays(grid_arrays(refined), 4)
    assert isinstance(again.base, FiberGrid)
    np.testing.assert_array_equal(again.interpolation(points).toarray(),
                                  refined.interpolation(points).toarray())
    # a refined base refines again: the speeds where the occupancy is, then the base
    occupancy = np.zeros(refined.n_nodes)
    occupancy[refined.offsets[7] + 4] = 1.0
    twice = refined.refine(occupancy, threshold=0.5).refine_base([7])
    assert twice.n_nodes > refined.n_nodes
    np.testing.assert_allclose(twice.interpolation(points) @ twice.nodes(), points,
                               atol=1e-9)


def test_a_new_base_node_takes_the_union_of_its_neighbours_fibers():
    grid = small_grid()
    occupancy = np.zeros(grid.n_nodes)
    occupancy[grid.offsets[0] + 4] = 1.0  # base node (0, 0), the fiber's middle node
    speeds = grid.refine(occupancy, threshold=0.5, margin=1)
    coarse, fine = (speeds.fibers[speeds.fiber_of[b]] for b in (19, 0))
    assert fine.n_nodes > coarse.n_nodes
    refined = speeds.refine_base([0])  # x0 halved in [0, 1], x2 in [0, 1]
    base = refined.base.nodes()
    fibers = [refined.fibers[k] for k in refined.fiber_of]
    # (0.5, 0) lies between (0, 0), refined, and (1, 0), refined as its neighbour; (0.5,
    # 0.5) between those and (0, 1), (1, 1), also neighbours: all take the finer fiber;
    # (4, 3) was a node and keeps the coarse one
    for point, expected in (((0.5, 0.0), fine), ((0.5, 0.5), fine), ((4.0, 3.0), coarse)):
        b = int(np.flatnonzero(np.all(base == point, axis=1))[0])
        for got, want in zip(fibers[b].axes, expected.axes, strict=True):
            np.testing.assert_array_equal(got, want)


def test_marking_every_base_node_halves_the_base_everywhere():
    grid = small_grid()
    refined = grid.refine_base(np.arange(grid.base.n_nodes))
    tensor = Grid.regular([0, 0, 0, 0], [4, 1, 3, 1], [9, 3, 7, 3])
    assert refined.n_nodes == tensor.n_nodes
    order = np.array([np.flatnonzero(np.all(tensor.nodes() == node, axis=1))[0]
                      for node in refined.nodes()])
    points = np.random.default_rng(2).uniform(tensor.lower, tensor.upper, (200, 4))
    noise = np.array([0.3, 0.1, 0.2, 0.1])
    np.testing.assert_allclose(refined.interpolation(points, noise).toarray(),
                               tensor.interpolation(points, noise).toarray()[:, order],
                               atol=1e-13)


def test_refine_base_refuses_a_base_it_cannot_split():
    with pytest.raises(ValueError, match="2-coordinate base"):
        FiberGrid.from_grid(Grid.regular([0, 0], [1, 1], [3, 3]), (0,)).refine_base([0])
    with pytest.raises(ValueError, match="marked"):
        small_grid().refine_base([20])


class Jump3:
    """Three independent coordinates x' = c x + sigma z, never ending; the one feature
    is the jump 1{x1' > a}, whose discounted sum has a closed form (``jump_value``)."""

    state_names, reward_dims, coordinates = ("x1", "x2", "x3"), (0, 1, 2), None

    def __init__(self, c=0.8, sigma=0.3, a=0.37, x0=(1.1, -0.7, 0.4)):
        self.c, self.a, self.x0 = c, a, np.asarray(x0, float)
        self.noise = np.full(3, sigma)
        self.lower, self.upper = np.full(3, -3.0), np.full(3, 3.0)
        self.initial_points, self.initial_weights = self.x0[None, :], np.ones(1)

    def step_mean(self, states, action):
        return self.c * states

    def features(self, states):
        return (states[:, :1] > self.a).astype(float)

    def ends(self, states):
        return np.zeros(states.shape[0])


def jump_value(model: Jump3, gamma: float) -> float:
    """sum_t gamma^t P(x1_t+1 > a): x1_t ~ N(c^t x0, sigma^2 (1 - c^2t) / (1 - c^2))."""
    t = np.arange(1, 3000)
    mean = model.c ** t * model.x0[0]
    sd = model.noise[0] * np.sqrt((1 - model.c ** (2 * t)) / (1 - model.c ** 2))
    return float(np.sum(gamma ** (t - 1) * norm.sf((model.a - mean) / sd)))


def test_jump_nodes_are_where_a_visited_node_sees_the_jump_one_spacing_away():
    model = Jump3(a=2.5)
    grid = FiberGrid.from_grid(Grid.regular([0, 0, 0], [4, 2, 1], [5, 3, 2]), (0, 1))
    # x1 = 2 sees 3 > 2.5 one spacing up, x1 = 3 sees 2 one down: base nodes 6-11
    np.testing.assert_array_equal(jump_nodes(model, grid, np.ones(grid.n_nodes), 0.5, (0,)),
                                  np.arange(6, 12))
    visited = np.zeros(grid.n_nodes)
    visited[grid.offsets[10]] = 1.0  # base node (3, 1) only
    np.testing.assert_array_equal(jump_nodes(model, grid, visited, 0.5, (0,)), [10])
    with pytest.raises(ValueError, match="occupancy"):
        jump_nodes(model, grid, np.ones(3), 0.5, (0,))


def test_refining_the_base_at_the_jump_matches_refining_it_everywhere():
    """The discounted time above a: the base refined around the jump where the chain goes
    is as near the closed form as the base halved everywhere, with fewer nodes."""
    model, gamma = Jump3(), 0.9
    exact = jump_value(model, gamma)

    def error(grid):
        chain = build_chain(model, grid, np.zeros((1, 1)), gamma)
        values = chain.mdp.evaluate(np.zeros(chain.mdp.n_states, dtype=int),
                                    chain.mdp.reward([1.0]))
        return abs(chain.mdp.initial @ values - exact), chain

    coarse = FiberGrid.from_grid(Grid.regular(model.lower, model.upper, [13, 13, 13]),
                                 (0, 1))
    coarse_error, chain = error(coarse)
    occupancy = chain.mdp.state_occupancy(np.eye(1)[np.zeros(chain.mdp.n_states, int)])
    local = coarse.refine_base(jump_nodes(model, coarse, occupancy[: coarse.n_nodes],
                                          1e-3, (0,)))
    local_error, _ = error(local)
    uniform_error, _ = error(Grid.regular(model.lower, model.upper, [25, 25, 13]))
    assert local.n_nodes < 25 * 25 * 13 / 2
    assert local_error < coarse_error / 2, (coarse_error, local_error)
    assert local_error < 1.05 * uniform_error, (local_error, uniform_error)


def test_the_convergence_script_drops_levels_that_refine_another_thing(tmp_path,
                                                                       monkeypatch):
    """A committed level that halved the fibers where the task now halves the base is
    dropped, with its rows and every level after it; the levels before stay."""
    import importlib
    import json
    from pathlib import Path

    from broil.chain import read_grids, save_grids

    root = Path(__file__).resolve().parents[1]
    monkeypatch.syspath_prepend(str(root / "paper_figures"))
    convergence = importlib.import_module("reference_convergence")
    monkeypatch.setattr(convergence, "OUT", tmp_path)
    spec = dict(env="PointBot-v0", lams=(0.0,), runs=[],
                local=dict(start=1, levels=None, threshold=1e-3, base_levels=(3,),
                           jump_features=(1,)))
    start = convergence.start_grid(spec)
    occupancy = np.zeros(start.n_nodes)
    occupancy[start.offsets[300] + 12] = 1.0
    level2 = start.refine(occupancy, 0.5)
    occupancy = np.zeros(level2.n_nodes)
    occupancy[level2.offsets[300] + 12] = 1.0
    grids = {2: level2, 3: level2.refine(occupancy, 0.5)}  # 3 halves the fibers again
    save_grids(convergence.grids_path("tiny"), grids)
    rows = [{"resolution": r, "refined": True, "lam": 0.0} for r in (2, 3)] + [
        {"resolution": 3, "lam": 0.0}]
    data, path = {"rows": rows}, tmp_path / "tiny.json"
    kept = convergence.drop_stale_levels("tiny", spec, data, path, dict(grids))
    assert sorted(kept) == [2]
    assert sorted(read_grids(convergence.grids_path("tiny"))) == [2]
    assert json.loads(path.read_text())["rows"] == [rows[0], rows[2]]
    # what the spec says is what is there: nothing dropped
    spec["local"]["base_levels"] = ()
    assert sorted(convergence.drop_stale_levels("tiny", spec, data, path, dict(grids))) \
        == [2, 3]


def test_broil_reference_solves_saves_and_loads_a_refined_base(tmp_path):
    from broil.app.cli import main
    from broil.chain import save_grids
    from broil.envs.continuous import get_model
    from lp.reference import Reference

    coarse = FiberGrid.from_grid(get_model("CartPole-v1").grid(1), (2, 3))
    refined = coarse.refine_base([coarse.base.n_nodes // 2])  # the upright pole
    assert refined.n_nodes > coarse.n_nodes
    save_grids(tmp_path / "grids.npz", {2: refined})
    out = tmp_path / "ref"
    assert main(["reference", "--env", "CartPole-v1", "--lam", "1", "--resolution", "2",
                 "--grids", str(tmp_path / "grids.npz"), "--episodes", "50",
                 "--out", str(out)]) == 0
    loaded = Reference.load(out).policy.grid
    assert isinstance(loaded.base, FiberGrid) and loaded.n_nodes == refined.n_nodes
    points = np.random.default_rng(3).uniform(refined.lower, refined.upper, (50, 4))
    np.testing.assert_array_equal(loaded.interpolation(points).toarray(),
                                  refined.interpolation(points).toarray())


def test_the_convergence_script_refines_the_resting_positions_on_request(tmp_path, monkeypatch,
                                                                          capsys):
    """--base-levels 5 --out DIR runs PointBot with level 5 refining the resting positions,
    in DIR, from copies of the committed table and grids; the committed task is untouched;
    bad requests are refused naming the flag."""
    import importlib
    import shutil as _shutil

    root = Path(__file__).resolve().parents[1]
    monkeypatch.syspath_prepend(str(root / "paper_figures"))
    convergence = importlib.import_module("reference_convergence")
    committed = root / "docs" / "references"
    monkeypatch.setattr(convergence, "OUT", committed)  # main moves it: restored after
    seen = []
    monkeypatch.setattr(convergence, "run", lambda task, r, e, spec: seen.append(
        (task, spec, convergence.OUT)))
    out = tmp_path / "base5"
    convergence.main(["--task", "pointbot", "--base-levels", "5", "--out", str(out)])
    [(task, spec, where)] = seen
    assert task == "pointbot" and where == out
    assert spec["local"]["base_levels"] == (5,) and spec["local"]["jump_features"] == (1,)
    assert "base_levels" not in convergence.TASKS["pointbot"]["local"]
    for name in ("pointbot.json", "pointbot-grids.npz"):
        assert (out / name).read_bytes() == (committed / name).read_bytes()
    # a folder that has the task already keeps its own files
    (out / "pointbot.json").write_text("{}")
    _shutil.copy2(committed / "pointbot-grids.npz", out / "pointbot-grids.npz")
    convergence.main(["--task", "pointbot", "--base-levels", "5", "--out", str(out)])
    assert (out / "pointbot.json").read_text() == "{}"
    for argv, message in ((["--task", "pointbot", "--base-levels", "5"], "needs --out"),
                          (["--task", "cartpole", "--base-levels", "5", "--out", str(out)],
                           "cartpole has no local levels"),
                          (["--task", "pointbot", "--base-levels", "5,x", "--out", str(out)],
                           "comma-separated integers")):
        with pytest.raises(SystemExit):
            convergence.main(argv)
        assert message in capsys.readouterr().err
