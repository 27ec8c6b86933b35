"""``python -m moisac.bench learn``: do the DRL agents learn the task? Measured side by side in one run.

For each method it trains ``seeds`` agents (one batched job) for ``slots`` training slots of the
default scenario (T = ``horizon`` slots per episode), evaluates them on the runner's evaluation
episodes (`solvers.api.eval_seed`: the same episodes for every method), and prints one line

    METHOD rate=R gain_db=G energy=E penalties=P saturated=S return=X

with the mean over seeds (penalties: boundary penalties per evaluation episode; saturated: the
fraction of the greedy policy's action entries at +-1, `solvers.drl.diagnose.action_stats`). The
random policy and the per-slot convex baseline with LoS knowledge (``ao-hover``, what the DRL state
implies about the channel) are measured in the same run, on the same episodes.

The defaults are the converge profile's (``studies/profiles.toml [converge]``): `CONVERGE_SLOTS`
training slots of T = 100 per agent and its hyperparameters `CONVERGE_HP` (networks 64 wide, batch 64;
``hp`` is merged over them). A preset that sets those sizes itself keeps its own (``ddpg-paper`` and
``gdmddpg-paper``: the paper's 256 wide, batch 128). On a 2-core CPU that is hours per method, so ``--slots`` sets a smaller
budget and ``workers`` trains the methods in that many processes at once (the lines are printed in the
same order either way; each job is the same, so the numbers do not depend on ``workers``). With ``out``
kept, a killed run resumes from its checkpoints. Nothing here asserts anything: it prints what it measures.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Sequence

import numpy as np

__all__ = ["run", "CONVERGE_SLOTS", "CONVERGE_HP"]

CONVERGE_SLOTS = 200_000  # the converge profile: training slots per agent (docs/drl.md)
CONVERGE_HP = {"hidden": 64, "batch_size": 64}  # the converge profile's hp (a test checks profiles.toml agrees)


def _line(name: str, rows: list[dict], saturated: float | None) -> str:
    m = {k: float(np.mean([r[k] for r in rows])) for k in ("rate", "gain_db", "energy", "penalties", "return")}
    sat = "n/a" if saturated is None else f"{saturated:.3f}"
    return (f"{name} rate={m['rate']:.3f} gain_db={m['gain_db']:.2f} energy={m['energy']:.2f} "
            f"penalties={m['penalties']:.2f} saturated={sat} return={m['return']:.1f}")


def _measure(name: str, knowledge: str, sc, seed_list: tuple[int, ...], episodes: int, hp: dict,
             eval_episodes: int, eval_every: int, out: Path, device: str, progress: bool) -> tuple[list[dict], float | None, float]:
    """Train (or evaluate) one method's job into `out`: its evaluation rows, saturation and wall-clock."""
    from solvers import api

    from .diagnose import action_stats
    from .train import load_agent

    t0 = time.perf_counter()
    learns = api.method(name).learns  # random runs one episode of the loop; the baselines do not train
    job = api.Job(method=name, scenarios=(sc,) * len(seed_list), seeds=seed_list,
                  episodes=episodes if learns else 1, hp=dict(hp), eval_episodes=eval_episodes,
                  eval_every=eval_every if learns else 0, knowledge=knowledge, device=device)
    res = api.run(job, out, progress=progress)
    sat = None
    if learns:
        spec, agent = load_agent(out, device=device)
        sat = action_stats(spec, agent, episodes=1)["saturated"]
    return res.eval, sat, time.perf_counter() - t0


def _method_hp(name: str, given: dict) -> dict:
    """A method's hp: `CONVERGE_HP` under what its preset sets itself (the paper presets fix their own
    network sizes, `solvers.drl.presets.PAPER_SIZES`), then the caller's ``hp`` over both."""
    from solvers import api

    own = api.method(name).settings or {}
    return {**{k: v for k, v in CONVERGE_HP.items() if k not in own}, **given}


def run(methods: Sequence[str], seeds: int, slots: int = CONVERGE_SLOTS, horizon: int = 100,
        eval_episodes: int = 5, hp: dict | None = None, out: str | None = None, device: str = "cpu",
        workers: int = 1, eval_every: int = 0, first_seed: int = 0) -> list[str]:
    """Train and evaluate each method; print and return the lines (see the module docstring).
    Seeds ``first_seed .. first_seed + seeds - 1`` (each seed has its own evaluation episodes).

    hp: overrides merged over `CONVERGE_HP`; workers: methods trained at once, in separate processes;
    eval_every: also evaluate every that many episodes (the run's eval.csv curve; 0: only at the end)."""
    from moisac.scenario import Scenario

    sc = Scenario().with_overrides({"horizon.slots": int(horizon)})
    episodes = max(1, int(slots) // int(horizon))
    seed_list = tuple(range(int(first_seed), int(first_seed) + int(seeds)))
    hp_given = dict(hp or {})
    hp = {**CONVERGE_HP, **hp_given}
    root = Path(out) if out else Path(tempfile.mkdtemp(prefix="moisac-learn-"))
    print(f"bench learn: default scenario, T = {horizon}, {episodes} episodes ({episodes * horizon} training slots) "
          f"per agent, {len(seed_list)} seeds, {eval_episodes} evaluation episodes per seed, hp {hp}, "
          f"{workers} worker(s); runs in {root}{'' if out else ' (temporary: removed at the end; --out keeps them)'}",
          flush=True)
    try:
        return _run(methods, root, sc, seed_list, episodes, hp, hp_given, eval_episodes, eval_every, device, workers)
    finally:
        if not out:  # a temporary folder cannot be resumed from: nothing to keep (checkpoints are 10s of MB)
            import shutil

            shutil.rmtree(root, ignore_errors=True)


def _run(methods, root: Path, sc, seed_list, episodes: int, hp: dict, hp_given: dict, eval_episodes: int,
         eval_every: int, device: str, workers: int) -> list[str]:
    todo = [("random", "full"), ("ao-hover", "los"), *[(m, "full") for m in methods]]
    from solvers import api

    for m in methods:
        own = {k: v for k, v in (api.method(m).settings or {}).items() if k in CONVERGE_HP and k not in hp_given}
        if own:
            print(f"  {m}: its preset's own {', '.join(f'{k}={v}' for k, v in own.items())}, not the bench's default",
                  flush=True)
    args = [(name, knowledge, sc, seed_list, episodes, _method_hp(name, hp_given), eval_episodes, eval_every,
             root / name, device) for name, knowledge in todo]
    if workers > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=int(workers), mp_context=mp.get_context("spawn")) as pool:
            futures = [pool.submit(_measure, *a, False) for a in args]
            results = [f.result() for f in futures]
    else:
        results = None
    lines = []
    for k, (name, _) in enumerate(todo):
        rows, sat, wall = results[k] if results is not None else _measure(*args[k], True)
        label = "ao-hover(los)" if name == "ao-hover" else name
        line = _line(label, rows, sat)
        print(line, flush=True)
        print(f"  ({label}: {wall:.0f} s wall-clock)", flush=True)
        lines.append(line)
    return lines
