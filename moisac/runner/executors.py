"""Where jobs run: in this process, on a local process pool, or on a Ray cluster.

Every backend runs the same function, `execute_job(payload)`, which calls `solvers.api.run` for one
batched job in its own directory and returns everything the runner stores (the `solvers.api.Result`
as plain data: rows, the evaluation curve, UAV trajectories when the job asks for them, fronts) and
``wall_s``, the job's whole cost in wall-clock seconds: a resumed DRL job's includes the attempts
before the resume (`Result.elapsed_s`, carried by its checkpoint), any other job's is this call's. The
runner, in the main process, writes what comes back; workers write nothing but the solver's own files
(DRL checkpoints, so a killed job resumes).
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any, Iterable, Iterator

from solvers import api

__all__ = ["execute_job", "make_executor", "InlineExecutor", "PoolExecutor", "RayExecutor"]


def _limit_threads(threads: int | None) -> None:
    if threads:
        for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
            os.environ.setdefault(k, str(threads))
        import torch

        torch.set_num_threads(threads)


def execute_job(payload: dict[str, Any]) -> dict[str, Any]:
    """Run one batched job (payload: job, out, runs, threads, progress); return its data."""
    _limit_threads(payload.get("threads"))
    job, out = payload["job"], Path(payload["out"])
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    res = api.run(job, out, progress=payload.get("progress", False))
    wall = time.perf_counter() - t0
    data = res.to_dict()
    elapsed = data.pop("elapsed_s", None)
    # wall_s (a run's job_wall_s) is the job's whole cost: a solver that resumes (DRL) counts its earlier
    # attempts too (`Result.elapsed_s`, from its checkpoint); for any other this call's wall time is all
    return {"runs": list(payload["runs"]), "method": job.method, **data, "wall_s": wall if elapsed is None else elapsed}


# ----------------------------------------------------------------------------------------------
# Backends: map(payloads) yields (index, result or None, error or None) as jobs finish; payloads is an
# iterable (indices count its items in order), asked for lazily by the local backends
# ----------------------------------------------------------------------------------------------


class InlineExecutor:
    """One job after another in this process (--workers 1): no start-up cost, easy to debug."""

    def map(self, payloads: Iterable[dict]) -> Iterator[tuple[int, dict | None, BaseException | None]]:
        for i, p in enumerate(payloads):
            try:
                yield i, execute_job(p), None
            except (KeyboardInterrupt, SystemExit):
                raise
            except Exception as e:  # one failed job must not stop the others
                yield i, None, e

    def close(self) -> None:
        pass


_THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def _init_worker(threads: int, parent: int) -> None:
    _limit_threads(threads)

    def watch() -> None:  # a worker whose runner was killed (kill -9) stops too, not to race its resume
        import time

        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    import threading

    threading.Thread(target=watch, daemon=True).start()


class PoolExecutor:
    """A local pool of `workers` processes (spawned), each with one torch thread so that they do not
    oversubscribe the cores."""

    def __init__(self, workers: int):
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        # one BLAS/OpenMP thread per worker: set before the workers start, restored at close()
        self.workers = workers
        self._env = {k: os.environ.get(k) for k in _THREAD_VARS}
        os.environ.update({k: "1" for k in _THREAD_VARS})
        self.pool = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                                        initializer=_init_worker, initargs=(1, os.getpid()))

    def map(self, payloads: Iterable[dict]) -> Iterator[tuple[int, dict | None, BaseException | None]]:
        """At most `workers` jobs in flight: the next payload is asked for when one finishes (the study
        runner takes a job's lock when its payload is asked for)."""
        from concurrent.futures import FIRST_COMPLETED, wait

        it = enumerate(payloads)
        futs: dict = {}

        def fill() -> None:
            while len(futs) < self.workers:
                nxt = next(it, None)
                if nxt is None:
                    return
                i, p = nxt
                futs[self.pool.submit(execute_job, {**p, "threads": 1, "progress": False})] = i

        fill()
        while futs:
            done, _ = wait(list(futs), return_when=FIRST_COMPLETED)
            for f in done:
                i = futs.pop(f)
                e = f.exception()
                yield i, (None if e else f.result()), e
            fill()

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)
        for k, v in self._env.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class RayExecutor:
    """The same jobs as Ray tasks (one CPU each). ``address=None`` starts a local Ray instance of
    `workers` CPUs; ``"auto"`` or ``"ray://host:10001"`` joins a cluster. On a multi-node cluster put
    the cache on a shared file system so that a killed DRL job can resume from its checkpoint; the
    results themselves come back to this process and are written here."""

    def __init__(self, address: str | None = None, workers: int = 1):
        try:
            import ray
        except ImportError:
            from moisac.scenario import ConfigError

            raise ConfigError("--backend", "ray", "an installed Ray (pip install 'moisac[ray]')") from None
        self.ray = ray
        if not ray.is_initialized():
            kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
            if address is None:
                kw["num_cpus"] = max(1, workers)
            ray.init(address=address, **kw)
        self.remote = ray.remote(num_cpus=1, max_retries=0)(execute_job)

    def map(self, payloads: list[dict]) -> Iterator[tuple[int, dict | None, BaseException | None]]:
        refs = {self.remote.remote({**p, "threads": 1, "progress": False}): i for i, p in enumerate(list(payloads))}
        while refs:
            done, _ = self.ray.wait(list(refs), num_returns=1)
            for r in done:
                i = refs.pop(r)
                try:
                    yield i, self.ray.get(r), None
                except Exception as e:
                    yield i, None, e

    def close(self) -> None:
        pass


def make_executor(backend: str = "local", workers: int = 1, address: str | None = None):
    if backend == "ray":
        return RayExecutor(address, workers)
    if backend != "local":
        from moisac.scenario import ConfigError

        raise ConfigError("--backend", backend, "local or ray")
    return InlineExecutor() if workers <= 1 else PoolExecutor(workers)
