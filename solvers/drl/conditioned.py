"""Weight-conditioned environment: one training covers every reward weight zeta (beyond the paper).

The paper trains one GDMDDPG agent per weight vector zeta (Fig. 9). Conditioned-network
multi-objective RL instead feeds the weight to the networks and trains on many weights at once, so
that a single agent answers for any zeta afterwards (Abels, Roijers, Lenaerts, Nowe, Steckelmacher,
"Dynamic weights in multi-objective deep reinforcement learning", ICML 2019; their conditioned
network learns a vector-valued Q; here the critic stays scalar and is conditioned on zeta, which is
all GDMDDPG needs since the scalarisation is linear and zeta is part of the state).

`ZetaConditionedVecEnv` wraps the batched environment (`moisac.vec.BatchedIRSISACEnv`). Copy k
carries a weight zeta_k for a whole episode; with the inner observation s and the copy's scenario
constants eta (magnitude alignment) and PV (boundary penalty):

    observation   s~ = [s, zeta_k / (zeta_k1 + zeta_k2 + zeta_k3)]           (3 more entries, in [0, 1])
    reward        r  = sum_i zeta_ki eta_ki v_i - PV_k * violation            (Eq. 24 with zeta_k)

where v = info["vector_reward"] = [R^U, G', E'] and violation = info["violation"] of the inner step.
With zeta_k = the scenario's reward.zeta, r is exactly the inner environment's reward.

Modes:
    "draw"   (training) a fresh zeta_k ~ Dirichlet(alpha, alpha, alpha) per copy at every episode
             start (reset and Gymnasium's NEXT_STEP autoreset); alpha = 1 is uniform on the simplex
             (HParams.zeta_alpha, a choice). Copy k draws from its own numpy generator, seeded from
             the copy's environment seed (a separate stream: the channel draws do not move).
    "fixed"  (evaluation) zeta_k = the copy's scenario.reward.zeta at every episode.

(choice) The network sees the weight normalised to the simplex: drawn weights already sum to 1; a
scenario weight off the simplex (the plain reward's (1, 1, 1)) is shown as its direction (1/3, 1/3,
1/3), while the reward keeps its raw scale. ``info["zeta"]`` (K, 3) is the raw weight in use.

`_rngs` lists the inner environment's generators and then the zeta generators (the same objects),
so a training checkpoint that saves and restores their states resumes exactly.

Not supported: the flight-only hybrid (action_mode="flight"), whose per-slot solver sets W and theta
for the scenario's fixed zeta. Measured (tests/test_conditioned.py): on a tiny task the conditioned
policy needs more training than one agent per weight, and on some seeds the diffusion actor stops
following zeta once its tanh(eps) saturates.
"""

from __future__ import annotations

from typing import Any, Sequence

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from moisac.vec import BatchedIRSISACEnv, copy_seeds

__all__ = ["ZetaConditionedVecEnv", "MODES", "ZETA_STREAM"]

MODES = ("draw", "fixed")
ZETA_STREAM = 0x7A657461  # "zeta": the zeta generator of a copy seeded s is PCG64(SeedSequence([s, ZETA_STREAM]))


def _zeta_rng(seed: int | None) -> np.random.Generator:
    if seed is None:
        return np.random.default_rng()
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(seed), ZETA_STREAM])))


