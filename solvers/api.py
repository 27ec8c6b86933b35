"""The one interface between the study runner (or the CLI) and every solver family.

A `Job` names a method, K scenario/seed pairs and a budget; `run(job, out)` trains (DRL) or simply
evaluates (per-slot convex baselines, closed-form heuristics) and returns rows in one format:

    {"episodes": [training rows, empty for methods that do not learn],
     "eval": [{"episode", "agent", "seed", "return", "rate", "gain_db", "energy", "penalties",
               "rate_bound", "gain_bound_db"}, ...]}

rate_bound and gain_bound_db are the per-slot upper bounds at the positions the method flew
(`solvers.convex.bounds`), so a table can say "method X reaches Y% of the per-slot bound".

Two kinds of method answer for a whole set of weights at once (issue 6):

* the weight-conditioned DRL preset ``gdmddpg-cond``: one agent per distinct (scenario without
  zeta, seed) of the job is trained with a weight drawn per episode, then evaluated at every run's zeta
  (`solvers.drl.train.evaluate_weights`); run k's row is its agent at its weight.
* the reference family (``nsga2``, ``nsga3``): one search per distinct (scenario without zeta, seed)
  (`solvers.pareto.reference.reference_front`); its front, re-evaluated on the shared evaluation
  episodes, is returned as ``"fronts"`` (per run, a list of (rate, gain_db, energy)), and run k's
  row is the front point a decision maker with weights zeta picks (`pareto.best_for_weight`). The
  bounds of these rows are NaN (the front's flights are not kept).

Every method is evaluated on the same fresh episodes: agent k with seed s sees the environment seeds
1_000_003 + 1000 s + e, e = 0..eval_episodes-1. A figure never needs to know the family of a method.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from moisac.scenario import Scenario

__all__ = ["METHODS", "REFERENCE", "family", "conditioned", "units", "Job", "run", "eval_seed"]


def _drl_methods() -> tuple[str, ...]:
    from .drl.presets import PRESETS

    return tuple(PRESETS)


CONVEX = ("ao-hover", "ao-greedy")
HEURISTIC = ("sensing-optimal",)
REFERENCE = ("nsga2", "nsga3")
METHODS: tuple[str, ...] = _drl_methods() + CONVEX + HEURISTIC + REFERENCE


def family(method: str) -> str:
    """"drl", "convex", "heuristic" or "reference"; KeyError for an unknown method."""
    if method in CONVEX:
        return "convex"
    if method in HEURISTIC:
        return "heuristic"
    if method in REFERENCE:
        return "reference"
    if method in _drl_methods():
        return "drl"
    raise KeyError(f"unknown method {method!r}: expected one of {list(METHODS)}")


def eval_seed(seed: int, e: int) -> int:
    """Environment seed of evaluation episode e of the agent with seed `seed` (shared by all methods)."""
    return 1_000_003 + 1000 * int(seed) + int(e)


@dataclass(frozen=True)
class Job:
    """K runs of one method that can go as one batch (same scenario shape)."""

    method: str
    scenarios: tuple[Scenario, ...]
    seeds: tuple[int, ...]
    episodes: int = 0  # training episodes (DRL); ignored by methods that do not learn
    hp: dict[str, Any] = field(default_factory=dict)  # DRL hyperparameter overrides; reference: ReferenceConfig fields
    eval_episodes: int = 3
    eval_every: int = 0
    lrs: tuple[tuple[float, float], ...] | None = None
    schedules: tuple[str, ...] | None = None
    knowledge: str = "full"  # convex baselines: "full" slot channels or "los" (what a position-only agent knows)
    device: str = "cpu"


_KEYS = ("return", "rate", "gain_db", "energy", "penalties", "rate_bound", "gain_bound_db")  # an eval row's metrics


def _mean_eval(method_rows: list[dict], episode: int, k: int, seed: int) -> dict:
    return {"episode": episode, "agent": k, "seed": seed, **{m: float(np.mean([r[m] for r in method_rows])) for m in _KEYS}}


def conditioned(method: str) -> bool:
    """True for a weight-conditioned DRL preset (one training answers for every zeta)."""
    if family(method) != "drl":
        return False
    from .drl.presets import preset

    return preset(method)["spec"].get("conditioning", "none") != "none"


_NEUTRAL_ZETA = (1 / 3, 1 / 3, 1 / 3)  # the zeta of a training unit's scenario (its eval_every curve)


def units(job: Job) -> tuple[list[tuple[Scenario, int]], list[int]]:
    """The training units of a job whose method answers for every weight (`conditioned`, the reference
    family): its distinct (scenario with zeta neutralised, seed), and the unit of each run."""
    found: list[tuple[Scenario, int]] = []
    of: list[int] = []
    for sc, s in zip(job.scenarios, job.seeds):
        u = (sc.with_overrides({"reward.zeta": list(_NEUTRAL_ZETA)}), int(s))
        if u not in found:
            found.append(u)
        of.append(found.index(u))
    return found, of


def run(job: Job, out: str | Path, progress: bool = True) -> dict[str, Any]:
    kind = family(job.method)
    if kind == "drl" and conditioned(job.method):
        return _run_conditioned(job, out, progress)
    if kind == "reference":
        return _run_reference(job, progress)
    if kind == "drl":
        from .drl.train import make_spec, train

        spec = make_spec(job.method, max(job.episodes, 1), list(job.seeds), scenarios=list(job.scenarios),
                         hp_overrides=job.hp, eval_every=job.eval_every, eval_episodes=job.eval_episodes,
                         lrs=job.lrs, schedules=job.schedules, device=job.device)
        res = train(spec, out, progress=progress)
        return {"episodes": res["episodes"], "eval": [r for r in res["eval"] if r["episode"] == spec.episodes]}
    rows = []
    for k, (sc, s) in enumerate(zip(job.scenarios, job.seeds)):
        per = [_episode(job, sc, eval_seed(s, e)) for e in range(job.eval_episodes)]
        rows.append(_mean_eval(per, 0, k, s))
    return {"episodes": [], "eval": rows}


def _run_conditioned(job: Job, out: str | Path, progress: bool) -> dict[str, Any]:
    from .drl.train import evaluate_weights, load_agent, make_spec, train

    us, of = units(job)
    spec = make_spec(job.method, max(job.episodes, 1), [s for _, s in us], scenarios=[u for u, _ in us],
                     hp_overrides=job.hp, eval_every=job.eval_every, eval_episodes=job.eval_episodes,
                     lrs=None, schedules=None, device=job.device)
    res = train(spec, out, progress=progress)
    _, agent = load_agent(out, device=job.device)  # the trained agents, from the run's checkpoint
    zetas = sorted({tuple(float(z) for z in sc.reward.zeta) for sc in job.scenarios})
    rows = evaluate_weights(agent, spec, zetas, job.eval_episodes)
    by = {(r["agent"], tuple(float(z) for z in r["zeta"])): r for r in rows}
    eval_rows, ep_rows, curve = [], [], []
    for k, (sc, s) in enumerate(zip(job.scenarios, job.seeds)):
        r = by[(of[k], tuple(float(z) for z in sc.reward.zeta))]
        eval_rows.append({**{m: r[m] for m in _KEYS}, "episode": spec.episodes, "agent": k, "seed": int(s)})
        ep_rows += [{**e, "agent": k} for e in res["episodes"] if e["agent"] == of[k]]
        curve += [{**e, "agent": k} for e in res["eval"] if e["agent"] == of[k]]
    # eval_curve: the periodic evaluations during training, at the neutral weight of the training scenario
    return {"episodes": ep_rows, "eval": eval_rows, "eval_curve": curve}


def _run_reference(job: Job, progress: bool) -> dict[str, Any]:
    from .pareto.indicators import best_for_weight
    from .pareto.reference import ReferenceConfig, reference_front

    us, of = units(job)
    cfg = ReferenceConfig(**{**job.hp, "algorithm": job.method, "knowledge": job.knowledge})
    fronts = []
    for sc, s in us:
        res = reference_front(sc, s, [eval_seed(s, e) for e in range(job.eval_episodes)], cfg, progress=progress)
        fronts.append(np.asarray(res["F"], float))
    eval_rows, out_fronts = [], []
    for k, (sc, s) in enumerate(zip(job.scenarios, job.seeds)):
        F = fronts[of[k]]
        i = best_for_weight(F, sc.reward.zeta)
        rate, gain_db, energy = (float(v) for v in F[i])
        eval_rows.append({"episode": 0, "agent": k, "seed": int(s), "return": float("nan"), "rate": rate,
                          "gain_db": gain_db, "energy": energy, "penalties": float("nan"),
                          "rate_bound": float("nan"), "gain_bound_db": float("nan")})
        out_fronts.append(F.tolist())
    return {"episodes": [], "eval": eval_rows, "fronts": out_fronts}


def _episode(job: Job, sc: Scenario, env_seed: int) -> dict:
    from .convex.bounds import episode_bounds

    if family(job.method) == "convex":
        from .convex import run_episode

        ep = run_episode(job.method, sc, env_seed, channel_knowledge=job.knowledge)
    else:
        from moisac.env import IRSISACEnv

        from .heuristic import SensingOptimalPolicy

        env, pol = IRSISACEnv(sc), SensingOptimalPolicy(sc)
        obs, _ = env.reset(seed=env_seed)
        acc: dict[str, list] = {k: [] for k in ("rate", "gain_db", "energy", "violation", "reward", "position")}
        for _ in range(sc.horizon.slots):
            obs, r, _, _, info = env.step(pol(obs)[0].astype(np.float32))
            for k in ("rate", "gain_db", "energy", "violation", "position"):
                acc[k].append(info[k])
            acc["reward"].append(r)
        ep = {k: np.array(v) for k, v in acc.items()}
    # The per-slot bounds at the positions flown (the same function for every family).
    b = episode_bounds(sc, env_seed, ep["position"])
    return {"return": float(np.sum(ep["reward"])), "rate": float(np.mean(ep["rate"])),
            "gain_db": float(np.mean(ep["gain_db"])), "energy": float(np.mean(ep["energy"])),
            "penalties": float(np.sum(ep["violation"])), "rate_bound": float(np.mean(b["rate_bound"])),
            "gain_bound_db": float(np.mean(b["gain_bound_db"]))}
