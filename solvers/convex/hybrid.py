"""The flight-only hybrid method (beyond the paper): a DRL agent flies the UAV, a per-slot solver sets W and theta.

The environment is `moisac.wrappers.FlightOnlyWrapper` (K copies of the MDP whose action is only
``(speed, yaw)``; its module docstring gives the slot's order: the move of Eq. 15, the slot's channels
under "los" or "full" knowledge, the beamformer, `moisac.mdp.encode_action`, the wrapped environment's
step). This module gives it its beamformer, `SlotBeamformer`: for each copy, (W, theta) for the
zeta-weighted slot objective ``f = zeta1 eta1 R^U + zeta2 eta2 10 log10 G`` (`fast_weighted`; solver
``"tradeoff"``: the full `ao.tradeoff` sweep, ~50x slower, for checking), with the solver's own
prediction (pred_rate, pred_gain, value; equal to the environment's numbers under "full" knowledge).
`FlightOnlyVecEnv` here is that wrapper with this beamformer, built from scenarios.

`fast_weighted`, batched over the copies: the best in f of the closed-form sensing optimum
(`closed_forms.sensing_closed_form`, optimal when zeta1 eta1 = 0) and of a short alternation run from two
starts in one batched call (the sensing phases with every beam along alpha_b at equal power; the copy's
previous solution, a warm start):

    rounds x [W step: `wmmse_weighted` (WMMSE for f, with a virtual sensing receiver);
              theta step: `irs_step.irs_elementwise_weighted` (element-wise ascent of f)], then a W step.

Neither step lowers f, so each start's last iterate is its best. Iteration counts are fixed (no
tolerance-based early exit), so copy k of a batch gets exactly what the copy alone gets, and the cost is
predictable. Measured (Table I scenario): on 12 random slots, mean f 0.19 (full channels) and 0.12 (LoS
channels) above `ao.tradeoff(taus=(0.5,), max_iter=2)`, worst slot 0.24 below it; along a 20-slot flight
towards the BS (2 copies, full knowledge, warm starts) mean f -0.297 against the sweep's -0.314, at
~2-7 ms per copy-slot against ~110 ms. `trajectories.proxy_values`' recipe (sum-rate WMMSE: W ignores
G) was 0.2-0.4 below the sweep. Cost per step (`FlightOnlyVecEnv.step`, 2-core machine): ~7 ms for
K = 1, ~9 ms for K = 4, ~16 ms for K = 16 (numpy overhead dominates, so batching is nearly free).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from moisac import physics, wrappers
from moisac.scenario import Scenario
from moisac.vec import BatchedIRSISACEnv

from .ao import tradeoff
from .closed_forms import sensing_closed_form
from .irs_step import irs_elementwise_weighted
from .slot import Slot, SlotWeights, full_power

__all__ = ["FlightOnlyVecEnv", "SlotBeamformer", "FastConfig", "SlotSolution", "fast_weighted", "wmmse_weighted",
           "KNOWLEDGE", "SOLVERS"]

KNOWLEDGE = wrappers.KNOWLEDGE
SOLVERS = ("fast", "tradeoff")


@dataclass(frozen=True)
class FastConfig:
    """Sizes of `fast_weighted` (fixed iteration counts: no early exit)."""

    rounds: int = 2  # (W step, theta step) rounds per start, then a last W step
    wmmse_iters: int = 10  # iterations of each W step (`wmmse_weighted`)
    sweeps: int = 1  # element-wise sweeps over the L phases per theta step
    grid: int = 16  # coarse phases per element ...
    fine: int = 8  # ... then this many within one coarse step of the best
    kappa: float = 1.0  # the virtual sensing receiver's noise relative to the current G (`wmmse_weighted`)
    warm: bool = True  # also start from the copy's previous solution


@dataclass
class SlotSolution:
    """(W, theta) of a batch of slots, the next warm start, and the solver's own numbers."""

    W: np.ndarray  # (B, M, N), full power
    theta: np.ndarray  # (B, L) in [0, 2 pi)
    rate: np.ndarray  # (B,) R^U on the solver's slot
    gain: np.ndarray  # (B,) G (linear)
    value: np.ndarray  # (B,) f
    W_warm: np.ndarray  # (B, M, N): the best iterate (never the closed form, whose W is rank one)
    theta_warm: np.ndarray  # (B, L)


