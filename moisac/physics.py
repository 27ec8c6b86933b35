"""The system model of the paper (Section II), as pure numpy functions.

Every function broadcasts over any leading batch dimensions ("...": slots, environments, agents).
Shapes follow `docs/model.md`: M BS antennas, N users, L = Lx*Ly IRS elements. Complex arrays are
complex128. Names, argument orders and return shapes here are the public API.

Conventions (one everywhere): for a unit direction `k` from an array towards a far point,
a ULA of M elements along x has response ``a_M(u)[m] = exp(-j pi m u)`` with ``u = k_x``; the
horizontal UPA has ``b(k) = a_Lx(k_x) kron a_Ly(k_y)``, element ``l = lx*Ly + ly``.

`SlotEvaluator` is the fused evaluation of a slot's (R^U, G) from positions, W and theta that the
environment (`moisac.mdp.BatchMDP.step`) runs, with the numbers of composing `channels`,
`composite_channel`, `sum_rate` and `beampattern_gain` (to rounding): a compiled loop over the copies
(`moisac.kernels`, numba), the same per-copy code in both. It holds its inputs batch last, the one
exception to the layout above. `slot_objectives` applies it to any batch of slots
(``python -m moisac.bench physics`` times the environment's step, both and a per-slot loop).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np

from . import kernels
from .scenario import UAV, Scenario

__all__ = [
    "ula_response",
    "upa_response",
    "LinkParams",
    "Channels",
    "channels",
    "draw_nlos",
    "composite_channel",
    "sinr",
    "sum_rate",
    "beampattern_gain",
    "propulsion_power",
    "sensing_optimal_phases",
    "sensing_gain_bound",
    "SlotEvaluator",
    "slot_objectives",
]


# ----------------------------------------------------------------------------------------------
# Array responses
# ----------------------------------------------------------------------------------------------


def ula_response(M: int, u: np.ndarray | float) -> np.ndarray:
    """ULA response ``a_M(u)[m] = exp(-j pi m u)``, m = 0..M-1 -> (..., M).

    Computed as powers of one phasor ``z = exp(-j pi u)`` (a cumulative product), which is exact to
    rounding and costs one complex exponential per array instead of M.
    """
    z = np.exp(-1j * np.pi * np.asarray(u, dtype=float))
    out = np.empty(z.shape + (M,), dtype=complex)
    out[..., 0] = 1.0
    if M > 1:
        out[..., 1:] = z[..., None]
        np.cumprod(out[..., 1:], axis=-1, out=out[..., 1:])
    return out


def upa_response(Lx: int, Ly: int, kx: np.ndarray | float, ky: np.ndarray | float) -> np.ndarray:
    """Horizontal UPA response ``b = a_Lx(kx) kron a_Ly(ky)`` -> (..., Lx*Ly), y index fastest."""
    ax = ula_response(Lx, kx)
    ay = ula_response(Ly, ky)
    kron = ax[..., :, None] * ay[..., None, :]
    return kron.reshape(kron.shape[:-2] + (Lx * Ly,))


def _unit(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance and unit direction of the vectors d (..., 3)."""
    dist = np.sqrt(np.einsum("...i,...i->...", d, d))
    return dist, d / dist[..., None]


