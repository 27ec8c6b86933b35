"""The reference family (``nsga2``, ``nsga3``): one search per distinct (scenario without zeta, seed)
of the job (`solvers.pareto.reference.reference_front`); its front, re-evaluated on the shared
evaluation episodes, is returned in ``fronts``, and run k's row is the front point a decision maker
with weights zeta picks (`solvers.pareto.indicators.best_for_weight`). The bounds of these rows are NaN.
The algorithm comes from the method's settings (``Method.settings["algorithm"]``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from solvers.registry import Job, Result, eval_seed, method, units

__all__ = ["solve"]


def solve(job: Job, out: Path, progress: bool) -> Result:
    """One NSGA search per training unit, its front, the pick per weight."""
    from solvers.pareto.indicators import best_for_weight
    from solvers.pareto.reference import ReferenceConfig, reference_front

    us, of = units(job)
    cfg = ReferenceConfig(**{**job.hp, **method(job.method).settings, "knowledge": job.knowledge})
    fronts = []
    for sc, s in us:
        res = reference_front(sc, s, [eval_seed(s, e) for e in range(job.eval_episodes)], cfg, progress=progress)
        fronts.append(np.asarray(res["F"], float))
    eval_rows, out_fronts = [], []
    nan = float("nan")
    for k, (sc, s) in enumerate(zip(job.scenarios, job.seeds)):
        F = fronts[of[k]]
        i = best_for_weight(F, sc.reward.zeta)
        rate, gain_db, energy = (float(v) for v in F[i])
        eval_rows.append({"episode": 0, "agent": k, "seed": int(s), "return": nan, "rate": rate, "gain_db": gain_db,
                          "energy": energy, "penalties": nan, "rate_bound": nan, "gain_bound_db": nan})
        out_fronts.append(F.tolist())
    return Result(eval=eval_rows, fronts=out_fronts, trajectories=[None] * job.K if job.trajectory else None)
