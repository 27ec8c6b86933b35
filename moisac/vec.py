"""The batched environment: K independent copies stepped by one array-in, array-out call.

A Gymnasium `VectorEnv` over `moisac.mdp.BatchMDP`. Copies can be different seeds and different
scenario variants of the same shape (say P_max or the UAV altitude per copy), for training many
agents at once. Copy k seeded with s gives exactly the numbers of ``IRSISACEnv`` reset with seed s.
All copies end together after T slots; the step after that resets them (Gymnasium's NEXT_STEP
autoreset), or call `reset()` yourself.

The copies' generators are the environment's own: `rng_states` / `set_rng_states` save and restore
them (a checkpoint resumes exactly), and the MDP draws each copy's slots in blocks (`BatchMDP`'s
``draw_ahead``: the same numbers, far fewer calls for many copies).
"""

from __future__ import annotations

from typing import Any, Sequence

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .env import REWARD_DIM, action_space, mo_reward, observation_space, reward_space
from .mdp import BatchMDP
from .scenario import Scenario

__all__ = ["BatchedIRSISACEnv", "BatchedIRSISACMOEnv", "copy_seeds"]


def copy_seeds(seed: int | Sequence[int | None] | None, num_envs: int) -> list[int | None]:
    """One seed per copy: None for all, an int ``seed`` as ``seed + k`` (Gymnasium's convention), or the
    list as given (its length checked)."""
    if seed is None:
        return [None] * num_envs
    if isinstance(seed, (int, np.integer)):
        return [int(seed) + k for k in range(num_envs)]
    seeds = list(seed)
    if len(seeds) != num_envs:
        raise ValueError(f"need {num_envs} seeds, got {len(seeds)}")
    return seeds


class BatchedIRSISACEnv(VectorEnv):
    """K copies of ``moisac/IRSISAC-v0`` (or of the MO variant with ``vector_reward=True``: (K, 4)
    float32 rewards, `moisac.env.mo_reward`).

    ``scenarios`` is one scenario (copied ``num_envs`` times) or a sequence of scenarios of one
    shape. ``infos`` holds arrays of shape (K, ...) with the keys of the single environment's info.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, scenarios: Scenario | Sequence[Scenario] | None = None, num_envs: int | None = None,
                 vector_reward: bool = False, **_: Any):
        if scenarios is None or isinstance(scenarios, Scenario):
            scs = [scenarios or Scenario()] * (1 if num_envs is None else num_envs)
        else:
            scs = list(scenarios)
            if num_envs is not None and num_envs != len(scs):
                raise ValueError(f"num_envs={num_envs} but {len(scs)} scenarios were given")
        self.scenarios = scs
        self._mdp = BatchMDP(scs, draw_ahead=True)
        self.num_envs = len(scs)
        self.vector_reward = vector_reward
        self.single_observation_space = observation_space(scs[0])
        self.single_action_space = action_space(scs[0])
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        if vector_reward:
            self.single_reward_space = reward_space(scs[0])
            self.reward_space = batch_space(self.single_reward_space, self.num_envs)
            self.reward_dim = REWARD_DIM
        self._needs_reset = True
        self._rngs: list[np.random.Generator] | None = None

    @property
    def mdp(self) -> BatchMDP:
        """The batch of MDPs stepped (state, decoding, `BatchMDP.peek_draws`)."""
        return self._mdp

    @property
    def needs_reset(self) -> bool:
        """True before the first reset and once every copy has terminated: the next `step` only resets
        (NEXT_STEP autoreset) and ignores its actions."""
        return self._needs_reset

    def rng_states(self) -> list[dict[str, Any]]:
        """The ``bit_generator.state`` of every copy's generator, copy 0 first (JSON-serialisable dicts):
        the state after exactly the draws made so far. Raises before the first `reset`."""
        if self._rngs is None:
            raise RuntimeError("call reset() before rng_states()")
        return self._mdp.rng_states()

    def set_rng_states(self, states: Sequence[dict[str, Any]]) -> None:
        """Restore states from `rng_states` (copy 0 first), in place. Raises before the first `reset`."""
        if self._rngs is None:
            raise RuntimeError("call reset() before set_rng_states()")
        self._mdp.set_rng_states(states)

    def reset(self, *, seed: int | Sequence[int | None] | None = None, options: dict[str, Any] | None = None):
        """Reset all copies. ``seed`` is an int (copy k gets seed + k, Gymnasium's convention) or one
        seed per copy; copies without a seed keep their generator (or get a fresh random one)."""
        seeds = copy_seeds(seed, self.num_envs)
        if self._rngs is None:
            self._rngs = [seeding.np_random(s)[0] for s in seeds]
        else:
            self._rngs = [seeding.np_random(s)[0] if s is not None else r for s, r in zip(seeds, self._rngs)]
        self._mdp.set_rngs(self._rngs)
        obs = self._mdp.reset()
        self._needs_reset = False
        return obs, {"position": self._mdp.q_r.copy()}

    def step(self, actions):
        if self._rngs is None:
            raise RuntimeError("call reset() before step()")
        K = self.num_envs
        if self._needs_reset:  # NEXT_STEP autoreset: this step only resets, its actions are ignored
            obs, info = self.reset()
            rew = np.zeros((K, REWARD_DIM), np.float32) if self.vector_reward else np.zeros(K)
            return obs, rew, np.zeros(K, bool), np.zeros(K, bool), info
        res = self._mdp.step(np.asarray(actions, dtype=float))
        self._needs_reset = bool(res.terminated.all())
        rew = mo_reward(res) if self.vector_reward else res.reward
        return res.obs, rew, res.terminated.copy(), np.zeros(K, bool), res.info


class BatchedIRSISACMOEnv(BatchedIRSISACEnv):
    """The batched MO variant: rewards are (K, 4) float32 ``[R^U, G', E', -violation]``; row k dotted
    with ``moisac.env.scalar_weights(scenarios[k])`` is copy k's scalar reward."""

    def __init__(self, scenarios: Scenario | Sequence[Scenario] | None = None, num_envs: int | None = None,
                 **kw: Any):
        kw.pop("vector_reward", None)
        super().__init__(scenarios, num_envs, vector_reward=True, **kw)
