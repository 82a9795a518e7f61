"""Study 3's static model against an independent Monte Carlo of the same reward and against hand-computed
power figures."""
from __future__ import annotations

import numpy as np
import pytest

from research.studies.study3_model import detectable, expected_reward, predicted_shift, seeds_for
from services.dqn.reward import RewardConfig, reward_term_arrays


def monte_carlo_reward(h, sigma, weight, confidence, factor, n=400_000, seed=7):
    """The yaw term of services/dqn/reward.py itself, averaged over x = h + sigma e (fixed draws), the weak half
    x < 0 reporting factor x confidence."""
    x = h + sigma * np.random.default_rng(seed).standard_normal(n)
    conf = np.where(x < 0, factor * confidence, confidence)
    yaw, _pitch = reward_term_arrays(x, np.zeros(n), conf, np.zeros(n, bool), RewardConfig(confidence_weight=weight))
    # the term is split evenly over the axes: the pitch axis carries the other half, the same at every h
    return float(np.mean(yaw + 0.5 * weight * conf))


@pytest.mark.parametrize("h", [0.0, 0.05, 0.12])
def test_the_expected_reward_is_the_rewards_mean_over_the_spread(h):
    mc = monte_carlo_reward(h, 0.15, 1.0, 0.9, 0.5)
    assert expected_reward(h, 0.15, 1.0, 0.9, 0.5) == pytest.approx(mc, abs=3e-3)


def test_the_shift_is_where_the_monte_carlo_reward_peaks():
    grid = np.arange(0.0, 0.301, 0.01)
    mc = [monte_carlo_reward(h, 0.15, 1.0, 0.9, 0.5) for h in grid]
    assert predicted_shift(0.15, 1.0, 0.9, 0.5) == pytest.approx(grid[int(np.argmax(mc))], abs=0.02)


def test_no_term_or_no_weakness_no_shift_and_a_stronger_weakness_a_larger_one():
    assert predicted_shift(0.15, 0.0, 0.9, 0.5) < 1e-3
    assert predicted_shift(0.15, 1.0, 0.9, 1.0) < 1e-3
    assert predicted_shift(0.15, 1.0, 0.9, 0.95) < predicted_shift(0.15, 1.0, 0.9, 0.75) < predicted_shift(0.15, 1.0, 0.9, 0.5)


def test_power_figures_by_hand():
    """(1.95996 + 0.84162)^2 = 7.8489; d = 0.1, SD 0.35: 2 x 7.8489 x 12.25 = 192.3 seeds per arm; 40 seeds
    detect 2.80158 x 0.35 x sqrt(2 / 40) = 0.2193."""
    assert seeds_for(0.1, 0.35) == pytest.approx(192.3, abs=0.1)
    assert detectable(40, 0.35) == pytest.approx(0.2193, abs=1e-4)
