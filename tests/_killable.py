"""Shared by the reliability tests: `moisac.cli.main` in a child forked from a forkserver that imported
the toolkit once, optionally killed at a named fault point (`moisac.atomic.fault_point`)."""

from __future__ import annotations

import multiprocessing as mp
import os
import sys
from pathlib import Path

import pytest

from moisac.atomic import KILL_ENV

# Everything a run imports, so that a child only forks (evaluation's bounds import cvxpy and scipy).
PRELOAD = ["torch", "moisac.cli", "solvers.api", "solvers.drl.train", "solvers.drl.gdmddpg", "solvers.convex",
           "moisac.runner.study", "moisac.runner.results", "_killable"]


def forkserver_context():
    """A forkserver context that preloads `PRELOAD`."""
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(PRELOAD)
    return ctx


def _child(argv: list[str], kill_at: str | None, log: str) -> None:
    """`moisac ARGV` with ``MOISAC_KILL_AT=kill_at`` (unset when None), one thread, output into ``log``."""
    if kill_at:
        os.environ[KILL_ENV] = kill_at
    else:
        os.environ.pop(KILL_ENV, None)
    os.environ["OMP_NUM_THREADS"] = "1"
    import torch

    torch.set_num_threads(1)
    with open(log, "w") as f:
        os.dup2(f.fileno(), 1)
        os.dup2(f.fileno(), 2)
    from moisac.cli import main

    code = main(argv)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def run_cli(ctx, argv: list[str], log: str | Path, kill_at: str | None = None, timeout: float = 300) -> int:
    """`moisac ARGV` in a child of ``ctx``; its exit code (-9 when killed by SIGKILL). Fails the test
    when the child hangs past ``timeout`` seconds."""
    p = ctx.Process(target=_child, args=(argv, kill_at, str(log)))
    p.start()
    p.join(timeout)
    if p.is_alive():
        p.kill()
        pytest.fail(f"{argv} {kill_at}: hung")
    return p.exitcode
