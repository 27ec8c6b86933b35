"""Vector environments built on `moisac.vec.BatchedIRSISACEnv`: the flight-only MDP and the
weight-conditioned MDP. Both keep the wrapped environment's observations, infos (same keys), seeding,
NEXT_STEP autoreset and random-state API (`rng_states` / `set_rng_states`, `needs_reset`).

`FlightOnlyWrapper` (the flight-only hybrid, beyond the paper; `solvers.convex.hybrid.FlightOnlyVecEnv`
is it with the per-slot solver as its beamformer): the agent's action is only ``(speed, yaw)`` in
``[-1, 1]^2``, decoded like the last two entries of the full action (``v = (a + 1)/2 V_max``, ``yaw = pi a``). Every
slot, for each copy, it

1. places the slot exactly as the MDP will: the move of Eq. 15 from the decoded (v, yaw), clipped to
   the area; the scored position is the one after the move under ``mdp.evaluate_at="after_move"``, the
   one before it otherwise;
2. builds that slot's channels (`moisac.physics.channels`, one batched call) with the chosen knowledge:
   ``"los"``: the mean (LoS) channel at the known positions (UAV, the users as last observed, target),
   what a position-only agent knows; ``"full"``: the slot's actual channel, the users' random-walk step
   and the NLoS draw read ahead with `moisac.mdp.BatchMDP.peek_draws` (exactly the environment's draw);
3. hands them to its *beamformer*, a callable ``beamformer(channels) -> {"W": (K, M, N), "theta": (K, L),
   ...}`` (more per-copy arrays may come back: they are kept in ``last_solution``), with an optional
   ``reset()`` called at every episode start; the convex per-slot solver of `solvers.convex.hybrid` is
   one. moisac never imports a solver: the beamformer is given;
4. encodes the full action with `moisac.mdp.encode_action` (the agent's two entries kept as they are)
   and steps the wrapped environment, which scores it exactly as any method's.

`ZetaConditionedVecEnv` (weight conditioning, beyond the paper): one training covers every reward weight zeta. The paper trains one
GDMDDPG agent per weight vector zeta (Fig. 9); conditioned-network multi-objective RL feeds the weight to
the networks and trains on many weights at once, so that one agent answers for any zeta afterwards
(Abels, Roijers, Lenaerts, Nowe, Steckelmacher, "Dynamic weights in multi-objective deep reinforcement
learning", ICML 2019; their conditioned network learns a vector-valued Q; here the critic stays scalar
and is conditioned on zeta, which is all GDMDDPG needs since the scalarisation is linear and zeta is
part of the state). Copy k carries a weight zeta_k for a whole episode; with the inner observation s and
the copy's scenario constants eta (magnitude alignment) and PV (boundary penalty):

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

`rng_states` lists the inner environment's generators and then the zeta generators, so a training
checkpoint that saves and restores them resumes exactly. Not supported: wrapping the flight-only MDP,
whose beamformer sets W and theta for the scenario's fixed zeta. Measured (tests/test_conditioned.py):
on a tiny task the conditioned policy needs more training than one agent per weight, and on some seeds
the diffusion actor stops following zeta once its tanh(eps) saturates.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping, Sequence

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from . import physics
from .mdp import BatchMDP, decode_action, encode_action
from .vec import BatchedIRSISACEnv, copy_seeds

__all__ = ["FlightOnlyWrapper", "Beamformer", "KNOWLEDGE", "ZetaConditionedVecEnv", "MODES", "ZETA_STREAM"]

KNOWLEDGE = ("los", "full")

# beamformer(channels) -> {"W": (K, M, N) complex, "theta": (K, L), ...per-copy arrays}; may have reset().
Beamformer = Callable[[physics.Channels], Mapping[str, np.ndarray]]


class FlightOnlyWrapper(VectorEnv):
    """K copies of the MDP where the agent's action is only (speed, yaw) in [-1, 1]^2 and ``beamformer``
    sets W and theta every slot from the slot's channels (module docstring).

    ``env``: the wrapped `BatchedIRSISACEnv` (``self.env``); ``knowledge``: "los" or "full".
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, env: BatchedIRSISACEnv, beamformer: Beamformer, knowledge: str = "los"):
        if knowledge not in KNOWLEDGE:
            raise ValueError(f"knowledge must be one of {KNOWLEDGE}, got {knowledge!r}")
        self.env, self.beamformer, self.knowledge = env, beamformer, knowledge
        self.scenarios = env.scenarios
        self.num_envs = env.num_envs
        self.vector_reward = env.vector_reward
        self.single_observation_space = env.single_observation_space
        self.observation_space = env.observation_space
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        if self.vector_reward:
            self.single_reward_space = env.single_reward_space
            self.reward_space = env.reward_space
        self._zeros = np.zeros((self.num_envs, self.mdp.action_dim))
        self.last_solution: dict[str, np.ndarray] | None = None

    # -- the wrapped environment's state ----------------------------------------------------------
    @property
    def mdp(self) -> BatchMDP:
        return self.env.mdp

    @property
    def needs_reset(self) -> bool:
        """As `BatchedIRSISACEnv.needs_reset`: the next step only resets."""
        return self.env.needs_reset

    def rng_states(self) -> list[dict[str, Any]]:
        """The wrapped environment's generator states (`BatchedIRSISACEnv.rng_states`)."""
        return self.env.rng_states()

    def set_rng_states(self, states: Sequence[dict[str, Any]]) -> None:
        self.env.set_rng_states(states)

    def _new_episode(self) -> None:
        self.last_solution = None
        reset = getattr(self.beamformer, "reset", None)
        if reset is not None:
            reset()

    def reset(self, *, seed: int | Sequence[int | None] | None = None, options: dict[str, Any] | None = None):
        """As `BatchedIRSISACEnv.reset`; also resets the beamformer (its warm starts)."""
        self._new_episode()
        return self.env.reset(seed=seed, options=options)

    # -- one slot ---------------------------------------------------------------------------------
    def scored_positions(self, flight: np.ndarray) -> np.ndarray:
        """The positions (K, 3) at which the next slot is scored for flight actions (K, 2) in [-1, 1]
        (`BatchMDP.scored_positions` of the decoded speed and yaw)."""
        m = self.mdp
        a = self._zeros.copy()
        a[:, -2:] = flight
        _, _, v, yaw = decode_action(a, m.M, m.N, m.L, m.p_max, m.v_max)
        return m.scored_positions(v, yaw)

    def channels(self, flight: np.ndarray) -> tuple[physics.Channels, np.ndarray]:
        """The next slot's channels under flight actions (K, 2) with the wrapper's knowledge, and the
        scored positions (K, 3)."""
        m, K = self.mdp, self.num_envs
        q_eval = self.scored_positions(flight)
        if self.knowledge == "full":
            peeks = [m.peek_draws(k) for k in range(K)]
            q_u, nlos = np.stack([p["q_u"][0] for p in peeks]), np.stack([p["nlos"][0] for p in peeks])
        else:
            q_u, nlos = m.q_u.copy(), None
        return physics.channels(m.link, q_eval, None, q_u=q_u, q_g=m.q_g.copy(), nlos=nlos), q_eval

    def solve(self, flight: np.ndarray) -> dict[str, np.ndarray]:
        """W (K, M, N) and theta (K, L) for the next slot under flight actions (K, 2), with the scored
        ``position`` (K, 3) and the beamformer's other arrays."""
        ch, q_eval = self.channels(flight)
        sol = dict(self.beamformer(ch))
        return {"W": sol.pop("W"), "theta": sol.pop("theta"), "position": q_eval, **sol}

    def step(self, actions):
        K = self.num_envs
        if self.env.needs_reset:  # NEXT_STEP autoreset: the wrapped env only resets (or raises before reset())
            self._new_episode()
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