# ----------------------------------------------------------------------------------------------
# Channels (Eqs. 1-7)
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LinkParams:
    """The numbers `channels` needs, as arrays that broadcast against the batch dimensions.

    Built from one `Scenario` (scalars) or from a sequence of scenarios of the same shape (arrays
    with one leading axis, one entry per scenario), so that a batch of scenario variants (different
    P_max, BS positions, exponents, ...) is evaluated in one call.
    """

    M: int
    Lx: int
    Ly: int
    q_b: np.ndarray  # (..., 3)
    q_u: np.ndarray  # (..., N, 3)
    q_g: np.ndarray  # (..., 3)
    L0: np.ndarray
    iota_bu: np.ndarray
    iota_br: np.ndarray
    iota_ru: np.ndarray
    rician: np.ndarray

    @classmethod
    def of(cls, scenario: "Scenario | Sequence[Scenario] | LinkParams") -> "LinkParams":
        if isinstance(scenario, LinkParams):
            return scenario
        if isinstance(scenario, Scenario):
            scs = [scenario]
        else:
            scs = list(scenario)
            shapes = {s.shape_key() for s in scs}
            if len(shapes) != 1:
                raise ValueError(f"scenarios of different shapes (M, N, L) cannot be stacked: {shapes}")
        s0 = scs[0]

        def stack(get, dtype=float):
            arr = np.array([get(s) for s in scs], dtype=dtype)
            return arr[0] if isinstance(scenario, Scenario) else arr

        return cls(
            M=s0.M, Lx=s0.irs.lx, Ly=s0.irs.ly,
            q_b=stack(lambda s: s.bs.position),
            q_u=stack(lambda s: s.users.positions),
            q_g=stack(lambda s: s.geometry.target),
            L0=stack(lambda s: s.channel.L0),
            iota_bu=stack(lambda s: s.channel.iota_bu),
            iota_br=stack(lambda s: s.channel.iota_br),
            iota_ru=stack(lambda s: s.channel.iota_ru),
            rician=stack(lambda s: s.channel.rician_factor),
        )


class Channels(NamedTuple):
    """One slot's channels, with the pieces the closed forms need."""

    H_br: np.ndarray  # (..., L, M)   BS -> IRS, rank one (Eq. 2)
    h_ru: np.ndarray  # (..., N, L)   IRS -> user n (Eq. 4)
    h_bu: np.ndarray  # (..., N, M)   BS -> user n, Rician (Eq. 1)
    b: np.ndarray  # (..., L)      IRS steering vector towards the target (Eq. 14)
    alpha_br: np.ndarray  # (..., L) IRS response towards the BS
    alpha_b: np.ndarray  # (..., M)  BS response towards the IRS
    beta_br: np.ndarray  # (...)     path gain L0 / d_br^iota_br


