"""The paper's MDP (Section IV-B) for K independent copies at once, arrays in and arrays out.

`BatchMDP` is the one implementation of state, action decoding, transition, the order of a slot's random
draws, boundary penalty, reward and termination; the Gymnasium environment (`moisac.env`) is the batch
of one and the vector environment (`moisac.vec`) the batch of K. Copies may be scenario variants of the
same shape (M, N, L) and horizon: P_max, altitude, start, weights, channel constants... each copy keeps
its own. Every copy draws from its own random generator, so copy k of a batch reproduces exactly the
single environment seeded like it.

Beside it: `decode_action` and its inverse `encode_action` (the action layout), `decode_observation`
(the state in metres from an observation), `energy_bounds` (E' of Eq. 16's normalisation). A slot is
scored by `moisac.physics.SlotEvaluator`, the fused evaluation of Eqs. 1-14 (equal to composing the
public physics functions to rounding); `BatchMDP.peek_draws` reads what a copy will draw next without
drawing it, so no solver re-implements the step order.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from scipy.optimize import minimize_scalar

from . import kernels, physics
from .scenario import UAV, Scenario

__all__ = ["BatchMDP", "StepResult", "decode_action", "encode_action", "decode_observation", "energy_bounds",
           "move_uav"]


_SQRT_HALF = np.sqrt(0.5)  # the scale of `physics.draw_nlos`: CN(0, 1) = (x + j y) / sqrt(2)


def energy_bounds(uav: UAV, slot_duration: float) -> tuple[float, float]:
    """(E_min, E_max) of one slot over speeds 0..V_max: E' = (E_max - E)/(E_max - E_min) lies in [0, 1].

    P(v) falls then rises, so its maximum on [0, V_max] is at an end point: P(V_max) for the paper's
    V_max = 30 m/s (docs/model.md's E_max), P(0) for a slow UAV.
    """
    f = lambda v: float(physics.propulsion_power(v, uav))  # noqa: E731
    res = minimize_scalar(f, bounds=(0.0, uav.v_max), method="bounded", options={"xatol": 1e-9})
    e_min = min(res.fun, f(0.0), f(uav.v_max))
    e_max = max(f(0.0), f(uav.v_max))
    return e_min * slot_duration, e_max * slot_duration


# ----------------------------------------------------------------------------------------------
# Actions and observations
# ----------------------------------------------------------------------------------------------


def decode_action(a: np.ndarray, M: int, N: int, L: int, p_max: np.ndarray | float, v_max: np.ndarray | float):
    """Action in [-1, 1]^(2MN+L+2) -> (W (..., M, N), theta (..., L), v (...), yaw (...)).

    Layout: Re W then Im W, each the M x N matrix flattened row-major (entry m*N + n is w_n[m]),
    then L phases, speed, yaw. ``W = sqrt(P_max) W_raw / ||W_raw||_F`` (full power),
    ``theta = pi (a + 1)``, ``v = (a + 1)/2 V_max``, ``yaw = pi a``. An all-zero W_raw, which has no
    direction, decodes to equal power on every entry. Inputs outside [-1, 1] are clipped first.
    ``a (..., 2MN+L+2)`` float; W complex128, the rest float64.
    """
    a = np.clip(np.asarray(a, dtype=float), -1.0, 1.0)
    mn = M * N
    W = (a[..., :mn] + 1j * a[..., mn:2 * mn]).reshape(a.shape[:-1] + (M, N))
    norm = np.sqrt(np.einsum("...ij,...ij->...", W.real, W.real) + np.einsum("...ij,...ij->...", W.imag, W.imag))
    zero = norm <= 1e-300
    W = np.where(zero[..., None, None], 1.0 + 0j, W)
    norm = np.where(zero, np.sqrt(mn), norm)
    W = W * (np.sqrt(np.asarray(p_max, dtype=float)) / norm)[..., None, None]
    theta = np.pi * (a[..., 2 * mn:2 * mn + L] + 1.0)
    v = 0.5 * (a[..., -2] + 1.0) * np.asarray(v_max, dtype=float)
    yaw = np.pi * a[..., -1]
    return W, theta, v, yaw


def encode_action(W: np.ndarray, theta: np.ndarray, v: np.ndarray, yaw: np.ndarray,
                  v_max: np.ndarray | float) -> np.ndarray:
    """The inverse of `decode_action` up to the power normalisation of W -> (..., 2MN+L+2) in [-1, 1].

    ``W (..., M, N)`` complex is scaled so that its largest real or imaginary part is 1 (decoding
    restores full power); ``theta (..., L)`` any real phases (taken mod 2 pi); ``v (...)`` in
    [0, V_max]; ``yaw (...)`` in [-pi, pi]. So ``decode_action(encode_action(W, theta, v, yaw, V))``
    gives back ``sqrt(P_max) W / ||W||_F``, ``theta mod 2 pi``, v and yaw, to rounding.
    """
    W = np.asarray(W)
    peak = np.maximum(np.abs(W.real).max(axis=(-2, -1)), np.abs(W.imag).max(axis=(-2, -1)))
    Wn = W / np.where(peak > 0, peak, 1.0)[..., None, None]
    flat = Wn.reshape(W.shape[:-2] + (-1,))
    a_th = np.mod(theta, 2 * np.pi) / np.pi - 1.0
    a_v = 2.0 * np.asarray(v) / v_max - 1.0
    a_yaw = np.asarray(yaw) / np.pi
    return np.clip(np.concatenate([flat.real, flat.imag, a_th, a_v[..., None], a_yaw[..., None]], axis=-1), -1, 1)


def move_uav(q: np.ndarray, v: np.ndarray, yaw: np.ndarray, scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 15 clipped to the area, exactly as `BatchMDP.step` moves the UAV (the same compiled code):
    ``q (..., 3)``, speeds ``v`` and yaws ``yaw`` (decoded, `decode_action`), broadcast together ->
    (new positions (..., 3) float64, the violation (...) bool: the move left the area)."""
    q, v, yaw = np.broadcast_arrays(np.asarray(q, dtype=float)[..., :3], np.asarray(v, dtype=float)[..., None],
                                    np.asarray(yaw, dtype=float)[..., None])
    shape = q.shape[:-1]
    qr = np.array(q.reshape(-1, 3).T, order="C")
    n = qr.shape[1]
    t_d = np.full(n, float(scenario.horizon.slot_duration))
    area = np.empty((2, n))
    area[0], area[1] = scenario.geometry.x_max, scenario.geometry.y_max
    out = np.empty((3, n))
    kernels.move(qr, np.array(v[..., 0]).ravel(), np.array(yaw[..., 0]).ravel(), t_d, area, out)
    new = qr.T.copy()
    new[:, :2] = out[:2].T
    return new.reshape(shape + (3,)), (out[2] != 0.0).reshape(shape)


def _obs_scale(scs: Sequence[Scenario]) -> np.ndarray:
    """(K, 3): the observation's position scale (x_max, y_max, max(x_max, y_max)) of each scenario."""
    return np.array([(s.geometry.x_max, s.geometry.y_max, max(s.geometry.x_max, s.geometry.y_max))
                     for s in scs], dtype=float)


def decode_observation(obs: np.ndarray, scenario: Scenario | Sequence[Scenario]) -> dict[str, np.ndarray]:
    """The state, in slots and metres, of observations ``[t/T, q_r, q_u_1..q_u_N, q_g, ...]``
    (`BatchMDP.observation`; entries after q_g, such as a conditioned environment's weight, are ignored).

    ``obs (..., D)`` float with D >= 3N + 7; ``scenario``: one `Scenario` for all rows, or one per row of
    a ``(K, D)`` batch. Returns ``t (...)`` int64 (the slot index), ``q_r (..., 3)``, ``q_u (..., N, 3)``
    and ``q_g (..., 3)``, float64 (positions times the scale that `BatchMDP.observation` divides by).
    """
    one = isinstance(scenario, Scenario)
    scs = [scenario] if one else list(scenario)
    scale = _obs_scale(scs)
    horizon = np.array([s.horizon.slots for s in scs], dtype=float)
    if one:
        scale, horizon = scale[0], horizon[0]
    obs = np.asarray(obs, dtype=float)
    N = scs[0].N
    return {
        "t": np.rint(obs[..., 0] * horizon).astype(np.int64),
        "q_r": obs[..., 1:4] * scale,
        "q_u": obs[..., 4:4 + 3 * N].reshape(obs.shape[:-1] + (N, 3)) * scale[..., None, :],
        "q_g": obs[..., 4 + 3 * N:7 + 3 * N] * scale,
    }


# ----------------------------------------------------------------------------------------------
# The MDP
# ----------------------------------------------------------------------------------------------


@dataclass
class StepResult:
    """One step of K copies. `info` holds arrays with leading dim K."""

    obs: np.ndarray  # (K, obs_dim)
    reward: np.ndarray  # (K,) scalar reward
    vector_reward: np.ndarray  # (K, 3) [R^U, G', E']
    terminated: np.ndarray  # (K,) bool
    info: dict[str, np.ndarray]


def _walk_users(q_u: np.ndarray, heading: np.ndarray, step: np.ndarray, area: np.ndarray) -> np.ndarray:
    """The users' random-walk step: each user moves ``step`` metres along its heading, clipped to the
    area. ``q_u (..., N, 3)``, ``heading (..., N)``, ``step (...)``, ``area (..., 2)`` -> new q_u (a copy)."""
    q = np.array(q_u, dtype=float)
    d = np.asarray(step, dtype=float)[..., None]
    hi = np.asarray(area, dtype=float)
    q[..., 0] = np.minimum(np.maximum(q[..., 0] + d * np.cos(heading), 0.0), hi[..., 0, None])
    q[..., 1] = np.minimum(np.maximum(q[..., 1] + d * np.sin(heading), 0.0), hi[..., 1, None])
    return q


class BatchMDP:
    """K copies of the MDP stepped together. All copies share (M, N, L) and the horizon T.

    State: ``t`` (shared), ``q_r (K, 3)``, ``q_u (K, N, 3)``, ``q_g (K, 3)`` (float64, metres) and one
    numpy generator per copy (`set_rngs`; `rng_states` / `set_rng_states` save and restore their states).

    ``draw_ahead``: let each copy draw a block of its next slots at once (the same numbers, fewer calls;
    much faster for large K). Its generator is then ahead of the slot between steps, so only use it
    when nothing else draws from or reads those generator objects directly (the vector environment,
    whose generators are its own); `rng_states`, `set_rngs`, `reset` and `peek_draws` account for it.
    """

    def __init__(self, scenarios: Scenario | Sequence[Scenario], draw_ahead: bool = False):
        scs = [scenarios] if isinstance(scenarios, Scenario) else list(scenarios)
        if not scs:
            raise ValueError("BatchMDP needs at least one scenario")
        shapes = {(s.shape_key(), s.horizon.slots) for s in scs}
        if len(shapes) != 1:
            raise ValueError("copies of one batch must share (M, N, L) and horizon.slots; got "
                             f"{sorted(shapes)}")
        self.scenarios = scs
        self.K = K = len(scs)
        s0 = scs[0]
        self.M, self.N, self.L, self.T = s0.M, s0.N, s0.L, s0.horizon.slots
        self.obs_dim, self.action_dim = s0.obs_dim, s0.action_dim
        col = lambda get: np.array([get(s) for s in scs], dtype=float)  # noqa: E731
        self.link = physics.LinkParams.of(scs)
        self.p_max = col(lambda s: s.bs.p_max)
        self.noise = col(lambda s: s.channel.noise_power)
        self.v_max = col(lambda s: s.uav.v_max)
        self.t_d = col(lambda s: s.horizon.slot_duration)
        self.altitude = col(lambda s: s.uav.altitude)
        self.area = col(lambda s: (s.geometry.x_max, s.geometry.y_max))  # (K, 2)
        self.start = col(lambda s: s.uav.start)  # (K, 2)
        self.weights = col(lambda s: np.multiply(s.reward.zeta, s.reward.eta))  # (K, 3) zeta_i eta_i
        self.penalty = col(lambda s: s.reward.penalty)
        self.gain_floor = 10 ** (col(lambda s: s.reward.gain_floor_db) / 10)
        self.after_move = np.array([s.mdp.evaluate_at == "after_move" for s in scs])
        self.random_users = np.array([s.users.placement == "random" for s in scs])
        self.walk = col(lambda s: s.users.walk_speed if s.users.mobility == "random_walk" else 0.0)
        self.obs_scale = _obs_scale(scs)  # (K, 3)
        # Propulsion: one group per distinct UAV model (usually one), so P(v) is one array call.
        groups: dict[UAV, list[int]] = {}
        for k, s in enumerate(scs):
            groups.setdefault(s.uav, []).append(k)
        self._uav_groups = {u: np.array(ix) for u, ix in groups.items()}
        bounds = np.array([energy_bounds(s.uav, s.horizon.slot_duration) for s in scs])
        self.e_min, self.e_max = bounds[:, 0].copy(), bounds[:, 1].copy()
        self.rngs: list[np.random.Generator] = [np.random.default_rng(k) for k in range(K)]
        self.t = 0
        # The slot's evaluator holds the users and the target; q_u (K, N, 3) and q_g (K, 3) are views of
        # its (batch-last) arrays, as q_r (K, 3) is of the UAV's (3, K).
        ev = self._eval = physics.SlotEvaluator(self.link, self.noise, K)
        self.q_u = ev.targets[:self.N, :, :K].transpose(2, 0, 1)
        self.q_g = ev.targets[self.N, :, :K].T
        self._qr = np.zeros((3, K))
        self.q_r = self._qr.T
        self._area_t = np.ascontiguousarray(self.area.T)  # (2, K)
        self._neg_penalty = -self.penalty
        # P(v)'s constants per copy (8, K), as `physics.propulsion_power` uses them.
        self._prop = np.ascontiguousarray(
            np.array([[float(c) for c in physics._propulsion_constants(s.uav)] for s in scs]).T)
        # Constant per batch: the walking copies, the buffer of a slot's normals, the observation's
        # constant part.
        self._walkers = np.flatnonzero(self.walk > 0)
        self._walk_step = self.walk[self._walkers] * self.t_d[self._walkers]  # metres per slot
        self._walk_area = self.area[self._walkers]
        # Random draws: a block of slots per copy (one slot without draw_ahead; at most ~16 MB).
        per_slot = K * self.N * (self.M * 2 + 1)
        self._block = max(1, min(self.T, (1 << 21) // per_slot)) if draw_ahead else 1
        self._normals = np.empty((K, self._block, self.N, self.M, 2))  # copy-major: each copy's block as drawn
        self._headings = np.empty((self._walkers.size, self._block, self.N))
        self._drawn = (0, 0)  # the block holds slots [t0, t1)
        self._block_start: list[dict[str, Any]] = []
        self._scratch: dict[type, np.random.Generator] = {}
        self._obs = np.zeros((K, self.obs_dim))
        self._obs[:, 4 + 3 * self.N:] = self.q_g / self.obs_scale
        self._users_moved()

    # -- random state ---------------------------------------------------------------------------
    # Every copy draws, per slot and in this order, the users' random-walk headings (if they walk) and
    # the NLoS normals (`_draw`). With ``draw_ahead`` a copy draws a block of its next slots in one go
    # (the same numbers: one call of n slots is the stream of n calls) into `_normals` / `_headings`;
    # its generator is then ahead of the slot, and every place that shows or replaces a generator
    # state first puts it back where it would be without the block (`_exact_states`, `_sync`).

    def set_rngs(self, rngs: Sequence[np.random.Generator]) -> None:
        """Use these generators, one per copy (the objects themselves: their states move as copies draw).
        The generators given before are first put in their exact state (they may be given again)."""
        if len(rngs) != self.K:
            raise ValueError(f"need {self.K} generators, got {len(rngs)}")
        self._sync()
        self.rngs = list(rngs)

    def rng_states(self) -> list[dict[str, Any]]:
        """``bit_generator.state`` of every copy's generator, copy 0 first (what `set_rng_states` takes):
        the state after exactly the draws of the slots stepped so far."""
        return self._exact_states()

    def set_rng_states(self, states: Sequence[dict[str, Any]]) -> None:
        """Put every copy's generator (in place, copy 0 first) in a state `rng_states` returned."""
        if len(states) != self.K:
            raise ValueError(f"need {self.K} generator states, got {len(states)}")
        for g, st in zip(self.rngs, states):
            g.bit_generator.state = st
        self._drawn = (self.t, self.t)

    @staticmethod
    def _draw(g: np.random.Generator, heading: np.ndarray | None, normals: np.ndarray) -> None:
        """The random draws of one copy's next ``len(normals)`` slots from ``g``, in the order of `step`:
        per slot, the users' random-walk headings ``heading[i] (N,)`` ~ U[-pi, pi) if the users walk
        (``heading`` given), then the NLoS normals ``normals[i] (N, M, 2)`` that `physics.draw_nlos`
        draws (before its 1/sqrt(2)). Static users: all slots in one call, the stream of one call per slot."""
        if heading is None:
            g.standard_normal(out=normals)
            return
        for i in range(len(normals)):
            heading[i] = g.uniform(-np.pi, np.pi, size=heading.shape[-1])
            g.standard_normal(out=normals[i])

    def _scratch_gen(self, like: np.random.Generator) -> np.random.Generator:
        """A reusable generator of the same bit generator type as ``like`` (its state is then set)."""
        kind = type(like.bit_generator)
        g = self._scratch.get(kind)
        if g is None:
            g = self._scratch[kind] = np.random.Generator(kind())
        return g

    def _draw_block(self) -> None:
        """Draw every copy's next slots (a block of `_block` slots, at most to the horizon) into the
        buffers, each copy from its own generator; keep the states the block started from."""
        n = min(self._block, self.T - self.t)
        if n > 1:
            self._block_start = [g.bit_generator.state for g in self.rngs]
        j = 0
        for k, g in enumerate(self.rngs):
            if self.walk[k] > 0:
                self._draw(g, self._headings[j, :n], self._normals[k, :n])
                j += 1
            else:
                self._draw(g, None, self._normals[k, :n])
        self._drawn = (self.t, self.t + n)

    def _exact_states(self) -> list[dict[str, Any]]:
        """Every copy's generator state after exactly the draws of the slots stepped so far."""
        t0, t1 = self._drawn
        if self.t >= t1 or t1 - t0 <= 1:  # no block drawn ahead of the slot
            return [g.bit_generator.state for g in self.rngs]
        out, n = [], self.t - t0
        for k, (g, st) in enumerate(zip(self.rngs, self._block_start)):
            h = self._scratch_gen(g)
            h.bit_generator.state = st
            self._draw(h, np.empty((n, self.N)) if self.walk[k] > 0 else None, np.empty((n, self.N, self.M, 2)))
            out.append(h.bit_generator.state)
        return out

    def _sync(self) -> None:
        """Put every generator in its exact state (`_exact_states`) and forget the block."""
        t0, t1 = self._drawn
        if self.t < t1 and t1 - t0 > 1:
            for g, st in zip(self.rngs, self._exact_states()):
                g.bit_generator.state = st
        self._drawn = (self.t, self.t)

    def peek_draws(self, k: int, slots: int = 1, q_u: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """What copy k's next ``slots`` steps will draw, without drawing it (read from the block drawn
        ahead and from a copy of the copy's generator; the copy's own generator is not touched).
        Returns ``q_u (slots, N, 3)``, the users after each slot's random-walk step (from ``q_u (N, 3)``,
        default the copy's users now), and ``nlos (slots, N, M)`` complex128, each slot's NLoS parts g_N
        (Eq. 1), exactly as `step` will draw them."""
        walks = self.walk[k] > 0
        heading = np.empty((slots, self.N)) if walks else None
        normals = np.empty((slots, self.N, self.M, 2))
        t0, t1 = self._drawn
        have = min(max(t1 - self.t, 0), slots)  # slots already in the block
        if have:
            i = self.t - t0
            normals[:have] = self._normals[k, i:i + have]
            if walks:
                heading[:have] = self._headings[int(np.searchsorted(self._walkers, k)), i:i + have]
        if have < slots:
            g = self._scratch_gen(self.rngs[k])
            g.bit_generator.state = self.rngs[k].bit_generator.state
            self._draw(g, None if heading is None else heading[have:], normals[have:])
        q = np.array(self.q_u[k] if q_u is None else q_u, dtype=float)
        qs = np.empty((slots, self.N, 3))
        for i in range(slots):
            if walks:
                q = _walk_users(q, heading[i], self.walk[k] * self.t_d[k], self.area[k])
            qs[i] = q
        normals *= _SQRT_HALF
        return {"q_u": qs, "nlos": normals.view(complex)[..., 0]}

    def _slot_draws(self) -> int:
        """This slot's draws (`_draw_block` when the block is used up): moves the walking users; returns
        the slot's index in the block, whose normals `kernels.mdp_step` turns into the NLoS parts g_N."""
        if self.t >= self._drawn[1]:
            self._draw_block()
        i = self.t - self._drawn[0]
        if self._walkers.size:
            w = self._walkers
            self.q_u[w] = _walk_users(self.q_u[w], self._headings[:, i], self._walk_step, self._walk_area)
            self._users_moved()
        return i

    # -- state ------------------------------------------------------------------------------------
    def _users_moved(self) -> None:
        """Recompute what depends on the users only: their direct links' LoS part, their observation."""
        self._eval.refresh()
        K, N = self.K, self.N
        np.divide(self.q_u, self.obs_scale[:, None, :], out=self._obs[:, 4:4 + 3 * N].reshape(K, N, 3))

    def reset(self, mask: np.ndarray | None = None) -> np.ndarray:
        """Put the (masked) copies at t = 0 and the UAV at its start; returns all observations."""
        self._sync()
        ks = range(self.K) if mask is None else np.flatnonzero(mask)
        for k in ks:
            self.q_r[k] = (*self.start[k], self.altitude[k])
            if self.random_users[k]:
                xy = self.rngs[k].uniform(0.0, 1.0, size=(self.N, 2)) * self.area[k]
                self.q_u[k, :, :2] = xy
                self.q_u[k, :, 2] = 0.0
            else:
                self.q_u[k] = self.scenarios[k].users.positions
        self.t = 0
        self._drawn = (0, 0)
        self._users_moved()
        return self.observation()

    def observation(self) -> np.ndarray:
        """s = [t/T, q_r, q_u_1..q_u_N, q_g] with positions divided by (x_max, y_max, max(x_max, y_max))
        -> (K, obs_dim) float64, a fresh array."""
        obs = self._obs.copy()
        obs[:, 0] = self.t / self.T
        np.divide(self.q_r, self.obs_scale, out=obs[:, 1:4])
        return obs

    def propulsion(self, v: np.ndarray) -> np.ndarray:
        """P(v) in W for each copy's UAV model."""
        if len(self._uav_groups) == 1:
            (uav,) = self._uav_groups
            return physics.propulsion_power(v, uav)
        out = np.empty_like(v)
        for uav, ix in self._uav_groups.items():
            out[ix] = physics.propulsion_power(v[ix], uav)
        return out

    # -- dynamics ---------------------------------------------------------------------------------
    def _move(self, v: np.ndarray, yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Eq. 15 for speeds and yaws (K,) (`kernels.move`, as the step): the new horizontal positions
        (2, K), clipped to the area, and whether the move left it (K,) bool. The state is not changed."""
        out = np.empty((3, self.K))
        per = lambda x: np.ascontiguousarray(np.broadcast_to(np.asarray(x, dtype=float), (self.K,)))  # noqa: E731
        kernels.move(self._qr, per(v), per(yaw), self.t_d, self._area_t, out)
        return out[:2], out[2] != 0.0

    def scored_positions(self, v: np.ndarray, yaw: np.ndarray) -> np.ndarray:
        """Where `step` will score the next slot for speeds v and yaws (K,) (decoded, `decode_action`):
        the UAV after Eq. 15's move, clipped to the area, under ``mdp.evaluate_at="after_move"``, the UAV
        now otherwise -> (K, 3) float64. The state is not changed."""
        q = self._qr.copy()
        moved, _ = self._move(np.asarray(v, dtype=float), np.asarray(yaw, dtype=float))
        q[:2] = np.where(self.after_move, moved, q[:2])
        return np.ascontiguousarray(q.T)

    def step(self, actions: np.ndarray) -> StepResult:
        """Apply one action per copy (K, action_dim); score the slot; advance time."""
        actions = np.asarray(actions, dtype=float)
        K = self.K
        if actions.shape != (K, self.action_dim):
            raise ValueError(f"actions must have shape {(K, self.action_dim)}, got {actions.shape}")
        if self.t >= self.T:
            raise RuntimeError("the episode has ended (t = T): call reset() first")
        # The slot's draws (the users' random walk, then each copy's NLoS); they do not depend on the
        # action. Then, per copy, in one compiled loop (`kernels.mdp_step`): decoding (`decode_action`),
        # Eq. 15 clipped to the area (leaving it costs the penalty PV), the scored position (after the
        # move, or before it: mdp.evaluate_at), R^U and G (`physics.SlotEvaluator`), E (Eq. 16) and
        # the reward r = sum_i zeta_i eta_i v_i - PV violation (Eq. 24).
        slot = self._slot_draws()
        ev = self._eval
        out = np.empty((K, 13))
        kernels.mdp_step(actions, self.M, self.N, self.L, self.p_max, self.v_max, self.t_d, self._area_t, self._qr,
                     self.after_move, self._prop, self.weights, self._neg_penalty, self.gain_floor, self.e_min,
                     self.e_max, self._normals, slot, ev.Lx, ev.Ly, ev.q_b, ev.q_r, ev.targets, ev.expo, ev.L0,
                     ev.sqrt_L0, ev.theta, ev.W, ev.w_power, ev.los, ev.f, ev.noise, out)
        vec, terms = out[:, 0:3], out[:, 3:7]  # [R^U, 10 log10 G, E'], then zeta_i eta_i v_i and -PV violation
        reward, gain, energy, v, yaw, violation = out[:, 7:].T.copy()
        self.t += 1
        terminated = np.zeros(K, dtype=bool)
        if self.t >= self.T:
            terminated[:] = True
        info = {
            "rate": vec[:, 0], "gain": gain, "gain_db": vec[:, 1], "energy": energy, "energy_norm": vec[:, 2],
            "position": self.q_r.copy(), "speed": v, "yaw": yaw, "violation": violation != 0.0,
            "vector_reward": vec, "reward_terms": terms,
        }
        return StepResult(self.observation(), reward, vec, terminated, info)
