"""Active B-REX (broil.active): the acquisitions on toy posteriors whose answers are known
by hand, the synthetic oracle's noise model, the posterior concentrating on the true weights
as answers arrive, warm-started chains against cold-started ones, and a killed run that
resumes without asking a query twice."""

import json
import math

import numpy as np
import pytest

from broil import active
from broil.brex import diagnostics, sample_posterior


def test_the_preference_probability_is_the_logistic_of_the_margin():
    w = np.array([[1.0, 0.0], [0.0, 1.0]])
    p = active.preference_probabilities(w, [[0.0, 0.0]], [[2.0, -1.0]], beta=0.5)
    assert p[:, 0] == pytest.approx([1 / (1 + math.exp(-1.0)), 1 / (1 + math.exp(0.5))])
    # large margins stay finite
    big = active.preference_probabilities(w, [[0.0, 0.0]], [[1e4, -1e4]], beta=10.0)
    assert big[:, 0].tolist() == [1.0, 0.0]
    with pytest.raises(ValueError, match="first and second"):
        active.preference_probabilities(w, [[0.0, 0.0, 0.0]], [[1.0, 0.0, 0.0]])


def test_information_gain_is_largest_for_the_query_that_splits_the_posterior():
    """Four draws: query 0 is answered "yes" by half of them and "no" by the others, with
    certainty (1 bit); query 1 by all alike (0 bits); query 2 by three of four (H(3/4))."""
    probs = np.array([[1.0, 0.7, 1.0], [1.0, 0.7, 1.0], [0.0, 0.7, 1.0], [0.0, 0.7, 0.0]])
    gain = active.acquisition_scores("information_gain", probs)
    h = -(0.75 * math.log2(0.75) + 0.25 * math.log2(0.25))
    assert gain == pytest.approx([1.0, 0.0, h], abs=1e-9)
    assert active.acquisition_scores("disagreement", probs) == pytest.approx(
        [0.25, 0.0, 0.1875])
    assert active.acquisition_scores("volume_removal", probs) == pytest.approx(
        [0.5, 0.3, 0.25])
    with pytest.raises(ValueError, match="acquisition"):
        active.acquisition_scores("entropy", probs)


