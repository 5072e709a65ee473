from __future__ import annotations

import numpy as np
import pytest

from sulpes.controllers import Funnel, FunnelParams, GaussianRbf, Lens, LensParams
from sulpes.errors import ConfigError


def test_funnel_values_and_derivatives():
    funnel = Funnel(FunnelParams(), 2)
    start, late = funnel.at(0.0), funnel.at(50.0)
    np.testing.assert_allclose(start.lower, [0.01, 0.01])
    np.testing.assert_allclose(start.upper, [0.01, 0.01])
    np.testing.assert_allclose(late.lower, [1e-3, 1e-3])
    np.testing.assert_allclose(late.upper, [1.2e-3, 1.3e-3])
    t, h = 0.7, 1e-6
    a, b, m = funnel.at(t + h), funnel.at(t - h), funnel.at(t)
    np.testing.assert_allclose(m.dlower, (a.lower - b.lower) / (2 * h), rtol=1e-6)
    np.testing.assert_allclose(m.dupper, (a.upper - b.upper) / (2 * h), rtol=1e-6)
    np.testing.assert_allclose(m.ddlower, (a.dlower - b.dlower) / (2 * h), rtol=1e-6)
    np.testing.assert_allclose(m.ddupper, (a.dupper - b.dupper) / (2 * h), rtol=1e-6)
    batch = funnel.at(np.array([0.0, 0.7]))
    assert batch.upper.shape == (2, 2)
    np.testing.assert_allclose(batch.upper[1], m.upper)


def test_funnel_ratio_flags_violations():
    funnel = Funnel(FunnelParams(), 2)
    t = np.array([0.0, 50.0])
    z1 = np.array([[0.005, -0.02], [1.3e-3, -0.5e-3]])
    np.testing.assert_allclose(funnel.ratio(t, z1), [[0.5, 2.0], [1.3e-3 / 1.2e-3, 0.5]])


def test_widening_funnel_is_rejected():
    with pytest.raises(ConfigError, match="must not widen"):
        Funnel(FunnelParams(lower_final=0.02), 2)


@pytest.mark.parametrize("shape", ["A", "B"])
def test_lens_shape_and_derivative(shape):
    lens = Lens(LensParams(shape=shape), 2)
    z = np.array([0.0, 0.0])
    mu, dmu, clamped = lens.bound(z)
    np.testing.assert_allclose(mu, [1.5, 1.0])
    np.testing.assert_allclose(dmu, 0.0)
    assert not clamped.any()
    z, h = np.array([2e-3, -3e-3]), 1e-9
    mu, dmu, _ = lens.bound(z)
    fd = (lens.bound(z + h)[0] - lens.bound(z - h)[0]) / (2 * h)
    np.testing.assert_allclose(dmu, fd, rtol=1e-6)
    edge = lens.bound(np.array([6e-3, 9e-3]))[0]
    if shape == "A":
        np.testing.assert_allclose(lens.true_bound(np.array([6e-3, 9e-3])), 0.0)
    else:
        np.testing.assert_allclose(edge, np.array([1.5, 1.0]) * np.cos(1.0), rtol=1e-12)


def test_lens_clamp_is_reported_and_keeps_the_bound_positive():
    lens = Lens(LensParams(), 2)
    mu, _, clamped = lens.bound(np.array([5.99e-3, 0.02]))
    assert clamped.tolist() == [True, True]
    assert np.all(mu > 0)
    ratio = lens.ratio(np.array([[0.0, 0.02]]), np.array([[0.75, 0.1]]))
    assert ratio[0, 0] == pytest.approx(0.5) and np.isinf(ratio[0, 1])


def test_rbf_layer():
    rbf = GaussianRbf([1.0, 2.0], nodes=11)
    np.testing.assert_allclose(rbf.centers[:, 0], np.linspace(-2, 2, 11))
    q = rbf(np.array([[0.0, 0.0], [0.4, 0.8]]))
    assert q.shape == (2, 11)
    assert q[0, 5] == pytest.approx(1.0)            # at the middle centre
    assert q[1, 6] == pytest.approx(1.0)            # normalised input (0.4, 0.4) sits on node 6
    assert q[0, 4] == pytest.approx(np.exp(-(2 * 0.16) / 4))
    assert np.all((q > 0) & (q <= 1))
    with pytest.raises(ConfigError, match="rbf.scales"):
        GaussianRbf([1.0, 0.0])
    with pytest.raises(ConfigError, match="rbf.nodes"):
        GaussianRbf([1.0], nodes=1)


@pytest.mark.parametrize("shape", ["A", "B"])
def test_lens_true_bound_is_the_guarded_bound_where_open_and_zero_where_closed(shape):
    """The metrics' bound (no guard) is lens_bound's μ_x wherever the guard does not clamp,
    follows μ_a cos(scale·z) up to the closing point, and is zero beyond it."""
    n = 2
    lens = Lens(LensParams(shape=shape), n)
    closing = (np.pi / 2) / lens.scale  # |z_1| where the cosine reaches zero
    z = np.linspace(-1.5, 1.5, 601)[:, None] * closing[None, :]
    true = lens.true_bound(z)
    mu, _, clamped = lens.bound(z)
    np.testing.assert_array_equal(true[~clamped], mu[~clamped])
    inside = np.abs(z) < closing
    np.testing.assert_allclose(true[inside], (lens.amplitude * np.cos(lens.scale * z))[inside],
                               rtol=0, atol=1e-15)
    assert np.all(true[~inside] == 0.0) and np.any(~inside) and np.any(clamped & inside)
    np.testing.assert_array_equal(lens.true_bound(z[7]), true[7])  # one sample, shape (n,)


@pytest.mark.parametrize("d,nodes,spread,width", [(6, 11, 0.4, None), (17, 11, 0.4, None),
                                                  (3, 7, -0.25, None), (2, 2, 1.0, None),
                                                  (4, 5, 0.0, None), (1, 2, 3.0, 1e-3),
                                                  (2, 5, 1.0, 1e-3)])
def test_rbf_features_equal_the_gaussians_written_out(d, nodes, spread, width):
    # the recurrence from the peak node gives q_j = exp(−‖X̄ − c_j·1_d‖² / b²) node by node,
    # near the peak, far from it, beyond the outermost centres (by 1e100 too), for a NaN and
    # for an input so large that its square overflows
    rng = np.random.default_rng(d * nodes)
    # (a width so narrow that the fall per node underflows takes the exponentials)
    rbf = GaussianRbf(rng.uniform(0.3, 4.0, d), nodes=nodes, spread=spread,
                      width_squared=width)
    inputs = [rng.normal(0.0, scale, d) + rng.normal(0.0, scale)
              for scale in (0.01, 0.5, 2.0, 10.0, 300.0) for _ in range(200)]
    inputs += [np.full(d, np.nan), np.full(d, 1e200), np.full(d, 1e100), np.full(d, -1e100)]
    x = np.array(inputs)
    normalised = x / rbf.scales
    with np.errstate(invalid="ignore", over="ignore"):
        expected = np.exp(-((normalised[:, None, :] - rbf.centers[None]) ** 2).sum(-1)
                          / rbf.width_squared)
    got = rbf(x)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(expected))
    finite = ~np.isnan(expected)
    # (a narrow width scales the rounding of the squared distance by 1/b²)
    np.testing.assert_allclose(got[finite], expected[finite],
                               rtol=1e-12 if width is None else 1e-10, atol=1e-300)
