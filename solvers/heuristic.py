"""Reference policies that need no training: random, and the closed-form sensing optimum.

Both act on batches of observations (K, obs_dim) of `moisac.vec.BatchedIRSISACEnv` (a single
environment is the batch of one) and return actions in [-1, 1]^(2MN+L+2).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from moisac import physics
from moisac.scenario import Scenario
from scipy.optimize import minimize_scalar

__all__ = ["RandomPolicy", "SensingOptimalPolicy", "encode_action", "min_power_speed"]


def encode_action(W: np.ndarray, theta: np.ndarray, v: np.ndarray, yaw: np.ndarray, v_max: float) -> np.ndarray:
    """The inverse of `moisac.mdp.decode_action` up to the power normalisation of W.

    W (..., M, N) is scaled so that its largest real or imaginary part is 1 (decoding restores full power).
    """
    W = np.asarray(W)
    peak = np.maximum(np.abs(W.real).max(axis=(-2, -1)), np.abs(W.imag).max(axis=(-2, -1)))
    Wn = W / np.where(peak > 0, peak, 1.0)[..., None, None]
    flat = Wn.reshape(W.shape[:-2] + (-1,))
    a_th = np.mod(theta, 2 * np.pi) / np.pi - 1.0
    a_v = 2.0 * np.asarray(v) / v_max - 1.0
    a_yaw = np.asarray(yaw) / np.pi
    return np.clip(np.concatenate([flat.real, flat.imag, a_th, a_v[..., None], a_yaw[..., None]], axis=-1), -1, 1)


def min_power_speed(scenario: Scenario) -> float:
    """The speed in [0, V_max] of least propulsion power (10.21 m/s for Table I)."""
    res = minimize_scalar(lambda v: float(physics.propulsion_power(v, scenario.uav)),
                          bounds=(0.0, scenario.uav.v_max), method="bounded", options={"xatol": 1e-6})
    return float(res.x)


class RandomPolicy:
    """Uniform actions in [-1, 1]: the paper's random method."""

    def __init__(self, scenario: Scenario, seed: int | None = None):
        self.dim = scenario.action_dim
        self.rng = np.random.default_rng(seed)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.atleast_2d(obs)
        return self.rng.uniform(-1.0, 1.0, size=(obs.shape[0], self.dim))


class SensingOptimalPolicy:
    """Every slot at the closed-form sensing optimum; flies to a hover point at least-power speed.

    Beamforming: every w_n along alpha_b (the BS beam towards the IRS), phases
    ``theta_l = arg(b_l) - arg(alpha_br_l)``; then ``G = beta_br L^2 M P_max``, the largest G any
    action reaches at that position (MODEL.md). The UAV flies in a straight line towards ``hover``
    (default: straight above the BS, where beta_br is largest) at the speed of least power, and
    stays there. It knows only positions (the LoS geometry), like the DRL state.
    """

    def __init__(self, scenarios: Scenario | Sequence[Scenario], hover: tuple[float, float] | None = None):
        self.scs = [scenarios] if isinstance(scenarios, Scenario) else list(scenarios)
        s0 = self.scs[0]
        self.link = physics.LinkParams.of(self.scs)
        self.hover = np.array([hover if hover is not None else s.bs.position[:2] for s in self.scs], float)
        self.v_star = np.array([min_power_speed(s) for s in self.scs])
        self.v_max = np.array([s.uav.v_max for s in self.scs])
        self.t_d = np.array([s.horizon.slot_duration for s in self.scs])
        g = [(s.geometry.x_max, s.geometry.y_max, max(s.geometry.x_max, s.geometry.y_max)) for s in self.scs]
        self.scale = np.array(g, float)
        self.after_move = np.array([s.mdp.evaluate_at == "after_move" for s in self.scs])
        self.N = s0.N

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.atleast_2d(obs)
        q_r = obs[:, 1:4] * self.scale
        q_u = obs[:, 4:4 + 3 * self.N].reshape(-1, self.N, 3) * self.scale[:, None, :]
        q_g = obs[:, 4 + 3 * self.N:7 + 3 * self.N] * self.scale
        delta = self.hover - q_r[:, :2]
        dist = np.linalg.norm(delta, axis=-1)
        v = np.minimum(self.v_star, dist / self.t_d)
        yaw = np.arctan2(delta[:, 1], delta[:, 0])
        q_next = q_r.copy()
        q_next[:, :2] += (v * self.t_d)[:, None] * np.stack([np.cos(yaw), np.sin(yaw)], -1)
        q_eval = np.where(self.after_move[:, None], q_next, q_r)
        ch = physics.channels(self.link, q_eval, None, q_u=q_u, q_g=q_g)
        theta = physics.sensing_optimal_phases(ch.b, ch.alpha_br)
        W = np.repeat(ch.alpha_b[:, :, None], self.N, axis=-1)
        return encode_action(W, theta, v, yaw, self.v_max)
