"""``python -m moisac.bench learn``: do the DRL agents learn the task? Measured side by side in one run.

For each method it trains ``seeds`` agents (one batched job) for ``slots`` training slots of the
default scenario (T = ``horizon`` slots per episode), evaluates them on the runner's evaluation
episodes (`solvers.api.eval_seed`: the same episodes for every method), and prints one line

    METHOD rate=R gain_db=G energy=E penalties=P saturated=S return=X

with the mean over seeds (penalties: boundary penalties per evaluation episode; saturated: the
fraction of the greedy policy's action entries at +-1, `solvers.drl.diagnose.action_stats`). The
random policy and the per-slot convex baseline with LoS knowledge (``ao-hover``, what the DRL state
implies about the channel) are measured in the same run, on the same episodes.

The default budget is the converge profile's (`CONVERGE_SLOTS` training slots of T = 100 per agent,
as ``studies/*.toml [profiles.converge]``); on a 2-core CPU that is hours per method, so ``--slots``
sets a smaller one. Nothing here asserts anything: it prints what it measures.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Sequence

import numpy as np

__all__ = ["run", "CONVERGE_SLOTS"]

CONVERGE_SLOTS = 200_000  # the converge profile: training slots per agent (issue 10)


def _line(name: str, rows: list[dict], saturated: float | None) -> str:
    m = {k: float(np.mean([r[k] for r in rows])) for k in ("rate", "gain_db", "energy", "penalties", "return")}
    sat = "n/a" if saturated is None else f"{saturated:.3f}"
    return (f"{name} rate={m['rate']:.3f} gain_db={m['gain_db']:.2f} energy={m['energy']:.2f} "
            f"penalties={m['penalties']:.2f} saturated={sat} return={m['return']:.1f}")


def run(methods: Sequence[str], seeds: int, slots: int = CONVERGE_SLOTS, horizon: int = 100,
        eval_episodes: int = 5, hp: dict | None = None, out: str | None = None, device: str = "cpu") -> list[str]:
    """Train and evaluate each method; print and return the lines (see the module docstring)."""
    from moisac.scenario import Scenario

    from solvers import api

    from .diagnose import action_stats
    from .train import load_agent

    sc = Scenario().with_overrides({"horizon.slots": int(horizon)})
    episodes = max(1, int(slots) // int(horizon))
    seed_list = tuple(range(int(seeds)))
    root = Path(out) if out else Path(tempfile.mkdtemp(prefix="moisac-learn-"))
    print(f"bench learn: default scenario, T = {horizon}, {episodes} episodes ({episodes * horizon} training slots) "
          f"per agent, {len(seed_list)} seeds, {eval_episodes} evaluation episodes per seed; runs in {root}")
    lines = []
    for name, knowledge in [("random", "full"), ("ao-hover", "los"), *[(m, "full") for m in methods]]:
        t0 = time.perf_counter()
        learns = api.method(name).learns  # random runs one episode of the loop; the baselines do not train
        job = api.Job(method=name, scenarios=(sc,) * len(seed_list), seeds=seed_list,
                      episodes=episodes if learns else 1, hp=dict(hp or {}),
                      eval_episodes=eval_episodes, knowledge=knowledge, device=device)
        res = api.run(job, root / name, progress=True)
        sat = None
        if learns:
            spec, agent = load_agent(root / name, device=device)
            sat = action_stats(spec, agent, episodes=1)["saturated"]
        label = "ao-hover(los)" if name == "ao-hover" else name
        line = _line(label, res.eval, sat)
        print(line, flush=True)
        print(f"  ({label}: {time.perf_counter() - t0:.0f} s wall-clock)", flush=True)
        lines.append(line)
    return lines
