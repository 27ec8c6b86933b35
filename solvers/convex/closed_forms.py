"""Closed forms and classical beamformers, batched over leading dimensions.

* `sensing_closed_form`: docs/model.md's sensing optimum, ``theta_l = arg b_l - arg alpha_br_l`` and every
  beam along alpha_b, which gives ``G = beta_br L^2 M P_max`` (`physics.sensing_gain_bound`).
* `mrt`, `zero_forcing`: maximum-ratio transmission (equal power) and zero-forcing with water-filling.
* `wmmse`: weighted MMSE (Shi, Razaviyayn, Luo, He 2011) for the sum rate under ``sum ||w_n||^2 <= P``.
* `water_filling`: ``max sum log2(1 + q_n g_n)`` s.t. ``sum q_n <= P``.

All take composite rows ``H (..., N, M)`` (`physics.composite_channel`) and return ``W (..., M, N)``
with column n = w_n at full power ``sum ||w_n||^2 = P_max``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from moisac import physics

from .slot import Slot, full_power

__all__ = ["sensing_closed_form", "mrt", "zero_forcing", "wmmse", "water_filling", "WMMSEResult"]


def water_filling(g: np.ndarray, p_max: float) -> np.ndarray:
    """Powers q (..., N) maximising ``sum_n log2(1 + q_n g_n)``, ``sum q_n = P``: ``q_n = (nu - 1/g_n)^+``."""
    g = np.asarray(g, dtype=float)
    inv = 1.0 / np.maximum(g, 1e-300)
    s = np.sort(inv, axis=-1)
    k = np.arange(1, g.shape[-1] + 1)
    nu = (p_max + np.cumsum(s, axis=-1)) / k  # water level if the k smallest 1/g are active
    active = nu > s  # true for a prefix
    kk = active.sum(axis=-1, keepdims=True)
    level = np.take_along_axis(nu, kk - 1, axis=-1)
    return np.maximum(level - inv, 0.0)


def sensing_closed_form(slot: Slot, split: str = "best_rate") -> tuple[np.ndarray, np.ndarray]:
    """(W, theta) of the sensing optimum (docs/model.md): theta aligns the IRS towards the target, every w_n
    is along alpha_b. Any power split gives the same G; ``split="best_rate"`` puts all the power on
    the user with the strongest composite channel along alpha_b (the sum rate of users sharing one
    beam is convex in the split, so a vertex of the simplex is best); ``"equal"`` splits it evenly
    (like `solvers.heuristic.SensingOptimalPolicy`)."""
    theta = physics.sensing_optimal_phases(slot.b, slot.alpha_br)
    u = slot.alpha_b / np.linalg.norm(slot.alpha_b, axis=-1, keepdims=True)  # (..., M)
    if split == "equal":
        p = np.full(slot.h_bu.shape[:-1], slot.p_max / slot.N)
    elif split == "best_rate":
        g = np.abs((slot.H(theta) @ u[..., :, None])[..., 0]) ** 2  # (..., N)
        p = np.where(np.arange(slot.N) == np.argmax(g, axis=-1)[..., None], slot.p_max, 0.0)
    else:
        raise ValueError(f"split must be 'best_rate' or 'equal', got {split!r}")
    W = u[..., :, None] * np.sqrt(p)[..., None, :]
    return W, theta


def mrt(H: np.ndarray, p_max: float) -> np.ndarray:
    """Maximum-ratio transmission: ``w_n = sqrt(P/N) h~_n^H / ||h~_n||``."""
    Hh = np.swapaxes(H.conj(), -1, -2)
    N = H.shape[-2]
    return Hh / np.linalg.norm(Hh, axis=-2, keepdims=True) * np.sqrt(p_max / N)


def zero_forcing(H: np.ndarray, p_max: float, noise: float) -> np.ndarray:
    """Zero-forcing ``W = H^+ diag(sqrt(q)) / ||.||`` with water-filled user powers q (needs M >= N).

    Columns f_n of ``H^+ = H^H (H H^H)^{-1}`` have h~_i f_n = delta_in, so with w_n = sqrt(q_n) f_n / ||f_n||
    the SINR is ``q_n / (||f_n||^2 sigma^2)``; q water-fills these gains."""
    if H.shape[-2] > H.shape[-1]:
        raise ValueError(f"zero-forcing needs M >= N, got N={H.shape[-2]} > M={H.shape[-1]}")
    Hh = np.swapaxes(H.conj(), -1, -2)
    F = Hh @ np.linalg.inv(H @ Hh)  # (..., M, N)
    fn2 = (np.abs(F) ** 2).sum(axis=-2)  # (..., N)
    q = water_filling(1.0 / (fn2 * noise), p_max)
    return F / np.sqrt(fn2)[..., None, :] * np.sqrt(q)[..., None, :]


class WMMSEResult(NamedTuple):
    W: np.ndarray  # (..., M, N), full power
    rate: np.ndarray  # (...) final sum rate
    history: np.ndarray  # (iters + 1, ...) sum rate after each iteration (non-decreasing)
    iterations: int


def _power_constrained(B: np.ndarray, C: np.ndarray, p_max: float, iters: int = 40) -> np.ndarray:
    """``W = (B + mu I)^{-1} C`` with the least mu >= 0 such that ||W||_F^2 <= P.

    With ``B = U diag(lam) U^H`` the power is ``p(mu) = sum_m D_m / (lam_m + mu)^2``; mu solves
    ``p(mu)^{-1/2} = P^{-1/2}`` (linear in mu for one term) by Newton steps kept inside a bisection bracket."""
    lam, U = np.linalg.eigh(B)  # B Hermitian PSD
    lam = np.maximum(lam, 0.0)
    UhC = np.swapaxes(U.conj(), -1, -2) @ C
    Dm = (np.abs(UhC) ** 2).sum(axis=-1)  # (..., M)

    def pw(mu):
        x = 1.0 / np.maximum(lam + mu[..., None], 1e-150)
        return (Dm * x * x).sum(axis=-1), -2.0 * (Dm * x * x * x).sum(axis=-1)

    zero = np.zeros(B.shape[:-2])
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        need = ~(pw(zero)[0] <= p_max)  # mu = 0 gives too much power (or B is singular along C)
        lo = np.zeros_like(zero)
        hi = np.sqrt(Dm.sum(axis=-1) / p_max) + 1e-300  # p(hi) <= P since lam >= 0
        mu = hi.copy()
        target = p_max ** -0.5
        for _ in range(iters):
            p, dp = pw(mu)
            over = p > p_max
            lo, hi = np.where(over, mu, lo), np.where(over, hi, mu)
            if np.all(np.abs(p / p_max - 1) < 1e-12):
                break
            psi, dpsi = p ** -0.5, -0.5 * p ** -1.5 * dp
            new = mu + (target - psi) / dpsi
            ok = np.isfinite(new) & (new > lo) & (new < hi)
            mu = np.where(ok, new, 0.5 * (lo + hi))
        mu = np.where(need, np.where(pw(mu)[0] > p_max, hi, mu), 0.0)
    inv = 1.0 / np.maximum(lam + mu[..., None], 1e-150)
    return U @ (inv[..., :, None] * UhC)


def wmmse(H: np.ndarray, p_max: float, noise: float, W0: np.ndarray | None = None, *, init: str = "best",
          max_iter: int = 200, tol: float = 1e-7) -> WMMSEResult:
    """Sum-rate WMMSE (unit weights) for composite rows H (..., N, M); batched.

    Iteration (noise normalised to 1 by H <- H / sigma): ``u_n = h_n w_n / (sum_i |h_n w_i|^2 + 1)``,
    ``omega_n = 1 / (1 - u_n^* h_n w_n)``, ``w_n = omega_n u_n (sum_i omega_i |u_i|^2 h_i^H h_i + mu I)^{-1} h_n^H``
    with mu >= 0 for the power budget. Each iteration is a block-coordinate step of the equivalent
    weighted-MSE problem, so the sum rate never decreases; it stops when it rises by less than
    ``tol`` (relative) or after ``max_iter``. Start: ``W0``, or ``init`` = "mrt", "zf" or "best" (the better
    of both, so the result is never worse than either).
    """
    Hs = H / np.sqrt(noise)
    if W0 is None:
        cands = [mrt(H, p_max)]
        if init in ("zf", "best") and H.shape[-2] <= H.shape[-1]:
            cands.append(zero_forcing(H, p_max, noise))
        if init == "zf":
            cands = cands[-1:]
        rates = np.stack([physics.sum_rate(Hs, Wc, 1.0) for Wc in cands])
        best = np.argmax(rates, axis=0)
        W0 = np.choose(best[..., None, None], cands) if len(cands) > 1 else cands[0]
    W = full_power(W0, p_max)
    hist = [physics.sum_rate(Hs, W, 1.0)]
    Hh = np.swapaxes(Hs.conj(), -1, -2)  # (..., M, N): columns h_n^H
    it = 0
    for it in range(1, max_iter + 1):
        Y = Hs @ W  # Y[n, i] = h_n w_i
        T = (np.abs(Y) ** 2).sum(axis=-1) + 1.0
        s = np.diagonal(Y, axis1=-2, axis2=-1)
        u = s / T
        e = np.maximum(1.0 - (u.conj() * s).real, 1e-300)
        om = 1.0 / e
        B = (Hh * (om * np.abs(u) ** 2)[..., None, :]) @ np.swapaxes(Hh.conj(), -1, -2)
        C = Hh * (om * u)[..., None, :]
        W_new = full_power(_power_constrained(B, C, p_max), p_max)
        r_new = physics.sum_rate(Hs, W_new, 1.0)
        keep = r_new < hist[-1]  # guard against rounding: never step down
        W = np.where(keep[..., None, None], W, W_new)
        hist.append(np.maximum(r_new, hist[-1]))
        if np.all(hist[-1] - hist[-2] <= tol * np.maximum(np.abs(hist[-1]), 1e-12)):
            break
    return WMMSEResult(W, hist[-1], np.array(hist), it)
