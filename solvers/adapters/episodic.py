"""`episodic`: a `Method.solve` for methods that do not learn, from a function that plays one episode.

Run k's row is the mean over its evaluation episodes (`eval_seed`), with the per-slot bounds at the
positions it flew (`solvers.convex.bounds.episode_bounds`, the same function for every method); its
trajectory is the path of evaluation episode 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping

import numpy as np

from moisac.scenario import Scenario
from solvers.registry import METRICS, Job, Result, eval_seed, load_ref

__all__ = ["episodic", "Episode"]

Episode = Callable[[Job, Scenario, int], Mapping[str, np.ndarray]]


@dataclass(frozen=True)
class episodic:
    """A `Method.solve` from a function ``episode(job, scenario, env_seed)`` (or its "module:function"
    name) that plays one episode and returns per-slot arrays: reward, rate, gain_db, energy, violation
    (T,), position (T, 3) (after each slot) and start (3,)."""

    episode: Episode | str

    def __call__(self, job: Job, out: Path, progress: bool) -> Result:
        play = load_ref(self.episode)
        rows, paths = [], []
        for k, (sc, s) in enumerate(zip(job.scenarios, job.seeds)):
            per = []
            for e in range(job.eval_episodes):
                ep = play(job, sc, eval_seed(s, e))
                per.append(_episode_row(sc, eval_seed(s, e), ep))
                if e == 0:
                    paths.append(np.vstack([np.asarray(ep["start"], float)[None],
                                            np.asarray(ep["position"], float)]).tolist())
            rows.append({"episode": 0, "agent": k, "seed": int(s),
                         **{m: float(np.mean([r[m] for r in per])) for m in METRICS}})
        return Result(eval=rows, trajectories=paths if job.trajectory else None)


def _episode_row(sc: Scenario, env_seed: int, ep: Mapping[str, np.ndarray]) -> dict[str, float]:
    from solvers.convex.bounds import episode_bounds

    b = episode_bounds(sc, env_seed, np.asarray(ep["position"]))
    return {"return": float(np.sum(ep["reward"])), "rate": float(np.mean(ep["rate"])),
            "gain_db": float(np.mean(ep["gain_db"])), "energy": float(np.mean(ep["energy"])),
            "penalties": float(np.sum(ep["violation"])), "rate_bound": float(np.mean(b["rate_bound"])),
            "gain_bound_db": float(np.mean(b["gain_bound_db"]))}


