"""The on-disk cache of a study: run results keyed by hash, and the batched jobs that made them.

    <root>/runs/<run key>/config.json   the resolved config that was hashed
    <root>/runs/<run key>/result.json   {"key", "method", "point", "seed", "eval", "curve", "eval_curve",
                                         "trajectory", "job", "agent", "front" (reference methods: the
                                         run's front), "job_wall_s", "job_runs" (the job's cost)}
    <root>/runs/<run key>/done          written last: a run is done iff this marker exists
    <root>/jobs/<job key>/              the solver's own output directory (DRL: spec.json, episodes.csv,
                                        eval.csv, checkpoint.pt; a killed job resumes from it)
    <root>/jobs/<job key>/job.json      every row the job returned, written when it finished
    <root>/locks/<job key>.lock         the job's lock (`filelock`, an OS-level flock): a runner holds it
                                        while it executes the job and writes its results, so that two
                                        runners on one cache never execute one job twice; the OS
                                        releases it when its process dies (kill -9 included)

Every file is written to a temporary file in its folder, flushed, fsynced and renamed over its name,
so a kill at any moment leaves either the old state or the new one. A run whose `done` marker is
missing is not done, whatever else its folder holds; a job whose job.json exists has finished, and its
runs are filled in from it without recomputing anything. A run whose marker exists but whose result.json
does not parse (a disk that lost it, a hand edit) is not done either: `broken` records its path, and the
runner reports it and computes it again.

Kill points (`moisac.atomic.fault_point`) of `write_run`: ``runner.before_result`` (config.json written),
``runner.after_result``, ``runner.before_done``, ``runner.after_done`` (tests/test_reliability_runner.py).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Iterable

from ..atomic import atomic_write_text, fault_point

__all__ = ["Cache", "atomic_write_text"]


class Cache:
    def __init__(self, root: str | Path):
        self.root = Path(root)
        self._valid: set[str] = set()  # runs seen done with a readable result.json
        self.broken: dict[str, Path] = {}  # run key -> result.json of a run marked done that does not parse

    # -- runs ------------------------------------------------------------------------------------
    def run_dir(self, key: str) -> Path:
        return self.root / "runs" / key

    def done(self, key: str) -> bool:
        """The run's `done` marker exists and its result.json parses (else: not done; if only the
        result is unreadable, the run is recorded in `broken`)."""
        if key in self._valid:
            return True
        d = self.run_dir(key)
        if not (d / "done").exists():
            return False
        try:
            json.loads((d / "result.json").read_text())
        except (OSError, ValueError):
            self.broken[key] = d / "result.json"
            return False
        self.broken.pop(key, None)
        self._valid.add(key)
        return True

    def read(self, key: str) -> dict[str, Any]:
        return json.loads((self.run_dir(key) / "result.json").read_text())

    def write_run(self, key: str, config_json: str, result: dict[str, Any]) -> None:
        d = self.run_dir(key)
        atomic_write_text(d / "config.json", config_json)
        fault_point("runner.before_result")
        atomic_write_text(d / "result.json", json.dumps(result))
        fault_point("runner.after_result")
        fault_point("runner.before_done")
        atomic_write_text(d / "done", key + "\n")
        fault_point("runner.after_done")
        self.broken.pop(key, None)
        self._valid.add(key)

    # -- locks -----------------------------------------------------------------------------------
    def lock(self, job_key: str):
        """The job's lock: a `filelock.FileLock` (``acquire(timeout=0)`` raises `filelock.Timeout` when
        another runner holds it; ``acquire()`` waits). Not thread-local: one runner, one holder."""
        from filelock import FileLock

        d = self.root / "locks"
        d.mkdir(parents=True, exist_ok=True)
        return FileLock(str(d / f"{job_key}.lock"), thread_local=False)

    # -- jobs ------------------------------------------------------------------------------------
    def job_dir(self, key: str) -> Path:
        return self.root / "jobs" / key

    def write_job(self, key: str, payload: dict[str, Any]) -> None:
        atomic_write_text(self.job_dir(key) / "job.json", json.dumps(payload))

    def finished_jobs(self) -> Iterable[tuple[Path, dict[str, Any]]]:
        """(job dir, payload) of every job that finished."""
        jobs = self.root / "jobs"
        if not jobs.is_dir():
            return
        for d in sorted(jobs.iterdir()):
            f = d / "job.json"
            if f.is_file():
                try:
                    yield d, json.loads(f.read_text())
                except (OSError, ValueError):
                    continue  # cannot happen with atomic writes; treat as unfinished

    def started_jobs(self) -> list[Path]:
        jobs = self.root / "jobs"
        if not jobs.is_dir():
            return []
        return [d for d in sorted(jobs.iterdir()) if d.is_dir() and not (d / "job.json").exists()]
