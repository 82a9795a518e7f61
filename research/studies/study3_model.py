"""Study 3's static model of the reward (results/study3/PLAN.md, its section of 2026-12-25): what shift d of
the held target the confidence term can buy, before any training.

A policy holds the target at x_c = h with a spread: x = h + e, e ~ N(0, sigma^2) (sigma: the per-frame spread of
x_c around the hold point, measured in the pilot). The weak half (x < 0 here; the mirror is symmetric) reports
a confidence ``factor`` times the clear half's ``confidence``. The expected yaw reward per frame is

    R(h) = E[mu / (|h + e| + mu)] + w * confidence * (1 - (1 - factor) * P(h + e < 0)),

the paper's centring term plus the confidence term (services/dqn/reward.py: w * confidence in all, half on
each axis; the pitch axis carries no x dependence). Without the term (w = 0) R is symmetric and h* = 0; d is the
h* that maximises R with the term, positive toward the clear half. A miss-only weakness leaves the confidence
the controller sees unchanged (SORT carries its filtered confidence through a miss), so the term buys no shift
there: d = 0 by this model.
"""
from __future__ import annotations

import math

import numpy as np
from scipy import integrate, optimize, special

from services.dqn.reward import RewardConfig


def expected_reward(h: float, sigma: float, weight: float, confidence: float, factor: float,
                    mu: float = RewardConfig().mu) -> float:
    """R(h) of the module docstring: the centring term's expectation by adaptive quadrature over the normal
    density, split where h + e = 0 (its kink), the weak half's probability in closed form."""
    def density_times_centring(z: float) -> float:
        return math.exp(-z * z / 2) / math.sqrt(2 * math.pi) * mu / (abs(h + sigma * z) + mu)

    kink = -h / sigma
    centring = (integrate.quad(density_times_centring, -np.inf, kink, epsabs=1e-12)[0]
                + integrate.quad(density_times_centring, kink, np.inf, epsabs=1e-12)[0])
    p_weak = 0.5 * special.erfc(h / (sigma * math.sqrt(2)))
    return centring + weight * confidence * (1 - (1 - factor) * p_weak)


def predicted_shift(sigma: float, weight: float, confidence: float, factor: float,
                    mu: float = RewardConfig().mu) -> float:
    """d = argmax_h R(h) for h in [0, 1] (the term only pays toward the clear half): the best of a 0.005 grid,
    refined by a bounded search around it."""
    grid = np.linspace(0.0, 1.0, 201)
    best = grid[int(np.argmax([expected_reward(h, sigma, weight, confidence, factor, mu) for h in grid]))]
    res = optimize.minimize_scalar(lambda h: -expected_reward(h, sigma, weight, confidence, factor, mu),
                                   bounds=(max(0.0, best - 0.005), min(1.0, best + 0.005)), method="bounded",
                                   options={"xatol": 1e-7})
    return float(res.x)


def seeds_for(d: float, sd: float, power: float = 0.8, alpha: float = 0.05) -> float:
    """Training seeds per arm that detect a difference d of two arms' means (per-seed SD ``sd``) at ``power``,
    two-sided ``alpha``: 2 ((z_{1-alpha/2} + z_power) sd / d)^2 (the normal approximation)."""
    from scipy.stats import norm

    return 2 * ((norm.ppf(1 - alpha / 2) + norm.ppf(power)) * sd / d) ** 2


def detectable(seeds: int, sd: float, power: float = 0.8, alpha: float = 0.05) -> float:
    """The smallest d that ``seeds`` per arm detect at ``power`` (seeds_for's inverse)."""
    from scipy.stats import norm

    return (norm.ppf(1 - alpha / 2) + norm.ppf(power)) * sd * math.sqrt(2 / seeds)
