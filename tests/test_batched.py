"""Many agents in one loop (pg.train_batch): an agent inside a batch is its own run,
agents are independent, only alpha / lam / seed may differ, and every agent's run
directory is the one a run of its own writes."""

import dataclasses

import numpy as np
import pytest
import torch

from pg import Config, evaluate, load_run, train, train_batch
from pg.agents import StackedAdam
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


# ----------------------------------------------------------------- inside a batch
@pytest.mark.slow
@pytest.mark.parametrize("changes", [{}, {"normalize_obs": True}, {"algo": "vpg"},
                                     {"algo": "rtg"}, {"ent_coef": 0.05, "hidden": ()}],
                         ids=["ppo", "ppo-normalize-obs", "vpg", "rtg", "ppo-entropy-linear"])
def test_an_agent_inside_a_batch_is_its_own_run(changes):
    """The second of two agents trains as it does alone (K = 1: the modules' own
    operations; K = 2: a batched matrix product), to float32 round-off."""
    config = dataclasses.replace(SMALL, **changes)
    single = train(config, progress=False)
    batched = train_batch([dataclasses.replace(config, alpha=0.5, seed=8), config])[1]
    assert_same_run(single, batched)
    if single.critic is not None:
        for key, value in single.critic.state_dict().items():
            np.testing.assert_allclose(batched.critic.state_dict()[key].numpy(),
                                       value.numpy(), rtol=0, atol=1e-6, err_msg=key)


def test_a_gaussian_agent_inside_a_batch_has_its_own_runs_first_epoch():
    # continuous actions: the first epoch (the initial weights) draws its actions from the
    # same random numbers, to float round-off (the returns too, so they are compared to a
    # tolerance); later epochs start from weights ~1e-8 apart, which the dynamics (of
    # MuJoCo's contacts above all) amplify, so only the first epoch is compared
    config = Config(env="Pendulum-v1", posterior="env", epochs=1, steps_per_epoch=400,
                    max_episode_steps=100, normalize_obs=True, seed=1)
    single = train(config, progress=False)
    batched = train_batch([dataclasses.replace(config, seed=4), config])[1]
    assert_same_run(single, batched, exact=("epoch", "steps", "episodes", "episode_length",
                                            "pi_iters"))


def test_the_callers_random_state_is_untouched():
    torch.manual_seed(123)
    before = torch.get_rng_state()
    train_batch([dataclasses.replace(SMALL, epochs=1)])
    assert torch.equal(torch.get_rng_state(), before)


# ----------------------------------------------------------------- independent agents
@pytest.mark.slow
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
    # and an agent that stopped early is still its own run (its break, not another's)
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
    ([SMALL, SMALL], None, "vector_env_fn builds one agent's"),
    ([dataclasses.replace(SMALL, tensorboard=True)] * 2, None, "tensorboard=True needs"),
])
def test_bad_batches_are_refused(configs, run_dirs, match, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    vector_env_fn = (lambda n: None) if match.startswith("vector_env_fn") else None
    with pytest.raises(ValueError, match=match):
        train_batch(configs, run_dirs, vector_env_fn=vector_env_fn)
    assert not list(tmp_path.iterdir())  # refused before anything was written


@pytest.mark.slow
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


# ----------------------------------------------------------------- checkpoints and resume
RESUMABLE = dataclasses.replace(SMALL, checkpoint_every=1)


class Killed(Exception):
    """Stands for a kill in the middle of an epoch."""


def kill_at(monkeypatch, module, epoch):
    """Make ``module.update`` raise in ``epoch`` (0-based), after the checkpoints of the
    epochs before it were written."""
    name = "update"
    original = getattr(module, name)

    def update(*args, **kwargs):
        if args[-1] == epoch:
            raise Killed
        return original(*args, **kwargs)

    monkeypatch.setattr(module, name, update)


def assert_same_checkpoint(a, b, atol=1e-6):
    """Two checkpoint.pt states: the same config, epoch, history counts, weights and Adam
    moments (float32 round-off, as assert_same_run) and random state."""
    assert a["config"] == b["config"] and a["epoch"] == b["epoch"]
    assert [r["episodes"] for r in a["history"]] == [r["episodes"] for r in b["history"]]
    assert torch.equal(a["torch_rng"], b["torch_rng"])
    for part in ("actor", "critic"):
        assert (a[part] is None) == (b[part] is None)
        for key, value in (a[part] or {}).items():
            np.testing.assert_allclose(b[part][key].numpy(), value.numpy(), atol=atol,
                                       err_msg=f"{part} {key}")
    for part in ("pi_opt", "vf_opt"):
        assert (a[part] is None) == (b[part] is None)
        if a[part] is None:
            continue
        assert a[part]["state"].keys() == b[part]["state"].keys()
        assert a[part]["param_groups"][0]["lr"] == pytest.approx(b[part]["param_groups"][0]["lr"])
        for index, moments in a[part]["state"].items():
            for name, value in moments.items():
                np.testing.assert_allclose(b[part]["state"][index][name].numpy(),
                                           value.numpy(), rtol=1e-5, atol=atol,
                                           err_msg=f"{part} {index} {name}")


def load_checkpoint(run_dir):
    return torch.load(run_dir / "checkpoint.pt", weights_only=True)


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["ppo", "rtg"])
def test_a_batch_checkpoint_is_a_single_runs_checkpoint(algo, tmp_path):
    config = dataclasses.replace(RESUMABLE, algo=algo, epochs=2, anneal_lr=True)
    train(config, run_dir=tmp_path / "single", progress=False)
    train_batch([dataclasses.replace(config, seed=5), config],
                [tmp_path / "other", tmp_path / "batched"])
    assert_same_checkpoint(load_checkpoint(tmp_path / "single"),
                           load_checkpoint(tmp_path / "batched"))


