"""Running a study: expand, skip what is done, recover what finished, batch the rest, store results.

`run_study(spec)` is safe to kill at any moment and to run again: a run is done once its `done`
marker exists; a job that finished before the kill fills in its runs from its job.json; a DRL job that
was cut short resumes from its checkpoint in its job directory (the same runs give the same job key,
hence the same directory), so the final numbers equal those of an uninterrupted run. Two runners on
one cache execute every job once (job locks, `run_study`).
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Collection

from .cache import Cache
from .expand import JobPlan, Run, expand, group, unique
from .schema import Spec

__all__ = ["default_cache", "StudyPlan", "plan_study", "run_study", "RunSummary", "stale_index"]


def default_cache(spec: Spec, root: str | Path | None = None) -> Path:
    """results/<study>/ unless a cache root is given (then that folder itself holds runs/ and jobs/)."""
    return Path(root) if root is not None else Path("results") / spec.name


@dataclass
class StudyPlan:
    spec: Spec
    cache: Cache
    runs: list[Run]  # every (method, point, seed), duplicates included
    unique: list[Run]
    done: list[Run]
    pending: list[Run]


def plan_study(spec: Spec, cache_root: str | Path | None = None) -> StudyPlan:
    from .archive import open_cache

    cache = open_cache(default_cache(spec, cache_root))
    runs = expand(spec)
    uniq = unique(runs)
    done = [r for r in uniq if cache.done(r.key)]
    pending = [r for r in uniq if not cache.done(r.key)]
    return StudyPlan(spec, cache, runs, uniq, done, pending)


def stale_index(cache: Cache) -> dict[str, str]:
    """Version-free key -> key of a done run (the newest), for results of an older code version."""
    from .expand import base_key

    if getattr(cache, "read_only", False):  # an archive (moisac.runner.archive)
        return cache.stale_index()
    out: dict[str, tuple[float, str]] = {}
    runs = cache.root / "runs"
    if not runs.is_dir():
        return {}
    for d in runs.iterdir():
        done = d / "done"
        if not done.exists() or cache.fault(d.name) is not None:  # not intact: not a result to use
            continue
        cfg = json.loads((d / "config.json").read_text())
        b, t = base_key(cfg), done.stat().st_mtime
        if b not in out or out[b][0] < t:
            out[b] = (t, d.name)
    return {b: k for b, (_, k) in out.items()}


def _result(run: Run, data: dict[str, Any], k: int, job_key: str) -> dict[str, Any]:
    ev = [r for r in data["eval"] if r["agent"] == k]
    if len(ev) != 1:
        raise RuntimeError(f"job {job_key}: expected one evaluation row of agent {k}, got {len(ev)}")
    strip = ("agent", "seed")
    traj = data.get("trajectories")
    return {"key": run.key, "method": run.method, "family": run.family, "point": [list(p) for p in run.point],
            "seed": run.seed, "eval": {m: v for m, v in ev[0].items() if m not in strip},
            "curve": [{m: v for m, v in r.items() if m not in strip} for r in data["episodes"] if r["agent"] == k],
            "eval_curve": [{m: v for m, v in r.items() if m not in strip} for r in data.get("eval_curve", [])
                           if r["agent"] == k],
            "trajectory": traj[k] if traj else None, "job": job_key, "agent": k,
            "front": data["fronts"][k] if data.get("fronts") else None,
            "job_wall_s": data.get("wall_s"), "job_runs": len(data["runs"])}


def _materialize(cache: Cache, by_key: dict[str, Run], data: dict[str, Any], job_key: str) -> int:
    """Write the results of a finished job's runs that are not done yet; returns how many."""
    n = 0
    for k, key in enumerate(data["runs"]):
        run = by_key.get(key)
        if run is None or cache.done(key):
            continue
        cache.write_run(key, run.config, _result(run, data, k, job_key))
        n += 1
    return n


@dataclass
class RunSummary:
    total: int
    cached: int
    recovered: int = 0
    computed: int = 0
    failed: list[tuple[str, str]] = field(default_factory=list)  # (job key, error)
    jobs: int = 0  # jobs this runner executed
    elsewhere: int = 0  # runs another runner on the same cache computed while this one ran (read, not redone)
    broken: list[str] = field(default_factory=list)  # the files at fault of done runs not intact (`Cache.fault`)


def _recover(cache: Cache, by_key: dict[str, Run], job_key: str) -> int:
    """Fill in the runs of job `job_key` from its job.json if it finished (0 if it did not)."""
    f = cache.job_dir(job_key) / "job.json"
    if not f.is_file():
        return 0
    try:
        data = json.loads(f.read_text())
    except (OSError, ValueError):
        return 0
    return _materialize(cache, by_key, data, job_key)


