"""IRS step for fixed beamformers W: the phases theta.

With ``v = exp(j theta)`` and the linear forms of `Slot.irs_terms` (``h~_n w_i = d_ni + a_ni^T v``,
``b^H Phi H_br w_n = c_n^T v``), the epsilon-constraint problem of the AO in theta is

    maximise    G(v) = sum_n |c_n^T v|^2                                             (Eq. 14)
    subject to  |d_nn + a_nn^T v|^2 >= Gamma_n (sum_{i != n} |d_ni + a_ni^T v|^2 + sigma^2),   |v_l| = 1.

Two solvers:

* `irs_sdr` (the textbook method, for checking): with ``vbar = [v; 1]`` and ``V = vbar vbar^H``,
  ``|abar^T vbar|^2 = tr(conj(abar) abar^T V)``; drop rank(V) = 1:
  ``max tr(Cbar V)`` s.t. ``tr(S_hat_n V) - tr(I_hat_n V) >= Gamma_n``, ``diag(V) = 1``, ``V >= 0``
  (``S_hat_n`` the user's own term / sigma^2, ``I_hat_n`` = Gamma_n times its interference terms / sigma^2,
  separate Hermitian Parameters for DPP); built once per (L, N) (`IRSProblem`). Extraction: Gaussian
  randomisation ``xi ~ CN(0, V)``, ``theta_l = arg xi_l - arg xi_{L+1}``, best feasible draw.
* `irs_elementwise_gain` (the fast default): exact block-coordinate ascent, one element at a time.
  With the other elements fixed, G and every constraint are sinusoids of theta_l
  (``|x + a e^{j phi}|^2 = |x|^2 + |a|^2 + 2 Re(conj(x) a e^{j phi})``), so each constraint holds on an arc
  and the 1-D constrained maximum is the unconstrained maximiser or an arc end point: all candidates
  are evaluated and the best feasible one is kept (the current phase is always a candidate). Every
  step keeps feasibility and never decreases G. No penalty, no step size. Plain coordinate ascent
  stalls on the SINR boundary (one element cannot move along it), so it runs in stages: in stage k an
  element step must keep a fraction rho_k of each constraint's current slack (``keep``; the AO uses
  rho = 0.9, 0.7, 0.4, 0), which keeps the path off the boundary until the last stage. Measured on 14
  random (slot, Gamma) pairs: G reached 0.70-1.89x (mean 1.01x) of the SDR after randomisation, at
  ~1/20 of its time; plain ascent (rho = 0 only) reached 0.25-1.05x (mean 0.80x).

`irs_elementwise_weighted` does the same element-wise ascent for the weighted slot objective
``w_R R^U + w_G 10 log10 G`` (no constraints; the 1-D problem is solved on a grid plus a finer grid
around its best point, the current phase included): the sum-rate end of the AO uses it with w_G = 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import cvxpy as cp
import numpy as np

from .bs_step import solve_clarabel
from .slot import Slot

__all__ = ["IRSProblem", "IRSResult", "irs_sdr", "irs_elementwise_gain", "irs_elementwise_weighted"]

STATS = {"solves": 0, "optimal_inaccurate": 0, "infeasible": 0, "solver_error": 0, "retried": 0}
_FEAS_RTOL = 1e-6  # as in bs_step


@dataclass
class IRSResult:
    status: str  # "optimal" | "optimal_inaccurate" | "infeasible" | "no_feasible_draw" | "solver_error"
    theta: np.ndarray | None = None
    gain: float = float("nan")
    sdr_value: float = float("nan")
    gap: float = float("nan")
    rank_one: bool = False
    rank_ratio: float = float("nan")
    inaccurate: bool = False
    solve_time: float = 0.0
    history: np.ndarray | None = None  # element-wise: G after each sweep

    @property
    def ok(self) -> bool:
        return self.theta is not None


def _normalised_terms(slot: Slot, W: np.ndarray):
    d, a, c = slot.irs_terms(W)
    s = 1.0 / np.sqrt(slot.noise)
    return d * s, a * s, c


class IRSProblem:
    """The IRS-step SDR for one size (L, N), built once; `solve` sets the Parameters and re-solves."""

    def __init__(self, L: int, N: int):
        self.L, self.N = L, N
        K = L + 1
        self.C_hat = cp.Parameter((K, K), hermitian=True, name="C_hat")
        self.S_hat = [cp.Parameter((K, K), hermitian=True, name=f"S_hat_{n}") for n in range(N)]
        self.I_hat = [cp.Parameter((K, K), hermitian=True, name=f"I_hat_{n}") for n in range(N)]
        self.gamma = cp.Parameter(N, nonneg=True, name="gamma")
        self.V = cp.Variable((K, K), hermitian=True, name="V")
        tr = lambda X: cp.real(cp.trace(X))  # noqa: E731
        cons = [self.V >> 0, cp.real(cp.diag(self.V)) == 1]
        cons += [tr(self.S_hat[n] @ self.V) - tr(self.I_hat[n] @ self.V) >= self.gamma[n] for n in range(N)]
        self.problem = cp.Problem(cp.Maximize(tr(self.C_hat @ self.V)), cons)
        assert self.problem.is_dcp(dpp=True)

    def set(self, slot: Slot, W: np.ndarray, Gamma: np.ndarray) -> float:
        d, a, c = _normalised_terms(slot, W)
        N, L = self.N, self.L
        cbar = np.concatenate([c, np.zeros((N, 1))], axis=-1)  # (N, L+1)
        C = np.einsum("nk,nj->kj", cbar.conj(), cbar)
        scale = float(np.trace(C).real)
        self.C_hat.value = C / scale
        abar = np.concatenate([a, d[..., None]], axis=-1)  # (N, N, L+1)
        S = np.einsum("nik,nij->nikj", abar.conj(), abar)  # S[n, i] = conj(abar_ni) abar_ni^T
        for n in range(N):
            self.S_hat[n].value = S[n, n]
            self.I_hat[n].value = Gamma[n] * (S[n].sum(axis=0) - S[n, n])
        self.gamma.value = np.asarray(Gamma, float)
        return scale

    def solve(self, **kw) -> str:
        """Re-solve with Clarabel (`solve_clarabel`); returns cvxpy's status, never raises."""
        return solve_clarabel(self.problem, STATS, **kw)


