"""Physics tests with teeth: every formula of `moisac.physics` against an independent hand computation.

The expected values are computed here, in the most literal way (explicit Python loops, `math`/`cmath`,
`np.kron`, explicit `diag(Phi)` matrices, the equations of `docs/model.md` and the paper as
written). No expected value is computed by another function of `moisac.physics`.

Equation numbers refer to the seed paper; section names to docs/model.md ("Geometry", "Array responses",
"Channels", "Objectives", "Typical magnitudes").
"""

from __future__ import annotations

import cmath
import math

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from moisac import physics as ph
from moisac.scenario import UAV, Scenario

PI = math.pi


# ----------------------------------------------------------------------------------------------
# Literal reference implementations (pure Python loops; independent of moisac.physics)
# ----------------------------------------------------------------------------------------------


def lit_ula(M: int, u: float) -> np.ndarray:
    """a_M(u)[m] = exp(-j pi m u), m = 0..M-1, one element at a time."""
    return np.array([cmath.exp(-1j * PI * m * u) for m in range(M)], dtype=complex)


def lit_upa(Lx: int, Ly: int, kx: float, ky: float) -> np.ndarray:
    """b(k)[lx*Ly + ly] = exp(-j pi lx kx) exp(-j pi ly ky), y index fastest."""
    out = np.zeros(Lx * Ly, dtype=complex)
    for lx in range(Lx):
        for ly in range(Ly):
            out[lx * Ly + ly] = cmath.exp(-1j * PI * lx * kx) * cmath.exp(-1j * PI * ly * ky)
    return out


def lit_unit(p_from, p_to) -> tuple[float, tuple[float, float, float]]:
    """Distance and unit direction from p_from towards p_to, coordinate by coordinate."""
    dx, dy, dz = (float(p_to[0]) - float(p_from[0]), float(p_to[1]) - float(p_from[1]),
                  float(p_to[2]) - float(p_from[2]))
    d = math.sqrt(dx * dx + dy * dy + dz * dz)
    return d, (dx / d, dy / d, dz / d)


def lit_channels(sc: Scenario, q_r, nlos=None) -> dict:
    """docs/model.md "Channels", element by element, for one UAV position q_r (3,).

    nlos (N, M) is g_N; None gives the LoS mean of the direct links.
    """
    M, Lx, Ly, N = sc.M, sc.irs.lx, sc.irs.ly, sc.N
    L = Lx * Ly
    c = sc.channel
    q_b = sc.bs.position
    eta = c.rician_factor

    d_br, k_br = lit_unit(q_b, q_r)  # k_{b->r}
    _, k_rb = lit_unit(q_r, q_b)  # k_{r->b}
    alpha_b = lit_ula(M, k_br[0])
    alpha_br = lit_upa(Lx, Ly, k_rb[0], k_rb[1])
    beta_br = c.L0 / d_br ** c.iota_br
    H_br = np.zeros((L, M), dtype=complex)
    for l in range(L):
        for m in range(M):
            H_br[l, m] = math.sqrt(beta_br) * alpha_br[l] * alpha_b[m].conjugate()

    h_ru = np.zeros((N, L), dtype=complex)
    h_bu = np.zeros((N, M), dtype=complex)
    for n, q_u in enumerate(sc.users.positions):
        d_ru, k_ru = lit_unit(q_r, q_u)
        a_ru = lit_upa(Lx, Ly, k_ru[0], k_ru[1])
        for l in range(L):
            h_ru[n, l] = math.sqrt(c.L0 / d_ru ** c.iota_ru) * a_ru[l]
        d_bu, k_bu = lit_unit(q_b, q_u)
        g_L = lit_ula(M, k_bu[0])
        for m in range(M):
            val = math.sqrt(eta / (eta + 1)) * g_L[m]
            if nlos is not None:
                val += math.sqrt(1 / (eta + 1)) * complex(nlos[n][m])
            h_bu[n, m] = math.sqrt(c.L0 / d_bu ** c.iota_bu) * val

    _, k_rg = lit_unit(q_r, sc.geometry.target)
    b = lit_upa(Lx, Ly, k_rg[0], k_rg[1])
    return dict(H_br=H_br, h_ru=h_ru, h_bu=h_bu, b=b, alpha_br=alpha_br, alpha_b=alpha_b,
                beta_br=beta_br, d_br=d_br)


def lit_composite(h_bu_n, h_ru_n, theta, H_br) -> np.ndarray:
    """Eq. 7: h~_n = h_bu_n^H + h_ru_n^H Phi H_br, with an explicit diagonal matrix Phi."""
    Phi = np.diag([cmath.exp(1j * t) for t in theta])
    return h_bu_n.conj() + h_ru_n.conj() @ Phi @ H_br


def lit_sinr(H, W, sigma2) -> list[float]:
    """Eq. 11 as written: loops over n and i != n."""
    N = H.shape[0]
    out = []
    for n in range(N):
        sig = abs(complex(np.dot(H[n], W[:, n]))) ** 2
        interf = 0.0
        for i in range(N):
            if i != n:
                interf += abs(complex(np.dot(H[n], W[:, i]))) ** 2
        out.append(sig / (interf + sigma2))
    return out


def lit_gain(b, theta, H_br, W) -> complex:
    """Eq. 14 as written: b^H Phi H_br (sum_n w_n w_n^H) H_br^H Phi^H b."""
    Phi = np.diag([cmath.exp(1j * t) for t in theta])
    M, N = W.shape
    R = np.zeros((M, M), dtype=complex)
    for n in range(N):
        R += np.outer(W[:, n], W[:, n].conj())
    return complex(b.conj() @ Phi @ H_br @ R @ H_br.conj().T @ Phi.conj().T @ b)


