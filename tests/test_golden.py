"""The trainer reproduces the golden histories of ``tests/data/golden.json`` (made by
``tests/golden.py`` before the two trainers became one): CartPole PPO, VPG and
reward-to-go, PointBot PPO, and ``pg.tabular.train``'s count-model defaults on the lava
corridor."""

import dataclasses

import golden
import numpy as np
import pytest

from pg import train, train_batch

GOLDEN = golden.load()
#: the tolerance of a number that numpy computed on another CPU
FLOAT_BITS = 1e-13


def assert_history(history, expected, rtol):
    assert len(history) == len(expected)
    for row, want in zip(history, expected, strict=True):
        assert row.keys() == want.keys()
        for key in row:
            np.testing.assert_allclose(row[key], want[key], rtol=rtol, atol=rtol, err_msg=key)


@pytest.mark.parametrize("name", list(golden.GYM_CASES))
def test_one_agent_reproduces_the_golden_history_bit_for_bit(name):
    """K = 1 computes what the single-agent trainer computed: every weight (a hash of
    their bytes) the same, and every metric to the last bits of a float (the metrics'
    numpy reductions round by the CPU's vector width, which differs between machines)."""
    record = golden.gym_record(train(golden.gym_case(name), progress=False))
    assert_history(record["history"], GOLDEN["gym"][name]["history"], rtol=FLOAT_BITS)
    for net in ("actor", "critic"):
        assert (record.get(net) or {}).get("sha256") == \
            (GOLDEN["gym"][name].get(net) or {}).get("sha256"), net


@pytest.mark.slow
@pytest.mark.parametrize("name", list(golden.GYM_CASES))
def test_an_agent_inside_a_batch_reproduces_the_golden_history(name):
    """The same config as the middle of three agents (the others with other alpha, lam
    and seed): its metrics and its weights to 1e-6 relative (a batched matrix product
    rounds otherwise than a plain one, and PointBot's continuous trajectories carry that
    along); a weight tensor's sums relative to its size, the sum of its absolute values
    (twice their squares for the sum of squares)."""
    config = golden.gym_case(name)
    configs = [dataclasses.replace(config, seed=config.seed + 10, lam=0.9), config,
               dataclasses.replace(config, alpha=0.5, seed=config.seed + 20)]
    record = golden.gym_record(train_batch(configs)[1])
    want = GOLDEN["gym"][name]
    assert_history(record["history"], want["history"], rtol=1e-6)
    for net in ("actor", "critic"):
        assert (net in record) == (net in want)
        for tensor, sums in record.get(net, {}).get("tensors", {}).items():
            total, squares, indexed, size = want[net]["tensors"][tensor]
            scale = np.array([size, 2 * squares, size, size]) + 1e-12  # d(x^2) = 2x dx
            error = np.abs(np.subtract(sums, want[net]["tensors"][tensor])) / scale
            assert error.max() <= 1e-6, (net, tensor, error)


@pytest.mark.parametrize("name", list(golden.TABULAR_CASES))
def test_the_tabular_defaults_reproduce_the_golden_policy(name):
    """``pg.tabular.train`` with its count-model estimator: the same policy table and the
    same exact objective after every epoch (to the last bits of a float, ``FLOAT_BITS``)."""
    run = golden.tabular_run(name)
    want = GOLDEN["tabular"][name]
    np.testing.assert_array_equal(run["policy"], want["policy"])
    np.testing.assert_allclose(run["objective"], want["objective"], rtol=FLOAT_BITS)
