"""The system model of the paper (Section II), as pure numpy functions.

Every function broadcasts over any leading batch dimensions ("...": slots, environments, agents).
Shapes follow `MODEL.md`: M BS antennas, N users, L = Lx*Ly IRS elements. Complex arrays are
complex128. Names, argument orders and return shapes here are the public API.

Conventions (one everywhere): for a unit direction `k` from an array towards a far point,
a ULA of M elements along x has response ``a_M(u)[m] = exp(-j pi m u)`` with ``u = k_x``; the
horizontal UPA has ``b(k) = a_Lx(k_x) kron a_Ly(k_y)``, element ``l = lx*Ly + ly``.

For many slots at once, `slot_objectives` gives a slot's (R^U, G) from positions, W and theta in
one fused, chunked, threaded call, with the numbers of composing `channels`, `composite_channel`,
`sum_rate` and `beampattern_gain` (``python -m moisac.bench physics`` times both).
"""

from __future__ import annotations

import math
import os
import queue
import threading
from concurrent.futures import ThreadPoolExecutor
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
    theta = np.mod(np.angle(b) - np.angle(alpha_br), 2 * np.pi)
    return np.where(theta >= 2 * np.pi, 0.0, theta)  # mod of a tiny negative number rounds to 2 pi


def sensing_gain_bound(beta_br: np.ndarray, L: int, M: int, p_max: float | np.ndarray) -> np.ndarray:
    """The largest G any (W, theta) can reach: ``beta_br L^2 M P_max`` (W aligned with alpha_b)."""
    return np.asarray(beta_br) * L ** 2 * M * np.asarray(p_max)


# ----------------------------------------------------------------------------------------------
# Fast exp(j x) for the batched kernels
# ----------------------------------------------------------------------------------------------

# exp(j x) = T[m mod NT] * exp(j h r) with x = (m + r) h, h = 2 pi / NT, |r| <= 1/2: |h r| <= 1.9e-4, so
# cos(h r) = 1 - (h r)^2 / 2 and sin(h r) = h r - (h r)^3 / 6 are exact to 6e-17. T is rounded from
# extended precision where the platform has it. Agrees with np.exp(1j x) to |x| 1e-16 + 3e-16; about
# 3x cheaper than np.cos + np.sin (13 numpy passes, all SIMD).
_NT = 16384
_ld = np.longdouble
_TAB_ANG = np.arange(_NT, dtype=_ld) * (8 * np.arctan(_ld(1)) / _NT)
_TAB = np.cos(_TAB_ANG).astype(float) + 1j * np.sin(_TAB_ANG).astype(float)
del _ld, _TAB_ANG
_TURN = _NT / (2 * np.pi)
_H = 2 * np.pi / _NT
_C1, _S2 = -_H ** 2 / 2, -_H ** 3 / 6
_FAST_BOUND = 8 * np.pi  # |x| beyond this (or non-finite x): np.exp, element by element


class _Workspace:
    """Scratch arrays of one thread for the fused kernel, reused from chunk to chunk and call to call
    (no allocation, no page faults). Holds a few MB per thread."""

    def __init__(self) -> None:
        self._flat: dict[tuple[str, str], np.ndarray] = {}
        self._views: dict[tuple, np.ndarray] = {}

    def __call__(self, name: str, shape: tuple[int, ...], dtype=float) -> np.ndarray:
        key = (name, shape, dtype)
        a = self._views.get(key)
        if a is None:
            n = math.prod(shape)
            fkey = (name, np.dtype(dtype).char)
            flat = self._flat.get(fkey)
            if flat is None or flat.size < n or len(self._views) > 4096:
                if flat is None or flat.size < n:
                    flat = self._flat[fkey] = np.empty(n, dtype=dtype)
                self._views.clear()
            a = self._views[key] = flat[:n].reshape(shape)
        return a


_TLS = threading.local()


def _workspace() -> _Workspace:
    ws = getattr(_TLS, "ws", None)
    if ws is None:
        ws = _TLS.ws = _Workspace()
    return ws