def lit_power(v: float, u: UAV) -> float:
    """Eq. 16 without t_d, as printed in the paper."""
    return (u.p_a * (1 + 3 * v ** 2 / u.v_tip ** 2)
            + u.p_b * (math.sqrt(1 + v ** 4 / (4 * u.v_a ** 4)) - v ** 2 / (2 * u.v_a ** 2)) ** 0.5
            + 0.5 * u.d_0 * u.rho * u.solidity * u.disc_area * v ** 3)


def crandn(rng: np.random.Generator, shape) -> np.ndarray:
    return rng.standard_normal(shape) + 1j * rng.standard_normal(shape)


def full_power_W(rng, shape, p_max) -> np.ndarray:
    """Random complex W (..., M, N) scaled to ||W||_F^2 = p_max."""
    W = crandn(rng, shape)
    return W * np.sqrt(p_max / (np.abs(W) ** 2).sum(axis=(-2, -1), keepdims=True))


def assert_close(actual, expected, rtol=1e-12):
    """Relative to the largest magnitude of the expected array (entries may span decades)."""
    actual = np.asarray(actual)
    expected = np.asarray(expected)
    assert actual.shape == expected.shape, (actual.shape, expected.shape)
    scale = max(np.max(np.abs(expected)), 1e-300)
    err = np.max(np.abs(actual - expected)) if actual.size else 0.0
    assert err <= rtol * scale, f"max abs err {err:.3e} > {rtol:.0e} * {scale:.3e}"


@pytest.fixture(scope="module")
def sc() -> Scenario:
    return Scenario()


# ----------------------------------------------------------------------------------------------
# 1. ULA response
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("M", [1, 2, 4, 7])
@pytest.mark.parametrize("u", [0.0, 0.37, -0.81, 1.0, -1.0])
def test_ula_response_elementwise(M, u):
    """docs/model.md "Array responses": a_M(u)[m] = exp(-j pi m u), m = 0..M-1."""
    a = ph.ula_response(M, u)
    assert a.shape == (M,)
    assert a.dtype == np.complex128
    for m in range(M):
        expected = complex(math.cos(PI * m * u), -math.sin(PI * m * u))
        assert abs(a[m] - expected) < 1e-13


def test_ula_response_large_array_accuracy():
    """a_M(u) stays exact to rounding for a long array (M = 256): no drift of the phase recursion."""
    for u in (0.123456789, -0.987654321, 0.5 + 1e-9):
        a = ph.ula_response(256, u)
        for m in range(256):
            assert abs(a[m] - cmath.exp(-1j * PI * m * u)) < 1e-12


def test_ula_response_batch():
    """a_M(u) broadcasts over a (2, 3) batch of u: shape (2, 3, M), each entry its own response."""
    u = np.array([[0.1, -0.4, 0.9], [0.0, 0.73, -1.0]])
    a = ph.ula_response(5, u)
    assert a.shape == (2, 3, 5)
    for i in range(2):
        for j in range(3):
            assert_close(a[i, j], lit_ula(5, u[i, j]), rtol=1e-13)


def test_ula_response_single_element():
    """M = 1: the response is exactly 1 whatever u (the reference element m = 0)."""
    a = ph.ula_response(1, np.array([[0.3, -0.7, 1.0], [0.0, 0.5, -0.2]]))
    assert a.shape == (2, 3, 1)
    assert np.all(a == 1.0)
    assert ph.ula_response(1, 0.42).shape == (1,)


# ----------------------------------------------------------------------------------------------
# 2. UPA response
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("Lx,Ly", [(2, 3), (3, 2), (4, 4), (1, 5), (5, 1)])
def test_upa_response_kron_and_order(Lx, Ly):
    """docs/model.md: b(k) = a_Lx(k_x) kron a_Ly(k_y), element l = lx*Ly + ly (y fastest)."""
    kx, ky = 0.31, -0.57
    b = ph.upa_response(Lx, Ly, kx, ky)
    assert b.shape == (Lx * Ly,)
    assert_close(b, np.kron(lit_ula(Lx, kx), lit_ula(Ly, ky)), rtol=1e-13)
    for lx in range(Lx):
        for ly in range(Ly):
            expected = cmath.exp(-1j * PI * (lx * kx + ly * ky))
            assert abs(b[lx * Ly + ly] - expected) < 1e-13


def test_upa_response_not_transposed():
    """Non-square Lx=2, Ly=3 with k_x != k_y: element 1 is (lx=0, ly=1), element 3 is (lx=1, ly=0)."""
    kx, ky = 0.2, 0.7
    b = ph.upa_response(2, 3, kx, ky)
    assert abs(b[1] - cmath.exp(-1j * PI * ky)) < 1e-14
    assert abs(b[3] - cmath.exp(-1j * PI * kx)) < 1e-14
    assert abs(b[5] - cmath.exp(-1j * PI * (kx + 2 * ky))) < 1e-14


def test_upa_response_batch():
    """b(k) broadcasts over a (2, 3) batch of (k_x, k_y): shape (2, 3, Lx*Ly)."""
    rng = np.random.default_rng(1)
    kx = rng.uniform(-1, 1, (2, 3))
    ky = rng.uniform(-1, 1, (2, 3))
    b = ph.upa_response(2, 3, kx, ky)
    assert b.shape == (2, 3, 6)
    for i in range(2):
        for j in range(3):
            assert_close(b[i, j], np.kron(lit_ula(2, kx[i, j]), lit_ula(3, ky[i, j])), rtol=1e-13)


# ----------------------------------------------------------------------------------------------
# 3. Channels
# ----------------------------------------------------------------------------------------------


