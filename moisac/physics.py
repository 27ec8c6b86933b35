"""The system model of the paper (Section II), as pure numpy functions.

Every function broadcasts over any leading batch dimensions ("...": slots, environments, agents).
Shapes follow `MODEL.md`: M BS antennas, N users, L = Lx*Ly IRS elements. Complex arrays are
complex128. Names, argument orders and return shapes here are the public API.

Conventions (one everywhere): for a unit direction `k` from an array towards a far point,
a ULA of M elements along x has response ``a_M(u)[m] = exp(-j pi m u)`` with ``u = k_x``; the
horizontal UPA has ``b(k) = a_Lx(k_x) kron a_Ly(k_y)``, element ``l = lx*Ly + ly``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np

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
    xy = rng.standard_normal(shape + (2,))
    return (xy[..., 0] + 1j * xy[..., 1]) * np.sqrt(0.5)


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
    v = np.exp(1j * np.asarray(theta, dtype=float))
    reflected = (h_ru.conj() * v[..., None, :]) @ H_br
    return h_bu.conj() + reflected


# ----------------------------------------------------------------------------------------------
# Objectives (Eqs. 10-16)
# ----------------------------------------------------------------------------------------------


def sinr(H: np.ndarray, W: np.ndarray, noise_power: float | np.ndarray) -> np.ndarray:
    """SINR_n = |h~_n w_n|^2 / (sum_{i != n} |h~_n w_i|^2 + sigma^2) (Eq. 11) -> (..., N).

    ``H (..., N, M)`` holds the composite rows, ``W (..., M, N)`` the beamformers as columns.
    """
    P = np.abs(H @ W) ** 2  # P[n, i] = |h~_n w_i|^2
    signal = np.diagonal(P, axis1=-2, axis2=-1)
    interference = P.sum(axis=-1) - signal
    return signal / (interference + np.asarray(noise_power)[..., None])


def sum_rate(H: np.ndarray, W: np.ndarray, noise_power: float | np.ndarray) -> np.ndarray:
    """R^U = sum_n log2(1 + SINR_n) (Eqs. 10, 17), bit/s/Hz -> (...)."""
    return np.log2(1.0 + sinr(H, W, noise_power)).sum(axis=-1)


def beampattern_gain(b: np.ndarray, theta: np.ndarray, H_br: np.ndarray, W: np.ndarray) -> np.ndarray:
    """G = b^H Phi H_br W W^H H_br^H Phi^H b = sum_n |b^H Phi H_br w_n|^2 (Eq. 14) -> (...), linear (W)."""
    v = np.exp(1j * np.asarray(theta, dtype=float))
    c = ((b.conj() * v)[..., None, :] @ H_br)  # (..., 1, M) = b^H Phi H_br
    y = c @ W  # (..., 1, N)
    return (y.real ** 2 + y.imag ** 2).sum(axis=(-2, -1))


_DEFAULT_UAV = UAV()


def propulsion_power(v: np.ndarray | float, uav: UAV | None = None) -> np.ndarray:
    """Rotary-wing propulsion power P(v) in W at horizontal speed v m/s (Eq. 16 without t_d).

    ``P(v) = Pa (1 + 3v^2/Vtip^2) + Pb sqrt(sqrt(1 + v^4/(4 va^4)) - v^2/(2 va^2)) + d0 rho s A v^3 / 2``.
    """
    u = _DEFAULT_UAV if uav is None else uav
    v = np.asarray(v, dtype=float)
    v2 = v * v
    blade = u.p_a * (1.0 + 3.0 * v2 / u.v_tip ** 2)
    induced = u.p_b * np.sqrt(np.sqrt(1.0 + v2 * v2 / (4.0 * u.v_a ** 4)) - v2 / (2.0 * u.v_a ** 2))
    parasite = 0.5 * u.d_0 * u.rho * u.solidity * u.disc_area * v2 * v
    return blade + induced + parasite


# ----------------------------------------------------------------------------------------------
# Closed forms
# ----------------------------------------------------------------------------------------------


def sensing_optimal_phases(b: np.ndarray, alpha_br: np.ndarray) -> np.ndarray:
    """IRS phases maximising G for every W: ``theta_l = arg(b_l) - arg(alpha_br_l)``, in [0, 2 pi) -> (..., L).

    H_br is rank one, so ``b^H Phi H_br w = sqrt(beta_br) (b^H Phi alpha_br) (alpha_b^H w)`` and these
    phases make every term of ``b^H Phi alpha_br`` real and positive: ``|b^H Phi alpha_br| = L``.
    """
    return np.mod(np.angle(b) - np.angle(alpha_br), 2 * np.pi)


def sensing_gain_bound(beta_br: np.ndarray, L: int, M: int, p_max: float | np.ndarray) -> np.ndarray:
    """The largest G any (W, theta) can reach: ``beta_br L^2 M P_max`` (W aligned with alpha_b)."""
    return np.asarray(beta_br) * L ** 2 * M * np.asarray(p_max)