def _expj_table(x: np.ndarray, out: np.ndarray, ws: _Workspace | None = None) -> np.ndarray:
    """exp(j x) into ``out`` (complex, x's shape): by table and series where |x| <= _FAST_BOUND, by
    np.exp elsewhere (and for NaN). Element by element, so a slot's value never depends on its
    neighbours. Scratch from ``ws`` when given (the fused kernel), else fresh arrays."""
    def tmp(name, dtype=float):
        return np.empty(x.shape, dtype) if ws is None else ws(name, x.shape, dtype)

    u = np.multiply(x, _TURN, out=tmp("xu"))
    m = np.rint(u, out=tmp("xm"))
    idx = tmp("xi", np.intp)
    np.copyto(idx, m, casting="unsafe")
    np.bitwise_and(idx, _NT - 1, out=idx)  # m mod NT, and in range whatever m is (NaN x gives NaN r)
    r = np.subtract(u, m, out=u)
    z = np.multiply(r, r, out=m)
    g = np.take(_TAB, idx, out=tmp("xg", complex), mode="clip")
    re, im = out.real, out.imag
    np.multiply(z, _C1, out=re)
    re += 1.0
    np.multiply(z, _S2, out=im)
    im += _H
    im *= r
    out *= g
    if not (-_FAST_BOUND <= x.min() and x.max() <= _FAST_BOUND):  # rare: wild or NaN phases
        wild = ~(np.abs(x) <= _FAST_BOUND)
        out[wild] = np.exp(1j * x[wild])
    return out


# ----------------------------------------------------------------------------------------------
# Fused slot evaluation: positions, W, theta -> (R^U, G), for big batches
# ----------------------------------------------------------------------------------------------

_CHUNK = 2048  # slots per kernel call (measured: smaller pays more per-call overhead, larger is no faster)
try:
    _CPUS = len(os.sched_getaffinity(0))
except AttributeError:  # pragma: no cover - not Linux
    _CPUS = os.cpu_count() or 1
_POOL: ThreadPoolExecutor | None = None
_POOL_LOCK = threading.Lock()


def _pool(n: int) -> ThreadPoolExecutor:
    global _POOL
    with _POOL_LOCK:
        if _POOL is None or _POOL._max_workers < n:  # type: ignore[attr-defined]
            _POOL = ThreadPoolExecutor(max_workers=n, thread_name_prefix="moisac-physics")
        return _POOL


def _flat(x: np.ndarray, full: tuple[int, ...], tail: tuple[int, ...], B: int) -> np.ndarray:
    """x broadcast to ``full + tail`` and flattened to ``(B,) + tail`` (a view when it can be)."""
    if x.shape != full + tail:
        x = np.broadcast_to(x, full + tail)
    return x.reshape((B,) + tail)


def _per_slot(x, full: tuple[int, ...], B: int):
    """A per-slot number as a float (when it is one number for all slots) or flattened: (B,)."""
    x = np.asarray(x, dtype=float)
    return float(x) if x.ndim == 0 else _flat(x, full, (), B)


_PAD = 8  # chunks are computed on a multiple of this many slots (see `_slot_chunk`)


def _rows(a: np.ndarray, i0: int, i1: int, Cp: int) -> np.ndarray:
    """Rows i0..i1 of a per-slot array, padded to Cp rows by repeating the last one."""
    if i1 - i0 == Cp:
        return a[i0:i1]
    out = np.empty((Cp,) + a.shape[1:], dtype=a.dtype)
    out[:i1 - i0] = a[i0:i1]
    out[i1 - i0:] = a[i1 - 1]
    return out


def _chunk_of(x, i0: int, i1: int, Cp: int):
    """Rows i0..i1 (padded to Cp) of a per-slot (B, ...) array, batch moved last: (..., Cp);
    constants (floats) come back as they are."""
    if isinstance(x, float):
        return x
    x = _rows(x, i0, i1, Cp)
    return x if x.ndim == 1 else x.T


def _unbroadcast(x: np.ndarray, full: tuple[int, ...], shape: tuple[int, ...]) -> np.ndarray:
    """x of shape `full`, constant along the axes that `shape` broadcasts: the `shape` part of it
    (0-d as a numpy scalar, as numpy's reductions give it)."""
    if shape != full:
        lead = len(full) - len(shape)
        ix = (0,) * lead + tuple(slice(0, 1) if s == 1 and f != 1 else slice(None)
                                 for s, f in zip(shape, full[lead:]))
        x = x[ix].copy()
    return x[()] if x.ndim == 0 else x


