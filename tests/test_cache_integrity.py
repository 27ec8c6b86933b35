"""Integrity of the study cache (issue 38, item 2; docs/reliability.md): a done run whose files do not
all parse, or whose config does not match its key, is treated as a truncated result.json is: `study run`
names the file on stderr and computes the run again (from its job's job.json when that is intact), and
`study table` / `study plot` refuse a method short of seeds (exit 2, one line) unless --allow-partial.

The tiny study (tests/test_bad_input.py) is built in two runs, seed 0 alone first, so that each seed
has its own job: a garbled job.json then breaks one seed, not both.
"""

from __future__ import annotations

import json
import re
import shutil
import textwrap
from pathlib import Path

import pytest

from moisac.cli import main
from moisac.runner.cache import Cache

STUDY = """
title = "tiny"
methods = ["sensing-optimal"]
seeds = [0, 1]
metrics = ["return", "rate", "gain_db", "energy"]
[scenario]
"horizon.slots" = 3
[run]
eval_episodes = 1
[plot]
kind = "bars"
[profiles.quick]
run = { eval_episodes = 1 }
[profiles.first]
seeds = [0]
run = { eval_episodes = 1 }
"""
SUMMARY = re.compile(r"(\d+) runs: (\d+) cached, (\d+) recovered, (\d+) computed in (\d+) job\(s\)")


def summary(out: str) -> dict[str, int]:
    m = SUMMARY.search(out)
    assert m, out
    return dict(zip(("total", "cached", "recovered", "computed", "jobs"), map(int, m.groups())))


def results(cache: Path) -> dict[str, dict]:
    """Every run's result less its wall-clock cost (a measurement, not a result), and its config."""
    out = {}
    for d in sorted((cache / "runs").iterdir()):
        r = json.loads((d / "result.json").read_text())
        r.pop("job_wall_s")
        out[d.name] = {"result": r, "config": json.loads((d / "config.json").read_text())}
    return out


@pytest.fixture(scope="module")
def ref(tmp_path_factory):
    root = tmp_path_factory.mktemp("integrity")
    f = root / "tiny.toml"
    f.write_text(textwrap.dedent(STUDY))
    cache = root / "cache"
    assert main(["study", "run", str(f), "--cache", str(cache), "--profile", "first", "--quiet"]) == 0
    assert main(["study", "run", str(f), "--cache", str(cache), "--quiet"]) == 0
    assert len(list((cache / "jobs").glob("*/job.json"))) == 2  # one job per seed
    return f, cache, results(cache)


@pytest.fixture
def ws(ref, tmp_path, capsys):
    f, cache, before = ref
    shutil.copytree(cache, tmp_path / "cache")
    capsys.readouterr()
    return f, tmp_path / "cache", before


def run_of(cache: Path, seed: int) -> Path:
    return next(d for d in (cache / "runs").iterdir()
                if json.loads((d / "result.json").read_text())["seed"] == seed)


def check_refused_then_recomputed(f: Path, cache: Path, key: str, bad: Path, why: str, before: dict, capsys,
                                  recovered: int, computed: int, tmp: Path) -> None:
    """Run `key` is not done (`bad` is at fault: `why`): table and plot refuse, or go on without it with
    --allow-partial; then `study run` names `bad`, computes the run again and the cache equals `before`."""
    c = Cache(cache)
    assert not c.done(key) and (c.broken[key].path, c.broken[key].why) == (bad, why)
    assert main(["study", "table", str(f), "--cache", str(cache)]) == 2
    out, err = capsys.readouterr()
    assert err.startswith("moisac: error: ") and len(err.strip().splitlines()) == 1, err
    assert str(f) in err and "method sensing-optimal has 1 of the study's 2 seeds" in err, err
    assert "1 of 2 runs missing, 1 of them broken" in err and "--allow-partial" in err and not out, err
    assert main(["study", "table", str(f), "--cache", str(cache), "--allow-partial", "--runs"]) == 0
    out, err = capsys.readouterr()
    assert "moisac: error" not in err and f"{bad} {why}" in err and "1 of 2 runs missing" in err, err
    assert out.count("sensing-optimal") == 1  # the intact seed only
    figs = tmp / "figs"
    assert main(["study", "plot", str(f), "--cache", str(cache), "--out", str(figs)]) == 2
    assert "has 1 of the study's 2 seeds" in capsys.readouterr().err and not figs.exists()
    assert main(["study", "status", str(f), "--cache", str(cache)]) == 0
    out, err = capsys.readouterr()
    assert "1/2 distinct runs done" in out and f"{bad} {why}" in err
    # study run: one warning line naming the file, and the run is back
    assert main(["study", "run", str(f), "--cache", str(cache), "--quiet"]) == 0
    out, err = capsys.readouterr()
    warnings = [line for line in err.splitlines() if "not intact" in line]
    assert warnings == [f"moisac: warning: {bad} {why}: a done run that is not intact; computing it again"], err
    s = summary(out)
    assert (s["cached"], s["recovered"], s["computed"]) == (1, recovered, computed), out
    assert results(cache) == before
    assert all(Cache(cache).done(k) for k in before)
    assert main(["study", "table", str(f), "--cache", str(cache)]) == 0
    out, err = capsys.readouterr()
    assert out.count("sensing-optimal") == 1 and not err, err  # the summary: one row, both seeds
    assert main(["study", "run", str(f), "--cache", str(cache), "--quiet"]) == 0
    assert summary(capsys.readouterr().out)["cached"] == 2  # nothing left to redo


