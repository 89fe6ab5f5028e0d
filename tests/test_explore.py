import numpy as np
import pytest
from omegaconf import OmegaConf

from daqn.dqn.explore import Explorer, boltzmann_probabilities, linear_schedule
from daqn.errors import ConfigError


def test_boltzmann_is_softmax_of_q_over_tau():
    q = np.array([1.0, 2.0, 0.5])
    for tau in (1.0, 0.5, 3.0):
        expected = np.exp(q / tau) / np.exp(q / tau).sum()
        np.testing.assert_allclose(boltzmann_probabilities(q, tau, (-500, 500)), expected)


def test_boltzmann_clip_keeps_huge_q_finite_and_ties_clipped_values():
    p = boltzmann_probabilities(np.array([1e6, 2e6, 0.0]), 1.0, (-500.0, 500.0))
    assert np.all(np.isfinite(p))
    # Both large values clip to 500: keras-rl then treats them as equally likely.
    assert p[0] == pytest.approx(p[1])
    assert p[2] == pytest.approx(np.exp(-500.0) / (2 * np.exp(0.0)), abs=1e-12)
    narrow = boltzmann_probabilities(np.array([3.0, -3.0]), 1.0, (-1.0, 1.0))
    np.testing.assert_allclose(narrow, np.exp([1.0, -1.0]) / np.exp([1.0, -1.0]).sum())


def test_linear_schedule_anneals_then_holds():
    assert linear_schedule(1.0, 0.1, 100, 0) == 1.0
    assert linear_schedule(1.0, 0.1, 100, 50) == pytest.approx(0.55)
    assert linear_schedule(1.0, 0.1, 100, 100) == pytest.approx(0.1)
    assert linear_schedule(1.0, 0.1, 100, 10_000) == pytest.approx(0.1)


def test_eps_greedy_extremes_and_boltzmann_sampling_frequencies():
    rng = np.random.default_rng(0)
    q = np.array([0.0, 5.0, 1.0])
    greedy = Explorer(OmegaConf.create({"kind": "eps_greedy", "eps_start": 0.0, "eps_end": 0.0, "eps_steps": 1}))
    assert {greedy.act(lambda: q, 3, 0, rng) for _ in range(50)} == {1}
    random = Explorer(OmegaConf.create({"kind": "eps_greedy", "eps_start": 1.0, "eps_end": 1.0, "eps_steps": 1}))
    assert {random.act(lambda: q, 3, 0, rng) for _ in range(200)} == {0, 1, 2}
    boltz = Explorer(OmegaConf.create({"kind": "boltzmann", "tau": 2.0, "clip": [-500, 500]}))
    counts = np.bincount([boltz.act(lambda: q, 3, 0, rng) for _ in range(20_000)], minlength=3) / 20_000
    np.testing.assert_allclose(counts, boltzmann_probabilities(q, 2.0, (-500, 500)), atol=0.02)


def test_unknown_exploration_names_valid_kinds():
    with pytest.raises(ConfigError, match="boltzmann, eps_greedy"):
        Explorer(OmegaConf.create({"kind": "softmax"}))
