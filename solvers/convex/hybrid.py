"""The hybrid method (issue 4, item 6): a DRL agent flies the UAV, a per-slot solver sets W and theta.

`FlightOnlyVecEnv` is K copies of the MDP whose action is only ``(speed, yaw)`` in ``[-1, 1]^2``, decoded
like the last two entries of the full action (``v = (a + 1)/2 V_max``, ``yaw = pi a``). Every slot, for
each copy, it

1. places the slot exactly as the MDP will: the move of Eq. 15 from the decoded (v, yaw), clipped to
   the area; the scored position is the one after the move under ``mdp.evaluate_at="after_move"``, the
   one before it otherwise;
2. builds that slot's channels with the chosen knowledge: ``"los"``: the mean (LoS) channel at the
   known positions (UAV, the users as last observed, target), what a position-only agent knows;
   ``"full"``: the slot's actual channel, the users' random-walk step and the NLoS draw read ahead from
   a copy of the copy's generator (as `bounds.future_draws`), so it is exactly the environment's draw;
3. solves (W, theta) for the zeta-weighted slot objective ``f = zeta1 eta1 R^U + zeta2 eta2 10 log10 G``
   (`fast_weighted`; solver ``"tradeoff"``: the full `ao.tradeoff` sweep, ~50x slower, for checking);
4. encodes the full action with `solvers.heuristic.encode_action` (the agent's two entries kept as they
   are) and steps a wrapped `moisac.vec.BatchedIRSISACEnv`, which scores it exactly as any method's.

Observations, rewards, terminations, infos (same keys), autoreset (NEXT_STEP), seeding and the ``_rngs``
list are those of the wrapped environment. ``last_solution`` holds the last slot's W, theta, scored
position and the solver's own prediction (pred_rate, pred_gain, value): equal to the environment's
numbers under "full" knowledge.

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

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from moisac import physics
from moisac.mdp import BatchMDP, decode_action
from moisac.scenario import Scenario
from moisac.vec import BatchedIRSISACEnv
from solvers.heuristic import encode_action

from .ao import tradeoff
from .closed_forms import sensing_closed_form
from .irs_step import irs_elementwise_weighted
from .slot import Slot, SlotWeights, full_power

__all__ = ["FlightOnlyVecEnv", "FastConfig", "SlotSolution", "fast_weighted", "wmmse_weighted",
           "KNOWLEDGE", "SOLVERS"]

KNOWLEDGE = ("los", "full")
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


class FlightOnlyVecEnv(VectorEnv):
    """K copies of the MDP where the agent's action is only (speed, yaw) in [-1, 1]^2 (decoded like the last
    two entries of the full action: v = (a+1)/2 V_max, yaw = pi a) and, every slot, a fast per-slot solver
    sets W and theta for the zeta-weighted slot objective zeta1 eta1 R + zeta2 eta2 10log10 G at the slot's
    scoring position (mdp.evaluate_at: after_move -> the position after the move). See the module docstring.

    ``knowledge``: "los" or "full"; ``solver``: "fast" (`fast_weighted`, sized by ``config``) or "tradeoff".
    Other keywords (``vector_reward``) go to the wrapped `moisac.vec.BatchedIRSISACEnv` (``self.env``).
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, scenarios: Scenario | Sequence[Scenario] | None = None, num_envs: int | None = None,
                 knowledge: str = "los", solver: str = "fast", config: FastConfig | None = None, **kw: Any):
        if knowledge not in KNOWLEDGE:
            raise ValueError(f"knowledge must be one of {KNOWLEDGE}, got {knowledge!r}")
        if solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
        self.env = BatchedIRSISACEnv(scenarios, num_envs, **kw)
        self.knowledge, self.solver = knowledge, solver
        self.config = config or FastConfig()
        self.scenarios = self.env.scenarios
        self.num_envs = self.env.num_envs
        self.vector_reward = self.env.vector_reward
        self.single_observation_space = self.env.single_observation_space
        self.observation_space = self.env.observation_space
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        if self.vector_reward:
            self.single_reward_space = self.env.single_reward_space
            self.reward_space = self.env.reward_space
        # Copies sharing (P_max, sigma^2, weights) are solved in one batched call (usually all of them).
        groups: dict[tuple, list[int]] = {}
        for k, s in enumerate(self.scenarios):
            groups.setdefault((s.bs.p_max, s.channel.noise_power, SlotWeights.of(s)), []).append(k)
        self._groups = [(np.array(ix), physics.LinkParams.of([self.scenarios[k] for k in ix]), w, noise, p)
                        for (p, noise, w), ix in groups.items()]
        self._warm: tuple[np.ndarray, np.ndarray] | None = None
        self._scratch: dict[type, np.random.Generator] = {}
        self._zeros = np.zeros((self.num_envs, self.mdp.action_dim))
        self.last_solution: dict[str, np.ndarray] | None = None

    # -- the wrapped environment's state ----------------------------------------------------------
    @property
    def mdp(self) -> BatchMDP:
        return self.env.mdp

    @property
    def _rngs(self) -> list[np.random.Generator] | None:
        """The wrapped environment's generators (the same objects: setting their states in place works)."""
        return self.env._rngs

    def reset(self, *, seed: int | Sequence[int | None] | None = None, options: dict[str, Any] | None = None):
        """As `BatchedIRSISACEnv.reset`; also forgets the warm starts."""
        self._warm, self.last_solution = None, None
        return self.env.reset(seed=seed, options=options)

    # -- one slot ---------------------------------------------------------------------------------
    def _peek(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(q_u (N, 3), nlos (N, M)) that copy k's next step will draw, from a copy of its generator
        (in the order of `BatchMDP.step`: the users' random-walk step if any, then `physics.draw_nlos`)."""
        m, bg = self.mdp, self._rngs[k].bit_generator
        g = self._scratch.get(type(bg))
        if g is None:
            g = self._scratch[type(bg)] = np.random.Generator(type(bg)())
        g.bit_generator.state = bg.state
        q_u = m.q_u[k].copy()
        if m.walk[k] > 0:
            ang = g.uniform(-np.pi, np.pi, size=m.N)
            d = m.walk[k] * m.t_d[k]
            q_u[:, 0] = np.clip(q_u[:, 0] + d * np.cos(ang), 0, m.area[k, 0])
            q_u[:, 1] = np.clip(q_u[:, 1] + d * np.sin(ang), 0, m.area[k, 1])
        return q_u, physics.draw_nlos(g, (m.N, m.M))

    def scored_positions(self, flight: np.ndarray) -> np.ndarray:
        """The positions (K, 3) at which the next slot is scored for flight actions (K, 2) in [-1, 1]: Eq. 15
        from the decoded (v, yaw), clipped to the area, as `BatchMDP.step` computes it."""
        m = self.mdp
        a = self._zeros.copy()
        a[:, -2:] = flight
        _, _, v, yaw = decode_action(a, m.M, m.N, m.L, m.p_max, m.v_max)
        q_old = m.q_r.copy()
        xy = q_old[:, :2] + (v * m.t_d)[:, None] * np.stack([np.cos(yaw), np.sin(yaw)], axis=-1)
        q_new = q_old.copy()
        q_new[:, :2] = np.clip(xy, 0.0, m.area)
        return np.where(m.after_move[:, None], q_new, q_old)

    def solve(self, flight: np.ndarray) -> dict[str, np.ndarray]:
        """W (K, M, N) and theta (K, L) for the next slot under flight actions (K, 2), with the scored
        position and the solver's prediction (pred_rate, pred_gain, value); updates the warm starts."""
        m, K = self.mdp, self.num_envs
        q_eval = self.scored_positions(flight)
        if self.knowledge == "full":
            peeks = [self._peek(k) for k in range(K)]
            q_u, nlos = np.stack([p[0] for p in peeks]), np.stack([p[1] for p in peeks])
        else:
            q_u, nlos = m.q_u.copy(), None
        W, th = np.empty((K, m.M, m.N), complex), np.empty((K, m.L))
        Ww, thw = np.empty_like(W), np.empty_like(th)
        out = {k: np.empty(K) for k in ("pred_rate", "pred_gain", "value")}
        for ix, link, weights, noise, p_max in self._groups:
            ch = physics.channels(link, q_eval[ix], None, q_u=q_u[ix], q_g=m.q_g[ix],
                                  nlos=None if nlos is None else nlos[ix])
            slot = Slot.of(ch, noise, p_max)
            if self.solver == "fast":
                warm = None if self._warm is None else (self._warm[0][ix], self._warm[1][ix])
                sol = fast_weighted(slot, weights, warm, self.config)
            else:
                sol = _tradeoff_solve(slot, weights)
            W[ix], th[ix], Ww[ix], thw[ix] = sol.W, sol.theta, sol.W_warm, sol.theta_warm
            out["pred_rate"][ix], out["pred_gain"][ix], out["value"][ix] = sol.rate, sol.gain, sol.value
        self._warm = (Ww, thw)
        return {"W": W, "theta": th, "position": q_eval, **out}

    def step(self, actions):
        if self._rngs is None:
            raise RuntimeError("call reset() before step()")
        K = self.num_envs
        if self.env._needs_reset:  # NEXT_STEP autoreset: the wrapped env only resets, actions are ignored
            self._warm, self.last_solution = None, None
            return self.env.step(self._zeros)
        flight = np.clip(np.asarray(actions, dtype=float), -1.0, 1.0)
        if flight.shape != (K, 2):
            raise ValueError(f"actions must have shape {(K, 2)}, got {flight.shape}")
        sol = self.solve(flight)
        a = encode_action(sol["W"], sol["theta"], np.zeros(K), np.zeros(K), 1.0)
        a[:, -2:] = flight  # the agent's entries as they are: the env decodes the (v, yaw) solved for
        self.last_solution = sol
        return self.env.step(a)

    def close_extras(self, **kwargs: Any) -> None:
        self.env.close()