def _cat(slots: Sequence[Slot]) -> Slot:
    """Slots of one (noise, P_max) stacked along their leading axis."""
    f = lambda name: np.concatenate([getattr(s, name) for s in slots], axis=0)  # noqa: E731
    s0 = slots[0]
    return Slot(f("H_br"), f("h_ru"), f("h_bu"), f("b"), f("alpha_br"), f("alpha_b"), f("beta_br"),
                s0.noise, s0.p_max)


def wmmse_weighted(slot: Slot, theta: np.ndarray, W0: np.ndarray, weights: SlotWeights, iters: int,
                   kappa: float = 1.0) -> np.ndarray:
    """W steps for ``f = w_R R^U + w_G 10 log10 G`` at fixed theta, batched; f never decreases.

    WMMSE (Shi et al. 2011) with two changes. (i) The power budget is folded into the MSE (Christensen
    et al. 2008): one M x M solve per iteration, no search for the multiplier. (ii) The sensing term is a
    virtual receiver: ``G = ||c W||^2`` with ``c = b^H Phi H_br`` is the power of all N streams at a
    one-antenna receiver with row c, so ``ln(1 + G / eps)`` has the WMMSE form; with ``eps = kappa G0`` at
    the current G0 and weight ``c_G (1 + kappa)`` (``c_G = 10 w_G / ln 10``) its slope in G at G0 is that
    of ``c_G ln G``. With the users' ``g_n = c_R omega_n |u_n|^2`` (``c_R = w_R / ln 2``, noise-normalised
    rows h_n, MMSE receivers u_n, MSE weights omega_n), one iteration is

        Q = c_G c^H c / (kappa G0),
        W <- (sum_n g_n h_n^H h_n + Q + (sum_n g_n + c_G) / P I)^{-1} ([c_R omega_n u_n h_n^H]_n + (1 + kappa) Q W)

    scaled to full power. The surrogate matches f's slope, not its curvature, so a step that would lower
    the true f is not taken. ``w_G = 0`` is the plain sum-rate WMMSE. Exactly ``iters`` iterations."""
    cR, cG = weights.rate / np.log(2), weights.gain_db * 10 / np.log(10)
    P = slot.p_max
    Hs = slot.H(theta) / np.sqrt(slot.noise)
    Hh = np.swapaxes(Hs.conj(), -1, -2)  # (..., M, N): columns h_n^H
    Hr = np.swapaxes(Hh.conj(), -1, -2)
    c = slot.sensing_row(theta)  # (..., M)
    ccH = c.conj()[..., :, None] * c[..., None, :]  # c^H c
    eye = np.eye(slot.M)
    W = full_power(np.asarray(W0), P)

    def value(W):
        y = (c[..., None, :] @ W)[..., 0, :]
        G = (y.real ** 2 + y.imag ** 2).sum(-1)
        return weights.value(physics.sum_rate(Hs, W, 1.0), G), G

    f, G = value(W)
    for _ in range(iters):
        Y = Hs @ W  # Y[n, i] = h_n w_i
        T = (Y.real ** 2 + Y.imag ** 2).sum(-1) + 1.0
        s = np.diagonal(Y, axis1=-2, axis2=-1)
        u = s / T
        om = 1.0 / np.maximum(1.0 - (u.conj() * s).real, 1e-300)
        g = cR * om * (u.real ** 2 + u.imag ** 2)
        A = (Hh * g[..., None, :]) @ Hr + ((g.sum(-1) + cG) / P)[..., None, None] * eye
        R = Hh * (cR * om * u)[..., None, :]
        if cG > 0:
            Q = (cG / (kappa * np.maximum(G, 1e-300)))[..., None, None] * ccH
            A = A + Q
            R = R + (1.0 + kappa) * (Q @ W)
        Wn = full_power(np.linalg.solve(A, R), P)
        fn, Gn = value(Wn)
        up = fn >= f
        W = np.where(up[..., None, None], Wn, W)
        f, G = np.where(up, fn, f), np.where(up, Gn, G)
    return W


