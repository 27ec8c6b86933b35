"""Alternating optimisation of (W, theta) in one slot, and the epsilon-constraint trade-off sweep.

The slot objective (Eq. 24 without the energy term, which W and theta do not change) is
``f = zeta1 eta1 R^U + zeta2 eta2 10 log10 G``. It is traced by the epsilon-constraint problems

    P(Gamma):   maximise_{W, theta} G   s.t.  SINR_n >= Gamma_n,  sum ||w_n||^2 <= P_max,  |v_l| = 1,

each solved by AO (`ao_gain`): the BS step (`bs_step.bs_sdr`, SDR + extraction) and the IRS step
(`irs_step.irs_elementwise_gain` by default, or `irs_step.irs_sdr`) alternate; a step's result is
accepted only if it is feasible and does not lower G, so the recorded G history never decreases.

`tradeoff` sweeps Gamma = tau * SINR^rate, where SINR^rate is the per-user SINR of the sum-rate point
(`ao_sum_rate`: WMMSE and element-wise phases alternating; targets below 1e-3 become 0). tau runs
downwards from below 1 (default 0.9, 0.6, 0.3, 0.1; tau = 1 itself is degenerate: the sum-rate point
is on the boundary of the SINR region, so P(SINR^rate) has no interior and the SDR fails
numerically), so every target is feasible (the previous point meets it) and each AO warm-starts from
the previous point. The curve's end points are the sum-rate point and the closed-form sensing optimum
(Gamma = 0). Because the targets fix every user's SINR while f only sees their sum, the curve's best
f is then improved by `ao_weighted` (element-wise phases for f, then the BS SDR with Gamma = the
current SINRs: neither lowers f), started from the best curve point and from the sum-rate point
(measured: the latter usually ends higher).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .bs_step import _FEAS_RTOL, bs_sdr
from .closed_forms import sensing_closed_form, wmmse
from .irs_step import irs_elementwise_gain, irs_elementwise_weighted, irs_sdr
from .slot import Slot, SlotWeights

__all__ = ["SlotPoint", "AOResult", "ao_gain", "ao_sum_rate", "ao_weighted", "tradeoff", "TradeOff"]

FAST_KEEP = (0.9, 0.7, 0.4, 0.0)  # slack schedule of the fast IRS step (irs_elementwise_gain)


@dataclass
class SlotPoint:
    """A feasible (W, theta) of one slot with its objectives."""

    W: np.ndarray
    theta: np.ndarray
    rate: float
    gain: float
    value: float  # f
    label: str  # "sensing" | "sum-rate" | "eps" | "polished"
    Gamma: np.ndarray | None = None
    tau: float | None = None


def _point(slot: Slot, W, theta, weights: SlotWeights, label: str, **kw) -> SlotPoint:
    r, g = float(slot.rate(W, theta)), float(slot.gain(W, theta))
    return SlotPoint(W, np.mod(theta, 2 * np.pi), r, g, float(weights.value(r, g)), label, **kw)


@dataclass
class AOResult:
    status: str  # "optimal" (converged or max_iter), or the first BS step's status when infeasible
    W: np.ndarray | None = None
    theta: np.ndarray | None = None
    gain: float = float("nan")
    history: list[float] = field(default_factory=list)  # G after every half-step (non-decreasing)
    iterations: int = 0
    bs_gaps: list[float] = field(default_factory=list)  # relaxation gap of each BS step
    bs_rank_one: list[bool] = field(default_factory=list)
    inaccurate: int = 0  # BS/IRS solves that ended optimal_inaccurate (accepted, flagged)

    @property
    def ok(self) -> bool:
        return self.W is not None


def ao_gain(slot: Slot, Gamma: np.ndarray | float, theta0: np.ndarray, *, W0: np.ndarray | None = None,
            irs: str = "fast", max_iter: int = 4, tol: float = 1e-4, n_random: int = 16,
            rng: np.random.Generator | None = None) -> AOResult:
    """AO for P(Gamma) from phases theta0 (module docstring). ``W0``: a feasible start at theta0 (optional;
    kept if the first BS step cannot improve on it, e.g. when its extraction fails)."""
    Gamma = np.broadcast_to(np.asarray(Gamma, dtype=float), (slot.N,)).copy()
    theta = np.mod(np.asarray(theta0, float), 2 * np.pi)
    out = AOResult("optimal")
    G = -np.inf
    if W0 is not None and np.all(slot.sinr(W0, theta) >= Gamma * (1 - _FEAS_RTOL)):
        out.W, G = W0, float(slot.gain(W0, theta))
        out.history.append(G)
    for k in range(max_iter):
        r = bs_sdr(slot, theta, Gamma, n_random=n_random, rng=rng)
        out.inaccurate += r.inaccurate
        if not r.ok:
            if out.W is None:
                out.status = r.status
                return out
        else:
            out.bs_gaps.append(r.gap)
            out.bs_rank_one.append(r.rank_one)
            if r.gain >= G:
                out.W, G = r.W, r.gain
        out.history.append(G)
        if irs == "fast":
            q = irs_elementwise_gain(slot, out.W, theta, Gamma, keep=FAST_KEEP)
        elif irs == "sdr":
            q = irs_sdr(slot, out.W, Gamma, theta_fallback=theta, rng=rng)
            out.inaccurate += q.inaccurate
        else:
            raise ValueError(f"irs must be 'fast' or 'sdr', got {irs!r}")
        if q.ok and q.gain >= G:
            theta, G = q.theta, q.gain
        out.history.append(G)
        out.iterations = k + 1
        prev = out.history[-3] if len(out.history) >= 3 else -np.inf
        if np.isfinite(prev) and G - prev <= tol * abs(G):
            break
    out.theta, out.gain = theta, G
    return out


def ao_sum_rate(slot: Slot, theta0: np.ndarray, *, W0: np.ndarray | None = None, max_iter: int = 6,
                tol: float = 1e-4) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sum-rate AO: WMMSE for W, element-wise ascent of R^U for theta, alternating; from theta0.

    Returns (W, theta, history of R^U after each half-step, non-decreasing)."""
    theta = np.mod(np.asarray(theta0, float), 2 * np.pi)
    res = wmmse(slot.H(theta), slot.p_max, slot.noise, W0, max_iter=100, tol=1e-5)
    W = res.W
    hist = [float(res.rate)]
    for _ in range(max_iter):
        theta, h = irs_elementwise_weighted(slot, W, theta, 1.0, 0.0, max_sweeps=4)
        hist.append(max(float(h[-1]), hist[-1]))
        res = wmmse(slot.H(theta), slot.p_max, slot.noise, W, max_iter=100, tol=1e-5)  # warm: never lower
        W = res.W
        hist.append(max(float(res.rate), hist[-1]))
        if hist[-1] - hist[-3] <= tol * abs(hist[-1]):
            break
    return W, theta, np.array(hist)


