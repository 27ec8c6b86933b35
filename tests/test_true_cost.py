"""A resumed job's cost is its whole cost (docs/reliability.md): the checkpoint carries the training
wall-clock time so far, so `job_wall_s` (and `results.costs`, the Pareto table) counts the attempts
before a resume too, not only the last one.

The killed run is `moisac study run` in a child forked from the reliability tests' forkserver
(tests/_killable.py), killed with SIGKILL right after its first checkpoint, then run again. The child
stamps, with its own clock, moments that lie inside what the code counts (the start of training, the
moment a save begins, the end of training), so each measured part is a lower bound of its counted part,
and the test asserts only an inequality of sums, never a wall-clock limit.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import textwrap
import time
from pathlib import Path

import pytest
import torch

from _killable import _child, forkserver_context

TINY_HP = "hp = { hidden = 16, learning_starts = 8, batch_size = 8, buffer_size = 400 }"
# One ddpg run: 12 episodes, a checkpoint every 10 (the study default) and at the end, so the killed
# attempt trains 10 episodes and the resumed one 2.
STUDY = f"""
title = "true cost"
methods = ["ddpg"]
seeds = [0]
metrics = ["return", "rate", "gain_db", "energy"]
[scenario]
"horizon.slots" = 5
[run]
episodes = 12
eval_episodes = 1
max_agents = 1
[sweep.grid]
"scenario.bs.power_dbm" = [30]
[plot]
kind = "lines"
x = "scenario.bs.power_dbm"
[profiles.quick]
{TINY_HP}
"""
KILL_AT = "train.after_checkpoint:1"  # the first checkpoint is on disk, the process dies


def _stamped_child(argv: list[str], kill_at: str | None, log: str, stamps: str) -> None:
    """`_killable._child` with stamps ("<name> <perf_counter>" lines, appended to `stamps`, which a
    SIGKILL does not lose): "start" when training builds its run (after its clock started), "save" when a
    save begins its checkpoint (before the elapsed time it holds is read), "end" when `train` returns."""
    import solvers.drl.checkpoint as checkpoint
    import solvers.drl.train as training

    fd = os.open(stamps, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)

    def stamp(name: str) -> None:
        os.write(fd, f"{name} {time.perf_counter()!r}\n".encode())

    start, point, train = training._start, checkpoint.fault_point, training.train

    def _start(spec):
        stamp("start")
        return start(spec)

    def fault_point(name: str) -> None:
        if name == "train.before_checkpoint":
            stamp("save")
        point(name)

    def timed_train(*a, **kw):
        res = train(*a, **kw)
        stamp("end")
        return res

    training._start, checkpoint.fault_point, training.train = _start, fault_point, timed_train
    _child(argv, kill_at, log)


def run_study(ctx, argv: list[str], log: Path, stamps: Path, kill_at: str | None = None) -> tuple[int, list]:
    """`moisac ARGV` in a child of ``ctx``: (its exit code, -9 when killed; its stamps as (name, t))."""
    p = ctx.Process(target=_stamped_child, args=(argv, kill_at, str(log), str(stamps)))
    p.start()
    p.join(300)
    if p.is_alive():
        p.kill()
        pytest.fail(f"{argv} {kill_at}: hung")
    lines = stamps.read_text().split() if stamps.exists() else []
    return p.exitcode, [(n, float(t)) for n, t in zip(lines[::2], lines[1::2])]


def results(cache: Path) -> list[dict]:
    return [json.loads(f.read_text()) for f in sorted((cache / "runs").glob("*/result.json"))]


def test_a_killed_then_resumed_job_costs_both_parts(tmp_path):
    ctx = forkserver_context()
    study = tmp_path / "cost.toml"
    study.write_text(textwrap.dedent(STUDY))

    def argv(cache: Path) -> list[str]:
        return ["study", "run", str(study), "--quiet", "--cache", str(cache)]

    cache = tmp_path / "cache"
    code, first = run_study(ctx, argv(cache), tmp_path / "killed.log", tmp_path / "killed.stamps", KILL_AT)
    assert code == -signal.SIGKILL, (tmp_path / "killed.log").read_text()
    assert [n for n, _ in first] == ["start", "save"]  # killed right after its first checkpoint
    assert not results(cache)
    (ck,) = cache.glob("jobs/*/checkpoint.pt")
    held = torch.load(ck, weights_only=True)
    assert held["episode"] == 10
    # part 1: the killed attempt's training up to its checkpoint, the part a resume keeps
    part1 = first[1][1] - first[0][1]
    assert held["elapsed_s"] >= part1

    code, second = run_study(ctx, argv(cache), tmp_path / "resumed.log", tmp_path / "resumed.stamps")
    assert code == 0, (tmp_path / "resumed.log").read_text()
    assert [n for n, _ in second] == ["start", "save", "end"]  # resumed at 10: one save, at 12
    part2 = second[2][1] - second[0][1]  # the resumed attempt's training
    (res,) = results(cache)
    assert res["job_wall_s"] >= part1 + part2
    assert res["job_wall_s"] >= held["elapsed_s"] + part2
    (job,) = [json.loads(f.read_text()) for f in cache.glob("jobs/*/job.json")]
    assert job["wall_s"] == res["job_wall_s"] and "elapsed_s" not in job
    from moisac.runner.results import costs

    c = costs(study, cache=cache)
    assert c.loc[0, "wall_s"] == res["job_wall_s"]

    # The resumed run's numbers are an uninterrupted run's (tests/test_reliability_*.py check it in
    # full); the cost is bookkeeping and changes none of them.
    ref = tmp_path / "ref"
    code, _ = run_study(ctx, argv(ref), tmp_path / "ref.log", tmp_path / "ref.stamps")
    assert code == 0, (tmp_path / "ref.log").read_text()
    (r,) = results(ref)
    assert (res["key"], res["eval"], res["curve"], res["trajectory"]) == (r["key"], r["eval"], r["curve"],
                                                                         r["trajectory"])


def test_a_checkpoint_without_elapsed_time_still_resumes(tmp_path):
    """A checkpoint written before it carried the elapsed time counts 0 for the time before it; one
    that carries it adds it. Both resumes give the same numbers, and the files of an uninterrupted run."""
    from solvers.drl.train import make_spec, train

    spec = make_spec("ddpg", 4, [0, 1], scenario_overrides={"horizon.slots": 5},
                     hp_overrides={"hidden": 16, "batch_size": 8, "learning_starts": 10, "buffer_size": 64},
                     eval_every=2, eval_episodes=1, checkpoint_every=2)
    full = train(spec, tmp_path / "full", progress=False)

    class Killed(Exception):
        pass

    def kill_at(done: int) -> None:
        if done == 2:  # after the checkpoint at 2
            raise Killed

    with pytest.raises(Killed):
        train(spec, tmp_path / "new", progress=False, on_episode=kill_at)
    shutil.copytree(tmp_path / "new", tmp_path / "old")
    ck = torch.load(tmp_path / "old" / "checkpoint.pt", weights_only=True)
    held = ck.pop("elapsed_s")
    torch.save(ck, tmp_path / "old" / "checkpoint.pt")  # as an older version of the code wrote it

    t0 = time.perf_counter()
    old = train(spec, tmp_path / "old", progress=False)
    call = time.perf_counter() - t0
    new = train(spec, tmp_path / "new", progress=False)
    assert old["elapsed_s"] <= call  # the old checkpoint's time is unknown: only this call counts
    assert new["elapsed_s"] > held
    assert torch.load(tmp_path / "old" / "checkpoint.pt", weights_only=True)["elapsed_s"] > 0  # carried from now on
    for res in (old, new):
        assert (res["episodes"], res["eval"]) == (full["episodes"], full["eval"])
    for d in ("old", "new"):
        for f in ("episodes.csv", "eval.csv", "spec.json"):
            assert (tmp_path / d / f).read_bytes() == (tmp_path / "full" / f).read_bytes(), (d, f)