_PROBLEMS: dict[tuple[int, int], IRSProblem] = {}


def irs_sdr(slot: Slot, W: np.ndarray, Gamma: np.ndarray | float = 0.0, *, n_random: int = 64,
            theta_fallback: np.ndarray | None = None, rng: np.random.Generator | None = None,
            fresh: bool = False) -> IRSResult:
    """The IRS step by SDR + Gaussian randomisation (module docstring). ``theta_fallback`` (e.g. the
    current phases) joins the candidates, so the result is never worse than it when it is feasible."""
    Gamma = np.broadcast_to(np.asarray(Gamma, dtype=float), (slot.N,)).copy()
    key = (slot.L, slot.N)
    if fresh:
        pb = IRSProblem(*key)
    else:
        pb = _PROBLEMS.get(key) or _PROBLEMS.setdefault(key, IRSProblem(*key))
    scale = pb.set(slot, W, Gamma)
    status = pb.solve()
    st = pb.problem.solver_stats
    t = float(st.solve_time or 0.0) if st is not None else 0.0
    if status in ("infeasible", "infeasible_inaccurate"):
        STATS["infeasible"] += 1
        return IRSResult("infeasible", solve_time=t)
    if status not in ("optimal", "optimal_inaccurate"):
        return IRSResult(status, solve_time=t)
    inacc = status == "optimal_inaccurate"
    STATS["optimal_inaccurate"] += inacc
    V = np.asarray(pb.V.value)
    sdr_value = float(pb.problem.value) * scale
    lam, U = np.linalg.eigh(V)
    lam = np.maximum(lam, 0.0)
    ratio = float(lam[-2] / lam[-1]) if lam[-1] > 0 else 0.0
    rng = np.random.default_rng(0) if rng is None else rng
    K = slot.L + 1
    z = (rng.standard_normal((n_random, K)) + 1j * rng.standard_normal((n_random, K))) * np.sqrt(0.5)
    xi = np.concatenate([U[:, -1][None, :], (z * np.sqrt(lam)) @ U.T], axis=0)  # principal + draws
    thetas = np.mod(np.angle(xi[:, :-1]) - np.angle(xi[:, -1:]), 2 * np.pi)
    if theta_fallback is not None:
        thetas = np.concatenate([thetas, np.asarray(theta_fallback, float)[None, :]], axis=0)
    s = slot.sinr(W, thetas)  # (draws, N), batched physics
    g = slot.gain(W, thetas)
    feas = np.all(s >= Gamma * (1 - _FEAS_RTOL), axis=-1)
    if not feas.any():
        return IRSResult("no_feasible_draw", sdr_value=sdr_value, rank_ratio=ratio, inaccurate=inacc, solve_time=t)
    k = int(np.argmax(np.where(feas, g, -np.inf)))
    gap = (sdr_value - g[k]) / sdr_value if sdr_value > 0 else 0.0
    return IRSResult(status, thetas[k], float(g[k]), sdr_value, float(gap), ratio < 1e-5, ratio, inacc, t)