def _check_channels(ch, ref, rtol=1e-12):
    for name in ("H_br", "h_ru", "h_bu", "b", "alpha_br", "alpha_b"):
        assert_close(getattr(ch, name), ref[name], rtol=rtol)
    assert np.allclose(ch.beta_br, ref["beta_br"], rtol=rtol, atol=0)


def test_channels_hand_numbers_above_bs(sc):
    """Eq. 2 with numbers by hand: UAV right above the BS, k_{b->r} = (0, 0, 1), d_br = 30 m,
    so alpha_b = 1, alpha_br = 1 and H_br = sqrt(1e-3 / 30^2.2) * ones(L, M)."""
    ch = ph.channels(sc, np.array([100.0, 150.0, 40.0]), None)
    amp = math.sqrt(1e-3 / 30.0 ** 2.2)
    assert np.allclose(ch.alpha_b, np.ones(4), rtol=0, atol=1e-15)
    assert np.allclose(ch.alpha_br, np.ones(16), rtol=0, atol=1e-15)
    assert np.allclose(ch.H_br, amp * np.ones((16, 4)), rtol=1e-13, atol=0)
    assert math.isclose(float(ch.beta_br), 1e-3 / 30.0 ** 2.2, rel_tol=1e-13)


def test_channels_hand_numbers_345_triangle(sc):
    """Eq. 2 with a 3-4-5 triangle: UAV at (140, 150, 40), BS at (100, 150, 10): d_br = 50 m,
    k_{b->r} = (0.8, 0, 0.6). alpha_b[m] = exp(-j 0.8 pi m); alpha_br = b(k_{r->b}) with
    k_{r->b} = (-0.8, 0, -0.6), i.e. element (lx, ly) = exp(+j 0.8 pi lx), independent of ly."""
    ch = ph.channels(sc, np.array([140.0, 150.0, 40.0]), None)
    amp = math.sqrt(1e-3 / 50.0 ** 2.2)
    for m in range(4):
        assert abs(ch.alpha_b[m] - cmath.exp(-0.8j * PI * m)) < 1e-13
    for lx in range(4):
        for ly in range(4):
            assert abs(ch.alpha_br[lx * 4 + ly] - cmath.exp(0.8j * PI * lx)) < 1e-13
            for m in range(4):
                expected = amp * cmath.exp(0.8j * PI * lx) * cmath.exp(0.8j * PI * m)
                assert abs(ch.H_br[lx * 4 + ly, m] - expected) < 1e-13 * amp


def test_channels_vs_model_literal(sc):
    """docs/model.md "Channels" / Eqs. 1, 2, 4, 14 at a hand-chosen UAV position, with a known g_N."""
    q_r = np.array([61.5, 243.0, 40.0])
    rng = np.random.default_rng(7)
    g_N = (rng.standard_normal((3, 4)) + 1j * rng.standard_normal((3, 4))) / math.sqrt(2)
    ch = ph.channels(sc, q_r, None, nlos=g_N)
    assert ch.H_br.shape == (16, 4) and ch.h_ru.shape == (3, 16) and ch.h_bu.shape == (3, 4)
    assert ch.b.shape == (16,) and ch.alpha_br.shape == (16,) and ch.alpha_b.shape == (4,)
    _check_channels(ch, lit_channels(sc, q_r, g_N))
    # An rng passed alongside nlos must not override the given g_N.
    ch2 = ph.channels(sc, q_r, np.random.default_rng(0), nlos=g_N)
    assert_close(ch2.h_bu, ch.h_bu, rtol=1e-15)


def test_channels_rng_none_is_los_mean(sc):
    """rng=None (no nlos): h_bu_n = sqrt(L0/d^iota_bu) sqrt(eta/(eta+1)) g_L_n, the mean of Eq. 1."""
    q_r = np.array([222.0, 35.0, 40.0])
    ch = ph.channels(sc, q_r, None)
    ref = lit_channels(sc, q_r, None)
    _check_channels(ch, ref)
    # eta = 1: exactly 1/sqrt(2) of the LoS-only amplitude sqrt(L0/d^4.6) on every antenna.
    for n, q_u in enumerate(sc.users.positions):
        d_bu = math.dist(sc.bs.position, q_u)
        assert np.allclose(np.abs(ch.h_bu[n]), math.sqrt(1e-3 / d_bu ** 4.6) / math.sqrt(2), rtol=1e-13, atol=0)


def test_channels_rank_one(sc):
    """Eq. 2: H_br = sqrt(beta) alpha_br alpha_b^H is rank one with ||H_br||_2 = sqrt(beta L M)."""
    rng = np.random.default_rng(3)
    for _ in range(5):
        q_r = np.array([*rng.uniform(0, 300, 2), 40.0])
        ch = ph.channels(sc, q_r, None)
        s = np.linalg.svd(ch.H_br, compute_uv=False)
        d_br = math.dist(sc.bs.position, q_r)
        assert math.isclose(s[0], math.sqrt(1e-3 / d_br ** 2.2 * 16 * 4), rel_tol=1e-12)
        assert np.all(s[1:] < 1e-12 * s[0])


