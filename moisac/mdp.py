"""The paper's MDP (Section IV-B) for K independent copies at once, arrays in and arrays out.

`BatchMDP` is the one implementation of state, action decoding, transition, boundary penalty, reward
and termination; the Gymnasium environment (`moisac.env`) is the batch of one and the vector
environment (`moisac.vec`) the batch of K. Copies may be scenario variants of the same shape
(M, N, L) and horizon: P_max, altitude, start, weights, channel constants... each copy keeps its own.
Every copy draws from its own random generator, so copy k of a batch reproduces exactly the single
environment seeded like it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.optimize import minimize_scalar

from . import physics
from .scenario import UAV, Scenario

__all__ = ["BatchMDP", "StepResult", "decode_action", "energy_bounds"]


def energy_bounds(uav: UAV, slot_duration: float) -> tuple[float, float]:
    """(E_min, E_max) of one slot over speeds 0..V_max: E' = (E_max - E)/(E_max - E_min) lies in [0, 1].

    P(v) falls then rises, so its maximum on [0, V_max] is at an end point: P(V_max) for the paper's
    V_max = 30 m/s (MODEL.md's E_max), P(0) for a slow UAV.
    """
    f = lambda v: float(physics.propulsion_power(v, uav))  # noqa: E731
    res = minimize_scalar(f, bounds=(0.0, uav.v_max), method="bounded", options={"xatol": 1e-9})
    e_min = min(res.fun, f(0.0), f(uav.v_max))
    e_max = max(f(0.0), f(uav.v_max))
    return e_min * slot_duration, e_max * slot_duration


def decode_action(a: np.ndarray, M: int, N: int, L: int, p_max: np.ndarray | float, v_max: np.ndarray | float):
    """Action in [-1, 1]^(2MN+L+2) -> (W (..., M, N), theta (..., L), v (...), yaw (...)).

    Layout: Re W then Im W, each the M x N matrix flattened row-major (entry m*N + n is w_n[m]),
    then L phases, speed, yaw. ``W = sqrt(P_max) W_raw / ||W_raw||_F`` (full power),
    ``theta = pi (a + 1)``, ``v = (a + 1)/2 V_max``, ``yaw = pi a``. An all-zero W_raw, which has no
    direction, decodes to equal power on every entry. Inputs outside [-1, 1] are clipped first.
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


@dataclass
class StepResult:
    """One step of K copies. `info` holds arrays with leading dim K."""

    obs: np.ndarray  # (K, obs_dim)
    reward: np.ndarray  # (K,) scalar reward
    vector_reward: np.ndarray  # (K, 3) [R^U, G', E']
    terminated: np.ndarray  # (K,) bool
    info: dict[str, np.ndarray]


class BatchMDP:
    """K copies of the MDP stepped together. All copies share (M, N, L) and the horizon T."""

    def __init__(self, scenarios: Scenario | Sequence[Scenario]):
        scs = [scenarios] if isinstance(scenarios, Scenario) else list(scenarios)
        if not scs:
            raise ValueError("BatchMDP needs at least one scenario")
        shapes = {(s.shape_key(), s.horizon.slots) for s in scs}
        if len(shapes) != 1:
            raise ValueError("copies of one batch must share (M, N, L) and horizon.slots; got "
                             f"{sorted(shapes)}")
        self.scenarios = scs
        self.K = len(scs)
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
        scale = np.maximum(self.area[:, 0], self.area[:, 1])
        self.obs_scale = np.stack([self.area[:, 0], self.area[:, 1], scale], axis=-1)  # (K, 3)
        # Propulsion: one group per distinct UAV model (usually one), so P(v) is one array call.
        self._uav_groups: dict[UAV, np.ndarray] = {}
        for k, s in enumerate(scs):
            self._uav_groups.setdefault(s.uav, []).append(k)  # type: ignore[arg-type]
        self._uav_groups = {u: np.array(ix) for u, ix in self._uav_groups.items()}
        bounds = np.array([energy_bounds(s.uav, s.horizon.slot_duration) for s in scs])
        self.e_min, self.e_max = bounds[:, 0], bounds[:, 1]
        self.rngs: list[np.random.Generator] = [np.random.default_rng(k) for k in range(self.K)]
        self.t = 0
        self.q_r = np.zeros((self.K, 3))
        self.q_u = np.array(self.link.q_u, dtype=float).copy()
        self.q_g = np.array(self.link.q_g, dtype=float).copy()

    # -- state ------------------------------------------------------------------------------------
    def set_rngs(self, rngs: Sequence[np.random.Generator]) -> None:
        if len(rngs) != self.K:
            raise ValueError(f"need {self.K} generators, got {len(rngs)}")
        self.rngs = list(rngs)

    def reset(self, mask: np.ndarray | None = None) -> np.ndarray:
        """Put the (masked) copies at t = 0 and the UAV at its start; returns all observations."""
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
        return self.observation()

    def observation(self) -> np.ndarray:
        """s = [t/T, q_r, q_u_1..q_u_N, q_g] with positions divided by (x_max, y_max, max(x_max, y_max))."""
        sc = self.obs_scale
        parts = [np.full((self.K, 1), self.t / self.T), self.q_r / sc,
                 (self.q_u / sc[:, None, :]).reshape(self.K, -1), self.q_g / sc]
        return np.concatenate(parts, axis=-1)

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
    def step(self, actions: np.ndarray) -> StepResult:
        """Apply one action per copy (K, action_dim); score the slot; advance time."""
        actions = np.asarray(actions, dtype=float)
        if actions.shape != (self.K, self.action_dim):
            raise ValueError(f"actions must have shape {(self.K, self.action_dim)}, got {actions.shape}")
        if self.t >= self.T:
            raise RuntimeError("the episode has ended (t = T): call reset() first")
        W, theta, v, yaw = decode_action(actions, self.M, self.N, self.L, self.p_max, self.v_max)

        # Eq. 15, clipped to the area; leaving it costs the penalty PV.
        q_old = self.q_r.copy()
        step = (v * self.t_d)[:, None] * np.stack([np.cos(yaw), np.sin(yaw)], axis=-1)
        xy = q_old[:, :2] + step
        clipped = np.clip(xy, 0.0, self.area)
        violation = np.any(clipped != xy, axis=-1)
        self.q_r[:, :2] = clipped

        # Users' random walk (a no-op for static users: no random number is drawn for them).
        for k in np.flatnonzero(self.walk > 0):
            ang = self.rngs[k].uniform(-np.pi, np.pi, size=self.N)
            d = self.walk[k] * self.t_d[k]
            self.q_u[k, :, 0] = np.clip(self.q_u[k, :, 0] + d * np.cos(ang), 0, self.area[k, 0])
            self.q_u[k, :, 1] = np.clip(self.q_u[k, :, 1] + d * np.sin(ang), 0, self.area[k, 1])

        # The slot's channels, with each copy's own NLoS draw.
        q_eval = np.where(self.after_move[:, None], self.q_r, q_old)
        nlos = np.stack([physics.draw_nlos(r, (self.N, self.M)) for r in self.rngs])
        ch = physics.channels(self.link, q_eval, None, q_u=self.q_u, q_g=self.q_g, nlos=nlos)
        H = physics.composite_channel(ch.h_bu, ch.h_ru, theta, ch.H_br)
        rate = physics.sum_rate(H, W, self.noise)
        gain = physics.beampattern_gain(ch.b, theta, ch.H_br, W)
        gain_db = 10.0 * np.log10(np.maximum(gain, self.gain_floor))
        energy = self.propulsion(v) * self.t_d
        energy_n = (self.e_max - energy) / (self.e_max - self.e_min)

        vec = np.stack([rate, gain_db, energy_n], axis=-1)
        reward = (self.weights * vec).sum(axis=-1) - self.penalty * violation
        terms = np.concatenate([self.weights * vec, -(self.penalty * violation)[:, None]], axis=-1)
        self.t += 1
        terminated = np.full(self.K, self.t >= self.T)
        info = {
            "rate": rate, "gain": gain, "gain_db": gain_db, "energy": energy, "energy_norm": energy_n,
            "position": self.q_r.copy(), "speed": v, "yaw": yaw, "violation": violation,
            "vector_reward": vec, "reward_terms": terms,
        }
        return StepResult(self.observation(), reward, vec, terminated, info)