def fast_weighted(slot: Slot, weights: SlotWeights, warm: tuple[np.ndarray, np.ndarray] | None = None,
                  config: FastConfig | None = None) -> SlotSolution:
    """The fast per-slot solver for f (module docstring), batched over slot's leading axis (B,).

    ``warm``: (W (B, M, N), theta (B, L)), the previous slot's `SlotSolution.W_warm` and `.theta_warm`.
    Every row is computed independently of the others (fixed iteration counts)."""
    cfg = config or FastConfig()
    B, L = slot.b.shape[0], slot.L
    Ws, ths = sensing_closed_form(slot)
    allc = [(Ws, ths)]  # the closed form: optimal for w_R = 0
    if weights.rate > 0:
        th0s, W0s = [ths], [sensing_closed_form(slot, split="equal")[0]]
        if warm is not None and cfg.warm:
            th0s.append(np.mod(np.asarray(warm[1], float), 2 * np.pi))
            W0s.append(full_power(np.asarray(warm[0]), slot.p_max))
        n = len(th0s)
        big = _cat([slot] * n)  # every start in one batched call
        th, W = np.concatenate(th0s, axis=0), np.concatenate(W0s, axis=0)
        for _ in range(cfg.rounds):  # neither step lowers f: the last iterate is the path's best
            W = wmmse_weighted(big, th, W, weights, cfg.wmmse_iters, cfg.kappa)
            th, _ = irs_elementwise_weighted(big, W, th, weights.rate, weights.gain_db, grid=cfg.grid,
                                             fine=cfg.fine, max_sweeps=cfg.sweeps, tol=-1.0,
                                             gain_floor=weights.gain_floor)
        W = wmmse_weighted(big, th, W, weights, cfg.wmmse_iters, cfg.kappa)
        allc += [(W[j * B:(j + 1) * B], th[j * B:(j + 1) * B]) for j in range(n)]
    Wc = np.stack([c[0] for c in allc])  # (C, B, M, N)
    thc = np.stack([np.broadcast_to(c[1], (B, L)) for c in allc])  # (C, B, L)
    rate = slot.rate(Wc, thc)  # batched physics over (C, B)
    gain = slot.gain(Wc, thc)
    val = weights.value(rate, gain)
    i = np.arange(B)
    best = np.argmax(val, axis=0)
    wb = np.argmax(val[1:], axis=0) + 1 if len(allc) > 1 else best
    return SlotSolution(Wc[best, i], np.mod(thc[best, i], 2 * np.pi), rate[best, i], gain[best, i],
                        val[best, i], Wc[wb, i], np.mod(thc[wb, i], 2 * np.pi))


def _tradeoff_solve(slot: Slot, weights: SlotWeights) -> SlotSolution:
    """The full `ao.tradeoff` sweep per row (cold; slow, for checking the fast solver)."""
    outs = [tradeoff(slot[i], weights, taus=(0.5,), max_iter=2).best for i in range(slot.b.shape[0])]
    W = np.stack([np.reshape(o.W, (slot.M, slot.N)) for o in outs])
    th = np.stack([np.mod(np.reshape(o.theta, slot.L), 2 * np.pi) for o in outs])
    return SlotSolution(W, th, np.array([o.rate for o in outs]), np.array([o.gain for o in outs]),
                        np.array([o.value for o in outs]), W, th)