def test_channels_overridden_scenario():
    """Changed fields flow through: M = 5, IRS 2 x 3, iota_bu = 3, other L0, eta, exponents,
    BS, two users and target; shapes (L, M) = (6, 5) and values equal the literal model."""
    sc = Scenario().with_overrides({
        "bs.antennas": 5, "irs.lx": 2, "irs.ly": 3, "channel.iota_bu": 3.0,
        "channel.iota_br": 2.5, "channel.iota_ru": 2.0, "channel.L0": 2e-3,
        "channel.rician_factor": 3.0, "bs.position": [50.0, 80.0, 15.0],
        "users.positions": [[10.0, 20.0, 0.0], [250.0, 280.0, 1.5]],
        "geometry.target": [290.0, 10.0, 0.0],
    })
    q_r = np.array([123.0, 45.0, 40.0])
    rng = np.random.default_rng(11)
    g_N = (rng.standard_normal((2, 5)) + 1j * rng.standard_normal((2, 5))) / math.sqrt(2)
    ch = ph.channels(sc, q_r, None, nlos=g_N)
    assert ch.H_br.shape == (6, 5)
    assert ch.h_ru.shape == (2, 6)
    assert ch.h_bu.shape == (2, 5)
    assert ch.b.shape == (6,) and ch.alpha_br.shape == (6,) and ch.alpha_b.shape == (5,)
    _check_channels(ch, lit_channels(sc, q_r, g_N))
    _check_channels(ph.channels(sc, q_r, None), lit_channels(sc, q_r, None))
    # The default scenario must give different numbers (the overrides are really used).
    assert not np.allclose(ph.channels(Scenario(), q_r, None).h_bu[:2, :4], ch.h_bu[:, :4])


def test_channels_scenario_batch():
    """A sequence of same-shape scenarios is a batch: entry i equals channels(scenario_i)."""
    scs = [Scenario(), Scenario().with_overrides({"channel.iota_bu": 3.3, "bs.position": [120.0, 100.0, 20.0],
                                                  "channel.rician_factor": 0.5})]
    q_r = np.array([[30.0, 40.0, 40.0], [200.0, 260.0, 40.0]])
    g_N = crandn(np.random.default_rng(5), (2, 3, 4)) / math.sqrt(2)
    ch = ph.channels(scs, q_r, None, nlos=g_N)
    assert ch.H_br.shape == (2, 16, 4) and ch.h_bu.shape == (2, 3, 4)
    for i in range(2):
        ref = lit_channels(scs[i], q_r[i], g_N[i])
        for name in ("H_br", "h_ru", "h_bu", "b", "alpha_br", "alpha_b"):
            assert_close(getattr(ch, name)[i], ref[name])


def test_channels_nlos_statistics(sc):
    """Eq. 1: g_N ~ CN(0, I_M). Recover g_N from channels(..., rng) over 600k complex samples and check
    E g = 0, E|g|^2 = 1, E g^2 = 0 (circular), Re/Im variances 1/2, E g_m g_m'^* = 0, each within
    5 standard errors (SE = 1/sqrt(n) for these unit-variance statistics)."""
    K = 50_000
    q_u = np.broadcast_to(np.array(sc.users.positions), (K, 3, 3))
    ch = ph.channels(sc, np.array([80.0, 200.0, 40.0]), np.random.default_rng(2024), q_u=q_u)
    assert ch.h_bu.shape == (K, 3, 4)
    ref = lit_channels(sc, (80.0, 200.0, 40.0), None)  # LoS mean
    g = np.empty((K, 3, 4), dtype=complex)
    for n, q in enumerate(sc.users.positions):
        scale = math.sqrt(1e-3 / math.dist(sc.bs.position, q) ** 4.6) * math.sqrt(1 / 2)
        g[:, n, :] = (ch.h_bu[:, n, :] - ref["h_bu"][n]) / scale
    x = g.ravel()
    n = x.size
    tol = 5 / math.sqrt(n)
    assert abs(x.mean()) < tol * math.sqrt(1.0)  # |mean| of CN(0, 1/n): SE 1/sqrt(n)
    assert abs(np.mean(np.abs(x) ** 2) - 1) < tol  # |g|^2 ~ Exp(1): SD 1
    assert abs(np.mean(x * x)) < tol  # pseudo-variance of a circular variable
    assert abs(np.mean(x.real ** 2) - 0.5) < tol  # Re^2 has SD 0.5 * sqrt(2) < 1
    assert abs(np.mean(x.imag ** 2) - 0.5) < tol
    for m, mp in ((0, 1), (1, 3), (0, 3)):
        assert abs(np.mean(g[..., m] * g[..., mp].conj())) < 5 / math.sqrt(g[..., m].size)
    # Fresh draws every call (every slot), reproducible from the seed.
    q = np.array([80.0, 200.0, 40.0])
    a = ph.channels(sc, q, np.random.default_rng(9)).h_bu
    b = ph.channels(sc, q, np.random.default_rng(9)).h_bu
    rng = np.random.default_rng(9)
    c1 = ph.channels(sc, q, rng).h_bu
    c2 = ph.channels(sc, q, rng).h_bu
    assert np.array_equal(a, b) and np.array_equal(a, c1)
    assert not np.allclose(c1, c2)


def test_draw_nlos_statistics():
    """draw_nlos gives CN(0, 1): 200k x 3 samples, E g = 0, E|g|^2 = 1, E g^2 = 0 within 5 SE."""
    x = ph.draw_nlos(np.random.default_rng(123), (200_000, 3))
    assert x.shape == (200_000, 3) and x.dtype == np.complex128
    x = x.ravel()
    tol = 5 / math.sqrt(x.size)
    assert abs(x.mean()) < tol
    assert abs(np.mean(np.abs(x) ** 2) - 1) < tol
    assert abs(np.mean(x * x)) < tol


