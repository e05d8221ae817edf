"""Many agents in one process (pg.batched): K = 1 is pg.train, agents are independent,
only alpha / lam / seed may differ, and every agent's run directory is a pg.train one."""

import dataclasses

import numpy as np
import pytest
import torch

from pg import Config, evaluate, load_run, train
from pg.batched import StackedAdam, train_batch
from pg.runs import read_config, read_metrics

#: the metrics that are counts or come from the discrete trajectory: equal exactly
EXACT = ("epoch", "steps", "true_return", "episode_length", "episodes", "pi_iters")
TIMING = ("seconds", "steps_per_second")

SMALL = Config(epochs=3, steps_per_epoch=400, seed=3, alpha=0.9, lam=0.3)


def assert_same_run(single, batched, exact=EXACT, weights_atol=1e-6):
    """The histories and actor weights of two runs of one config, to float32 round-off.

    Both trainers do the same float32 operations, but not all with the same kernels
    (torch.baddbmm and its backward against nn.Linear's addmm, the critic on E or 2E rows
    against a subset): results differ in the last bits, ~1e-7 relative, and 240 Adam steps
    carry that along without growing it (measured: weights within 6e-8, metrics within
    3e-7 of each other). CartPole's actions are discrete, so the trajectories, episode
    counts and PPO's early stopping stay identical (``exact``)."""
    assert len(single.history) == len(batched.history)
    for a, b in zip(single.history, batched.history, strict=True):
        assert a.keys() == b.keys()
        for key in a:
            if key in exact:
                assert a[key] == b[key], key
            elif key not in TIMING:
                np.testing.assert_allclose(b[key], a[key], rtol=1e-5, atol=1e-6, err_msg=key)
    sa, sb = single.actor.state_dict(), batched.actor.state_dict()
    assert sa.keys() == sb.keys()
    for key in sa:
        np.testing.assert_allclose(sb[key].numpy(), sa[key].numpy(), rtol=0,
                                   atol=weights_atol, err_msg=key)


# ----------------------------------------------------------------- K = 1 is pg.train
@pytest.mark.parametrize("changes", [{}, {"normalize_obs": True}, {"algo": "vpg"},
                                     {"algo": "rtg"}],
                         ids=["ppo", "ppo-normalize-obs", "vpg", "rtg"])
def test_one_agent_is_pg_train(changes):
    config = dataclasses.replace(SMALL, **changes)
    single = train(config, progress=False)
    [batched] = train_batch([config])
    assert_same_run(single, batched)
    if single.critic is not None:
        for key, value in single.critic.state_dict().items():
            np.testing.assert_allclose(batched.critic.state_dict()[key].numpy(),
                                       value.numpy(), rtol=0, atol=1e-6, err_msg=key)


def test_one_gaussian_agent_has_pg_trains_first_epoch():
    # continuous actions: the first epoch (the initial weights) draws its actions from the
    # same random numbers, to float round-off (the returns too, so they are compared to a
    # tolerance); later epochs start from weights ~1e-8 apart, which the dynamics (of
    # MuJoCo's contacts above all) amplify, so only the first epoch is compared
    config = Config(env="Pendulum-v1", posterior="env", epochs=1, steps_per_epoch=400,
                    max_episode_steps=100, normalize_obs=True, seed=1)
    single = train(config, progress=False)
    [batched] = train_batch([config])
    assert_same_run(single, batched, exact=("epoch", "steps", "episodes", "episode_length",
                                            "pi_iters"))


def test_the_callers_random_state_is_untouched():
    torch.manual_seed(123)
    before = torch.get_rng_state()
    train_batch([dataclasses.replace(SMALL, epochs=1)])
    assert torch.equal(torch.get_rng_state(), before)