class ZetaConditionedVecEnv(VectorEnv):
    """The batched environment with a per-copy reward weight zeta in the observation (module docstring)."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, env: BatchedIRSISACEnv, mode: str = "draw", alpha: float = 1.0):
        if not isinstance(env, BatchedIRSISACEnv):
            raise TypeError(
                f"ZetaConditionedVecEnv wraps a moisac.vec.BatchedIRSISACEnv, got {type(env).__name__}: the "
                "flight-only hybrid (action_mode='flight') solves W and theta for the scenario's fixed zeta, so "
                "it cannot follow a per-episode weight (conditioning='zeta' needs action_mode='full')")
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if not (alpha > 0 and np.isfinite(alpha)):
            raise ValueError(f"alpha must be a finite number > 0, got {alpha!r}")
        self.env, self.mode, self.alpha = env, mode, float(alpha)
        self.scenarios = env.scenarios
        self.num_envs = env.num_envs
        K = self.num_envs
        self.eta = np.array([s.reward.eta for s in self.scenarios], dtype=float)  # (K, 3)
        self.penalty = np.array([s.reward.penalty for s in self.scenarios], dtype=float)  # (K,)
        self.fixed_zeta = np.array([s.reward.zeta for s in self.scenarios], dtype=float)  # (K, 3)
        inner = env.single_observation_space
        self.single_observation_space = gym.spaces.Box(
            low=np.concatenate([inner.low, np.zeros(3)]), high=np.concatenate([inner.high, np.ones(3)]),
            dtype=np.float64)
        self.observation_space = batch_space(self.single_observation_space, K)
        self.single_action_space = env.single_action_space
        self.action_space = env.action_space
        self.zeta = self.fixed_zeta.copy()
        self._zeta_rngs: list[np.random.Generator] | None = None
        self._needs_reset = True

    @property
    def mdp(self):
        return self.env.mdp

    @property
    def _rngs(self) -> list[np.random.Generator] | None:
        """The inner environment's generators, then the zeta generators (the same objects)."""
        if self.env._rngs is None or self._zeta_rngs is None:
            return None
        return list(self.env._rngs) + list(self._zeta_rngs)

    # -- weights ------------------------------------------------------------------------------------
    def _new_weights(self) -> None:
        if self.mode == "fixed":
            self.zeta = self.fixed_zeta.copy()
        else:
            self.zeta = np.stack([g.dirichlet([self.alpha] * 3) for g in self._zeta_rngs])

    def _obs(self, obs: np.ndarray) -> np.ndarray:
        shown = self.zeta / self.zeta.sum(axis=-1, keepdims=True)
        return np.concatenate([np.asarray(obs, dtype=float), shown], axis=-1)

    def reward(self, info: dict[str, np.ndarray]) -> np.ndarray:
        """r_k = sum_i zeta_ki eta_ki v_ki - PV_k violation_k from an inner step's info."""
        w = np.multiply(self.zeta, self.eta)  # the product order of moisac.mdp, so fixed mode is bit-exact
        return (w * info["vector_reward"]).sum(axis=-1) - self.penalty * info["violation"]

    # -- the VectorEnv interface -----------------------------------------------------------------------
    def reset(self, *, seed: int | Sequence[int | None] | None = None, options: dict[str, Any] | None = None):
        """As `BatchedIRSISACEnv.reset`; seeded copies also reseed their zeta generator, then every copy
        gets its episode's weight."""
        seeds = copy_seeds(seed, self.num_envs)
        obs, info = self.env.reset(seed=seeds, options=options)
        if self._zeta_rngs is None:
            self._zeta_rngs = [_zeta_rng(s) for s in seeds]
        else:
            self._zeta_rngs = [_zeta_rng(s) if s is not None else g for s, g in zip(seeds, self._zeta_rngs)]
        self._new_weights()
        self._needs_reset = False
        return self._obs(obs), {**info, "zeta": self.zeta.copy()}

    def step(self, actions):
        autoreset = self._needs_reset
        obs, r, term, trunc, info = self.env.step(actions)
        if autoreset:  # the inner env only reset (NEXT_STEP): a new episode, a new weight, reward 0
            self._new_weights()
            self._needs_reset = False
            return self._obs(obs), np.zeros(self.num_envs), term, trunc, {**info, "zeta": self.zeta.copy()}
        rew = self.reward(info)
        w = np.multiply(self.zeta, self.eta)
        terms = np.concatenate([w * info["vector_reward"], -(self.penalty * info["violation"])[:, None]], axis=-1)
        info = {**info, "zeta": self.zeta.copy(), "reward_terms": terms}
        self._needs_reset = bool(np.all(term))
        return self._obs(obs), rew, term, trunc, info