def ao_weighted(slot: Slot, p: SlotPoint, weights: SlotWeights, *, rounds: int = 2) -> tuple[SlotPoint, list[float]]:
    """Polish a point for f: element-wise phases for f, then the BS SDR with Gamma = the current SINRs
    (R^U cannot fall, G cannot fall). Returns the point and the f history (non-decreasing)."""
    hist = [p.value]
    for _ in range(rounds):
        theta, _ = irs_elementwise_weighted(slot, p.W, p.theta, weights.rate, weights.gain_db, max_sweeps=3,
                                            gain_floor=weights.gain_floor)
        q = _point(slot, p.W, theta, weights, "polished", Gamma=p.Gamma, tau=p.tau)
        if q.value >= p.value:
            p = q
        sinr = slot.sinr(p.W, p.theta)
        sinr = np.where(sinr >= 1e-3, sinr * (1 - 1e-4), 0.0)  # below: the current W is strictly feasible
        r = bs_sdr(slot, p.theta, sinr, n_random=8)
        if r.ok:
            q = _point(slot, r.W, p.theta, weights, "polished", Gamma=p.Gamma, tau=p.tau)
            if q.value >= p.value:
                p = q
        hist.append(p.value)
        if hist[-1] - hist[-2] <= 1e-6 * abs(hist[-1]):
            break
    return p, hist


@dataclass
class TradeOff:
    """One slot's rate-versus-gain curve and the point with the largest f."""

    points: list[SlotPoint]  # sensing, sum-rate, then the eps points (tau descending)
    best: SlotPoint  # after polishing
    best_on_curve: SlotPoint
    ao: list[AOResult]  # one per tau
    theta_rate: np.ndarray  # for warm starts
    W_rate: np.ndarray

    def curve(self) -> np.ndarray:
        """(K, 2) array of (R^U, G) of the points."""
        return np.array([(p.rate, p.gain) for p in self.points])


def tradeoff(slot: Slot, weights: SlotWeights, *, taus=(0.9, 0.6, 0.3, 0.1), irs: str = "fast", max_iter: int = 3,
             warm: TradeOff | None = None, polish: bool = True, gamma_floor: float = 1e-3,
             rng: np.random.Generator | None = None) -> TradeOff:
    """The epsilon-constraint sweep of one slot (module docstring). ``warm``: the previous slot's result."""
    Ws, ths = sensing_closed_form(slot)
    points = [_point(slot, Ws, ths, weights, "sensing", Gamma=np.zeros(slot.N), tau=0.0)]
    if weights.rate > 0:
        starts = [ths] + ([warm.theta_rate] if warm is not None else [])
        best_r = None
        for th0 in starts:
            W0 = warm.W_rate if (warm is not None and th0 is not ths) else None
            W, th, _ = ao_sum_rate(slot, th0, W0=W0)
            cand = _point(slot, W, th, weights, "sum-rate", tau=1.0)
            if best_r is None or cand.rate > best_r.rate:
                best_r = cand
        points.append(best_r)
        sinr_rate = slot.sinr(best_r.W, best_r.theta)
        theta, W, aos = best_r.theta, best_r.W, []
        for tau in sorted(taus, reverse=True):
            Gamma = np.where(tau * sinr_rate >= gamma_floor, tau * sinr_rate, 0.0)
            res = ao_gain(slot, Gamma, theta, W0=W, irs=irs, max_iter=max_iter, rng=rng)
            aos.append(res)
            if res.ok:
                theta, W = res.theta, res.W
                points.append(_point(slot, res.W, res.theta, weights, "eps", Gamma=Gamma, tau=tau))
        theta_rate, W_rate = best_r.theta, best_r.W
    else:  # sensing only: the closed form is optimal
        aos, theta_rate, W_rate = [], ths, Ws
    on_curve = max(points, key=lambda p: p.value)
    best = on_curve
    if polish and weights.rate > 0 and weights.gain_db > 0:
        # Polish the best curve point and the sum-rate point (measured: the latter usually wins).
        starts = [on_curve] + [p for p in points if p.label == "sum-rate" and p is not on_curve]
        best = max((ao_weighted(slot, p, weights)[0] for p in starts), key=lambda p: p.value)
    return TradeOff(points, best, on_curve, aos, theta_rate, W_rate)