@pytest.mark.slow
def test_a_killed_batch_resumes_as_if_it_had_not_stopped(tmp_path, monkeypatch):
    import pg.trainer

    configs = [dataclasses.replace(RESUMABLE, alpha=0.5, seed=1),
               dataclasses.replace(RESUMABLE, alpha=0.95, lam=0.8, seed=2)]
    whole = train_batch(configs, [tmp_path / "whole-a", tmp_path / "whole-b"])
    run_dirs = [tmp_path / "a", tmp_path / "b"]
    with monkeypatch.context() as patch:
        kill_at(patch, pg.trainer, epoch=2)
        with pytest.raises(Killed):
            train_batch(configs, run_dirs)
    assert [load_checkpoint(d)["epoch"] for d in run_dirs] == [2, 2]
    resumed = train_batch(configs, run_dirs, resume=True)
    for a, b in zip(whole, resumed, strict=True):
        assert_same_run(a, b, weights_atol=0)
        assert [r["epoch"] for r in read_metrics(b.run_dir / "metrics.csv")] == [1, 2, 3]


@pytest.mark.slow
def test_agents_that_stopped_at_different_epochs_resume_each_from_its_own(tmp_path,
                                                                         monkeypatch):
    """A kill between two agents' checkpoints: one is an epoch ahead; a third never
    wrote one. Each goes on from where it stopped, as if it had not."""
    import pg.trainer

    configs = [dataclasses.replace(RESUMABLE, seed=s) for s in (1, 2, 3)]
    whole = train_batch(configs)
    run_dirs = [tmp_path / "a", tmp_path / "b", tmp_path / "c"]
    with monkeypatch.context() as patch:
        kill_at(patch, pg.trainer, epoch=1)
        with pytest.raises(Killed):
            train_batch(configs[:2], run_dirs[:2])
    with monkeypatch.context() as patch:
        kill_at(patch, pg.trainer, epoch=2)
        with pytest.raises(Killed):
            train_batch(configs[1:2], [tmp_path / "ahead"])
    (tmp_path / "ahead" / "checkpoint.pt").replace(run_dirs[1] / "checkpoint.pt")
    assert [load_checkpoint(d)["epoch"] for d in run_dirs[:2]] == [1, 2]
    resumed = train_batch(configs, run_dirs, resume=True)
    for a, b in zip(whole, resumed, strict=True):
        assert_same_run(a, b)


@pytest.mark.slow
def test_a_single_run_resumes_a_batch_and_a_batch_resumes_a_single_run(tmp_path,
                                                                         monkeypatch):
    import pg.trainer

    whole = train(RESUMABLE, progress=False)
    other = dataclasses.replace(RESUMABLE, seed=5)
    with monkeypatch.context() as patch:
        kill_at(patch, pg.trainer, epoch=1)
        with pytest.raises(Killed):
            train_batch([other, RESUMABLE], [tmp_path / "other", tmp_path / "from-batch"])
    assert_same_run(whole, train(RESUMABLE, run_dir=tmp_path / "from-batch", resume=True,
                                 progress=False))
    with monkeypatch.context() as patch:
        kill_at(patch, pg.trainer, epoch=1)
        with pytest.raises(Killed):
            train(RESUMABLE, run_dir=tmp_path / "from-single", progress=False)
    resumed = train_batch([other, RESUMABLE], [tmp_path / "other-2", tmp_path / "from-single"],
                          resume=True)[1]
    assert_same_run(whole, resumed)


def test_a_checkpoint_of_another_config_is_refused(tmp_path):
    train_batch([dataclasses.replace(RESUMABLE, epochs=1)], [tmp_path / "a"])
    with pytest.raises(ValueError, match="config differs from the checkpoint"):
        train_batch([dataclasses.replace(RESUMABLE, epochs=1, seed=9)], [tmp_path / "a"],
                    resume=True)


def test_the_epoch_callback_sees_every_agent_after_every_epoch():
    """``epoch_callback(actors, epoch)`` gets the K actors with their weights after each
    epoch's update (the last call's are the results'); an ``env_fn`` builds every agent's
    environments."""
    import gymnasium as gym

    configs = [dataclasses.replace(SMALL, epochs=2, seed=s) for s in (1, 2)]
    seen = []

    def record(actors, epoch):
        seen.append((epoch, [{k: v.clone() for k, v in a.state_dict().items()}
                             for a in actors]))

    results = train_batch(configs, epoch_callback=record,
                          env_fn=lambda: gym.make("CartPole-v1"))
    assert [epoch for epoch, _ in seen] == [1, 2]
    assert all(len(states) == 2 for _, states in seen)
    for state, result in zip(seen[-1][1], results, strict=True):
        for key, value in result.actor.state_dict().items():
            assert torch.equal(state[key], value), key
    first, last = seen[0][1][0], seen[1][1][0]
    assert any(not torch.equal(first[k], last[k]) for k in first)  # the weights moved