def test_a_batch_skips_pairs_that_ask_the_same_question():
    scores = np.array([3.0, 2.0, 1.0, 0.5])
    # pair 1 is pair 0 reversed and scaled, pair 3 asks nothing (equal feature sums)
    differences = np.array([[1.0, 0.0], [-2.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    assert active.choose_queries(scores, differences, batch=3) == [0, 2]
    assert active.choose_queries(scores, differences, batch=1) == [0]


def test_the_synthetic_oracle_makes_the_mistakes_it_is_told():
    oracle = active.SyntheticOracle(lambda f: f[0], mistake_rate=0.2, seed=1)
    answers = [oracle.answer(np.array([0.0]), np.array([1.0])) for _ in range(20_000)]
    # the second is better: a wrong answer is a 0, with probability 0.2 (sd 0.0028)
    assert 1 - np.mean(answers) == pytest.approx(0.2, abs=0.012)
    rational = active.SyntheticOracle(lambda f: f[0], rationality=2.0, seed=2)
    answers = [rational.answer(np.array([0.0]), np.array([0.5])) for _ in range(20_000)]
    assert np.mean(answers) == pytest.approx(1 / (1 + math.exp(-1.0)), abs=0.012)
    with pytest.raises(ValueError, match="mistake_rate"):
        active.SyntheticOracle(lambda f: 0.0, mistake_rate=0.7)


SAMPLER = {"n_steps": 4_000, "burn_in": 1_000, "thin": 5, "chains": 4, "step_size": 0.3}


def _linear_problem(seed=0, n=40, k=3):
    rng = np.random.default_rng(seed)
    true_w = np.array([0.8, -0.6, 0.0])[:k]
    return rng.normal(size=(n, k)) * 3.0, true_w / np.linalg.norm(true_w)


@pytest.mark.slow
def test_the_posterior_concentrates_on_the_true_weights_as_answers_arrive(tmp_path):
    features, true_w = _linear_problem()
    oracle = active.SyntheticOracle(lambda f: f @ true_w, seed=0)
    run = active.ActiveBrex.open(tmp_path, features, [(0, 1)] if features[1] @ true_w
                                 > features[0] @ true_w else [(1, 0)], sampler=SAMPLER)
    cosines = []
    for _ in range(4):
        run.round(oracle, "information_gain", batch=8)
        mean = run.posterior().samples.mean(axis=0)
        cosines.append(float(mean @ true_w / np.linalg.norm(mean)))
    assert cosines[-1] > 0.97 and cosines[-1] >= cosines[0] - 0.01
    assert len(run.preferences) == 1 + 32


@pytest.mark.slow
def test_warm_started_chains_sample_the_posterior_of_cold_ones():
    """The same preferences sampled from random starts and from the ends of chains of a
    posterior with fewer preferences: both mix (R-hat of all eight chains <= 1.05) and their
    means agree."""
    features, true_w = _linear_problem(1)
    order = np.argsort(features @ true_w)
    preferences = [(int(order[i]), int(order[i + 1])) for i in range(0, 30, 2)]
    earlier = sample_posterior(features, preferences[:5], seed=0, **SAMPLER)
    cold = sample_posterior(features, preferences, seed=1, **SAMPLER)
    warm = sample_posterior(features, preferences, seed=2, init=earlier.chains[:, -1],
                            **SAMPLER)
    both = np.concatenate([cold.chains, warm.chains])
    assert diagnostics(both)["rhat"].max() <= 1.05
    assert np.abs(cold.mean_weights - warm.mean_weights).max() < 0.05


def test_a_killed_run_resumes_without_asking_a_query_twice(tmp_path):
    """The oracle fails at its fourth answer (a kill mid-round); the reopened run has the
    three answers, and its next round asks none of them again."""
    features, true_w = _linear_problem(2, n=8)
    sampler = {"n_steps": 600, "burn_in": 100, "thin": 5, "chains": 2, "step_size": 0.3}
    asked = []

    class Failing(active.SyntheticOracle):
        def answer(self, first, second):
            if len(asked) == 3:
                raise KeyboardInterrupt
            asked.append((tuple(first), tuple(second)))
            return super().answer(first, second)

    run = active.ActiveBrex.open(tmp_path, features, [(0, 1)], sampler=sampler)
    with pytest.raises(KeyboardInterrupt):
        run.round(Failing(lambda f: f @ true_w), "disagreement", batch=6)
    again = active.ActiveBrex.open(tmp_path)
    assert len(again.asked) == 3 and len(again.preferences) == 4
    new = again.round(active.SyntheticOracle(lambda f: f @ true_w), "disagreement", batch=6)
    assert not {q["query"] for q in new} & set(again.asked[:3])
    assert len(set(again.asked)) == len(again.asked) == 3 + len(new)
    saved = json.loads((tmp_path / active.STATE).read_text())
    assert saved["asked"] == again.asked


def test_new_features_drop_the_chains_and_must_fit(tmp_path):
    """A refitted encoder's features replace the old ones; the chains, draws over the old
    features, are dropped, so the next posterior starts afresh (and is over the new k)."""
    features, _ = _linear_problem(2, n=5)
    sampler = {"n_steps": 300, "burn_in": 50, "thin": 5, "chains": 2}
    run = active.ActiveBrex.open(tmp_path, features, [(0, 1), (2, 3)], sampler=sampler)
    run.posterior()
    assert (tmp_path / "chains.npz").exists()
    with pytest.raises(ValueError, match="one row per trajectory"):
        run.set_features(np.ones((4, 3)))
    refit = np.random.default_rng(1).normal(size=(5, 3))
    run.set_features(refit)
    assert not (tmp_path / "chains.npz").exists()
    np.testing.assert_array_equal(active.ActiveBrex.open(tmp_path).features, refit)
    assert run.posterior().samples.shape[1] == 3


def test_a_person_answers_through_a_file(tmp_path):
    oracle = active.FileOracle(tmp_path / "answers.json")
    with pytest.raises(LookupError, match='"0-3": 1'):
        oracle.answer_query("0-3")
    (tmp_path / "answers.json").write_text(json.dumps({"0-3": 1, "1-2": 2}))
    assert oracle.answer_query("0-3") == 1
    with pytest.raises(ValueError, match="0 or 1"):
        oracle.answer_query("1-2")


def test_the_oracle_is_shown_what_the_run_keeps_of_each_trajectory(tmp_path):
    """B-REX reads the features; the oracle judges by what it is shown (a true return that
    reads more than the features): here the first column only, which the features lack."""
    features = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    shown = np.array([[3.0], [1.0], [2.0]])
    seen = []

    class Recording(active.SyntheticOracle):
        def answer(self, first, second):
            seen.append((tuple(first), tuple(second)))
            return super().answer(first, second)

    sampler = {"n_steps": 400, "burn_in": 100, "thin": 5, "chains": 2}
    run = active.ActiveBrex.open(tmp_path, features, [(1, 0)], sampler=sampler, shown=shown,
                                 labels=["a", "b", "c"])
    asked = run.round(Recording(lambda s: s[0]), "random", batch=3)
    assert seen and all(len(pair[0]) == 1 for pair in seen)
    for q in asked:  # the answer follows the shown column: 0 (3) beats 2 (2) beats 1 (1)
        i, j = q["first"], q["second"]
        assert q["answer"] == int(shown[j, 0] > shown[i, 0])
    with pytest.raises(ValueError, match="shown must be given"):
        run.add_trajectories([[0.5, 0.5]])
    run.add_trajectories([[0.5, 0.5]], shown=[[0.0]], label="new")
    again = active.ActiveBrex.open(tmp_path)
    assert again.labels == ["a", "b", "c", "new"] and again.shown[:, 0].tolist() == [3, 1, 2, 0]


# ----------------------------------------------------------------- the PointBot pipeline
def _active_config(**changes):
    from broil.app.pipeline_settings import PipelineConfig

    return PipelineConfig(**{"active": True, "queries": 15, "active_brex_steps": 4_000,
                             "brex_chains": 2} | changes)


def test_arena_demonstrations_stay_outside_and_are_ranked_by_the_true_return():
    from broil.app.active_pointbot import arena_demonstrations

    features, preferences = arena_demonstrations(6, seed=3)
    assert features.shape == (6, 3) and np.all(features[:, 1] == 0)
    true_return = -features[:, 0] - 100.0 * features[:, 1]  # Eq. 20 with cost -100
    assert {(i, j) for i, j in preferences} == {
        (i, j) for i in range(6) for j in range(6) if true_return[i] < true_return[j]}


def test_the_active_pointbot_rounds_end_on_the_true_optimums_route(tmp_path):
    """No demonstration enters the obstacle, so at first every lam's BROIL policy goes
    straight through it; after 15 answers each one's true return is the optimum's, found
    here by policy iteration on the true reward (not by the LP the rounds use)."""
    from broil.app.active_pointbot import TRUE_WEIGHTS, arena_demonstrations, run_active
    from broil.envs import pointbot_grid

    config = _active_config()
    features, preferences = arena_demonstrations(config.active_demos, config.seed)
    rows = run_active(tmp_path, config, features, preferences, log=lambda _: None)
    mdp = pointbot_grid().mdp
    best = mdp.policy_iteration(mdp.reward(TRUE_WEIGHTS))
    best_value = float(mdp.feature_expectations(best.policy) @ TRUE_WEIGHTS)
    assert all(p["time_in_obstacle"] > 3 for p in rows[0]["policies"])
    assert rows[-1]["queries"] == 15
    for p in rows[-1]["policies"]:
        assert p["true_value"] == pytest.approx(best_value, abs=0.5)
        assert p["time_in_obstacle"] < 1e-6
    assert rows[-1]["mass_on_hack"] < rows[0]["mass_on_hack"]
    for name in ("rounds.json", "posterior.npz", "active.png", "chains.npz"):
        assert (tmp_path / name).exists()


def test_a_killed_active_pointbot_run_resumes_without_asking_twice(tmp_path, monkeypatch):
    from broil.app.active_pointbot import arena_demonstrations, run_active

    config = _active_config(queries=12)
    real = active.SyntheticOracle
    features, preferences = arena_demonstrations(config.active_demos, config.seed)
    calls = []

    class Dying(real):
        def answer(self, first, second):
            if len(calls) == 7:
                raise KeyboardInterrupt
            calls.append(1)
            return super().answer(first, second)

    monkeypatch.setattr(active, "SyntheticOracle", Dying)
    with pytest.raises(KeyboardInterrupt):
        run_active(tmp_path, config, features, preferences, log=lambda _: None)
    monkeypatch.setattr(active, "SyntheticOracle", real)
    rows = run_active(tmp_path, config, features, preferences, log=lambda _: None)
    state = json.loads((tmp_path / active.STATE).read_text())
    assert len(state["asked"]) == len(set(state["asked"])) == 12
    assert len(state["preferences"]) == len(preferences) + 12
    queries = [r["queries"] for r in rows]
    assert queries == sorted(set(queries)) and queries[-1] == 12
    asked = [q["query"] for r in rows for q in r["asked"]]
    assert len(asked) == len(set(asked))


def test_the_active_pipeline_settings_refuse_bad_values():
    for bad, match in (({"acquisition": "entropy"}, "acquisition"),
                       ({"oracle_mistakes": 0.7}, "oracle_mistakes"),
                       ({"active_lams": ()}, "active_lams"), ({"active_demos": 1}, "active_demos"),
                       ({"active_beta": 0.0}, "active_beta")):
        with pytest.raises(ValueError, match=match):
            _active_config(**bad)


def test_the_brex_page_shows_what_the_committed_active_runs_say(monkeypatch):
    """docs/brex.md's PointBot table is what ``active_pointbot.py --report`` makes of the
    committed runs, and each run's verdict follows from its own rounds."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    monkeypatch.syspath_prepend(str(root / "paper_figures"))
    import importlib

    script = importlib.import_module("active_pointbot")
    runs = json.loads((root / "docs/active" / script.RESULTS).read_text())
    assert len(runs) == len(script.RUNS) * len(script.SEEDS)
    assert script.report(runs) in (root / "docs/brex.md").read_text()
    for run in runs:  # "reaches the route" means every later round keeps regret ~0
        q = script.queries_to_route(run)
        if q is not None:
            later = [r for n, r in zip(run["queries"], run["regret"], strict=True) if n >= q]
            assert all(max(r) < 0.5 for r in later)
        assert run["queries"][-1] == 40
