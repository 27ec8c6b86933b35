"""The one interface between the study runner (or the CLI) and every solver family.

A `Job` names a method, K scenario/seed pairs and a budget; `run(job, out)` trains (DRL) or simply
evaluates (per-slot convex baselines, closed-form heuristics) and returns rows in one format:

    {"episodes": [training rows, empty for methods that do not learn],
     "eval": [{"episode", "agent", "seed", "return", "rate", "gain_db", "energy", "penalties",
               "rate_bound", "gain_bound_db"}, ...]}

rate_bound and gain_bound_db are the per-slot upper bounds at the positions the method flew
(`solvers.convex.bounds`), so a table can say "method X reaches Y% of the per-slot bound".

Every method is evaluated on the same fresh episodes: agent k with seed s sees the environment seeds
1_000_003 + 1000 s + e, e = 0..eval_episodes-1. A figure never needs to know the family of a method.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from moisac.scenario import Scenario

__all__ = ["METHODS", "family", "Job", "run", "eval_seed"]


def _drl_methods() -> tuple[str, ...]:
    from .drl.presets import PRESETS

    return tuple(PRESETS)


CONVEX = ("ao-hover", "ao-greedy")
HEURISTIC = ("sensing-optimal",)
METHODS: tuple[str, ...] = _drl_methods() + CONVEX + HEURISTIC


def family(method: str) -> str:
    """"drl", "convex" or "heuristic"; KeyError for an unknown method."""
    if method in CONVEX:
        return "convex"
    if method in HEURISTIC:
        return "heuristic"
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
    hp: dict[str, Any] = field(default_factory=dict)  # DRL hyperparameter overrides
    eval_episodes: int = 3
    eval_every: int = 0
    lrs: tuple[tuple[float, float], ...] | None = None
    schedules: tuple[str, ...] | None = None
    knowledge: str = "full"  # convex baselines: "full" slot channels or "los" (what a position-only agent knows)
    device: str = "cpu"


def _mean_eval(method_rows: list[dict], episode: int, k: int, seed: int) -> dict:
    keys = ("return", "rate", "gain_db", "energy", "penalties", "rate_bound", "gain_bound_db")
    return {"episode": episode, "agent": k, "seed": seed, **{m: float(np.mean([r[m] for r in method_rows])) for m in keys}}


def run(job: Job, out: str | Path, progress: bool = True) -> dict[str, list[dict]]:
    kind = family(job.method)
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
