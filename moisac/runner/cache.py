"""The on-disk cache of a study: run results keyed by hash, and the batched jobs that made them.

    <root>/runs/<run key>/config.json   the resolved config that was hashed
    <root>/runs/<run key>/result.json   {"key", "method", "point", "seed", "eval", "curve", "eval_curve",
                                         "trajectory", "job", "agent", "front" (reference methods: the
                                         run's front), "job_wall_s", "job_runs" (the job's cost)}
    <root>/runs/<run key>/done          written last: a run is done iff this marker exists
    <root>/jobs/<job key>/              the solver's own output directory (DRL: spec.json, episodes.csv,
                                        eval.csv, checkpoint.pt; a killed job resumes from it)
    <root>/jobs/<job key>/job.json      every row the job returned, written when it finished

Every file is written to a temporary file in its folder, flushed, fsynced and renamed over its name,
so a kill at any moment leaves either the old state or the new one. A run whose `done` marker is
missing is not done, whatever else its folder holds; a job whose job.json exists has finished, and its
runs are filled in from it without recomputing anything.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Iterable

from ..atomic import atomic_write_text

__all__ = ["Cache", "atomic_write_text"]


class Cache:
    def __init__(self, root: str | Path):
        self.root = Path(root)

    # -- runs ------------------------------------------------------------------------------------
    def run_dir(self, key: str) -> Path:
        return self.root / "runs" / key

    def done(self, key: str) -> bool:
        return (self.run_dir(key) / "done").exists()

    def read(self, key: str) -> dict[str, Any]:
        return json.loads((self.run_dir(key) / "result.json").read_text())

    def write_run(self, key: str, config_json: str, result: dict[str, Any]) -> None:
        d = self.run_dir(key)
        atomic_write_text(d / "config.json", config_json)
        atomic_write_text(d / "result.json", json.dumps(result))
        atomic_write_text(d / "done", key + "\n")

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
