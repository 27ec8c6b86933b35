"""Evaluation of K agents without exploration noise on fresh episodes with fixed seeds.

Evaluation episode e of the agent with seed s runs in the environment seeded
`solvers.conventions.eval_seed(s, e)`, the episodes every method is evaluated on. The actors' noise
comes from streams of the evaluation's own (`eval_gens`), so evaluating never shifts training.

    evaluate          per-episode rows of K agents, with the per-slot bounds at the positions flown
    evaluate_weights  every agent at every weight zeta (the rows averaged over the episodes)
    rollout           one episode per agent, per-slot arrays (trajectories)
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np
import torch

from moisac.scenario import Scenario
from solvers.conventions import EVAL_FIELDS, eval_seed

from .agent import Agent
from .common import make_generators, resolve_dtype
from .spec import TrainSpec, make_env

__all__ = ["evaluate", "evaluate_weights", "rollout", "eval_gens", "mean_rows", "EpisodeStats", "EpisodeLosses", "to_torch"]

EVAL_NOISE = 49979687  # the actors' noise in the evaluation after `done` episodes: seed_k + EVAL_NOISE + done
ROLLOUT_NOISE = 7  # the actors' noise in a rollout: seed_k + ROLLOUT_NOISE


class EpisodeStats:
    """Accumulates one episode's per-slot metrics for K agents."""

    def __init__(self, K: int):
        self.ret = np.zeros(K)
        self.sums = {k: np.zeros(K) for k in ("rate", "gain_db", "energy")}
        self.pen = np.zeros(K)
        self.n = 0

    def add(self, r: np.ndarray, info: dict) -> None:
        self.ret += r
        for k in self.sums:
            self.sums[k] += info[k]
        self.pen += info["violation"]
        self.n += 1

    def rows(self, episode: int, seeds: Sequence[int]) -> list[dict]:
        """One row per agent: the return, the slot means of rate, gain_db and energy, the penalties."""
        return [{"episode": int(episode), "agent": k, "seed": int(s), "return": float(self.ret[k]),
                 **{m: float(v[k] / self.n) for m, v in self.sums.items()}, "penalties": float(self.pen[k])}
                for k, s in enumerate(seeds)]


def to_torch(x: np.ndarray, spec: TrainSpec) -> torch.Tensor:
    return torch.as_tensor(x, dtype=resolve_dtype(spec.dtype), device=spec.device)


def eval_gens(spec: TrainSpec, done: int) -> list[torch.Generator]:
    """The actors' noise streams of the evaluation after `done` training episodes."""
    return make_generators([s + EVAL_NOISE + done for s in spec.seeds], spec.device)


def evaluate(agent: Agent, spec: TrainSpec, episodes: int, gens=None) -> list[dict]:
    """Metrics of `episodes` fresh episodes per agent without exploration noise (environment seeds
    `eval_seed(seed_k, e)`), one row per (episode, agent), with the per-slot bounds at the positions the
    agent flew (`solvers.convex.bounds.episode_bounds`): rate_bound (interference-free, best-phase,
    water-filled sum rate on the realised channel) and gain_bound_db (the sensing optimum
    beta_br L^2 M P_max), each averaged over the slots. ``gens``: the actors' noise streams (default:
    the agents' own)."""
    from solvers.convex.bounds import episode_bounds

    env = make_env(spec, mode="fixed")
    T = spec.scenarios[0].horizon.slots
    agent.begin_evaluation()
    rows = []
    for e in range(episodes):
        seeds = [eval_seed(s, e) for s in spec.seeds]
        obs, _ = env.reset(seed=seeds)
        stats, pos = EpisodeStats(spec.K), []
        for _ in range(T):
            a = agent.act(to_torch(obs, spec), explore=False, gens=gens).cpu().numpy()
            obs, r, _, _, info = env.step(a)
            stats.add(r, info)
            pos.append(info["position"])
        ep_rows = stats.rows(e, spec.seeds)
        for k, row in enumerate(ep_rows):
            b = episode_bounds(spec.scenarios[k], seeds[k], np.array(pos)[:, k])
            row["rate_bound"], row["gain_bound_db"] = float(b["rate_bound"].mean()), float(b["gain_bound_db"].mean())
        rows += ep_rows
    return rows


