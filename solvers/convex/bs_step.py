"""BS step: semidefinite relaxation of the beampattern-gain problem for fixed IRS phases.

With composite rows h~_n (fixed theta), ``Q_n = h~_n^H h~_n`` and ``A = H_br^H Phi^H b b^H Phi H_br`` the
problem in the covariances ``R_n = w_n w_n^H`` is (rank(R_n) = 1 dropped):

    maximise    sum_n tr(A R_n)                                              (G, Eq. 14)
    subject to  tr(Q_n R_n) - Gamma_n sum_{i != n} tr(Q_n R_i) >= Gamma_n sigma^2,   n = 1..N   (Eq. 11)
                sum_n tr(R_n) <= P_max,   R_n Hermitian PSD.

It is stated once per (M, N) (`BSProblem`) with Hermitian Parameters and re-solved (DPP): ``A_hat``,
``Q_hat_n = Q_n / sigma^2``, ``GQ_hat_n = Gamma_n Q_hat_n`` (a separate Parameter keeps the product
Gamma_n Q_n parameter-affine), ``gamma`` (the right-hand side Gamma_n sigma^2 / sigma^2) and ``p_max``.
``A_hat = A / tr(A)`` scales the objective to O(P_max).

Rank-one extraction (`extract`): principal eigenvectors, then (when some R_n is not numerically rank
one) Gaussian randomisation ``w_n ~ CN(0, R_n)``; each candidate keeps only its directions u_n, and the
powers are re-optimised exactly by the LP ``max sum_n p_n |c u_n|^2`` s.t. the SINR constraints (linear
in p) and ``sum p_n <= P_max``, so every returned W is feasible by construction, then checked with
`moisac.physics.sinr` (targets to 1e-6 relative) and scaled to full power. The relaxation gap is
(SDR value - extracted G) / SDR value. Theory: the problem is a separable SDP with N + 1 linear
constraints, so a rank-one optimum exists (Huang & Palomar 2010: at most N + 2 constraints); measured on
150 random slots and targets, Clarabel returned rank one every time, so randomisation is the fallback.
The optimum lies on the SINR boundary; if the solver's residuals leave the extracted directions just
short of the targets, the SDR is re-solved once with targets raised by 1e-4 (relative) and extracted
again against the original targets.

Solver handling (deliberate): Clarabel runs with tolerances 1e-7 (`CLARABEL_OPTS`; at its default
1e-8 it stalls at residuals ~2e-8 on about half of these degenerate SDPs and reports AlmostSolved).
``optimal_inaccurate`` (Clarabel's reduced tolerances, ~5e-5) is accepted with ``inaccurate=True`` and
counted in `STATS`: its SDR value is approximate, but the returned W never relies on it. Infeasible
targets give ``status="infeasible"`` (from the certificate ``Gamma_n > P_max ||h~_n||^2 / sigma^2`` or
from the solver); a solver failure is retried with `RETRY_OPTS` and only then gives
``status="solver_error"``; never an exception. cvxpy's
``warm_start`` (Clarabel's in-place data update) is off: re-solves that reused the previous solver
object failed with NumericalError where a fresh solver object succeeded; the compiled DPP problem is
still reused, which is where the cached re-solve saves its time.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np
from scipy.optimize import linprog

from .slot import Slot, full_power, power

__all__ = ["BSProblem", "BSResult", "bs_sdr", "power_lp", "STATS", "CLARABEL_OPTS"]

# Clarabel's defaults ask for 1e-8 (see the module docstring); 1e-7 is ample for targets checked to 1e-6.
CLARABEL_OPTS = {"tol_feas": 1e-7, "tol_gap_abs": 1e-7, "tol_gap_rel": 1e-7}
# On a Clarabel failure (NumericalError / InsufficientProgress, which cvxpy raises as SolverError) the
# solve is retried with these settings in turn; measured: a stronger static regularisation rescues
# the IRS-SDR failures we met. Only after the last one is the result "solver_error".
RETRY_OPTS = ({"static_regularization_constant": 1e-7}, {"max_step_fraction": 0.95, "equilibrate_enable": False})
STATS = {"solves": 0, "optimal_inaccurate": 0, "infeasible": 0, "solver_error": 0, "retried": 0}


def solve_clarabel(problem: cp.Problem, stats: dict, **kw) -> str:
    """Solve with Clarabel (`CLARABEL_OPTS`, no warm start), retrying with `RETRY_OPTS` on failure;
    returns cvxpy's status, or "solver_error" instead of raising. Counts into ``stats``."""
    stats["solves"] += 1
    for k, extra in enumerate(({},) + RETRY_OPTS):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # optimal_inaccurate is counted and flagged instead
                problem.solve(solver=cp.CLARABEL, warm_start=False, **{**CLARABEL_OPTS, **extra, **kw})
            return problem.status
        except cp.SolverError:
            if k < len(RETRY_OPTS):
                stats["retried"] += 1
    stats["solver_error"] += 1
    return "solver_error"