# ----------------------------------------------------------------------------------------------
# Weight-conditioned
# ----------------------------------------------------------------------------------------------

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
    def mdp(self) -> BatchMDP:
        return self.env.mdp

    @property
    def needs_reset(self) -> bool:
        """True before the first reset and once every copy has terminated: the next step only resets."""
        return self._needs_reset

    def rng_states(self) -> list[dict[str, Any]]:
        """The inner environment's generator states (copy 0 first), then the zeta generators' (2K dicts).
        Raises before the first `reset`."""
        if self._zeta_rngs is None:
            raise RuntimeError("call reset() before rng_states()")
        return self.env.rng_states() + [g.bit_generator.state for g in self._zeta_rngs]

    def set_rng_states(self, states: Sequence[dict[str, Any]]) -> None:
        """Restore the 2K states of `rng_states`, in place."""
        if self._zeta_rngs is None:
            raise RuntimeError("call reset() before set_rng_states()")
        K = self.num_envs
        if len(states) != 2 * K:
            raise ValueError(f"need {2 * K} generator states, got {len(states)}")
        self.env.set_rng_states(states[:K])
        for g, st in zip(self._zeta_rngs, states[K:]):
            g.bit_generator.state = st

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
        neg_pv = -(self.penalty * info["violation"])[:, None]
        terms = np.concatenate([w * info["vector_reward"], neg_pv], axis=-1)
        # The terms before the weight: r = zeta . basis[:, :3] + basis[:, 3] for any zeta (solvers.drl.relabel).
        basis = np.concatenate([self.eta * info["vector_reward"], neg_pv], axis=-1)
        info = {**info, "zeta": self.zeta.copy(), "reward_terms": terms, "reward_basis": basis}
        self._needs_reset = bool(np.all(term))
        return self._obs(obs), rew, term, trunc, info