def run_study(spec: Spec, cache_root: str | Path | None = None, workers: int = 1, backend: str = "local",
              address: str | None = None, device: str = "cpu", progress: bool = True,
              on_job: Callable[[JobPlan], None] | None = None, executor=None,
              jobs: Collection[str] | None = None) -> RunSummary:
    """Compute every run of `spec` that is not done yet (see the module docstring); with `jobs` (job keys,
    `JobPlan.key`), only the runs of those batched jobs (`study run --jobs`).

    Jobs are locked (`Cache.lock`): a job another runner holds is skipped at first, then waited for
    once this runner's other jobs are done; its runs are then read from the cache (``elsewhere``), or
    computed here if that runner died before it finished. A lock left by a killed runner is free (the
    OS releases it). Under its lock a job's folder and its runs' folders are cleared of the temporary
    files that a killed writer left (`moisac.atomic.clean_orphans`)."""
    from filelock import Timeout
    from tqdm.auto import tqdm

    from ..atomic import clean_orphans
    from .executors import make_executor

    p = plan_study(spec, cache_root)
    cache, by_key = p.cache, {r.key: r for r in p.pending}
    if p.pending and getattr(cache, "read_only", False):
        cache.lock("")  # an archive: refused, naming `study unpack` (ArchiveError)
    summary = RunSummary(total=len(p.unique), cached=len(p.done), broken=[str(v) for v in p.cache.broken.values()])
    for b in p.cache.broken.values():
        print(f"moisac: warning: {b.path} {b.why}: a done run that is not intact; computing it again",
              file=sys.stderr)
    # 0. Temporary files a killed writer left in the folders of the runs to write (those of a live
    # writer, another runner on this machine, are kept; the jobs' folders are cleared under their locks).
    for r in p.pending:
        clean_orphans(cache.run_dir(r.key))
    # 1. Jobs that finished before an interruption: their runs are filled in, nothing is recomputed.
    if by_key:
        for d, data in cache.finished_jobs():
            if any(k in by_key for k in data.get("runs", [])):
                clean_orphans(d, recursive=True)
                summary.recovered += _materialize(cache, by_key, data, d.name)
    pending = [r for r in p.pending if not cache.done(r.key)]
    plans = group(pending, spec.run["max_agents"], workers)
    if jobs is not None:
        plans = [jp for jp in plans if jp.key in jobs]
    if not plans:
        return summary
    left = sum(len(jp.runs) for jp in plans)  # of `pending`: fewer when only some jobs are asked for
    bar = tqdm(total=summary.total - len(pending) + left, initial=summary.total - len(pending), unit="run",
               desc=f"{spec.name} [{spec.profile}]", disable=not progress, file=sys.stderr)
    claimed: list[tuple[JobPlan, Any]] = []  # (job, its lock) in the order handed to the executor
    skipped: list[JobPlan] = []

    def claim(jobs: list[JobPlan], wait: bool):
        """The payloads of the jobs this runner gets the lock of (lazily: a lock is taken when the
        executor asks for the next job)."""
        for jp in jobs:
            lock = cache.lock(jp.key)
            try:
                lock.acquire(timeout=-1 if wait else 0)
            except Timeout:
                skipped.append(jp)
                continue
            try:
                summary.recovered += _recover(cache, by_key, jp.key)  # a runner that died after its job.json
                todo = [r for r in jp.runs if not cache.done(r.key)]
                if len(todo) < len(jp.runs):
                    summary.elsewhere += len(jp.runs) - len(todo)
                    bar.update(len(jp.runs) - len(todo))
                if not todo:
                    lock.release()
                    continue
                clean_orphans(cache.job_dir(jp.key), recursive=True)
                for r in jp.runs:
                    clean_orphans(cache.run_dir(r.key))
            except BaseException:
                lock.release()
                raise
            claimed.append((jp, lock))
            yield {"job": jp.job(device), "out": str(cache.job_dir(jp.key)), "runs": [r.key for r in jp.runs],
                   "progress": progress and workers <= 1}

    ex = executor or make_executor(backend, workers, address)
    try:
        for jobs, wait in ((plans, False), (None, True)):
            if jobs is None:  # 2. the jobs other runners held: wait for them, then read or compute them
                jobs, skipped[:], claimed[:] = list(skipped), [], []
                if not jobs:
                    break
            for i, data, err in ex.map(claim(jobs, wait)):
                jp, lock = claimed[i]
                try:
                    summary.jobs += 1
                    if err is not None:
                        summary.failed.append((jp.key, f"{jp.method} x{len(jp.runs)}: {type(err).__name__}: {err}"))
                        continue
                    cache.write_job(jp.key, data)
                    summary.computed += _materialize(cache, by_key, data, jp.key)
                    bar.update(len(jp.runs))
                finally:
                    lock.release()
                if on_job is not None:
                    on_job(jp)
    finally:
        for _, lock in claimed:
            if lock.is_locked:
                lock.release(force=True)
        ex.close()
        bar.close()
    return summary
