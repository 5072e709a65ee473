"""Time-delay estimation recovers the lumped term of the ultra-local model (SPEC §6)."""

from __future__ import annotations

import numpy as np

from sulpes.controllers import TimeDelayEstimator


def test_tde_recovers_a_known_lumped_term():
    # ÿ = F(t) + α u with F(t) = 3 sin(5t) + 0.5, u a bounded input held over each period.
    alpha, h = 1.0, 1e-4
    F = lambda t: 3 * np.sin(5 * t) + 0.5  # noqa: E731
    tde = TimeDelayEstimator(np.array([alpha]))
    v, t = 0.0, 0.0
    errors = []
    for k in range(20000):
        f_hat = tde.estimate(np.array([v]), h)
        if k > 0:
            # The estimate is the mean of F over the last interval, i.e. F at its middle.
            errors.append(abs(f_hat[0] - F(t - h / 2)))
        u = np.array([np.cos(17 * t)])
        tde.commit(np.array([v]), u)
        # exact integration of ÿ = F + α u over [t, t+h] (u constant)
        v += (-3 / 5 * (np.cos(5 * (t + h)) - np.cos(5 * t)) + 0.5 * h) + alpha * u[0] * h
        t += h
    assert max(errors) < 1e-6


def test_first_estimate_is_zero():
    tde = TimeDelayEstimator(np.array([1.0, 1.0]))
    np.testing.assert_array_equal(tde.estimate(np.array([0.3, -0.2]), 1e-4), [0.0, 0.0])