def mean_rows(rows: list[dict], episode: int, K: int, seeds) -> list[dict]:
    """One row per agent: the mean of its `evaluate` rows, labelled with training episode `episode`."""
    out = []
    for k in range(K):
        mine = [r for r in rows if r["agent"] == k]
        out.append({"episode": episode, "agent": k, "seed": seeds[k],
                    **{f: float(np.mean([r[f] for r in mine])) for f in EVAL_FIELDS[3:]}})
    return out


def evaluate_weights(agent: Agent, spec: TrainSpec, zetas: Sequence[Sequence[float]], episodes: int,
                     gens=None) -> list[dict]:
    """Every agent of `spec` at every weight in `zetas`: one row per (weight, agent), weights in the
    order given, with the mean over `episodes` evaluation episodes (environment seeds
    `eval_seed(seed_k, e)`, as `evaluate`) of return (under that zeta), rate, gain_db, energy,
    penalties, rate_bound and gain_bound_db, plus "zeta" (a tuple), "agent" and "seed".

    Weight j is one batched evaluation of the K agents on their scenarios with reward.zeta = zetas[j]
    (for a conditioned agent, the weight it is shown). Every weight starts from the same actor noise:
    the states of `gens`, by default the streams of the final evaluation of `train` (so a weight equal
    to the training scenarios' zeta reproduces the last eval.csv rows)."""
    if gens is None:
        gens = eval_gens(spec, spec.episodes)
    start = [g.get_state() for g in gens]
    out = []
    for z in zetas:
        z = tuple(float(v) for v in z)
        if len(z) != 3:
            raise ValueError(f"a weight has three entries (zeta1, zeta2, zeta3), got {z}")
        for g, st in zip(gens, start):
            g.set_state(st)
        scs = tuple(s.with_overrides({"reward.zeta": list(z)}) for s in spec.scenarios)
        rows = evaluate(agent, dataclasses.replace(spec, scenarios=scs), episodes, gens)
        out += [{**r, "zeta": z} for r in mean_rows(rows, spec.episodes, spec.K, spec.seeds)]
    return [{k: v for k, v in r.items() if k != "episode"} for r in out]


def rollout(agent: Agent, spec: TrainSpec, seeds: Sequence[int] | None = None,
            scenarios: Sequence[Scenario] | None = None, explore: bool = False) -> dict[str, np.ndarray]:
    """One episode per agent (default environment seeds `eval_seed(seed_k, 0)`): per-slot arrays
    (T, K, ...) of position, rate, gain, gain_db, energy, violation and reward, and "start" (K, 3)."""
    scs = list(scenarios or spec.scenarios)
    env = make_env(spec, scs, mode="fixed")
    obs, info0 = env.reset(seed=list(seeds or [eval_seed(s, 0) for s in spec.seeds]))
    keys = ("position", "rate", "gain", "gain_db", "energy", "violation")
    out = {k: [] for k in keys}
    out["reward"] = []
    gens = make_generators([s + ROLLOUT_NOISE for s in spec.seeds], spec.device)
    agent.begin_evaluation()
    for _ in range(scs[0].horizon.slots):
        a = agent.act(to_torch(obs, spec), explore=explore, gens=gens).cpu().numpy()
        obs, r, _, _, info = env.step(a)
        for k in keys:
            out[k].append(info[k])
        out["reward"].append(r)
    res = {k: np.array(v) for k, v in out.items()}
    res["start"] = info0["position"]
    return res


class EpisodeLosses:
    """The per-agent losses (K,) of an episode's gradient steps, summed on the device."""

    def __init__(self, spec: TrainSpec):
        dt = resolve_dtype(spec.dtype)
        self.sums = {k: torch.zeros(spec.K, dtype=dt, device=spec.device) for k in ("critic_loss", "actor_loss")}
        self.n = 0

    def add(self, res: dict[str, torch.Tensor]) -> None:
        for k, v in self.sums.items():
            v += res[k]
        self.n += 1

    def means(self) -> dict[str, np.ndarray]:
        """Per agent, the mean over the episode's gradient steps (0 without any)."""
        return {k: (v / max(self.n, 1)).cpu().numpy() for k, v in self.sums.items()}