def _sinusoid(x: np.ndarray, a: np.ndarray):
    """``|x + a e^{j phi}|^2 = k0 + Re(k e^{j phi})`` -> (k0, k) with k = 2 conj(x) a."""
    return (x.real ** 2 + x.imag ** 2) + (a.real ** 2 + a.imag ** 2), 2 * x.conj() * a


def irs_elementwise_gain(slot: Slot, W: np.ndarray, theta: np.ndarray, Gamma: np.ndarray | float = 0.0, *,
                         max_sweeps: int = 4, tol: float = 1e-4, eps: float = 1e-9,
                         keep: tuple[float, ...] = (0.0,)) -> IRSResult:
    """Exact element-wise ascent of G s.t. SINR_n >= Gamma_n (module docstring), from a feasible theta.

    Returns ``status="infeasible"`` (and theta unchanged) if the start violates the targets. ``eps``
    moves arc end points inside their arc so that rounding cannot make a chosen point infeasible."""
    N, L = slot.N, slot.L
    Gamma = np.broadcast_to(np.asarray(Gamma, dtype=float), (N,)).copy()
    theta = np.mod(np.asarray(theta, float), 2 * np.pi).copy()
    s0 = slot.sinr(W, theta)
    if np.any(s0 < Gamma * (1 - _FEAS_RTOL)):
        return IRSResult("infeasible", theta=None)
    d, a, c = _normalised_terms(slot, W)  # d (N, N), a (N, N, L), c (N, L)
    v = np.exp(1j * theta)
    z = d + a @ v  # z[n, i] = h~_n w_i / sigma
    y = c @ v  # y[n] = b^H Phi H_br w_n
    off = ~np.eye(N, dtype=bool)
    hist = [float(np.sum(np.abs(y) ** 2))]
    for rho in keep:  # stage: each element step keeps a fraction rho of every constraint's slack
        for _ in range(max_sweeps):
            for l in range(L):
                x = z - a[..., l] * v[l]
                yx = y - c[:, l] * v[l]
                g0, gk = _sinusoid(yx, c[:, l])  # G(phi) = sum g0 + Re(sum gk e^{j phi})
                G0, Gk = g0.sum(), gk.sum()
                q0, qk = _sinusoid(x, a[..., l])  # (N, N) each
                # constraint n: K0 + Re(Kk e^{j phi}) >= 0
                K0 = np.diagonal(q0) - Gamma * (q0 * off).sum(-1) - Gamma
                Kk = np.diagonal(qk) - Gamma * (qk * off).sum(-1)
                if rho:
                    K0 = K0 - rho * np.maximum(K0 + (Kk * v[l]).real, 0.0)
                r = np.abs(Kk)
                ratio = np.divide(-K0, r, out=np.full(N, 2.0), where=r > 0)
                arc = np.abs(ratio) < 1
                beta = np.arccos(np.clip(ratio[arc], -1, 1)) * (1 - eps)
                mid = -np.angle(Kk[arc])
                phi = np.concatenate([[-np.angle(Gk), theta[l]], mid + beta, mid - beta])
                e = np.exp(1j * phi)
                feas = np.all(K0[None, :] + (Kk[None, :] * e[:, None]).real >= 0, axis=-1)
                feas[1] = True  # the current phase is feasible by induction
                Gval = np.where(feas, G0 + (Gk * e).real, -np.inf)
                j = int(np.argmax(Gval))
                if j != 1 and Gval[j] > Gval[1]:
                    theta[l] = np.mod(phi[j], 2 * np.pi)
                    v[l] = np.exp(1j * theta[l])
                    z = x + a[..., l] * v[l]
                    y = yx + c[:, l] * v[l]
            hist.append(float(np.sum(np.abs(y) ** 2)))
            if hist[-1] - hist[-2] <= tol * hist[-1]:
                break
    G = float(slot.gain(W, theta))
    return IRSResult("optimal", theta, G, history=np.array(hist))