def draw_nlos(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """CN(0, 1) samples of the given shape: (x + j y) / sqrt(2) from one standard-normal draw."""
    xy = rng.standard_normal(tuple(shape) + (2,))
    g = xy.view(complex)[..., 0]  # x + j y, no copy
    g *= np.sqrt(0.5)
    return g if g.ndim else g[()]


def channels(
    scenario: "Scenario | Sequence[Scenario] | LinkParams",
    q_r: np.ndarray,
    rng: np.random.Generator | None,
    *,
    q_u: np.ndarray | None = None,
    q_g: np.ndarray | None = None,
    nlos: np.ndarray | None = None,
) -> Channels:
    """All channels of a slot for UAV (IRS) positions ``q_r (..., 3)`` (Eqs. 1, 2, 4, 14).

    The NLoS part ``g_N ~ CN(0, I_M)`` of each direct link is drawn from ``rng`` (shape
    ``(..., N, M)``), or taken from ``nlos`` if given. With ``rng=None`` and no ``nlos`` the direct
    links are their mean (the LoS part only), the channel a position-only observer can compute.
    ``q_u (..., N, 3)`` and ``q_g (..., 3)`` default to the scenario's users and target.
    """
    p = LinkParams.of(scenario)
    q_r = np.asarray(q_r, dtype=float)
    q_u = p.q_u if q_u is None else np.asarray(q_u, dtype=float)
    q_g = p.q_g if q_g is None else np.asarray(q_g, dtype=float)
    q_b = p.q_b

    # BS <-> IRS: alpha_b = a_M(k_{b->r}_x), alpha_br = b(k_{r->b}) = b(-k_{b->r}).
    d_br, k_br = _unit(q_r - q_b)
    alpha_b = ula_response(p.M, k_br[..., 0])
    alpha_br = upa_response(p.Lx, p.Ly, -k_br[..., 0], -k_br[..., 1])
    beta_br = p.L0 / d_br ** p.iota_br
    H_br = np.sqrt(beta_br)[..., None, None] * alpha_br[..., :, None] * alpha_b.conj()[..., None, :]

    # IRS -> users: h_ru_n = sqrt(L0 / d_ru^iota_ru) b(k_{r->u_n}).
    d_ru, k_ru = _unit(q_u - q_r[..., None, :])
    alpha_ru = upa_response(p.Lx, p.Ly, k_ru[..., 0], k_ru[..., 1])
    h_ru = np.sqrt(np.asarray(p.L0)[..., None] / d_ru ** np.asarray(p.iota_ru)[..., None])[..., None] * alpha_ru

    # Target steering vector from the IRS.
    _, k_rg = _unit(q_g - q_r)
    b = upa_response(p.Lx, p.Ly, k_rg[..., 0], k_rg[..., 1])

    # BS -> users, Rician: sqrt(L0/d^iota) (sqrt(eta/(eta+1)) g_L + sqrt(1/(eta+1)) g_N).
    d_bu, k_bu = _unit(q_u - np.asarray(q_b)[..., None, :])
    g_L = ula_response(p.M, k_bu[..., 0])
    eta = np.asarray(p.rician)[..., None, None]
    scale_bu = np.sqrt(np.asarray(p.L0)[..., None] / d_bu ** np.asarray(p.iota_bu)[..., None])[..., None]
    batch = np.broadcast_shapes(q_r.shape[:-1], q_u.shape[:-2], np.shape(p.L0))
    if nlos is None and rng is not None:
        nlos = draw_nlos(rng, batch + (q_u.shape[-2], p.M))
    if nlos is None:
        h_bu = scale_bu * np.sqrt(eta / (eta + 1)) * g_L
    else:
        h_bu = scale_bu * (np.sqrt(eta / (eta + 1)) * g_L + np.sqrt(1 / (eta + 1)) * nlos)
    h_bu = np.broadcast_to(h_bu, batch + h_bu.shape[-2:])
    return Channels(H_br, h_ru, h_bu, b, alpha_br, alpha_b, beta_br)


def composite_channel(h_bu: np.ndarray, h_ru: np.ndarray, theta: np.ndarray, H_br: np.ndarray) -> np.ndarray:
    """Rows ``h~_n = h_bu_n^H + h_ru_n^H Phi H_br`` with ``Phi = diag(exp(j theta))`` (Eq. 7) -> (..., N, M)."""
    v = np.exp(1j * np.asarray(theta, dtype=float))[..., None, :]
    h_ru = np.asarray(h_ru)
    if h_ru.dtype == np.complex128 and np.broadcast_shapes(h_ru.shape, v.shape) == h_ru.shape:
        a = np.conjugate(h_ru)  # conj(h_ru) * v in one temporary
        a *= v
    else:
        a = np.conjugate(h_ru) * v
    out = np.matmul(a, H_br)
    h_bu = np.asarray(h_bu)
    if out.dtype == np.complex128 and h_bu.dtype in (np.complex128, np.float64) \
            and np.broadcast_shapes(out.shape, h_bu.shape) == out.shape:
        out.real += h_bu.real  # conj(h_bu) + reflected, without a conjugated copy
        if np.iscomplexobj(h_bu):
            out.imag -= h_bu.imag
        return out
    return np.conjugate(h_bu) + out


# ----------------------------------------------------------------------------------------------
# Objectives (Eqs. 10-16)
# ----------------------------------------------------------------------------------------------


def _abs2(x: np.ndarray) -> np.ndarray:
    """|x|^2 elementwise (re^2 + im^2; x may be overwritten when it is a fresh complex array)."""
    if not np.iscomplexobj(x):
        return x * x
    if not x.flags.c_contiguous:
        x = np.ascontiguousarray(x)
    xv = x.view(x.real.dtype)
    np.multiply(xv, xv, out=xv)
    return np.add(xv[..., 0::2], xv[..., 1::2])


def sinr(H: np.ndarray, W: np.ndarray, noise_power: float | np.ndarray) -> np.ndarray:
    """SINR_n = |h~_n w_n|^2 / (sum_{i != n} |h~_n w_i|^2 + sigma^2) (Eq. 11) -> (..., N).

    ``H (..., N, M)`` holds the composite rows, ``W (..., M, N)`` the beamformers as columns.
    """
    P = np.abs(np.matmul(H, W))  # P[n, i] = |h~_n w_i|^2
    P *= P
    signal = np.diagonal(P, axis1=-2, axis2=-1)
    interference = P.sum(axis=-1)
    interference -= signal
    noise = np.asarray(noise_power)[..., None]
    if np.broadcast_shapes(interference.shape, noise.shape) == interference.shape \
            and np.result_type(interference, noise) == interference.dtype:
        interference += noise
    else:
        interference = interference + noise
    return np.divide(signal, interference, out=interference if interference.shape == signal.shape else None)


def sum_rate(H: np.ndarray, W: np.ndarray, noise_power: float | np.ndarray) -> np.ndarray:
    """R^U = sum_n log2(1 + SINR_n) (Eqs. 10, 17), bit/s/Hz -> (...)."""
    s = sinr(H, W, noise_power)
    s += 1.0
    return np.log2(s, out=s).sum(axis=-1)


def beampattern_gain(b: np.ndarray, theta: np.ndarray, H_br: np.ndarray, W: np.ndarray) -> np.ndarray:
    """G = b^H Phi H_br W W^H H_br^H Phi^H b = sum_n |b^H Phi H_br w_n|^2 (Eq. 14) -> (...), linear (W)."""
    v = np.exp(1j * np.asarray(theta, dtype=float))
    bc = np.conjugate(b)
    if bc.dtype == np.complex128 and np.broadcast_shapes(bc.shape, v.shape) == bc.shape:
        bc *= v
    else:
        bc = bc * v
    c = np.matmul(bc[..., None, :], H_br)  # (..., 1, M) = b^H Phi H_br
    y = np.matmul(c, W)  # (..., 1, N)
    return _abs2(y).sum(axis=(-2, -1))


_DEFAULT_UAV = UAV()


@functools.lru_cache(maxsize=64)
def _propulsion_constants(u: UAV) -> tuple[np.ndarray, ...]:
    """The constants of `propulsion_power` for one UAV model, as 0-d arrays (numpy converts a Python
    float on every call; these are the same float64 values, so the same results)."""
    c = lambda x: np.array(float(x))  # noqa: E731
    return (c(u.p_a), c(3.0), c(u.v_tip ** 2), c(1.0), c(4.0 * u.v_a ** 4), c(u.p_b), c(2.0 * u.v_a ** 2),
            c(0.5 * u.d_0 * u.rho * u.solidity * u.disc_area))


def propulsion_power(v: np.ndarray | float, uav: UAV | None = None) -> np.ndarray:
    """Rotary-wing propulsion power P(v) in W at horizontal speed v m/s (Eq. 16 without t_d) -> v's shape.

    ``P(v) = Pa (1 + 3v^2/Vtip^2) + Pb sqrt(sqrt(1 + v^4/(4 va^4)) - v^2/(2 va^2)) + d0 rho s A v^3 / 2``.
    """
    p_a, three, v_tip2, one, va4_4, p_b, va2_2, k_par = _propulsion_constants(_DEFAULT_UAV if uav is None else uav)
    v = np.asarray(v, dtype=float)
    v2 = v * v
    blade = p_a * (one + three * v2 / v_tip2)
    induced = p_b * np.sqrt(np.sqrt(one + v2 * v2 / va4_4) - v2 / va2_2)
    parasite = k_par * v2 * v
    return blade + induced + parasite


# ----------------------------------------------------------------------------------------------
# Closed forms
# ----------------------------------------------------------------------------------------------


def sensing_optimal_phases(b: np.ndarray, alpha_br: np.ndarray) -> np.ndarray:
    """IRS phases maximising G for every W: ``theta_l = arg(b_l) - arg(alpha_br_l)``, in [0, 2 pi) -> (..., L).

    H_br is rank one, so ``b^H Phi H_br w = sqrt(beta_br) (b^H Phi alpha_br) (alpha_b^H w)`` and these
    phases make every term of ``b^H Phi alpha_br`` real and positive: ``|b^H Phi alpha_br| = L``.
    """
    theta = np.mod(np.angle(b) - np.angle(alpha_br), 2 * np.pi)
    return np.where(theta >= 2 * np.pi, 0.0, theta)  # mod of a tiny negative number rounds to 2 pi


def sensing_gain_bound(beta_br: np.ndarray, L: int, M: int, p_max: float | np.ndarray) -> np.ndarray:
    """The largest G any (W, theta) can reach: ``beta_br L^2 M P_max`` (W aligned with alpha_b)."""
    return np.asarray(beta_br) * L ** 2 * M * np.asarray(p_max)


# ----------------------------------------------------------------------------------------------
# Fused slot evaluation: positions, W, theta -> (R^U, G); what `moisac.mdp.BatchMDP.step` runs
# ----------------------------------------------------------------------------------------------


def _per_copy(x, B: int, tail: tuple[int, ...] = ()) -> np.ndarray:
    """A parameter broadcast to B copies, batch last and contiguous: tail + (B,), float64."""
    x = np.broadcast_to(np.asarray(x, dtype=float), (B,) + tail)
    return np.ascontiguousarray(np.moveaxis(x, 0, -1))


class SlotEvaluator:
    """One slot's ``(R^U, G)`` for B copies with fixed link parameters (BS, exponents, Rician factor,
    noise): the fused evaluation that `moisac.mdp.BatchMDP.step` runs, one compiled loop over the
    copies (`moisac.kernels`).

    Equals, to ~1e-14 relative (rounding only)::

        ch = channels(link, q_r, None, q_u=q_u, q_g=q_g, nlos=nlos)
        H = composite_channel(ch.h_bu, ch.h_ru, theta, ch.H_br)
        R, G = sum_rate(H, sqrt(w_power) W, noise), beampattern_gain(ch.b, theta, ch.H_br, sqrt(w_power) W)

    How: H_br is rank one (Eq. 2), so ``h_ru_n^H Phi H_br = sqrt(beta_br) s_n S_n alpha_b^H`` and
    ``b^H Phi H_br w = sqrt(beta_br) S_g alpha_b^H w``, with ``s_n = sqrt(L0 / d_ru_n^iota_ru)`` (Eq. 4)
    and ``S_t = sum_l conj(a_t,l) e^{j theta_l} alpha_br_l`` for every user t and the target (Eqs. 7,
    14): a UPA sum ``sum_lx zx^lx sum_ly zy^ly e^{j theta}`` with ``z = e^{j pi (k_r->t + k_b->r)}``.
    Nothing of size L x M is formed; the direct links' LoS part (Eq. 1) is computed once per users'
    positions (`refresh`).

    Inputs live in the evaluator, batch last but for ``nlos``: write copies ``[..., :B]`` of ``q_r (3, B)``
    (UAV positions), ``theta (L, B)``, ``W (M, N, B)`` complex128 (the beamformers are ``sqrt(w_power) W``),
    ``w_power (B,)`` and ``targets (N + 1, 3, B)`` (the users, then the sensing target; ``link``'s at first;
    call `refresh` after moving users), and ``nlos[:B]`` of ``nlos (B, N, M)`` complex128 (g_N), all float64
    unless said, then call. Every input starts as a valid slot (the UAV just off its BS). A copy's
    numbers depend on its own inputs only, bit for bit: not on B or on its place in the batch.

    ``link``: a `LinkParams` whose parameters broadcast to (B,); ``noise_power``: sigma^2, (B,) or a
    scalar; N is that of ``link.q_u``.
    """

    def __init__(self, link: LinkParams, noise_power: float | np.ndarray, batch: int):
        p = LinkParams.of(link)
        B = int(batch)
        self.B, self.M, self.Lx, self.Ly = B, p.M, p.Lx, p.Ly
        N = self.N = np.shape(p.q_u)[-2]
        per = lambda x, tail=(): _per_copy(x, B, tail)  # noqa: E731
        self.q_b = per(p.q_b, (3,))  # (3, B)
        self.L0 = per(p.L0)
        self.sqrt_L0 = np.sqrt(self.L0)
        self.iota_bu = per(p.iota_bu)
        eta = per(p.rician)
        self.c_los, self.c_nlos = np.sqrt(eta / (eta + 1)), np.sqrt(1 / (eta + 1))
        self.noise = per(noise_power)
        # d^2 ** expo: the amplitudes d_br^(-iota_br / 2), then d_ru_n^(-iota_ru / 2) (Eqs. 2, 4); (N + 1, B).
        self.expo = np.empty((1 + N, B))
        self.expo[0] = -0.25 * per(p.iota_br)
        self.expo[1:] = -0.25 * per(p.iota_ru)
        T, L, M = N + 1, self.Lx * self.Ly, self.M
        self.targets = np.empty((T, 3, B))
        self.targets[:N] = per(p.q_u, (N, 3))
        self.targets[N] = per(p.q_g, (3,))
        self.q_r = self.q_b + np.array([[0.5], [0.25], [1.0]])
        self.theta = np.zeros((L, B))
        self.W = np.ones((M, N, B), dtype=complex)
        self.w_power = np.ones(B)
        self.nlos = np.zeros((B, N, M), dtype=complex)
        self.los = np.empty((N, M, B), dtype=complex)
        self.f = np.empty((N, B))
        self.refresh()

    def refresh(self) -> None:
        """Recompute the direct links of the users in ``targets[:N]`` (Eq. 1): ``conj(h_bu) = los + f
        conj(g_N)`` with ``los (N, M, B)`` complex128, ``sqrt(L0/d^iota_bu) sqrt(eta/(eta+1)) conj(g_L)``,
        and ``f (N, B)`` float64, ``sqrt(L0/d^iota_bu) sqrt(1/(eta+1))``."""
        kernels.direct_links(self.B, self.q_b, self.targets, self.L0, self.iota_bu, self.c_los, self.c_nlos,
                             self.los, self.f)

    def __call__(self, nlos: bool = True, w_power: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """``(R^U (B,), G (B,))``, float64, of the inputs (class docstring); ``nlos=False``: the LoS mean
        of the direct links (``self.nlos`` unused); ``w_power=False``: beamformers ``W`` (no scale)."""
        return kernels.evaluate(self.B, self.Lx, self.Ly, self.q_b, self.q_r, self.targets, self.expo, self.L0,
                                self.sqrt_L0, self.theta, self.W, self.w_power, bool(w_power), bool(nlos),
                                self.nlos, self.los, self.f, self.noise)


_CHUNK = 4096  # slots per evaluator in `slot_objectives` (keeps its arrays in cache)


def slot_objectives(
    scenario: "Scenario | Sequence[Scenario] | LinkParams",
    q_r: np.ndarray,
    rng: np.random.Generator | None,
    theta: np.ndarray,
    W: np.ndarray,
    noise_power: float | np.ndarray | None = None,
    *,
    q_u: np.ndarray | None = None,
    q_g: np.ndarray | None = None,
    nlos: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """One slot's objectives ``(R^U, G)`` for a batch of slots by `SlotEvaluator`, the environment's path.

    Equals, to ~1e-14 relative (rounding only)::

        ch = channels(scenario, q_r, rng, q_u=q_u, q_g=q_g, nlos=nlos)
        H = composite_channel(ch.h_bu, ch.h_ru, theta, ch.H_br)
        rate, G = sum_rate(H, W, noise_power), beampattern_gain(ch.b, theta, ch.H_br, W)

    including the random numbers: with ``rng`` and no ``nlos`` it draws ``draw_nlos(rng, batch + (N, M))``
    as `channels` does. Arguments as in `channels`, `composite_channel` and `sinr`: ``q_r (..., 3)``,
    ``theta (..., L)``, ``W (..., M, N)``, ``q_u (..., N, 3)``, ``q_g (..., 3)``, ``nlos (..., N, M)``;
    ``noise_power`` defaults to the scenario's sigma^2 (give it for a `LinkParams`). Both results have the
    broadcast batch shape of all the inputs, float64. A slot's result depends on that slot's inputs only,
    bit for bit, so a batch equals its slots evaluated one at a time exactly.
    """
    p = LinkParams.of(scenario)
    if noise_power is None:
        if isinstance(scenario, LinkParams):
            raise TypeError("slot_objectives: give noise_power when the scenario is a LinkParams")
        scs = [scenario] if isinstance(scenario, Scenario) else list(scenario)
        noise = [s.channel.noise_power for s in scs]
        noise_power = noise[0] if isinstance(scenario, Scenario) else np.array(noise)
    q_r = np.asarray(q_r, dtype=float)
    q_u = np.asarray(p.q_u if q_u is None else q_u, dtype=float)
    q_g = np.asarray(p.q_g if q_g is None else q_g, dtype=float)
    theta, W = np.asarray(theta, dtype=float), np.asarray(W, dtype=complex)
    M, N, L = p.M, q_u.shape[-2], p.Lx * p.Ly
    if theta.shape[-1:] != (L,) or W.shape[-2:] != (M, N):
        raise ValueError(f"theta (..., {L}) and W (..., {M}, {N}) expected, got {theta.shape}, {W.shape}")
    batch = np.broadcast_shapes(q_r.shape[:-1], q_u.shape[:-2], np.shape(p.L0))  # channels' batch
    if nlos is None and rng is not None:
        nlos = draw_nlos(rng, batch + (N, M))
    params = (p.q_b, p.L0, p.iota_bu, p.iota_br, p.iota_ru, p.rician, noise_power)
    full = np.broadcast_shapes(batch, theta.shape[:-1], W.shape[:-2], q_g.shape[:-1],
                               *(np.shape(x)[:np.ndim(x) - (i == 0)] for i, x in enumerate(params)),
                               () if nlos is None else np.shape(nlos)[:-2])
    B = math.prod(full)
    flat = lambda x, tail: np.broadcast_to(x, full + tail).reshape((B,) + tail)  # noqa: E731
    q_r, q_u, q_g = flat(q_r, (3,)), flat(q_u, (N, 3)), flat(q_g, (3,))
    theta, W = flat(theta, (L,)), flat(W, (M, N))
    nlos = None if nlos is None else flat(np.asarray(nlos, dtype=complex), (N, M))
    per = [flat(np.asarray(x, dtype=float), (3,) if i == 0 else ()) for i, x in enumerate(params)]
    rate, G = np.empty(B), np.empty(B)
    for i0 in range(0, B, _CHUNK):
        s = slice(i0, min(B, i0 + _CHUNK))
        n = s.stop - s.start
        link = LinkParams(M, p.Lx, p.Ly, per[0][s], q_u[s], q_g[s], *(x[s] for x in per[1:6]))
        ev = SlotEvaluator(link, per[6][s], n)
        ev.q_r[:, :n] = q_r[s].T
        ev.theta[:, :n] = theta[s].T
        ev.W[..., :n] = W[s].transpose(1, 2, 0)
        if nlos is not None:
            ev.nlos[:n] = nlos[s]
        rate[s], G[s] = ev(nlos=nlos is not None, w_power=False)
    return rate.reshape(full), G.reshape(full)
