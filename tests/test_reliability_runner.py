"""Fault injection for the study runner (docs/reliability.md): `moisac study run` killed (SIGKILL) at each named point
of a run's write (`moisac.cli` -> `Cache.write_run`: before and after result.json, before and after the
done marker), then rerun; the final `moisac study table --csv` must equal an uninterrupted run's and
nothing finished is computed again. Also: two runners on one cache execute every job once (job locks), a
lock left by a killed process is taken over, a done run whose result.json does not parse is reported
and recomputed, and `study table` / `study status` say what is missing.

The killed runs are `moisac.cli.main` in children forked from a forkserver that imported the toolkit
once (as tests/test_reliability_train.py); the two concurrent runners are real `moisac study run`
processes.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from moisac.atomic import KILL_ENV
from moisac.cli import main
from moisac.runner.cache import Cache

from _killable import forkserver_context, run_cli

TINY_HP = 'hp = { hidden = 8, learning_starts = 4, batch_size = 4, buffer_size = 200, f_min = 4, diffusion_steps = 2 }'
# 8 runs: ddpg (one agent per job: 4 jobs) and sensing-optimal (1 job), 2 seeds x 2 sweep points
STUDY = f"""
title = "tiny"
methods = ["ddpg", "sensing-optimal"]
seeds = [0, 1]
metrics = ["return", "rate", "gain_db", "energy"]
[scenario]
"horizon.slots" = 3
[run]
episodes = 2
eval_episodes = 1
max_agents = 1
[sweep.grid]
"scenario.bs.power_dbm" = [25, 30]
[plot]
kind = "lines"
x = "scenario.bs.power_dbm"
[profiles.quick]
{TINY_HP}
"""
N_RUNS, N_JOBS = 8, 5
MOISAC = Path(sys.executable).with_name("moisac")
SUMMARY = re.compile(r"(\d+) runs: (\d+) cached, (\d+) recovered, (\d+) computed in (\d+) job\(s\)"
                     r"(?:, (\d+) computed by another runner)?")

# The runner's kill points (moisac/runner/cache.py), each at the 3rd run write: the first job's runs are
# partly written, its job.json is on disk.
KILLS = ["runner.before_result:3", "runner.after_result:3", "runner.before_done:3", "runner.after_done:3"]


def summary(text: str) -> dict[str, int]:
    m = SUMMARY.search(text)
    assert m, text
    keys = ("total", "cached", "recovered", "computed", "jobs", "elsewhere")
    return {k: int(v or 0) for k, v in zip(keys, m.groups())}


@pytest.fixture(scope="module")
def forkserver():
    return forkserver_context()


def study_file(tmp_path: Path) -> Path:
    f = tmp_path / "tiny.toml"
    f.write_text(textwrap.dedent(STUDY))
    return f


def run(ctx, argv: list[str], log: Path, kill_at: str | None = None) -> tuple[int, str]:
    """`moisac ARGV` in a forked child: (exit code, -9 if killed; its output)."""
    code = run_cli(ctx, argv, log, kill_at)
    return code, log.read_text()


def table(ctx, f: Path, cache: Path, tmp: Path) -> str:
    csv = tmp / f"table-{cache.name}.csv"
    code, out = run(ctx, ["study", "table", str(f), "--cache", str(cache), "--csv", str(csv)], tmp / "table.log")
    assert code == 0, out
    return csv.read_text()


@pytest.fixture(scope="module")
def reference(tmp_path_factory, forkserver):
    """An uninterrupted run: (study file, cache, its table CSV)."""
    root = tmp_path_factory.mktemp("ref")
    f = study_file(root)
    code, out = run(forkserver, ["study", "run", str(f), "--quiet", "--cache", str(root / "cache")], root / "run.log")
    assert code == 0, out
    s = summary(out)
    assert (s["computed"], s["jobs"]) == (N_RUNS, N_JOBS), out
    return f, root / "cache", table(forkserver, f, root / "cache", root)


def in_finished_jobs(cache: Path) -> set[str]:
    return {k for j in (cache / "jobs").glob("*/job.json") for k in json.loads(j.read_text())["runs"]}


@pytest.mark.parametrize("kill_at", KILLS)
def test_killed_at_a_point_then_rerun_equals_uninterrupted(kill_at, reference, forkserver, tmp_path):
    f, _, ref_table = reference
    cache = tmp_path / "cache"
    argv = ["study", "run", str(f), "--quiet", "--cache", str(cache)]
    code, out = run(forkserver, argv, tmp_path / "killed.log", kill_at)
    assert code == -signal.SIGKILL, out
    done = {d.parent.name for d in (cache / "runs").glob("*/done")}
    finished = in_finished_jobs(cache)
    assert len(done) == (3 if kill_at == "runner.after_done:3" else 2) and done <= finished
    # temporary files of a dead writer (pid 99999999 exceeds pid_max) in a run's and a job's folder
    # (where the kill left a run folder without its done marker: every point but after_done)
    orphans = []
    for undone in [d for d in (cache / "runs").iterdir() if not (d / "done").exists()][:1]:
        job = next(j.parent for j in (cache / "jobs").glob("*/job.json") if undone.name in j.read_text())
        orphans = [undone / "result.json.99999999.abcd1234.tmp", job / "eval.csv.99999999.abcd1234.tmp"]
    assert orphans or kill_at == "runner.after_done:3"
    for o in orphans:
        o.write_text("half")
    code, out = run(forkserver, argv, tmp_path / "rerun.log")
    assert code == 0, out
    assert not any(o.exists() for o in orphans)
    s = summary(out)
    # nothing finished is computed again: the done runs are cached, the rest of the killed job recovered
    assert (s["cached"], s["recovered"], s["computed"]) == (len(done), len(finished - done), N_RUNS - len(finished))
    assert table(forkserver, f, cache, tmp_path) == ref_table
    assert not list(cache.rglob("*.tmp"))
    code, out = run(forkserver, argv, tmp_path / "again.log")  # and a third run changes nothing
    assert code == 0 and summary(out)["cached"] == N_RUNS


def test_two_runners_on_one_cache_execute_each_job_once(reference, tmp_path):
    f, _, ref_table = reference
    cache = tmp_path / "cache"
    cmd = [str(MOISAC), "study", "run", str(f), "--quiet", "--cache", str(cache)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    env.pop(KILL_ENV, None)
    ps = [subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=600) for p in ps]
    assert [p.returncode for p in ps] == [0, 0], outs
    a, b = (summary(o) for o, _ in outs)
    print("runner summaries:", a, b)
    assert a["computed"] + b["computed"] == N_RUNS, outs  # every run written once
    assert a["jobs"] + b["jobs"] == N_JOBS, outs  # every job executed once
    # what one runner did not compute, it read from the other's results
    assert a["computed"] + a["elsewhere"] == N_RUNS == b["computed"] + b["elsewhere"], outs
    csv = tmp_path / "t.csv"
    assert main(["study", "table", str(f), "--cache", str(cache), "--csv", str(csv)]) == 0
    assert csv.read_text() == ref_table


def _hold(path: str, ready: str) -> None:
    from filelock import FileLock

    lock = FileLock(path, thread_local=False)
    lock.acquire()
    Path(ready).write_text("held")
    time.sleep(600)


def test_a_lock_left_by_a_killed_runner_is_taken_over(tmp_path):
    from filelock import Timeout

    cache = Cache(tmp_path / "cache")
    lock = cache.lock("job0")
    ready = tmp_path / "ready"
    p = mp.get_context("spawn").Process(target=_hold, args=(lock.lock_file, str(ready)))
    p.start()
    t0 = time.time()
    while not ready.exists() and time.time() - t0 < 60:
        time.sleep(0.05)
    assert ready.exists()
    with pytest.raises(Timeout):  # held by a live process: not taken
        lock.acquire(timeout=0)
    os.kill(p.pid, signal.SIGKILL)
    p.join()
    lock.acquire(timeout=0)  # the OS released the flock of the dead process
    assert lock.is_locked
    lock.release()


def test_a_truncated_result_is_reported_and_recomputed(reference, tmp_path, capsys):
    import shutil

    f, ref_cache, ref_table = reference
    cache = tmp_path / "cache"
    shutil.copytree(ref_cache, cache)
    key = sorted(d.parent.name for d in (cache / "runs").glob("*/done"))[0]
    bad = cache / "runs" / key / "result.json"
    bad.write_text(bad.read_text()[:40])
    # study table refuses a table short of a seed (exit 2), and with --allow-partial leaves it out and says so
    assert main(["study", "table", str(f), "--cache", str(cache)]) == 2
    assert "1 of 8 runs missing, 1 of them broken" in capsys.readouterr().err
    assert main(["study", "table", str(f), "--cache", str(cache), "--allow-partial"]) == 0
    err = capsys.readouterr().err
    assert str(bad) in err and "1 of 8 runs missing" in err
    # study run: the warning with the path; the run is filled in again from its job's job.json
    assert main(["study", "run", str(f), "--quiet", "--cache", str(cache)]) == 0
    out, err = capsys.readouterr()
    assert str(bad) in err and "Traceback" not in err
    assert summary(out)["recovered"] == 1 and summary(out)["cached"] == N_RUNS - 1
    assert json.loads(bad.read_text()) == json.loads((ref_cache / "runs" / key / "result.json").read_text())
    # with its job's job.json gone as well, it is computed again
    job = json.loads(bad.read_text())["job"]
    (cache / "jobs" / job / "job.json").unlink()
    bad.write_text("{")
    assert main(["study", "run", str(f), "--quiet", "--cache", str(cache)]) == 0
    out, err = capsys.readouterr()
    assert str(bad) in err and summary(out)["computed"] == 1
    csv = tmp_path / "t.csv"
    assert main(["study", "table", str(f), "--cache", str(cache), "--csv", str(csv)]) == 0
    assert csv.read_text() == ref_table


def test_table_and_status_say_what_is_missing(reference, tmp_path, capsys):
    import shutil

    f, ref_cache, _ = reference
    empty = tmp_path / "empty"
    csv = tmp_path / "t.csv"
    assert main(["study", "table", str(f), "--cache", str(empty), "--csv", str(csv)]) == 1
    err = capsys.readouterr().err
    assert "8 of 8 runs missing" in err and "moisac study run" in err and not csv.exists()
    part = tmp_path / "part"
    shutil.copytree(ref_cache, part)
    for d in sorted((part / "runs").iterdir())[:3]:
        (d / "done").unlink()
    assert main(["study", "table", str(f), "--cache", str(part), "--allow-partial"]) == 0
    assert "3 of 8 runs missing" in capsys.readouterr().err
    # a started job without a checkpoint does not "resume from its checkpoint"
    (part / "jobs" / "started").mkdir()
    assert main(["study", "status", str(f), "--cache", str(part)]) == 0
    out = capsys.readouterr().out
    assert "1 job(s) started and not finished (none has a checkpoint: they start over)" in out
    (part / "jobs" / "started" / "checkpoint.pt").write_bytes(b"x")
    assert main(["study", "status", str(f), "--cache", str(part)]) == 0
    assert "(they resume from their checkpoints)" in capsys.readouterr().out


def test_a_runner_skips_a_held_job_then_takes_it_over_when_its_holder_dies(reference, tmp_path):
    """A job locked by another process is left for the end; when that process is killed, this runner
    takes the lock over and computes the job itself."""
    import threading

    from moisac.runner.expand import expand, group
    from moisac.runner.schema import load_study
    from moisac.runner.study import run_study

    f, ref_cache, _ = reference
    spec = load_study(f).spec("quick")
    first = group(expand(spec), spec.run["max_agents"], 1)[0]
    cache = Cache(tmp_path / "cache")
    ready = tmp_path / "ready"
    p = mp.get_context("spawn").Process(target=_hold, args=(cache.lock(first.key).lock_file, str(ready)))
    p.start()
    t0 = time.time()
    while not ready.exists() and time.time() - t0 < 60:
        time.sleep(0.05)
    out: dict = {}
    t = threading.Thread(target=lambda: out.update(s=run_study(spec, cache.root, progress=False)))
    t.start()
    others = N_RUNS - len(first.runs)
    t0 = time.time()  # the runner does every other job, then waits for the held one
    while len(list(cache.root.glob("runs/*/done"))) < others and time.time() - t0 < 300:
        time.sleep(0.1)
    time.sleep(0.5)
    assert t.is_alive() and len(list(cache.root.glob("runs/*/done"))) == others
    assert not any(cache.done(r.key) for r in first.runs)
    os.kill(p.pid, signal.SIGKILL)
    p.join()
    t.join(300)
    s = out["s"]
    assert (s.computed, s.jobs, s.elsewhere, s.failed) == (N_RUNS, N_JOBS, 0, [])
    from test_runner import results_of

    assert results_of(cache.root, where=False) == results_of(ref_cache, where=False)
