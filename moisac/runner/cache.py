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
runs are filled in from it without recomputing anything. A run whose marker exists but that is not intact
(a disk that lost a file, a hand edit) is not done either: `broken` records the file at fault and why, and
the runner reports it and computes it again. Intact (`Cache.fault`): the marker, result.json and
config.json parse; the marker and the result name the run's key, config.json hashes to it (`run_key`);
the job.json of the run's job, if there is one (a committed cache keeps only runs/), parses and lists
the run.

Kill points (`moisac.atomic.fault_point`) of `write_run`: ``runner.before_result`` (config.json written),
``runner.after_result``, ``runner.before_done``, ``runner.after_done`` (tests/test_reliability_runner.py).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

from ..atomic import atomic_write_text, fault_point
from .expand import run_key

__all__ = ["Cache", "Broken", "atomic_write_text"]


@dataclass(frozen=True)
class Broken:
    """A run marked done that is not intact: the file at fault and what is wrong with it ("does not
    parse"; ``str``: the path)."""

    path: Path
    why: str

    def __str__(self) -> str:
        return str(self.path)


def _json(path: Path) -> Any:
    """The parsed file, or a `Broken` saying it is missing or does not parse."""
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        return Broken(path, "is missing")
    except (OSError, ValueError, RecursionError):  # UnicodeDecodeError included
        return Broken(path, "does not parse")


class Cache:
    def __init__(self, root: str | Path):
        self.root = Path(root)
        self._valid: set[str] = set()  # runs seen done and intact
        self.broken: dict[str, Broken] = {}  # run key -> what is wrong with a run marked done (`fault`)
        self._jobs: dict[str, frozenset[str] | Broken] = {}  # job key -> runs its job.json lists, or what is wrong

    # -- runs ------------------------------------------------------------------------------------
    def run_dir(self, key: str) -> Path:
        return self.root / "runs" / key

    def done(self, key: str) -> bool:
        """The run's `done` marker exists and the run is intact (else: not done; a marked run that is not
        intact is recorded in `broken`, and stays not done until `write_run` writes it again: a job.json
        rewritten by its job's new execution does not make the old result.json its result)."""
        if key in self._valid:
            return True
        if key in self.broken or not (self.run_dir(key) / "done").exists():
            return False
        bad = self.fault(key)
        if bad is not None:
            self.broken[key] = bad
            return False
        self.broken.pop(key, None)
        self._valid.add(key)
        return True

    def fault(self, key: str) -> Broken | None:
        """What is wrong with the files of marked run `key` (the module docstring), or None if intact."""
        d = self.run_dir(key)
        try:
            marker = (d / "done").read_text().strip()
        except (OSError, ValueError):
            return Broken(d / "done", "does not parse")
        if marker != key:
            return Broken(d / "done", "names another run")
        res = _json(d / "result.json")
        if isinstance(res, Broken):
            return res
        if not isinstance(res, dict) or res.get("key") != key:
            return Broken(d / "result.json", "is not the result of this run")
        cfg = _json(d / "config.json")
        if isinstance(cfg, Broken):
            return cfg
        try:
            got = run_key(cfg)
        except (TypeError, ValueError):  # NaN
            got = "nothing"
        if got != key:
            return Broken(d / "config.json", f"does not match the run's key (it hashes to {got})")
        job = res.get("job")
        if isinstance(job, str) and job:
            runs = self._job_runs(job)
            if isinstance(runs, Broken):
                return runs
            if runs is not None and key not in runs:
                return Broken(self.job_dir(job) / "job.json", f"(its job's record) does not list run {key}")
        return None

    def _job_runs(self, job: str) -> frozenset[str] | Broken | None:
        """The run keys that job `job`'s job.json lists, what is wrong with it, or None if it has none."""
        if job not in self._jobs:
            f = self.job_dir(job) / "job.json"
            if not f.exists():
                return None
            data = _json(f)
            runs = data.get("runs") if isinstance(data, dict) else None
            self._jobs[job] = (data if isinstance(data, Broken) else
                               frozenset(runs) if isinstance(runs, list) and all(isinstance(k, str) for k in runs)
                               else Broken(f, "is not the record of a job"))
        return self._jobs[job]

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
        self._jobs.pop(key, None)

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
