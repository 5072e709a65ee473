"""The iBLF closed forms and the ψ/φ functions against quadrature and finite differences (SPEC §7.1)."""

from __future__ import annotations

import numpy as np
import pytest

from sulpes.controllers.iblf import b_term, kernel, phi_psi_x, psi_z, v_b1, v_b2

NODES, WEIGHTS = np.polynomial.legendre.leggauss(80)


def quad_v1(z, lo, up):
    """V_b1 = ∫_0^z σ K(σ; μ_l, μ_u) dσ by Gauss–Legendre quadrature."""
    s = 0.5 * z * (NODES + 1)
    return 0.5 * z * np.sum(WEIGHTS * s * kernel(s, lo, up))


def quad_v2(z2, a, lo, up):
    s = 0.5 * z2 * (NODES + 1)
    return 0.5 * z2 * np.sum(WEIGHTS * s * kernel(s + a, lo, up))


def random_step1(rng):
    lo, up = rng.uniform(1e-3, 1e-2, 2)
    z = rng.uniform(-0.8 * lo, 0.8 * up)
    return z, lo, up


def random_step2(rng):
    lo, up = rng.uniform(0.5, 1.5, 2)
    a = rng.uniform(-0.5 * lo, 0.5 * up)
    z2 = rng.uniform(-0.8 * (lo + a), 0.8 * (up - a))
    return z2, a, lo, up


def test_v_b1_closed_form_equals_quadrature():
    rng = np.random.default_rng(0)
    for _ in range(100):
        z, lo, up = random_step1(rng)
        assert v_b1(z, lo, up) == pytest.approx(quad_v1(z, lo, up), rel=1e-9, abs=1e-15)


def test_v_b2_closed_form_equals_quadrature():
    rng = np.random.default_rng(1)
    for _ in range(100):
        z2, a, lo, up = random_step2(rng)
        assert v_b2(z2, a, lo, up) == pytest.approx(quad_v2(z2, a, lo, up), rel=1e-9, abs=1e-15)


def test_psi_z_are_the_partial_derivatives_of_v_b1():
    rng = np.random.default_rng(2)
    for _ in range(200):
        z, lo, up = random_step1(rng)
        h = 1e-7 * lo
        dv_dl = (quad_v1(z, lo + h, up) - quad_v1(z, lo - h, up)) / (2 * h)
        dv_du = (quad_v1(z, lo, up + h) - quad_v1(z, lo, up - h)) / (2 * h)
        k = kernel(z, lo, up)
        psi_l, psi_u = psi_z(np.array(z), np.array(lo), np.array(up))
        scale = abs(z) * k + 1e-12
        assert z * psi_l + z * k * (up - z) / (lo + up) == pytest.approx(dv_dl, abs=1e-6 * scale)
        assert z * psi_u - z * k * (lo + z) / (lo + up) == pytest.approx(dv_du, abs=1e-6 * scale)
        # and b_1 collects the remainders exactly, eq. (20)
        remainder = k * (up - z) / (lo + up) * 0.3 - k * (lo + z) / (lo + up) * -0.7
        assert k * b_term(z, lo, 0.3, up, -0.7) == pytest.approx(remainder, rel=1e-12)


def test_phi_psi_x_are_the_partial_derivatives_of_v_b2():
    rng = np.random.default_rng(3)
    for _ in range(200):
        z2, a, lo, up = random_step2(rng)
        h = 1e-6
        dv_da = (quad_v2(z2, a + h, lo, up) - quad_v2(z2, a - h, lo, up)) / (2 * h)
        dv_dl = (quad_v2(z2, a, lo + h, up) - quad_v2(z2, a, lo - h, up)) / (2 * h)
        dv_du = (quad_v2(z2, a, lo, up + h) - quad_v2(z2, a, lo, up - h)) / (2 * h)
        ydot = a + z2
        k2 = kernel(ydot, lo, up)
        phi, psi_l, psi_u = phi_psi_x(np.array(z2), np.array(a), np.array(lo), np.array(up))
        tol = 1e-6 * (abs(z2) * k2 + 1e-9)
        assert z2 * k2 + z2 * phi == pytest.approx(dv_da, abs=tol)
        assert z2 * psi_l + z2 * k2 * (up - ydot) / (lo + up) == pytest.approx(dv_dl, abs=tol)
        assert z2 * psi_u - z2 * k2 * (lo + ydot) / (lo + up) == pytest.approx(dv_du, abs=tol)


def test_limits_at_zero_and_no_jump():
    lo, up = np.array(1e-3), np.array(1.2e-3)
    psi_l0, psi_u0 = psi_z(np.array(0.0), lo, up)
    assert psi_l0 == pytest.approx(-(lo + up) / lo)
    assert psi_u0 == pytest.approx((lo + up) / up)
    for z in (1e-16, 1e-14, 1e-11, 1e-9):  # below and above the 1e-12 relative threshold
        psi_l, psi_u = psi_z(np.array(z), lo, up)
        assert psi_l == pytest.approx(psi_l0, rel=1e-5)
        assert psi_u == pytest.approx(psi_u0, rel=1e-5)
    mu, a = np.array(1.0), np.array(0.3)
    phi0, pl0, pu0 = phi_psi_x(np.array(0.0), a, mu, mu)
    assert phi0 == pytest.approx(-kernel(a, mu, mu))
    assert pl0 == pytest.approx(-2 * mu / (mu + a))
    assert pu0 == pytest.approx(2 * mu / (mu - a))
    for z2 in (1e-15, 1e-10, 1e-8):
        phi, pl, pu = phi_psi_x(np.array(z2), a, mu, mu)
        np.testing.assert_allclose([phi, pl, pu], [phi0, pl0, pu0], rtol=1e-6)


def test_kernel_is_at_least_four_and_blows_up_at_the_bounds():
    x = np.linspace(-0.999e-3, 1.1988e-3, 1001)
    k = kernel(x, 1e-3, 1.2e-3)
    assert np.all(k >= 4 - 1e-12)
    assert k[0] > 500 and k[-1] > 500