def test_a_deleted_config_is_reported_and_recomputed(ws, capsys, tmp_path):
    f, cache, before = ws
    run = run_of(cache, 1)
    bad = run / "config.json"
    bad.unlink()
    # filled in again from its job's job.json: nothing is executed
    check_refused_then_recomputed(f, cache, run.name, bad, "is missing", before, capsys, recovered=1, computed=0,
                                  tmp=tmp_path)


def test_a_garbled_job_json_is_reported_and_its_job_computed_again(ws, capsys, tmp_path):
    f, cache, before = ws
    run = run_of(cache, 0)
    job = json.loads((run / "result.json").read_text())["job"]
    bad = cache / "jobs" / job / "job.json"
    bad.write_bytes(b'{"runs": ["\xff\x00 garbage')
    # the job's record cannot be read back: the job is executed again and its job.json rewritten
    check_refused_then_recomputed(f, cache, run.name, bad, "does not parse", before, capsys, recovered=0,
                                  computed=1, tmp=tmp_path)
    assert json.loads(bad.read_text())["runs"] == [run.name]


def test_a_config_that_does_not_match_its_key_is_reported_and_recomputed(ws, capsys, tmp_path):
    f, cache, before = ws
    run = run_of(cache, 1)
    bad = run / "config.json"
    cfg = json.loads(bad.read_text())
    cfg["scenario"]["horizon"]["slots"] = 4  # valid JSON, another run's config
    bad.write_text(json.dumps(cfg))
    from moisac.runner.expand import run_key

    why = f"does not match the run's key (it hashes to {run_key(cfg)})"
    check_refused_then_recomputed(f, cache, run.name, bad, why, before, capsys, recovered=1, computed=0,
                                  tmp=tmp_path)


@pytest.mark.parametrize("name,text,why", [
    ("done", b"0123456789abcdef\n", "names another run"),
    ("result.json", b'{"key": "0123456789abcdef"}', "is not the result of this run"),
    ("result.json", b"[1, 2", "does not parse"),
    ("config.json", b"\xff\xfe", "does not parse"),
    ("config.json", b'{"seed": NaN}', "does not match the run's key (it hashes to nothing)"),
])
def test_every_file_of_a_run_is_checked(ws, name, text, why):
    _, cache, _ = ws
    d, other = run_of(cache, 1), run_of(cache, 0)
    (d / name).write_bytes(text)
    c = Cache(cache)
    assert not c.done(d.name)
    assert (c.broken[d.name].path, c.broken[d.name].why) == (d / name, why)
    assert c.done(other.name) and len(c.broken) == 1


def test_a_job_json_that_does_not_list_the_run_breaks_it_and_a_missing_one_does_not(ws):
    _, cache, _ = ws
    d = run_of(cache, 1)
    job = cache / "jobs" / json.loads((d / "result.json").read_text())["job"] / "job.json"
    data = json.loads(job.read_text())
    job.write_text(json.dumps({**data, "runs": ["0123456789abcdef"]}))
    c = Cache(cache)
    assert not c.done(d.name) and c.broken[d.name].path == job
    job.unlink()  # a cache that keeps only runs/ (the committed ones): its runs are intact
    assert Cache(cache).done(d.name)


def test_the_committed_caches_are_intact():
    """Every committed archive (paper_figs/results/<profile>/<study>/) opens, which checks that each run's
    config hashes to its key and that the series file is the one its runs.csv was written with, and every
    run's result reads back from it whole (its final evaluation and as many curve rows as runs.csv says)."""
    from moisac.runner.archive import Archive, is_archive

    root = Path(__file__).resolve().parents[1] / "paper_figs" / "results"
    archives = sorted(d for d in root.glob("*/*") if is_archive(d)) if root.is_dir() else []
    if not archives:
        pytest.skip("no committed archive")
    for d in archives:
        a = Archive(d)
        assert a.keys(), d
        for k in a.keys():
            res = a.read(k)
            assert res["key"] == k and "eval" in res, (d, k)