class SlotBeamformer:
    """The hybrid's beamformer (`moisac.wrappers.FlightOnlyWrapper`): ``(channels) -> W, theta`` per copy.

    For the K copies of ``scenarios``, given one slot's `physics.Channels` (leading dimension K), it solves
    (W (K, M, N), theta (K, L)) for each copy's zeta-weighted slot objective with ``solver`` "fast"
    (`fast_weighted`, sized by ``config``, warm-started from the copy's previous solution) or "tradeoff"
    (`_tradeoff_solve`), and returns them with the solver's ``pred_rate``, ``pred_gain`` and ``value``
    (K,). Copies sharing (P_max, sigma^2, weights) are solved in one batched call (usually all of them).
    `reset` forgets the warm starts (at every episode start).
    """

    def __init__(self, scenarios: Sequence[Scenario], solver: str = "fast", config: FastConfig | None = None):
        if solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
        self.solver, self.config = solver, config or FastConfig()
        scs = list(scenarios)
        self.K, self.M, self.N, self.L = len(scs), scs[0].M, scs[0].N, scs[0].L
        groups: dict[tuple, list[int]] = {}
        for k, s in enumerate(scs):
            groups.setdefault((s.bs.p_max, s.channel.noise_power, SlotWeights.of(s)), []).append(k)
        self._groups = [(np.array(ix), w, noise, p) for (p, noise, w), ix in groups.items()]
        self._warm: tuple[np.ndarray, np.ndarray] | None = None

    def reset(self) -> None:
        self._warm = None

    def __call__(self, ch: physics.Channels) -> dict[str, np.ndarray]:
        K = self.K
        W, th = np.empty((K, self.M, self.N), complex), np.empty((K, self.L))
        Ww, thw = np.empty_like(W), np.empty_like(th)
        out = {k: np.empty(K) for k in ("pred_rate", "pred_gain", "value")}
        for ix, weights, noise, p_max in self._groups:
            slot = Slot.of(physics.Channels(*(np.asarray(x)[ix] for x in ch)), noise, p_max)
            if self.solver == "fast":
                warm = None if self._warm is None else (self._warm[0][ix], self._warm[1][ix])
                sol = fast_weighted(slot, weights, warm, self.config)
            else:
                sol = _tradeoff_solve(slot, weights)
            W[ix], th[ix], Ww[ix], thw[ix] = sol.W, sol.theta, sol.W_warm, sol.theta_warm
            out["pred_rate"][ix], out["pred_gain"][ix], out["value"][ix] = sol.rate, sol.gain, sol.value
        self._warm = (Ww, thw)
        return {"W": W, "theta": th, **out}


class FlightOnlyVecEnv(wrappers.FlightOnlyWrapper):
    """`moisac.wrappers.FlightOnlyWrapper` over a `moisac.vec.BatchedIRSISACEnv` of ``scenarios`` with the
    per-slot solver `SlotBeamformer` (module docstring): the agent flies (speed, yaw in [-1, 1]^2), the
    solver sets W and theta for the zeta-weighted slot objective at the slot's scoring position.

    ``knowledge``: "los" or "full"; ``solver``: "fast" (`fast_weighted`, sized by ``config``) or "tradeoff".
    Other keywords (``vector_reward``) go to the wrapped environment (``self.env``).
    """

    def __init__(self, scenarios: Scenario | Sequence[Scenario] | None = None, num_envs: int | None = None,
                 knowledge: str = "los", solver: str = "fast", config: FastConfig | None = None, **kw: Any):
        if knowledge not in KNOWLEDGE:
            raise ValueError(f"knowledge must be one of {KNOWLEDGE}, got {knowledge!r}")
        if solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
        env = BatchedIRSISACEnv(scenarios, num_envs, **kw)
        super().__init__(env, SlotBeamformer(env.scenarios, solver, config), knowledge)
        self.solver, self.config = solver, self.beamformer.config