# ----------------------------------------------------------------- independent agents
def test_agents_are_independent():
    configs = [dataclasses.replace(SMALL, alpha=a, lam=lam, seed=s)
               for a, lam, s in ((0.5, 0.3, 1), (0.9, 0.0, 2), (0.95, 0.5, 3))]
    changed = configs[:2] + [dataclasses.replace(configs[2], lam=1.0)]
    first, second = train_batch(configs), train_batch(changed)

    def rows(result):
        return [{k: v for k, v in r.items() if k not in TIMING} for r in result.history]

    for i in (0, 1):  # bit for bit: nothing of agent 2 reaches agents 0 and 1
        assert rows(first[i]) == rows(second[i])
        for key, value in first[i].actor.state_dict().items():
            assert torch.equal(second[i].actor.state_dict()[key], value), key
    assert rows(first[2]) != rows(second[2])
    # KL early stopping stops the agents at different iterations: the masking is exercised
    iters = [[r["pi_iters"] for r in result.history] for result in first]
    assert any(len({agent[e] for agent in iters}) > 1 for e in range(SMALL.epochs))
    # and an agent that stopped early is still pg.train's run (its break, not ours)
    assert min(iters[1]) < SMALL.train_pi_iters
    assert_same_run(train(configs[1], progress=False), first[1])


# ----------------------------------------------------------------- bad input
@pytest.mark.parametrize("field, value", [("gamma", 0.9), ("n_envs", 2), ("hidden", (32,)),
                                          ("algo", "vpg"), ("env", "Acrobot-v1")])
def test_agents_may_differ_only_in_alpha_lam_and_seed(field, value):
    configs = [SMALL, dataclasses.replace(SMALL, alpha=0.5, seed=7, **{field: value})]
    with pytest.raises(ValueError, match=rf"configs\[1\]\.{field} is .* alpha, lam, seed"):
        train_batch(configs)


@pytest.mark.parametrize("configs, run_dirs, match", [
    ([], None, "at least one"),
    (SMALL, None, "list of pg.Config"),
    ([SMALL, {"seed": 1}], None, r"configs\[1\] must be a pg.Config"),
    ([SMALL, SMALL], ["a"], "one directory per agent"),
    ([SMALL, SMALL], "a", "list of 2 directories"),
    ([SMALL, SMALL], ["a", "a"], "all be different"),
])
def test_bad_batches_are_refused(configs, run_dirs, match, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ValueError, match=match):
        train_batch(configs, run_dirs)
    assert not list(tmp_path.iterdir())  # refused before anything was written


def test_stacked_adam_is_torch_adam_and_masks_agents():
    torch.manual_seed(0)
    weights = torch.randn(2, 5, 3)
    ours = StackedAdam([weights.clone().requires_grad_()], lr=1e-2)
    params = [w.clone().requires_grad_() for w in weights]
    theirs = [torch.optim.Adam([w], lr=1e-2) for w in params]
    for step in range(20):
        grad = torch.randn(2, 5, 3)
        active = np.array([True, step < 5])  # agent 1 stops after 5 steps
        ours.params[0].grad = grad.clone()
        ours.step(active)
        for i in np.flatnonzero(active):
            params[i].grad = grad[i].clone()
            theirs[i].step()
    for i in range(2):
        assert torch.equal(ours.params[0][i], params[i].detach())
    assert ours.steps.tolist() == [20, 5]


# ----------------------------------------------------------------- run directories
def test_every_agent_writes_a_pg_train_run_directory(tmp_path):
    configs = [dataclasses.replace(SMALL, epochs=2, alpha=0.5, lam=0.2, seed=1),
               dataclasses.replace(SMALL, epochs=2, alpha=0.95, lam=0.8, seed=2)]
    run_dirs = [tmp_path / "a", tmp_path / "b"]
    results = train_batch(configs, run_dirs)
    for config, run_dir, result in zip(configs, run_dirs, results, strict=True):
        assert result.run_dir == run_dir
        assert read_config(run_dir)["alpha"] == config.alpha
        metrics = read_metrics(run_dir / "metrics.csv")
        assert [r["true_return"] for r in metrics] == pytest.approx(
            [r["true_return"] for r in result.history])
        actor, saved, _ = load_run(run_dir)
        assert saved == config
        for key, value in result.actor.state_dict().items():
            assert torch.equal(actor.state_dict()[key], value), key
        report = evaluate(run_dir, episodes=2)
        assert (report["alpha"], report["lam"]) == (config.alpha, config.lam)
        assert report["true_return"] > 0