def _expj(x: np.ndarray) -> np.ndarray:
    """exp(j x) by `_expj_table`, into a fresh array."""
    return _expj_table(x, np.empty(x.shape, dtype=complex))


class _SlotPlan:
    """Everything `slot_objectives` needs, flattened to B slots (or kept constant where it is one)."""

    __slots__ = ("B", "M", "N", "Lx", "Ly", "q_r", "q_b", "b_const", "q_t", "q_u", "u_const", "q_g",
                 "g_const", "L0", "ib", "iru", "ibu", "eta", "theta", "W", "noise", "nlos_mode", "nlos",
                 "bu_const", "rate", "G")


def _bu_terms(q_u, q_b, L0, ibu, eta, M, phase):
    """conj(E h_bu) (N, M, X) = scale_bu c1 conj(g_L) and the complex factor scale_bu c2 (N, 1, X) of
    conj(g_N), for q_u (N, 3, X), q_b (3, X) (X = _PAD or C)."""
    d = q_u - q_b
    sq = d * d
    d2 = sq[:, 0] + sq[:, 1] + sq[:, 2]  # (N, X)
    kx = d[:, 0] * (np.pi / np.sqrt(d2))  # pi k_bu_x
    z = phase(kx)  # exp(j pi k_x) = conj(g_L[1])
    scale = np.sqrt(L0) * d2 ** (np.multiply(ibu, -0.25))
    c1 = np.sqrt(np.divide(eta, np.add(eta, 1.0)))
    c2 = np.sqrt(np.divide(1.0, np.add(eta, 1.0)))
    los = np.empty((d.shape[0], M) + d2.shape[1:], dtype=complex)
    los[:, 0] = scale * c1
    for m in range(1, M):
        np.multiply(los[:, m - 1], z, out=los[:, m])
    f = (scale * c2)[:, None].astype(complex)
    return los, f


