"""Gymnasium environments: ``moisac/IRSISAC-v0`` (scalar reward) and ``moisac/IRSISAC-MO-v0``.

Both are the batch of one of `moisac.mdp.BatchMDP`. The MO variant follows MO-Gymnasium: `step`
returns the float32 vector reward ``[R^U, G', E', -violation]`` (`REWARD_DIM` = 4 objectives) and
`reward_space` bounds it. The fourth objective is the boundary crossing of the slot (0, or -1 when the
move left the area), so the scalar reward (Eq. 24) is the vector's linear scalarisation with the weights
`scalar_weights` = ``[zeta1 eta1, zeta2 eta2, zeta3 eta3, PV]``: MO-Gymnasium's
``LinearReward(env, weights=scalar_weights(scenario))`` gives the scalar reward of ``moisac/IRSISAC-v0``
(to the float32 rounding of the vector; ``info["reward_terms"]`` holds the float64 weighted terms,
which sum to it exactly). ``info["vector_reward"]`` keeps the three physical objectives [R^U, G', E'].
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from .mdp import BatchMDP
from .scenario import Scenario

__all__ = ["IRSISACEnv", "IRSISACMOEnv", "observation_space", "action_space", "reward_space", "scalar_weights",
           "mo_reward", "REWARD_DIM", "OBJECTIVES"]

OBJECTIVES = ("rate", "gain_db", "energy_norm", "neg_violation")  # the MO reward's entries, in order
REWARD_DIM = len(OBJECTIVES)


def observation_space(scenario: Scenario) -> gym.spaces.Box:
    """[t/T, q_r, q_u.., q_g], every coordinate divided by its axis' scale, so all in [0, 1]
    except z, which is bounded by altitude / max(x_max, y_max) when the UAV flies higher than that."""
    g = scenario.geometry
    z_hi = max(1.0, scenario.uav.altitude / max(g.x_max, g.y_max),
               max(q[2] for q in (*scenario.users.positions, g.target)) / max(g.x_max, g.y_max))
    high = np.ones(scenario.obs_dim, dtype=np.float64)
    high[3::3] = z_hi  # z of q_r, each q_u_n and q_g sit at indices 3, 6, 9, ...
    return gym.spaces.Box(low=np.zeros(scenario.obs_dim), high=high, dtype=np.float64)


def action_space(scenario: Scenario) -> gym.spaces.Box:
    """[-1, 1]^(2MN + L + 2): Re W, Im W, IRS phases, speed, yaw (see `moisac.mdp.decode_action`)."""
    return gym.spaces.Box(low=-1.0, high=1.0, shape=(scenario.action_dim,), dtype=np.float32)


def reward_space(scenario: Scenario) -> gym.spaces.Box:
    """Bounds of [R^U, G', E', -violation]: R^U in [0, inf) (the Rayleigh part of the direct link is
    unbounded), G' between the floor and the sensing optimum with the UAV straight above the BS, E' in
    [0, 1], -violation in {-1, 0}."""
    d_min = scenario.uav.altitude - scenario.bs.position[2]
    g_max = scenario.channel.L0 / d_min ** scenario.channel.iota_br * scenario.L ** 2 * scenario.M * scenario.bs.p_max
    g_hi = max(10 * np.log10(g_max), scenario.reward.gain_floor_db)
    low = np.array([0.0, scenario.reward.gain_floor_db, 0.0, -1.0], dtype=np.float32)
    high = np.array([np.inf, np.nextafter(np.float32(g_hi), np.float32(np.inf)), 1.0, 0.0], dtype=np.float32)
    return gym.spaces.Box(low=low, high=high, dtype=np.float32)


def scalar_weights(scenario: Scenario) -> np.ndarray:
    """The weights [zeta1 eta1, zeta2 eta2, zeta3 eta3, PV] (float64) whose dot product with the MO
    reward is the scalar reward (module docstring)."""
    r = scenario.reward
    return np.array([*np.multiply(r.zeta, r.eta), r.penalty], dtype=np.float64)


def mo_reward(res) -> np.ndarray:
    """The (K, REWARD_DIM) float32 MO reward of a `moisac.mdp.StepResult`: [R^U, G', E', -violation]."""
    out = np.empty((res.vector_reward.shape[0], REWARD_DIM), dtype=np.float32)
    out[:, :3] = res.vector_reward
    out[:, 3] = np.where(res.info["violation"], -1.0, 0.0)  # 0.0, not -0.0, without a crossing
    return out


class IRSISACEnv(gym.Env):
    """One low-altitude IRS-assisted ISAC system (the MDP of Section IV-B), scalar reward.

    ``info`` carries the slot's ``rate`` (bit/s/Hz), ``gain`` (linear, W) and ``gain_db`` (G', floored),
    ``energy`` (J) and ``energy_norm`` (E'), the UAV ``position``, ``violation`` and ``vector_reward``.
    """

    metadata = {"render_modes": []}

    def __init__(self, scenario: Scenario | None = None, render_mode: str | None = None):
        self.scenario = Scenario() if scenario is None else scenario
        self._mdp = BatchMDP([self.scenario])
        self.observation_space = observation_space(self.scenario)
        self.action_space = action_space(self.scenario)
        self.render_mode = render_mode
        self._started = False

    @property
    def mdp(self) -> BatchMDP:
        """The batch of one MDP stepped (its generator is ``np_random``; `BatchMDP.peek_draws`)."""
        return self._mdp

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self._mdp.set_rngs([self.np_random])
        obs = self._mdp.reset()[0]
        self._started = True
        return obs, {"position": self._mdp.q_r[0].copy()}

    def step(self, action):
        if not self._started:
            raise RuntimeError("call reset() before step()")
        res = self._mdp.step(np.asarray(action, dtype=float)[None, :])
        info = {k: (v[0].item() if np.ndim(v[0]) == 0 else v[0].copy()) for k, v in res.info.items()}
        return res.obs[0], self._reward(res), bool(res.terminated[0]), False, info

    def _reward(self, res):
        return float(res.reward[0])


class IRSISACMOEnv(IRSISACEnv):
    """The same MDP with the MO-Gymnasium vector reward ``[R^U, G', E', -violation]`` (float32);
    ``LinearReward(env, weights=scalar_weights(scenario))`` is the scalar environment's reward."""

    def __init__(self, scenario: Scenario | None = None, render_mode: str | None = None):
        super().__init__(scenario, render_mode)
        self.reward_space = reward_space(self.scenario)
        self.reward_dim = REWARD_DIM

    def _reward(self, res):
        return mo_reward(res)[0]
