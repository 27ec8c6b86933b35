"""Closed-form policies (`solvers.heuristic`): the policies the records name (`Method.policy`) and
`policy_episode`, one episode of a method's policy on ``IRSISACEnv(sc)``."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from moisac.scenario import Scenario
from solvers.registry import Job, policy

from .episodic import episodic

__all__ = ["policy_episode", "sensing_policy", "random_policy", "solve"]


def policy_episode(job: Job, sc: Scenario, env_seed: int) -> dict[str, np.ndarray]:
    """One episode of a method's closed-form policy (`Method.policy`) on ``IRSISACEnv(sc)``."""
    from moisac.env import IRSISACEnv

    env, pol = IRSISACEnv(sc), policy(job.method, [sc])
    obs, info = env.reset(seed=env_seed)
    start = np.asarray(info["position"], float)
    acc: dict[str, list] = {k: [] for k in ("rate", "gain_db", "energy", "violation", "reward", "position")}
    for _ in range(sc.horizon.slots):
        obs, r, _, _, info = env.step(pol(obs)[0].astype(np.float32))
        for k in ("rate", "gain_db", "energy", "violation", "position"):
            acc[k].append(info[k])
        acc["reward"].append(r)
    return {**{k: np.array(v) for k, v in acc.items()}, "start": start}


def sensing_policy(scenarios: Sequence[Scenario], seed: int | None = None):
    from solvers.heuristic import SensingOptimalPolicy

    return SensingOptimalPolicy(list(scenarios))


def random_policy(scenarios: Sequence[Scenario], seed: int | None = None):
    from solvers.heuristic import RandomPolicy

    return RandomPolicy(scenarios[0], seed=seed)


solve = episodic(policy_episode)