def test_channels_batch_2x3(sc):
    """channels broadcasts over a (2, 3) batch of UAV positions: shapes (2, 3, ...) and values."""
    rng = np.random.default_rng(4)
    q_r = np.concatenate([rng.uniform(0, 300, (2, 3, 2)), np.full((2, 3, 1), 40.0)], axis=-1)
    g_N = crandn(rng, (2, 3, 3, 4)) / math.sqrt(2)
    ch = ph.channels(sc, q_r, None, nlos=g_N)
    assert ch.H_br.shape == (2, 3, 16, 4) and ch.h_ru.shape == (2, 3, 3, 16)
    assert ch.h_bu.shape == (2, 3, 3, 4) and ch.b.shape == (2, 3, 16) and ch.beta_br.shape == (2, 3)
    for i in range(2):
        for j in range(3):
            ref = lit_channels(sc, q_r[i, j], g_N[i, j])
            for name in ("H_br", "h_ru", "h_bu", "b", "alpha_br", "alpha_b"):
                assert_close(getattr(ch, name)[i, j], ref[name])
    ch_los = ph.channels(sc, q_r, None)
    assert ch_los.h_bu.shape == (2, 3, 3, 4)  # the LoS mean is broadcast to the batch too
    assert ph.channels(sc, q_r, rng).h_bu.shape == (2, 3, 3, 4)


# ----------------------------------------------------------------------------------------------
# 4. Composite channel
# ----------------------------------------------------------------------------------------------


def test_composite_channel_literal():
    """Eq. 7: h~_n = h_bu_n^H + h_ru_n^H diag(e^{j theta}) H_br, per user, over a (2, 3) batch."""
    rng = np.random.default_rng(10)
    B, N, M, L = (2, 3), 3, 4, 6
    h_bu, h_ru, H_br = crandn(rng, B + (N, M)), crandn(rng, B + (N, L)), crandn(rng, B + (L, M))
    theta = rng.uniform(0, 2 * PI, B + (L,))
    H = ph.composite_channel(h_bu, h_ru, theta, H_br)
    assert H.shape == B + (N, M)
    for i in range(2):
        for j in range(3):
            for n in range(N):
                assert_close(H[i, j, n], lit_composite(h_bu[i, j, n], h_ru[i, j, n], theta[i, j], H_br[i, j]))


def test_composite_channel_conjugation():
    """Eq. 7 uses h_bu^H and h_ru^H (conjugates): with theta = 0, H_br = I, h~ = conj(h_bu + h_ru)."""
    h_bu = np.array([[1 + 2j, 3 - 1j]])
    h_ru = np.array([[0.5j, -2.0]])
    H = ph.composite_channel(h_bu, h_ru, np.zeros(2), np.eye(2, dtype=complex))
    assert np.allclose(H, [[1 - 2j - 0.5j, 3 + 1j - 2.0]], rtol=0, atol=1e-15)


# ----------------------------------------------------------------------------------------------
# 5. SINR and sum rate
# ----------------------------------------------------------------------------------------------


def test_sinr_and_sum_rate_literal():
    """Eq. 11 (SINR) and Eqs. 10/17 (R^U = sum_n log2(1 + SINR_n)) with random complex H, W, batch (5,)."""
    rng = np.random.default_rng(20)
    N, M = 3, 4
    H = crandn(rng, (5, N, M)) * 1e-5
    W = crandn(rng, (5, M, N)) * 0.3
    sigma2 = 1e-12
    g = ph.sinr(H, W, sigma2)
    R = ph.sum_rate(H, W, sigma2)
    assert g.shape == (5, N) and R.shape == (5,)
    for s in range(5):
        ref = lit_sinr(H[s], W[s], sigma2)
        assert_close(g[s], ref)
        assert math.isclose(R[s], sum(math.log2(1 + x) for x in ref), rel_tol=1e-12)
        assert math.isclose(R[s], float(np.sum(np.log2(1 + g[s]))), rel_tol=1e-13)
    # A noise power per batch entry broadcasts.
    sig = np.array([1e-12, 1e-11, 1e-10, 1e-13, 2e-12])
    g2 = ph.sinr(H, W, sig)
    for s in range(5):
        assert_close(g2[s], lit_sinr(H[s], W[s], sig[s]))


def test_sinr_interference_matters():
    """Eq. 11: the denominator sums |h~_n w_i|^2 over i != n (row n of H, column i of W), not over n."""
    H = np.array([[1.0, 0.0], [0.0, 2.0]], dtype=complex)
    W = np.array([[1.0, 0.5], [0.25, 1.0]], dtype=complex)  # column n is w_n
    g = ph.sinr(H, W, 0.1)
    # user 0: signal |1*1|^2 = 1, interference |1*0.5|^2 = 0.25; user 1: signal |2*1|^2 = 4, interf |2*0.25|^2
    assert np.allclose(g, [1 / (0.25 + 0.1), 4 / (0.25 + 0.1)], rtol=1e-14)


def test_sinr_single_user_no_interference():
    """N = 1: SINR = |h~ w|^2 / sigma^2 (no interference term)."""
    rng = np.random.default_rng(21)
    H = crandn(rng, (1, 4))
    W = crandn(rng, (4, 1))
    g = ph.sinr(H, W, 0.7)
    assert g.shape == (1,)
    assert math.isclose(g[0], abs(complex(np.dot(H[0], W[:, 0]))) ** 2 / 0.7, rel_tol=1e-13)
    assert math.isclose(ph.sum_rate(H, W, 0.7), math.log2(1 + g[0]), rel_tol=1e-13)


def test_sinr_sum_rate_batch_2x3():
    """sinr / sum_rate broadcast over a (2, 3) batch."""
    rng = np.random.default_rng(22)
    H, W = crandn(rng, (2, 3, 3, 4)), crandn(rng, (2, 3, 4, 3))
    g, R = ph.sinr(H, W, 0.5), ph.sum_rate(H, W, 0.5)
    assert g.shape == (2, 3, 3) and R.shape == (2, 3)
    for i in range(2):
        for j in range(3):
            ref = lit_sinr(H[i, j], W[i, j], 0.5)
            assert_close(g[i, j], ref)
            assert math.isclose(R[i, j], sum(math.log2(1 + x) for x in ref), rel_tol=1e-12)