def _padded(C0: int) -> int:
    """The number of slots a chunk of C0 slots is computed on."""
    return max(_PAD, -(-C0 // _PAD) * _PAD)


def _theta_phasors(pl: _SlotPlan, i0: int, i1: int, out: np.ndarray, ws: _Workspace) -> np.ndarray:
    """exp(j theta) of slots i0..i1 (padded), as out[ly, lx, :] = exp(j theta[lx Ly + ly]): (Ly, Lx, C)."""
    Ly, Lx, C = out.shape
    th = ws("th", (Ly, Lx, C))
    th[...] = _rows(pl.theta, i0, i1, C).reshape(C, Lx, Ly).T
    return _expj_table(th, out, ws)


def _slot_chunk(pl: _SlotPlan, i0: int, i1: int, xy: np.ndarray | None, VT: np.ndarray | None = None) -> None:
    """R^U and G of slots i0..i1 into pl.rate, pl.G. All arrays batch-last: (..., C). ``xy``: the
    chunk's NLoS normals (C0, N, M, 2) if drawn; ``VT``: its `_theta_phasors` if already computed.

    A slot's numbers depend on that slot's inputs only, bit for bit: every elementwise op runs along
    the slot axis, contiguous, on a multiple of _PAD slots (a short chunk is padded by repeating its
    last slot), so numpy takes the same SIMD path for every slot whatever the batch size or position.
    """
    C0 = i1 - i0
    C = _padded(C0)
    M, N, Lx, Ly = pl.M, pl.N, pl.Lx, pl.Ly
    L, T = Lx * Ly, N + 1
    w = _workspace()
    q_r = _chunk_of(pl.q_r, i0, i1, C)  # (3, C)
    q_b = pl.q_b if pl.b_const else _chunk_of(pl.q_b, i0, i1, C)  # (3, 1) or (3, C)
    L0, ib, iru = (_chunk_of(x, i0, i1, C) for x in (pl.L0, pl.ib, pl.iru))

    # Geometry: D[0] = q_r - q_b (BS -> IRS), D[1 + t] = q_t - q_r (IRS -> user t, then the target).
    D = w("D", (T + 1, 3, C))
    np.subtract(q_r, q_b, out=D[0])
    q_t = pl.q_t  # (T, 3, 1): users, then the target
    if q_t is None:  # users or target per slot
        q_t = w("qt", (T, 3, C))
        q_t[:N] = pl.q_u if pl.u_const else _rows(pl.q_u, i0, i1, C).transpose(1, 2, 0)
        q_t[N] = pl.q_g if pl.g_const else _chunk_of(pl.q_g, i0, i1, C)
    np.subtract(q_t, q_r, out=D[1:])
    sq = np.multiply(D, D, out=w("sq", D.shape))
    d2 = np.add(sq[:, 0], sq[:, 1], out=w("d2", (T + 1, C)))
    d2 += sq[:, 2]  # squared distances
    ip = np.sqrt(d2, out=w("ip", (T + 1, C)))
    np.divide(np.pi, ip, out=ip)
    kp = np.multiply(D[:, :2], ip[:, None], out=sq[:, :2])  # pi k_x, pi k_y

    # The geometric phases: for each t pi (k_t + k_br) in x and y, then pi k_br_x; their phasors.
    ang = w("ang", (2 * T + 1, C))
    np.add(kp[1:], kp[0], out=ang[:2 * T].reshape(T, 2, C))
    ang[2 * T] = kp[0, 0]
    P = _expj_table(ang, w("P", ang.shape, complex), w)
    WXY = P[:2 * T].reshape(T, 2, C)
    wx, wy = WXY[:, 0], WXY[:, 1]  # (T, C): the x and y steps of conj(a_t) * alpha_br
    zc = P[2 * T]  # conj(alpha_b[1])
    if VT is None:
        VT = _theta_phasors(pl, i0, i1, w("V", (Ly, Lx, C), complex), w)

    # S_t = sum_l conj(a_t,l) v_l alpha_br_l = sum_lx wx^lx sum_ly wy^ly V[lx, ly], by Horner (T, C).
    if Ly == 1:
        Q = np.broadcast_to(VT[0], (T, Lx, C))
    else:
        Q = np.multiply(VT[Ly - 1], wy[:, None], out=w("Q", (T, Lx, C), complex))
        for ly in range(Ly - 2, -1, -1):
            Q += VT[ly]
            if ly:
                Q *= wy[:, None]
    if Lx == 1:
        S = Q[:, 0]
    else:
        S = np.multiply(Q[:, Lx - 1], wx, out=w("S", (T, C), complex))
        for lx in range(Lx - 2, -1, -1):
            S += Q[:, lx]
            if lx:
                S *= wx

    # y_i = alpha_b^H w_i (N, C), by Horner in conj(alpha_b[1]).
    Wc = w("W", (M, N, C), complex)
    Wc[...] = _rows(pl.W, i0, i1, C).transpose(1, 2, 0)
    if M == 1:
        y = Wc[0]
    else:
        y = np.multiply(Wc[M - 1], zc, out=w("y", (N, C), complex))
        for m in range(M - 2, -1, -1):
            y += Wc[m]
            if m:
                y *= zc

    # Path gains: pw_br = d_br^(-iota_br / 2), pw_ru[n] = d_ru_n^(-iota_ru / 2).
    pw = w("pw", (T, C))
    if isinstance(ib, float) and isinstance(iru, float) and ib == iru:
        np.power(d2[:T], -0.25 * ib, out=pw)
    else:
        np.power(d2[0], np.multiply(ib, -0.25), out=pw[0])
        np.power(d2[1:T], np.multiply(iru, -0.25), out=pw[1:])
    pw_br, pw_ru = pw[0], pw[1:]

    # G = beta_br |S_target|^2 sum_i |y_i|^2.
    t2 = w("t2", (N, 2 * C))
    yv = np.multiply(y.view(float), y.view(float), out=t2)
    yy = yv.sum(axis=0, out=w("yy", (2 * C,)))
    sg = S[N].view(float)
    sg = np.multiply(sg, sg, out=t2[0])
    G = np.multiply(pw_br, pw_br, out=w("G", (C,)))
    G *= L0
    c1 = w("c1", (C,))
    G *= np.add(sg[0::2], sg[1::2], out=c1)
    G *= np.add(yy[0::2], yy[1::2], out=c1)
    pl.G[i0:i1] = G[:C0]

    # Direct rows conj(h_bu) (N, M, C).
    if pl.bu_const is not None:
        los, f = pl.bu_const
    else:
        q_u = pl.q_u if pl.u_const else _rows(pl.q_u, i0, i1, C).transpose(1, 2, 0)
        los, f = _bu_terms(q_u, q_b, L0, _chunk_of(pl.ibu, i0, i1, C), _chunk_of(pl.eta, i0, i1, C), M,
                           _expj)
    if pl.nlos_mode is None:
        hc = los
    else:
        g = _rows(xy.view(complex)[..., 0] if pl.nlos_mode == "xy" else pl.nlos[i0:i1], 0, C0, C)  # (C, N, M)
        hc = np.conjugate(g.transpose(1, 2, 0), out=w("hc", (N, M, C), complex))
        if pl.nlos_mode == "xy":
            hc *= np.sqrt(0.5)  # (x - j y) / sqrt(2): conj(draw_nlos) exactly
        hc *= f
        hc += los

    # HW[n, i] = conj(h_bu_n) w_i + sqrt(beta_br) sqrt(L0 / d_ru_n^iota_ru) S_n y_i.
    HW = np.multiply(hc[:, 0, None], Wc[None, 0], out=w("HW", (N, N, C), complex))
    tmp = w("tmp", (N, N, C), complex)
    for m in range(1, M):
        np.multiply(hc[:, m, None], Wc[None, m], out=tmp)
        HW += tmp
    a = np.multiply(pw_ru, pw_br, out=w("a", (N, C)))
    a *= L0
    aS = np.multiply(S[:N], a, out=w("aS", (N, C), complex))
    np.multiply(aS[:, None], y[None], out=tmp)
    HW += tmp

    # SINR and R^U.
    hv = HW.view(float)
    np.multiply(hv, hv, out=hv)
    Pw = np.add(hv[..., 0::2], hv[..., 1::2], out=w("Pw", (N, N, C)))  # |h~_n w_i|^2
    sig = Pw.reshape(N * N, C)[:: N + 1]
    den = Pw.sum(axis=1, out=w("den", (N, C)))
    den -= sig
    den += _chunk_of(pl.noise, i0, i1, C)
    np.divide(sig, den, out=den)
    den += 1.0
    np.log2(den, out=den)
    pl.rate[i0:i1] = den.sum(axis=0, out=w("R", (C,)))[:C0]


def _chunk_bounds(pl: _SlotPlan, i: int) -> tuple[int, int]:
    return i * _CHUNK, min(pl.B, (i + 1) * _CHUNK)


def _run_chunks(pl: _SlotPlan, nchunks: int, rng: np.random.Generator | None, threads: int | None) -> None:
    """All chunks, in order. With 2+ threads, a helper thread makes each chunk's NLoS draw (``rng``:
    in chunk order, so the stream of one big draw) and its exp(j theta) into a ring of buffers, while
    the calling thread computes the rest. Both halves release the GIL in big numpy calls; more
    threads would only fight the caller for the GIL (a chunk is ~100 numpy calls), so there are none."""
    N, M, L = pl.N, pl.M, pl.Lx * pl.Ly
    draw = rng is not None
    if (threads is not None and int(threads) <= 1) or nchunks <= 1 or _CPUS == 1:
        w = _workspace()
        with np.errstate(invalid="ignore"):  # NaN phases (a UAV on the BS) give NaN, as np.exp does
            for i in range(nchunks):
                i0, i1 = _chunk_bounds(pl, i)
                if draw:
                    xy = rng.standard_normal(out=w("nlos", (i1 - i0, N, M, 2)))
                else:
                    xy = pl.nlos[i0:i1] if pl.nlos_mode == "xy" else None
                _slot_chunk(pl, i0, i1, xy)
        return
    R = 3  # ring slots: the helper works up to two chunks ahead
    w = _workspace()  # the caller's: it owns the ring for this call
    ring_xy = w("ring_xy", (R, _CHUNK, N, M, 2)) if draw else None
    ring_v = w("ring_v", (R, L * _padded(_CHUNK)), complex)
    free = [threading.Semaphore(1) for _ in range(R)]
    ready: queue.SimpleQueue = queue.SimpleQueue()
    stop = threading.Event()

    def produce() -> None:
        w = _workspace()
        try:
            with np.errstate(invalid="ignore"):
                for i in range(nchunks):
                    s = i % R
                    while not free[s].acquire(timeout=0.05):
                        if stop.is_set():
                            return
                    if stop.is_set():
                        return
                    i0, i1 = _chunk_bounds(pl, i)
                    if draw:
                        rng.standard_normal(out=ring_xy[s, :i1 - i0])
                    C = _padded(i1 - i0)
                    _theta_phasors(pl, i0, i1, ring_v[s, :L * C].reshape(pl.Ly, pl.Lx, C), w)
                    ready.put(i)
        except BaseException as e:  # handed to the caller
            ready.put(e)

    fut = _pool(1).submit(produce)
    try:
        with np.errstate(invalid="ignore"):
            for _ in range(nchunks):
                i = ready.get()
                if isinstance(i, BaseException):
                    raise i
                s = i % R
                i0, i1 = _chunk_bounds(pl, i)
                if draw:
                    xy = ring_xy[s, :i1 - i0]
                else:
                    xy = pl.nlos[i0:i1] if pl.nlos_mode == "xy" else None
                C = _padded(i1 - i0)
                _slot_chunk(pl, i0, i1, xy, ring_v[s, :L * C].reshape(pl.Ly, pl.Lx, C))
                free[s].release()
    finally:
        stop.set()
        fut.result()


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
    threads: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """One slot's objectives ``(R^U, G)`` for a batch of slots, in one fused call: the fast path.

    Equals, to ~1e-13 relative (rounding only), and with the same shapes::

        ch = channels(scenario, q_r, rng, q_u=q_u, q_g=q_g, nlos=nlos)
        H = composite_channel(ch.h_bu, ch.h_ru, theta, ch.H_br)
        rate, G = sum_rate(H, W, noise_power), beampattern_gain(ch.b, theta, ch.H_br, W)

    including the random numbers: with ``rng`` and no ``nlos`` it draws exactly what `channels`
    draws (the standard-normal stream of one draw of shape ``batch + (N, M, 2)``, in order), so a
    seeded call gives the composition's numbers and leaves ``rng`` in the same state. ``noise_power``
    defaults to the scenario's sigma^2 (give it for a `LinkParams`). Arguments as in `channels`,
    `composite_channel` and `sinr`: ``q_r (..., 3)``, ``theta (..., L)``, ``W (..., M, N)``.

    A slot's result depends on that slot's inputs only, bit for bit (not on the batch size or the
    slot's position in it), so a batch equals the same slots evaluated one at a time exactly.

    How: it never forms H_br (rank one: ``h_ru^H Phi H_br = sqrt(beta) (h_ru^H Phi alpha_br)
    alpha_b^H``), sums the IRS terms of all users and the target by Horner's rule over the UPA's x
    and y steps, computes exp(j x) by table, works batch-last in chunks of `_CHUNK` slots with
    reused scratch arrays, and, given 2+ ``threads`` (default: the usable cores), makes the chunks'
    NLoS draws and exp(j theta) in a helper thread while the calling thread computes the rest.
    For a handful of slots (< ~16) the composition is as fast; from ~100 slots this is several
    times faster, and ~5x at 100k slots on 2 cores.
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
    theta = np.asarray(theta, dtype=float)
    W = np.asarray(W)
    noise_power = np.asarray(noise_power, dtype=float)
    M, N, Lx, Ly = p.M, q_u.shape[-2], p.Lx, p.Ly
    if theta.shape[-1:] != (Lx * Ly,) or W.shape[-2:] != (M, N):
        raise ValueError(f"theta (..., {Lx * Ly}) and W (..., {M}, {N}) expected, got {theta.shape}, {W.shape}")

    # The shapes of the composition (see `channels`, `composite_channel`, `sinr`, `beampattern_gain`).
    pshape = np.broadcast_shapes(*(np.shape(x) for x in (p.L0, p.iota_bu, p.iota_br, p.iota_ru, p.rician)),
                                 p.q_b.shape[:-1])
    batch = np.broadcast_shapes(q_r.shape[:-1], q_u.shape[:-2], np.shape(p.L0))  # channels' batch
    hbr = np.broadcast_shapes(q_r.shape[:-1], pshape)
    rate_shape = np.broadcast_shapes(batch, hbr, q_u.shape[:-2], theta.shape[:-1], W.shape[:-2],
                                     noise_power.shape)
    gain_shape = np.broadcast_shapes(q_g.shape[:-1], q_r.shape[:-1], hbr, theta.shape[:-1], W.shape[:-2])
    full = np.broadcast_shapes(rate_shape, gain_shape)
    B = math.prod(full)

    pl = _SlotPlan()
    pl.B, pl.M, pl.N, pl.Lx, pl.Ly = B, M, N, Lx, Ly
    pl.q_r = _flat(q_r, full, (3,), B)
    q_b = np.asarray(p.q_b, dtype=float)
    pl.b_const = q_b.ndim == 1
    pl.q_b = q_b[:, None] if pl.b_const else _flat(q_b, full, (3,), B)
    pl.L0 = _per_slot(p.L0, full, B)
    pl.ib = _per_slot(p.iota_br, full, B)
    pl.iru = _per_slot(p.iota_ru, full, B)
    pl.ibu = _per_slot(p.iota_bu, full, B)
    pl.eta = _per_slot(p.rician, full, B)
    pl.noise = _per_slot(noise_power, full, B)
    pl.theta = _flat(theta, full, (Lx * Ly,), B)
    pl.W = _flat(W, full, (M, N), B)
    pl.u_const, pl.g_const = q_u.ndim == 2, q_g.ndim == 1
    pl.q_u = q_u[..., None] if pl.u_const else _flat(q_u, full, (N, 3), B)
    pl.q_g = q_g[:, None] if pl.g_const else _flat(q_g, full, (3,), B)
    pl.q_t = np.concatenate([pl.q_u, pl.q_g[None]]) if pl.u_const and pl.g_const else None
    params_const = pl.b_const and all(isinstance(x, float) for x in (pl.L0, pl.ibu, pl.eta))

    # NLoS: drawn per chunk in order (same stream as one draw), or given / drawn up front when the
    # channels' batch is smaller than the full one.
    pl.nlos_mode, pl.nlos = None, None
    draw_chunks = False
    if nlos is not None:
        g = np.asarray(nlos)
        np.broadcast_shapes(g.shape, batch + (N, M))
        pl.nlos_mode, pl.nlos = "c", _flat(g, full, (N, M), B)
    elif rng is not None:
        if batch == full:
            pl.nlos_mode, draw_chunks = "xy", True
        else:
            xy_all = rng.standard_normal(batch + (N, M, 2))
            pl.nlos_mode = "xy"
            pl.nlos = np.ascontiguousarray(np.broadcast_to(xy_all, full + (N, M, 2)).reshape(B, N, M, 2))
    pl.bu_const = None
    if pl.u_const and params_const:  # the direct links' constant part, computed once (on _PAD equal
        # slots, the way a chunk computes it per slot, so the numbers are the same bit for bit)
        los, f = _bu_terms(np.repeat(pl.q_u, _PAD, axis=-1), np.repeat(pl.q_b, _PAD, axis=-1), pl.L0, pl.ibu,
                           pl.eta, M, _expj)
        pl.bu_const = (los[..., :1].copy(), f[..., :1].copy())

    pl.rate = np.empty(B)
    pl.G = np.empty(B)
    nchunks = -(-B // _CHUNK)
    _run_chunks(pl, nchunks, rng if draw_chunks else None, threads)
    rate = _unbroadcast(pl.rate.reshape(full), full, rate_shape)
    G = _unbroadcast(pl.G.reshape(full), full, gain_shape)
    return rate, G