_FEAS_RTOL = 1e-6  # SINR_n >= Gamma_n (1 - rtol) counts as met (the SDR optimum sits on the SINR boundary)


@dataclass
class BSResult:
    status: str  # "optimal" | "optimal_inaccurate" | "infeasible" | "extraction_failed" | "solver_error"
    W: np.ndarray | None = None  # (M, N), feasible, sum ||w_n||^2 = P_max
    gain: float = float("nan")  # G of W (linear)
    sdr_value: float = float("nan")  # the SDR optimum (an upper bound on G for this theta)
    gap: float = float("nan")  # (sdr_value - gain) / sdr_value
    rank_one: bool = False  # every R_n numerically rank one (lambda_2 / lambda_1 < rank_tol)
    rank_ratio: float = float("nan")  # max_n lambda_2(R_n) / lambda_1(R_n)
    randomised: int = 0  # Gaussian draws used (0 when the SDR was rank one)
    inaccurate: bool = False
    solve_time: float = 0.0  # s, inside the solver
    R: list = field(default_factory=list)  # the SDR covariances

    @property
    def ok(self) -> bool:
        return self.W is not None


class BSProblem:
    """The BS-step SDR for one size (M, N), built once; `solve` sets the Parameters and re-solves."""

    def __init__(self, M: int, N: int):
        self.M, self.N = M, N
        self.A_hat = cp.Parameter((M, M), hermitian=True, name="A_hat")
        self.Q_hat = [cp.Parameter((M, M), hermitian=True, name=f"Q_hat_{n}") for n in range(N)]
        self.GQ_hat = [cp.Parameter((M, M), hermitian=True, name=f"GQ_hat_{n}") for n in range(N)]
        self.gamma = cp.Parameter(N, nonneg=True, name="gamma")
        self.p_max = cp.Parameter(nonneg=True, name="p_max")
        self.R = [cp.Variable((M, M), hermitian=True, name=f"R_{n}") for n in range(N)]
        R, tr = self.R, lambda X: cp.real(cp.trace(X))
        cons = [Rn >> 0 for Rn in R]
        cons.append(sum(tr(Rn) for Rn in R) <= self.p_max)
        for n in range(N):
            others = [R[i] for i in range(N) if i != n]
            interf = tr(self.GQ_hat[n] @ sum(others)) if others else 0
            cons.append(tr(self.Q_hat[n] @ R[n]) - interf >= self.gamma[n])
        self.problem = cp.Problem(cp.Maximize(sum(tr(self.A_hat @ Rn) for Rn in R)), cons)
        assert self.problem.is_dcp(dpp=True)

    def set(self, slot: Slot, theta: np.ndarray, Gamma: np.ndarray) -> tuple[np.ndarray, float]:
        """Set the Parameters for (slot, theta, Gamma); returns (c, tr A) with A = c^H c."""
        c = slot.sensing_row(theta)  # (M,)
        trA = float(np.vdot(c, c).real)
        self.A_hat.value = np.outer(c.conj(), c) / trA
        H = slot.H(theta) / np.sqrt(slot.noise)
        for n in range(self.N):
            Qn = np.outer(H[n].conj(), H[n])
            self.Q_hat[n].value = Qn
            self.GQ_hat[n].value = Gamma[n] * Qn
        self.gamma.value = np.asarray(Gamma, float)
        self.p_max.value = slot.p_max
        return c, trA

    def solve(self, **kw) -> str:
        """Re-solve with Clarabel (`solve_clarabel`); returns cvxpy's status, never raises."""
        return solve_clarabel(self.problem, STATS, **kw)


_PROBLEMS: dict[tuple[int, int], BSProblem] = {}


def _problem(M: int, N: int) -> BSProblem:
    if (M, N) not in _PROBLEMS:
        _PROBLEMS[(M, N)] = BSProblem(M, N)
    return _PROBLEMS[(M, N)]


