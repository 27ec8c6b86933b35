"""The per-slot convex baselines: one episode of `solvers.convex.run_episode` with the flight rule
(``Method.extra["flight"]``) and the channel knowledge (`channel_knowledge`) of the method's record."""

from __future__ import annotations

import numpy as np

from moisac.scenario import Scenario
from solvers.registry import Job, channel_knowledge, method

from .episodic import episodic

__all__ = ["episode", "solve"]


def episode(job: Job, sc: Scenario, env_seed: int) -> dict[str, np.ndarray]:
    from solvers.convex import run_episode

    return run_episode(method(job.method).extra["flight"], sc, env_seed,
                       channel_knowledge=channel_knowledge(job.method, job.knowledge))


solve = episodic(episode)