# ----------------------------------------------------------------------------------------------
# 6. Beampattern gain
# ----------------------------------------------------------------------------------------------


def test_beampattern_gain_literal():
    """Eq. 14: G = b^H Phi H_br (sum_n w_n w_n^H) H_br^H Phi^H b: real, >= 0, over a (2, 3) batch."""
    rng = np.random.default_rng(30)
    B, L, M, N = (2, 3), 6, 4, 3
    b, H_br, W = crandn(rng, B + (L,)), crandn(rng, B + (L, M)), crandn(rng, B + (M, N))
    theta = rng.uniform(0, 2 * PI, B + (L,))
    G = ph.beampattern_gain(b, theta, H_br, W)
    assert G.shape == B
    assert np.isrealobj(G) and np.all(G >= 0)
    for i in range(2):
        for j in range(3):
            ref = lit_gain(b[i, j], theta[i, j], H_br[i, j], W[i, j])
            assert abs(ref.imag) < 1e-12 * abs(ref.real)
            assert math.isclose(G[i, j], ref.real, rel_tol=1e-12)
            # the equivalent sum_n |b^H Phi H_br w_n|^2 form of docs/model.md
            Phi = np.diag(np.exp(1j * theta[i, j]))
            alt = sum(abs(complex(b[i, j].conj() @ Phi @ H_br[i, j] @ W[i, j][:, n])) ** 2 for n in range(N))
            assert math.isclose(G[i, j], alt, rel_tol=1e-12)


def test_beampattern_gain_single_element():
    """L = M = N = 1: G = |conj(b) e^{j theta} h w|^2 = |b|^2 |h|^2 |w|^2 (phases cancel in modulus)."""
    G = ph.beampattern_gain(np.array([2j]), np.array([1.3]), np.array([[0.5 - 0.5j]]), np.array([[3.0 + 0j]]))
    assert math.isclose(float(G), 4 * 0.5 * 9, rel_tol=1e-13)


# ----------------------------------------------------------------------------------------------
# 7. Propulsion power
# ----------------------------------------------------------------------------------------------


def test_propulsion_power_check_values():
    """docs/model.md check values of Eq. 16: P(0) = 168.48 W, P(30) = 356.28 W, min P = 125.997 W at 10.21 m/s."""
    assert math.isclose(float(ph.propulsion_power(0.0)), 168.48, abs_tol=1e-9)
    assert abs(float(ph.propulsion_power(30.0)) - 356.28) < 5e-3
    res = minimize_scalar(lambda v: float(ph.propulsion_power(v)), bounds=(0.0, 30.0), method="bounded",
                          options={"xatol": 1e-7})
    assert abs(res.x - 10.21) < 0.01
    assert abs(res.fun - 125.997) < 1e-3
    assert float(ph.propulsion_power(30.0, UAV())) == float(ph.propulsion_power(30.0))


def test_propulsion_power_custom_uav():
    """Eq. 16 by hand at v = 7.3 m/s for a UAV with every parameter changed."""
    u = UAV(p_a=60.0, p_b=100.0, v_tip=150.0, v_a=5.0, d_0=0.4, rho=1.0, solidity=0.08, disc_area=0.6)
    v = 7.3
    blade = 60.0 * (1 + 3 * 7.3 ** 2 / 150.0 ** 2)
    induced = 100.0 * math.sqrt(math.sqrt(1 + 7.3 ** 4 / (4 * 5.0 ** 4)) - 7.3 ** 2 / (2 * 5.0 ** 2))
    parasite = 0.5 * 0.4 * 1.0 * 0.08 * 0.6 * 7.3 ** 3
    assert math.isclose(float(ph.propulsion_power(v, u)), blade + induced + parasite, rel_tol=1e-13)
    assert math.isclose(float(ph.propulsion_power(v, u)), lit_power(v, u), rel_tol=1e-13)


def test_propulsion_power_batch_2x3():
    """propulsion_power broadcasts over a (2, 3) array of speeds."""
    v = np.array([[0.0, 1.5, 10.21], [17.0, 25.5, 30.0]])
    P = ph.propulsion_power(v)
    assert P.shape == (2, 3)
    for i in range(2):
        for j in range(3):
            assert math.isclose(P[i, j], lit_power(v[i, j], UAV()), rel_tol=1e-13)


# ----------------------------------------------------------------------------------------------
# 8. Sensing-optimal phases and the gain bound
# ----------------------------------------------------------------------------------------------