def power_lp(a: np.ndarray, Gm: np.ndarray, Gamma: np.ndarray, noise: float, p_max: float,
             margin: float = 1e-6) -> np.ndarray | None:
    """Powers p maximising ``sum p_n a_n`` s.t. ``p_n Gm[n,n] - Gamma_n sum_{i!=n} Gm[n,i] p_i >= Gamma_n sigma^2``,
    ``sum p <= P``, ``p >= 0`` (``Gm[n, i] = |h~_n u_i|^2``, ``a_n = |c u_n|^2``); None if infeasible.

    The targets are raised by the relative ``margin`` inside the LP so that the LP solver's own
    feasibility tolerance cannot leave a returned point below Gamma."""
    N = len(a)
    Gt = np.asarray(Gamma, float) * (1 + margin)
    Gm = np.asarray(Gm) / noise  # noise -> 1
    A_ub = Gt[:, None] * Gm
    A_ub[np.arange(N), np.arange(N)] = -np.diagonal(Gm)  # -(p_n g_nn) + Gamma_n sum_{i != n} g_ni p_i <= -Gamma_n
    b_ub = -Gt
    row = np.maximum(np.abs(A_ub).max(axis=1), 1e-300)  # row scaling for the LP solver
    A_ub, b_ub = A_ub / row[:, None], b_ub / row
    A_ub = np.vstack([A_ub, np.ones(N) / p_max])
    b_ub = np.concatenate([b_ub, [1.0]])
    s = max(float(np.max(a)), 1e-300)
    res = linprog(-np.asarray(a) / s, A_ub=A_ub, b_ub=b_ub, bounds=(0, None), method="highs")
    return res.x if res.status == 0 else None


def _sinr_ok(slot: Slot, W: np.ndarray, theta: np.ndarray, Gamma: np.ndarray) -> bool:
    s = slot.sinr(W, theta)
    return bool(np.all(s >= Gamma * (1 - _FEAS_RTOL)) and power(W) <= slot.p_max * (1 + 1e-9))


def _with_powers(U: np.ndarray, slot: Slot, theta, c, Gamma) -> tuple[np.ndarray | None, float]:
    """Directions U (M, N) (unit or zero columns) -> (W with LP powers at full power, G) or (None, -inf)."""
    H = slot.H(theta)
    Gm = np.abs(H @ U) ** 2
    a = np.abs(c @ U) ** 2
    p = power_lp(a, Gm, Gamma, slot.noise, slot.p_max, margin=1e-7)
    if p is None:  # the SDR optimum is on the boundary: retry without the safety margin
        p = power_lp(a, Gm, Gamma, slot.noise, slot.p_max, margin=0.0)
    if p is None:
        return None, -np.inf
    W = full_power(U * np.sqrt(np.maximum(p, 0.0)), slot.p_max)
    if not _sinr_ok(slot, W, theta, Gamma):
        return None, -np.inf
    return W, float(slot.gain(W, theta))


