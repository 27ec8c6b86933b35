"""Reference policies that need no training: random, and the closed-form sensing optimum.

Both act on batches of observations (K, obs_dim) of `moisac.vec.BatchedIRSISACEnv` (a single
environment is the batch of one) and return actions in [-1, 1]^(2MN+L+2).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from moisac import physics
from moisac.mdp import decode_observation, encode_action
from moisac.scenario import Scenario
from scipy.optimize import minimize_scalar

__all__ = ["RandomPolicy", "SensingOptimalPolicy", "min_power_speed"]


def min_power_speed(scenario: Scenario) -> float:
    """The speed in [0, V_max] of least propulsion power (10.21 m/s for Table I)."""
    res = minimize_scalar(lambda v: float(physics.propulsion_power(v, scenario.uav)),
                          bounds=(0.0, scenario.uav.v_max), method="bounded", options={"xatol": 1e-6})
    return float(res.x)


class RandomPolicy:
    """Uniform actions in [-1, 1]^A: the paper's random method.

    One numpy generator (seeded `seed`) draws the whole batch, row after row: a call on B observations
    returns ``rng.uniform(-1, 1, (B, A))``. The DRL runs' random method evaluates with this policy
    (seed 0; `solvers.drl.agent.RandomAgent`). `scenario` is a Scenario (A = its action_dim) or the
    action dimension A itself.
    """

    def __init__(self, scenario: Scenario | int, seed: int | None = None):
        self.dim = int(scenario) if isinstance(scenario, (int, np.integer)) else scenario.action_dim
        self.rng = np.random.default_rng(seed)

    def sample(self, n: int) -> np.ndarray:
        """Actions (n, A) for a batch of n."""
        return self.rng.uniform(-1.0, 1.0, size=(n, self.dim))

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.sample(np.atleast_2d(obs).shape[0])


class SensingOptimalPolicy:
    """Every slot at the closed-form sensing optimum; flies to a hover point at least-power speed.

    Beamforming: every w_n along alpha_b (the BS beam towards the IRS), phases
    ``theta_l = arg(b_l) - arg(alpha_br_l)``; then ``G = beta_br L^2 M P_max``, the largest G any
    action reaches at that position (docs/model.md). The UAV flies in a straight line towards ``hover``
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
        state = decode_observation(np.atleast_2d(obs), self.scs)
        q_r, q_u, q_g = state["q_r"], state["q_u"], state["q_g"]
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