def test_sensing_optimal_phases(sc):
    """docs/model.md "Known optimum": theta_l = arg(b_l) - arg(alpha_br_l) in [0, 2 pi) gives
    G = (L0/d_br^iota_br) L^2 sum_n |alpha_b^H w_n|^2, and no random phase vector does better."""
    q_r = np.array([75.0, 260.0, 40.0])
    ch = ph.channels(sc, q_r, None)
    ref = lit_channels(sc, q_r, None)
    rng = np.random.default_rng(40)
    W = full_power_W(rng, (4, 3), sc.bs.p_max)
    theta = ph.sensing_optimal_phases(ch.b, ch.alpha_br)
    assert theta.shape == (16,)
    assert np.all(theta >= 0) and np.all(theta < 2 * PI)
    for l in range(16):  # the closed form, element by element (mod 2 pi)
        d = (theta[l] - (cmath.phase(ref["b"][l]) - cmath.phase(ref["alpha_br"][l]))) % (2 * PI)
        assert min(d, 2 * PI - d) < 1e-12
    # every term of b^H Phi alpha_br is real and positive: the sum is L
    s = sum(ref["b"][l].conjugate() * cmath.exp(1j * theta[l]) * ref["alpha_br"][l] for l in range(16))
    assert abs(s - 16) < 1e-12

    G = float(ph.beampattern_gain(ch.b, theta, ch.H_br, W))
    beta = 1e-3 / math.dist(sc.bs.position, q_r) ** 2.2
    hand = beta * 16 ** 2 * sum(abs(complex(ref["alpha_b"].conj() @ W[:, n])) ** 2 for n in range(3))
    assert math.isclose(G, hand, rel_tol=1e-12)
    assert math.isclose(G, lit_gain(ref["b"], theta, ref["H_br"], W).real, rel_tol=1e-12)

    # 10,000 random phase vectors, vectorised by hand: G = sum_n |(b^* e^{j theta}) H_br w_n|^2.
    thetas = rng.uniform(0, 2 * PI, (10_000, 16))
    c = (ref["b"].conj()[None, :] * np.exp(1j * thetas)) @ ref["H_br"]  # (10000, M)
    G_rand = (np.abs(c @ W) ** 2).sum(axis=-1)
    assert G_rand.max() <= G * (1 + 1e-12)
    assert G_rand.max() < 0.9 * G  # and the optimum is strictly better than luck


def test_sensing_gain_bound_attained(sc):
    """docs/model.md: G <= (L0/d_br^iota_br) L^2 M P_max, attained by W = sqrt(P_max) alpha_b/||alpha_b||
    in one column (others zero) with the sensing-optimal phases."""
    q_r = np.array([210.0, 95.0, 40.0])
    ch = ph.channels(sc, q_r, None)
    ref = lit_channels(sc, q_r, None)
    p_max = sc.bs.p_max
    beta = 1e-3 / math.dist(sc.bs.position, q_r) ** 2.2
    bound_hand = beta * 16 ** 2 * 4 * p_max
    bound = ph.sensing_gain_bound(ch.beta_br, sc.L, sc.M, p_max)
    assert math.isclose(float(bound), bound_hand, rel_tol=1e-12)
    theta = ph.sensing_optimal_phases(ch.b, ch.alpha_br)
    for col in range(3):
        W = np.zeros((4, 3), dtype=complex)
        W[:, col] = math.sqrt(p_max) * ref["alpha_b"] / np.linalg.norm(ref["alpha_b"])
        assert math.isclose(float(ph.beampattern_gain(ch.b, theta, ch.H_br, W)), bound_hand, rel_tol=1e-12)
    rng = np.random.default_rng(41)
    for _ in range(50):  # nothing else at full power beats it
        W = full_power_W(rng, (4, 3), p_max)
        th = rng.uniform(0, 2 * PI, 16)
        assert ph.beampattern_gain(ch.b, th, ch.H_br, W) <= bound_hand * (1 + 1e-12)
        assert ph.beampattern_gain(ch.b, theta, ch.H_br, W) <= bound_hand * (1 + 1e-12)


def test_sensing_closed_forms_batch_2x3():
    """sensing_optimal_phases and sensing_gain_bound broadcast over a (2, 3) batch."""
    rng = np.random.default_rng(42)
    b, a = crandn(rng, (2, 3, 6)), crandn(rng, (2, 3, 6))
    th = ph.sensing_optimal_phases(b, a)
    assert th.shape == (2, 3, 6) and np.all((th >= 0) & (th < 2 * PI))
    for i in range(2):
        for j in range(3):
            for l in range(6):
                z = cmath.exp(1j * th[i, j, l]) * a[i, j, l] / b[i, j, l]  # must be real > 0
                assert abs(cmath.phase(z)) < 1e-12
    beta = rng.uniform(1e-7, 1e-6, (2, 3))
    bound = ph.sensing_gain_bound(beta, 6, 4, 1.0)
    assert bound.shape == (2, 3)
    assert np.allclose(bound, beta * 36 * 4, rtol=1e-14, atol=0)


# ----------------------------------------------------------------------------------------------
# 9. Batch == loop
# ----------------------------------------------------------------------------------------------


def test_batch_equals_loop(sc):
    """Every function on a batch of 64 UAV positions equals the same function called slot by slot
    (same g_N arrays, one rng for everything), to 1e-12 relative."""
    rng = np.random.default_rng(50)
    K = 64
    q_r = np.concatenate([rng.uniform(0, 300, (K, 2)), np.full((K, 1), 40.0)], axis=-1)
    g_N = crandn(rng, (K, 3, 4)) / math.sqrt(2)
    W = full_power_W(rng, (K, 4, 3), sc.bs.p_max)
    theta = rng.uniform(0, 2 * PI, (K, 16))
    sigma2 = sc.channel.noise_power

    ch = ph.channels(sc, q_r, None, nlos=g_N)
    H = ph.composite_channel(ch.h_bu, ch.h_ru, theta, ch.H_br)
    R = ph.sum_rate(H, W, sigma2)
    G = ph.beampattern_gain(ch.b, theta, ch.H_br, W)
    assert H.shape == (K, 3, 4) and R.shape == (K,) and G.shape == (K,)
    for k in range(K):
        c1 = ph.channels(sc, q_r[k], None, nlos=g_N[k])
        for name in ("H_br", "h_ru", "h_bu", "b", "alpha_br", "alpha_b"):
            assert_close(getattr(ch, name)[k], getattr(c1, name))
        H1 = ph.composite_channel(c1.h_bu, c1.h_ru, theta[k], c1.H_br)
        assert_close(H[k], H1)
        assert math.isclose(R[k], float(ph.sum_rate(H1, W[k], sigma2)), rel_tol=1e-12)
        assert math.isclose(G[k], float(ph.beampattern_gain(c1.b, theta[k], c1.H_br, W[k])), rel_tol=1e-12)
        # and the slot itself against the literal model
        if k % 16 == 0:
            ref = lit_channels(sc, q_r[k], g_N[k])
            Hl = np.array([lit_composite(ref["h_bu"][n], ref["h_ru"][n], theta[k], ref["H_br"]) for n in range(3)])
            assert_close(H[k], Hl)
            assert math.isclose(R[k], sum(math.log2(1 + x) for x in lit_sinr(Hl, W[k], sigma2)), rel_tol=1e-12)
            assert math.isclose(G[k], lit_gain(ref["b"], theta[k], ref["H_br"], W[k]).real, rel_tol=1e-12)