def irs_elementwise_weighted(slot: Slot, W: np.ndarray, theta: np.ndarray, w_rate: float = 1.0,
                             w_gain_db: float = 0.0, *, grid: int = 32, fine: int = 16, max_sweeps: int = 10,
                             tol: float = 1e-7, gain_floor: float = 1e-15) -> tuple[np.ndarray, np.ndarray]:
    """Element-wise ascent of ``f = w_R R^U + w_G 10 log10 G`` over theta, batched over leading dims.

    Each element's 1-D problem is solved on ``grid`` phases, then ``fine`` phases within one coarse
    step of the best; the current phase is a candidate, so f never decreases. Returns (theta, history
    of f after each sweep, shape (sweeps + 1, ...))."""
    N, L = slot.N, slot.L
    theta = np.mod(np.asarray(theta, float), 2 * np.pi).copy()
    theta = np.broadcast_to(theta, slot.b.shape[:-1] + (L,)).copy()
    d, a, c = _normalised_terms(slot, W)
    v = np.exp(1j * theta)
    z = d + (a @ v[..., None, :, None])[..., 0]  # (..., N, N)
    y = (c @ v[..., :, None])[..., 0]  # (..., N)
    eye = np.eye(N, dtype=bool)
    coarse = np.arange(grid) * (2 * np.pi / grid)
    offs = (np.arange(fine) - (fine - 1) / 2) * (2 * (2 * np.pi / grid) / fine)

    def f_of(zz, yy):
        P = zz.real ** 2 + zz.imag ** 2
        sig = np.diagonal(P, axis1=-2, axis2=-1)
        rate = np.log2(1 + sig / (P.sum(-1) - sig + 1.0)).sum(-1)
        out = w_rate * rate
        if w_gain_db:
            G = (yy.real ** 2 + yy.imag ** 2).sum(-1)
            out = out + w_gain_db * 10 * np.log10(np.maximum(G, gain_floor))
        return out

    hist = [f_of(z, y)]
    for _ in range(max_sweeps):
        for l in range(L):
            al, cl = a[..., l], c[..., l]
            x = z - al * v[..., l, None, None]
            yx = y - cl * v[..., l, None]
            best_phi = theta[..., l]
            for phis in (coarse, None):
                if phis is None:
                    phis = best_phi[..., None] + offs
                else:
                    phis = np.broadcast_to(phis, theta.shape[:-1] + (grid,))
                    phis = np.concatenate([best_phi[..., None], phis], axis=-1)
                phis = np.concatenate([theta[..., l, None], phis], axis=-1)  # current first: ties keep it
                e = np.exp(1j * phis)  # (..., K)
                zz = x[..., None, :, :] + al[..., None, :, :] * e[..., :, None, None]
                yy = yx[..., None, :] + cl[..., None, :] * e[..., :, None]
                f = f_of(zz, yy)  # (..., K)
                j = np.argmax(f, axis=-1)
                best_phi = np.take_along_axis(phis, j[..., None], axis=-1)[..., 0]
            theta[..., l] = np.mod(best_phi, 2 * np.pi)
            v[..., l] = np.exp(1j * theta[..., l])
            z = x + al * v[..., l, None, None]
            y = yx + cl * v[..., l, None]
        hist.append(f_of(z, y))
        if np.all(hist[-1] - hist[-2] <= tol * np.maximum(np.abs(hist[-1]), 1e-12)):
            break
    return theta, np.array(hist)