def extract(R: list[np.ndarray], slot: Slot, theta, Gamma, c, *, n_random: int = 16, rank_tol: float = 1e-5,
            rng: np.random.Generator | None = None):
    """Rank-one extraction (module docstring): (W, G, rank_one, rank_ratio, draws used)."""
    M, N = slot.M, slot.N
    lam, V = np.linalg.eigh(np.stack(R))  # ascending
    lam = np.maximum(lam, 0.0)
    top = lam[:, -1]
    off = top <= 1e-6 * max(top.sum(), 1e-300)  # users the SDR gives no power (solver noise only)
    ratio = np.where(off, 0.0, lam[:, -2] / np.maximum(top, 1e-300))
    rank_ratio = float(ratio.max())
    U0 = V[:, :, -1].T.copy()  # (M, N) principal eigenvectors
    U0[:, off] = 0.0
    W, G = _with_powers(U0, slot, theta, c, Gamma)
    rank_one = rank_ratio < rank_tol
    if rank_one or n_random <= 0:
        return W, G, rank_one, rank_ratio, 0
    rng = np.random.default_rng(0) if rng is None else rng
    sq = V * np.sqrt(lam)[:, None, :]  # R_n = sq_n sq_n^H
    sq[off] = 0.0
    z = (rng.standard_normal((n_random, N, M)) + 1j * rng.standard_normal((n_random, N, M))) * np.sqrt(0.5)
    xi = np.einsum("nmk,dnk->dmn", sq, z)  # (draws, M, N): w_n ~ CN(0, R_n)
    U = xi / np.maximum(np.linalg.norm(xi, axis=-2, keepdims=True), 1e-300)
    # Screen with the feasible min-power solution scaled to full power, then the exact LP on the best few.
    Hm = slot.H(theta)
    Gm = np.abs(Hm @ U) ** 2 / slot.noise  # (draws, N, N)
    a = np.abs(np.einsum("m,dmn->dn", c, U)) ** 2
    Mat = -Gamma[:, None] * Gm
    Mat[:, np.arange(N), np.arange(N)] = np.diagonal(Gm, axis1=-2, axis2=-1)
    try:
        pmin = np.linalg.solve(Mat, np.broadcast_to(Gamma, (n_random, N))[..., None])[..., 0]
    except np.linalg.LinAlgError:
        pmin = np.full((n_random, N), np.nan)
    tot = pmin.sum(axis=-1)
    feas = np.all(pmin >= 0, axis=-1) & (tot <= slot.p_max)
    score = np.where(feas, (a * pmin).sum(axis=-1) * slot.p_max / np.where(tot > 0, tot, 1.0), -np.inf)
    for d in np.argsort(-score)[:3]:
        if not np.isfinite(score[d]) and W is not None:
            break
        Wd, Gd = _with_powers(U[d], slot, theta, c, Gamma)
        if Gd > G:
            W, G = Wd, Gd
    return W, G, rank_one, rank_ratio, n_random


def bs_sdr(slot: Slot, theta: np.ndarray, Gamma: np.ndarray | float = 0.0, *, n_random: int = 16,
           rank_tol: float = 1e-5, rng: np.random.Generator | None = None, fresh: bool = False) -> BSResult:
    """The BS step for one slot and phases theta: SDR (cached `BSProblem` unless ``fresh``) + extraction."""
    Gamma = np.broadcast_to(np.asarray(Gamma, dtype=float), (slot.N,)).copy()
    # A certificate needing no solver: SINR_n <= P_max ||h~_n||^2 / sigma^2 for any feasible W.
    snr_max = slot.p_max * np.sum(np.abs(slot.H(theta)) ** 2, axis=-1) / slot.noise
    if np.any(Gamma > snr_max):
        STATS["infeasible"] += 1
        return BSResult("infeasible")
    pb = BSProblem(slot.M, slot.N) if fresh else _problem(slot.M, slot.N)
    c, trA = pb.set(slot, theta, Gamma)
    status = pb.solve()
    st = pb.problem.solver_stats
    t_solve = float(st.solve_time or 0.0) if st is not None else 0.0
    if status in ("infeasible", "infeasible_inaccurate"):
        STATS["infeasible"] += 1
        return BSResult("infeasible", solve_time=t_solve)
    if status not in ("optimal", "optimal_inaccurate"):
        return BSResult("solver_error" if status == "solver_error" else status, solve_time=t_solve)
    inacc = status == "optimal_inaccurate"
    STATS["optimal_inaccurate"] += inacc
    R = [np.asarray(Rn.value) for Rn in pb.R]
    sdr_value = float(pb.problem.value) * trA
    W, G, r1, ratio, draws = extract(R, slot, theta, Gamma, c, n_random=n_random, rank_tol=rank_tol, rng=rng)
    if W is None and np.any(Gamma > 0):
        # The optimum sits on the SINR boundary and the solver's 1e-7 residuals can leave its directions
        # just short of the targets: re-solve once with targets raised by 1e-4 (relative) and extract
        # from that solution, still against the original targets.
        pb.set(slot, theta, Gamma * (1 + 1e-4))
        if pb.solve() in ("optimal", "optimal_inaccurate"):
            R2 = [np.asarray(Rn.value) for Rn in pb.R]
            W, G, r1, ratio, d2 = extract(R2, slot, theta, Gamma, c, n_random=n_random, rank_tol=rank_tol, rng=rng)
            draws += d2
    if W is None:
        return BSResult("extraction_failed", sdr_value=sdr_value, rank_one=r1, rank_ratio=ratio,
                        randomised=draws, inaccurate=inacc, solve_time=t_solve, R=R)
    gap = (sdr_value - G) / sdr_value if sdr_value > 0 else 0.0
    return BSResult(status, W, G, sdr_value, gap, r1, ratio, draws, inacc, t_solve, R)