# ----------------------------------------------------------------------------------------------
# 10. Typical magnitudes (docs/model.md "Typical magnitudes", P_max = 30 dBm)
# ----------------------------------------------------------------------------------------------


def _random_slots(sc, rng, K, q_r=None):
    if q_r is None:
        q_r = np.concatenate([rng.uniform(0, 300, (K, 2)), np.full((K, 1), sc.uav.altitude)], axis=-1)
    ch = ph.channels(sc, q_r, rng)
    W = full_power_W(rng, (K, sc.M, sc.N), sc.bs.p_max)
    theta = rng.uniform(0, 2 * PI, (K, sc.L))
    return ch, W, theta


def test_typical_sum_rate(sc):
    """Mean R^U with random W (||W||_F^2 = P_max = 1 W), random theta and fresh g_N over 5000 slots at
    uniform positions of the area: docs/model.md says about 0.8-1.0 bit/s/Hz (window 0.6-1.2)."""
    assert math.isclose(sc.bs.p_max, 1.0) and math.isclose(sc.channel.noise_power, 1e-12)
    ch, W, theta = _random_slots(sc, np.random.default_rng(60), 5000)
    R = ph.sum_rate(ph.composite_channel(ch.h_bu, ch.h_ru, theta, ch.H_br), W, sc.channel.noise_power)
    assert np.all(R >= 0)
    assert 0.6 < R.mean() < 1.2, R.mean()


def test_typical_beampattern_gains(sc):
    """docs/model.md magnitudes of G: random W and theta about -50 dB above the BS and -71 dB at the far
    corner (300, 300); sensing-optimal (closed-form phases and W along alpha_b, i.e. the bound)
    about -32 dB and -53 dB. Checked within 1.5 dB."""
    rng = np.random.default_rng(61)
    K = 4000
    for xy, g_rand_db, g_opt_db in (((100.0, 150.0), -50.0, -32.0), ((300.0, 300.0), -71.0, -53.0)):
        q = np.array([xy[0], xy[1], 40.0])
        ch, W, theta = _random_slots(sc, rng, K, q_r=np.broadcast_to(q, (K, 3)))
        G_rand = ph.beampattern_gain(ch.b, theta, ch.H_br, W)
        assert abs(10 * math.log10(G_rand.mean()) - g_rand_db) < 1.5
        c = ph.channels(sc, q, None)
        th_opt = ph.sensing_optimal_phases(c.b, c.alpha_br)
        W_opt = np.zeros((4, 3), dtype=complex)
        W_opt[:, 0] = math.sqrt(sc.bs.p_max) * c.alpha_b / 2.0  # ||alpha_b|| = sqrt(M) = 2
        G_opt = float(ph.beampattern_gain(c.b, th_opt, c.H_br, W_opt))
        assert abs(10 * math.log10(G_opt) - g_opt_db) < 1.5
        # by hand: beta_br L^2 M P_max
        d = math.dist(sc.bs.position, q)
        assert math.isclose(G_opt, 1e-3 / d ** 2.2 * 256 * 4 * 1.0, rel_tol=1e-12)


def test_single_user_aligned_irs_mrt():
    """docs/model.md: a single user with an aligned IRS and MRT reaches a few bit/s/Hz. IRS above the user,
    theta_l = arg(alpha_ru_l) - arg(alpha_br_l), w = sqrt(P_max) h~^H / ||h~||: R = log2(1 + P ||h~||^2 / sigma^2)."""
    sc = Scenario().with_overrides({"users.positions": [[180.0, 190.0, 0.0]]})
    q = np.array([180.0, 190.0, 40.0])
    ch = ph.channels(sc, q, None)
    ref = lit_channels(sc, q, None)
    theta = np.array([cmath.phase(ref["h_ru"][0][l]) - cmath.phase(ref["alpha_br"][l]) for l in range(16)])
    H = ph.composite_channel(ch.h_bu, ch.h_ru, theta, ch.H_br)
    h = lit_composite(ref["h_bu"][0], ref["h_ru"][0], theta, ref["H_br"])
    w = math.sqrt(sc.bs.p_max) * h.conj() / np.linalg.norm(h)
    R = float(ph.sum_rate(H, w[:, None], sc.channel.noise_power))
    assert math.isclose(R, math.log2(1 + sc.bs.p_max * np.linalg.norm(h) ** 2 / sc.channel.noise_power),
                        rel_tol=1e-12)
    assert 2.0 < R < 8.0, R


def test_sensing_optimal_phases_half_open_edge():
    """Eq. 6 / docs/model.md: theta in [0, 2 pi), also when arg(b_l) - arg(alpha_br_l) is a tiny negative number."""
    th = ph.sensing_optimal_phases(np.array([cmath.exp(-1e-17j)]), np.array([1.0 + 0j]))
    assert 0 <= th[0] < 2 * PI
