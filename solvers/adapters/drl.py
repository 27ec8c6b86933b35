"""The DRL family: K agents trained as one batched job (`solvers.drl.train`), the record's settings
(`Method.preset`: HParams switches, scenario overrides, TrainSpec fields) passed to `make_spec`.

A weight-conditioned preset (`Method.answers_all_weights`, beyond the paper) trains one agent per
distinct (scenario without zeta, seed) of the job with a weight drawn per episode, then evaluates it
at every run's zeta (`solvers.drl.train.evaluate_weights`); run k's row is its agent at its weight.

`Result.elapsed_s` is the job's whole cost: the wall-clock time of this call (training, then the
evaluation after it) plus the training time of the earlier attempts that the checkpoint it resumed from
carried (`train`'s ``elapsed_before_s``).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from solvers.registry import METRICS, Job, Result, eval_seed, method, units

__all__ = ["solve"]

Path3 = list[list[float]]


def _spec(job: Job, seeds, scenarios, per_agent: bool):
    from solvers.drl.train import make_spec

    return make_spec(job.method, job.episodes, list(seeds), scenarios=list(scenarios), hp_overrides=job.hp,
                     eval_every=job.eval_every, eval_episodes=job.eval_episodes,
                     lrs=job.lrs if per_agent else None, schedules=job.schedules if per_agent else None,
                     device=job.device, checkpoint_every=job.checkpoint_every, dtype=job.dtype,
                     preset=method(job.method).preset())


def _paths(r: dict[str, np.ndarray], K: int) -> list[Path3]:
    """(T + 1, 3) paths (start, then after each slot) of a batched rollout's K agents."""
    return [np.vstack([r["start"][k][None], r["position"][:, k]]).tolist() for k in range(K)]


def solve(job: Job, out: Path, progress: bool) -> Result:
    """`Method.solve` of the DRL family (module docstring)."""
    started = time.perf_counter()
    if method(job.method).answers_all_weights:
        return _solve_conditioned(job, out, progress, started)
    from solvers.drl.train import load_agent, rollout, train

    spec = _spec(job, job.seeds, job.scenarios, per_agent=True)
    res = train(spec, out, progress=progress, resume=job.resume)
    paths = None
    if job.trajectory:  # the trained agents from their checkpoint, on evaluation episode 0
        spec2, agent = load_agent(out, device=job.device)
        paths = _paths(rollout(agent, spec2, seeds=[eval_seed(s, 0) for s in job.seeds]), job.K)
    return Result(eval=[r for r in res["eval"] if r["episode"] == spec.episodes], episodes=res["episodes"],
                  eval_curve=res["eval"], trajectories=paths, elapsed_s=_elapsed(res, started))


def _elapsed(res: dict, started: float) -> float:
    """The job's whole cost (module docstring): since `started`, plus the attempts before the resume."""
    return res["elapsed_before_s"] + time.perf_counter() - started


def _solve_conditioned(job: Job, out: Path, progress: bool, started: float) -> Result:
    from solvers.drl.train import evaluate_weights, load_agent, train

    us, of = units(job)
    spec = _spec(job, [s for _, s in us], [u for u, _ in us], per_agent=False)
    res = train(spec, out, progress=progress, resume=job.resume)
    _, agent = load_agent(out, device=job.device)  # the trained agents, from the run's checkpoint
    zetas = sorted({tuple(float(z) for z in sc.reward.zeta) for sc in job.scenarios})
    rows = evaluate_weights(agent, spec, zetas, job.eval_episodes)
    by = {(r["agent"], tuple(float(z) for z in r["zeta"])): r for r in rows}
    eval_rows, ep_rows, curve = [], [], []
    for k, (sc, s) in enumerate(zip(job.scenarios, job.seeds)):
        r = by[(of[k], tuple(float(z) for z in sc.reward.zeta))]
        eval_rows.append({**{m: r[m] for m in METRICS}, "episode": spec.episodes, "agent": k, "seed": int(s)})
        ep_rows += [{**e, "agent": k} for e in res["episodes"] if e["agent"] == of[k]]
        curve += [{**e, "agent": k} for e in res["eval"] if e["agent"] == of[k]]
    # eval_curve: the periodic evaluations during training, at the neutral weight of the training scenario
    return Result(eval=eval_rows, episodes=ep_rows, eval_curve=curve,
                  trajectories=[None] * job.K if job.trajectory else None, elapsed_s=_elapsed(res, started))
