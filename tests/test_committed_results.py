"""Committed results match the code (issue 38, item 4).

The committed study results (`paper_figs/results/<profile>/<study>/`, archives: runs.csv and
series.csv.gz, `moisac.runner.archive`) hold the results that the docs' tables and the figures in
`paper_figs/` are drawn from. Their code version is part of each run's key,
but a key says only which code made a run, not that today's code makes the same numbers. So this file
reruns, with the code as it is, a sample of the committed runs of the methods whose numbers are a
function of their config (no learning: `random`, which acts through the training loop, the closed-form
`sensing-optimal` and the per-slot convex baselines `ao-hover`, `ao-hover-los`, `ao-greedy`), through
the runner's own path (`expand`, `JobPlan.job`, `executors.execute_job`, `study._result`), and compares
every number of each with the committed one. It also checks the committed tables in docs/results/
against the committed runs, and that `study status` names results of an older code version and
`reproduce` remakes them.

The sample (`SAMPLE`): one run per deterministic method and committed study, the cheapest one that is
representative, about 70 s in all on one core; the runs given a reason in `SAMPLE` cost 25-150 s each
and run only with MOISAC_COMMITTED_ALL=1. A method batched as "agents" (`random`) is rerun with the whole job its
run was committed from, in the same agent order: its numbers depend on the job's composition (a random
run alone in a job of K = 1 differs from the same run in its committed K = 3 job). A "spread" method's
numbers do not (`expand.group`), so its run is rerun alone.

Tolerances: `random` and `sensing-optimal` within rtol 1e-9 (measured: bit-identical, also with
another BLAS kernel or numpy's SIMD paths switched off); the convex baselines within rtol 1e-6 (measured:
bit-identical here). The convex baselines are deterministic on one machine but not across machines: the
alternating optimisation with warm starts over slots, the hover-grid pick and the greedy moves turn a
last-bit difference of the linear algebra into a different trajectory (only changing OpenBLAS's kernel,
OPENBLAS_CORETYPE=Sandybridge against the Haswell one the committed runs used, moves ao-hover's quick
rates by up to 1.5% per seed; that, not a code change nor the package versions, is the likely reason
why a fresh clone on another machine measured ao-hover 4.334 against the committed 4.355). Clarabel's 1e-7 tolerances bound each solve's distance to the
optimum, not a rerun's distance to the committed run. So the reruns run in a child process whose
numerics are pinned to those of the committed runs (`pinned_env`: OpenBLAS's Haswell kernels, numpy's
AVX-512 paths off; a no-op on the AVX2 machines the runs were made on), and a mismatch of a convex run
says so.
"""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FIGS = ROOT / "paper_figs"
COMMITTED = FIGS / "results"  # <profile>/<study>/: the committed archives
PROFILE_OF = {"quick": "quick", "paper": "paper", "converge": "converge"}
RTOL = {"convex": 1e-6, "heuristic": 1e-9, "drl": 1e-9}
ATOL = 1e-12  # for values that are zero (penalties, a CI of 0)
FULL = os.environ.get("MOISAC_COMMITTED_ALL") == "1"

Z = "scenario.reward.zeta"
P = "scenario.bs.power_dbm"
# (committed cache, method, seed, sweep point, None or why it runs only with MOISAC_COMMITTED_ALL=1).
# Times: one core of the 2-core development machine.
SAMPLE = [
    ("quick/fig6_power", "sensing-optimal", 0, {P: 30}, None),  # < 1 s
    ("quick/fig6_power", "ao-hover", 0, {P: 30}, None),  # 14 s; also fig3_methods' quick run (one key)
    ("quick/fig6_power", "ao-greedy", 0, {P: 30}, None),  # 14 s; likewise
    ("converge/fig3_methods", "sensing-optimal", 0, {}, None),  # 1 s
    ("converge/fig3_methods", "ao-hover-los", 0, {}, None),  # 34 s; fig5_convergence holds the same run
    ("converge/fig3_methods", "random", 0, {}, "its whole K = 5 job of 2,000 episodes: 75 s"),
    ("converge/fig3_methods", "ao-hover", 0, {}, "T = 100, 5 episodes: 120 s"),
    ("converge/fig3_methods", "ao-greedy", 0, {}, "T = 100, 5 episodes: 150 s"),
    ("converge/pareto", "ao-greedy", 0, {Z: (0.0, 0.0, 1.0)}, None),  # 2.4 s
    ("converge/pareto", "ao-hover", 0, {Z: (0.0, 1.0, 0.0)}, None),  # 0.6 s
    ("converge/pareto", "ao-hover-los", 0, {Z: (0.0, 0.0, 1.0)}, None),  # 0.6 s
    ("converge/pareto", "ao-hover-los", 0, {Z: (0.25, 0.0, 0.75)}, "a weight with a rate term: 24 s"),
]


def _sample_id(s) -> str:
    rel, method, seed, point, _ = s
    pt = ",".join(f"{k.split('.')[-1]}={v}" for k, v in point.items())
    return f"{rel.split('/')[-1]}:{method}:s{seed}" + (f":{pt}" if pt else "")


def committed_caches() -> list[Path]:
    from moisac.runner.archive import is_archive

    return sorted(d for c in PROFILE_OF if (COMMITTED / c).is_dir() for d in (COMMITTED / c).iterdir()
                  if is_archive(d))


def is_committed(rel: str) -> bool:
    from moisac.runner.archive import is_archive

    return is_archive(COMMITTED / rel)


def deterministic(method: str) -> bool:
    """A method whose numbers are a function of its run's config (and job): no learning, no search."""
    from solvers import api

    m = api.method(method)
    return not m.learns and m.family in ("convex", "heuristic", "drl")


def _freeze(v):
    return tuple(_freeze(x) for x in v) if isinstance(v, (list, tuple)) else v


def _committed(cache: Path, methods=None) -> list[tuple[str, dict, dict]]:
    """(key, config, result) of the committed runs of an archive (of `methods` only, if given: the results
    of the DRL runs, with their learning curves, are most of the data)."""
    from moisac.runner.archive import Archive

    a = Archive(cache)
    out = []
    for k in sorted(a.keys()):
        cfg = json.loads(a.config(k))
        if methods is None or cfg["method"] in methods:
            out.append((k, cfg, a.read(k)))
    return out


def _rerun(sample) -> dict:
    """Rerun one sampled committed run (with its committed job-mates if its method batches agents) with
    the code as it is; returns {"runs": [[committed key, committed result, new result], ...], "s": time}."""
    from moisac.runner.executors import execute_job
    from moisac.runner.expand import JobPlan, base_key, expand
    from moisac.runner.schema import load_study
    from moisac.runner.study import _result
    from solvers import api

    rel, method, seed, point, _ = sample
    cache = COMMITTED / rel
    spec = load_study(ROOT / "studies" / f"{cache.name}.toml").spec(PROFILE_OF[cache.parent.name])
    planned = {r.base_key: r for r in expand(spec)}
    runs = _committed(cache, {method})
    want = {k: _freeze(v) for k, v in point.items()}
    hits = [(k, c, r) for k, c, r in runs if r["method"] == method and r["seed"] == seed
            and {a: _freeze(v) for a, v in r["point"]} == want]
    assert len(hits) == 1, f"{rel}: {len(hits)} committed runs of {method} seed {seed} at {point}"
    members = hits
    if api.method(method).batching == "agents":  # the job it was made in, in agent order
        members = sorted((x for x in runs if x[2]["job"] == hits[0][2]["job"]), key=lambda x: x[2]["agent"])
        assert [x[2]["agent"] for x in members] == list(range(hits[0][2]["job_runs"])), f"{rel}: job incomplete"
    plan = []
    for k, cfg, _ in members:
        r = planned.get(base_key(cfg))
        assert r is not None, f"{rel} run {k}: not a run of {cache.name} [{spec.profile}]"
        plan.append(r)
    jp = JobPlan(method, plan[0].family, tuple(plan), "rerun")
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        data = execute_job({"job": jp.job(), "out": tmp, "runs": [r.key for r in plan]})
    return {"runs": [[k, old, _result(r, data, i, "rerun")] for i, ((k, _, old), r) in enumerate(zip(members, plan))],
            "s": time.perf_counter() - t0}


# The numerics of the machines the committed runs were made on (AVX2, OpenBLAS's Haswell kernels). On a
# CPU with AVX-512, OpenBLAS and numpy would take other code paths, whose last-bit differences the
# convex baselines amplify (module docstring); these settings take the committed runs' paths there too.
def pinned_env() -> dict[str, str] | None:
    """The environment of the child that reruns the sample, or None where the committed runs' numerics
    cannot be had (not x86-64 with AVX2 and FMA)."""
    try:
        flags = set(re.search(r"^flags\s*:(.*)$", Path("/proc/cpuinfo").read_text(), re.M).group(1).split())
    except (OSError, AttributeError):
        return None
    if not {"avx2", "fma"} <= flags:
        return None
    try:
        from numpy._core._multiarray_umath import __cpu_dispatch__
    except ImportError:  # numpy 1.x
        from numpy.core._multiarray_umath import __cpu_dispatch__

    off = [f for f in __cpu_dispatch__ if f.startswith("AVX512") or f == "X86_V4"]
    env = {**os.environ, "OPENBLAS_CORETYPE": "Haswell", "PYTHONPATH": str(ROOT)}
    if off:
        env["NPY_DISABLE_CPU_FEATURES"] = " ".join(off)
    return env


def _main(argv: list[str]) -> None:
    """Child process: rerun the samples named in argv[0] (JSON list of indices), write JSON to argv[1]."""
    out = {}
    for i in json.loads(argv[0]):
        out[_sample_id(SAMPLE[i])] = _rerun(SAMPLE[i])
    Path(argv[1]).write_text(json.dumps(out))


@pytest.fixture(scope="module")
def reruns(tmp_path_factory):
    """Every sample due in this session, rerun in one child process with the pinned numerics."""
    env = pinned_env()
    due = [i for i, s in enumerate(SAMPLE) if is_committed(s[0]) and (FULL or s[4] is None)]
    if env is None:
        due = [i for i in due if not SAMPLE[i][1].startswith("ao-")]  # convex needs the pinned numerics
    if not due:
        return {}
    out = tmp_path_factory.mktemp("reruns") / "reruns.json"
    r = subprocess.run([sys.executable, __file__, json.dumps(due), str(out)], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, r.stderr[-4000:]
    return json.loads(out.read_text())


def _numbers(a, b, path: str, rtol: float, diffs: list[str]) -> None:
    """Append to `diffs` every number of `b` that is not `a`'s to rtol (dicts and lists walked)."""
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            diffs.append(f"{path}: fields {sorted(set(a) ^ set(b))} in one only")
        for k in sorted(set(a) & set(b)):
            _numbers(a[k], b[k], f"{path}.{k}", rtol, diffs)
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            diffs.append(f"{path}: {len(a)} rows committed, {len(b)} now")
        for i, (x, y) in enumerate(zip(a, b)):
            _numbers(x, y, f"{path}[{i}]", rtol, diffs)
    elif isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        if not (math.isclose(a, b, rel_tol=rtol, abs_tol=ATOL) or (math.isnan(a) and math.isnan(b))):
            diffs.append(f"{path}: committed {a!r}, now {b!r} (rel {abs(a - b) / max(abs(a), 1e-300):.1e})")
    elif a != b:
        diffs.append(f"{path}: committed {a!r}, now {b!r}")


@pytest.mark.parametrize("sample", SAMPLE, ids=[_sample_id(s) for s in SAMPLE])
def test_a_committed_run_reruns_to_its_committed_numbers(sample, reruns):
    rel, method, _, _, full = sample
    if not is_committed(rel):
        pytest.skip(f"paper_figs/results/{rel} is not committed")
    if full and not FULL:
        pytest.skip(f"{full} (MOISAC_COMMITTED_ALL=1 runs it)")
    got = reruns.get(_sample_id(sample))
    if got is None:
        pytest.skip("this CPU cannot run the committed runs' numerics (x86-64 with AVX2 and FMA): "
                    "the convex baselines are not compared")
    from solvers import api

    family = api.method(method).family
    diffs: list[str] = []
    for key, old, new in got["runs"]:
        for field in ("eval", "curve", "eval_curve"):
            # an archive keeps the training curves to 7 significant digits (archive.CURVE_DIGITS)
            rtol = max(RTOL[family], 1e-6) if field == "curve" else RTOL[family]
            _numbers(old[field], new[field], f"{rel} run {key} {field}", rtol, diffs)
    hint = (" The convex baselines amplify last-bit differences of the linear algebra (see this file's "
            "docstring): if the code did not change, this CPU computes differently from the committed runs'."
            if family == "convex" else "")
    assert not diffs, (f"{method}: the committed results in paper_figs/results/{rel} differ from what the code gives "
                       f"now ({len(diffs)} numbers; remake them: `moisac study status` / `moisac reproduce`):\n  "
                       + "\n  ".join(diffs[:12]) + hint)


def test_every_committed_deterministic_method_is_sampled():
    """Each deterministic method of each committed cache has a run in `SAMPLE`, or all its runs are copies
    (same key, same result) of those of a sampled cache (fig5_convergence's convex runs are fig3's)."""
    sampled = {(s[0], s[1]) for s in SAMPLE}
    caches = committed_caches()
    if not caches:
        pytest.skip("no committed cache")
    from solvers import api

    det = {m for m in api.REGISTRY if deterministic(m)}
    results = {c: {k: r for k, _, r in _committed(c, det)} for c in caches}
    missing = []
    for c in caches:
        rel = f"{c.parent.name}/{c.name}"
        for m in sorted({r["method"] for r in results[c].values()}):
            if (rel, m) in sampled:
                continue
            mine = {k: r for k, r in results[c].items() if r["method"] == m}
            if not any((f"{o.parent.name}/{o.name}", m) in sampled and all(results[o].get(k) == r for k, r in mine.items())
                       for o in caches if o != c):
                missing.append(f"{rel}: {m}")
    assert not missing, f"committed deterministic results with no sampled run in SAMPLE: {missing}"


# ---------------------------------------------------------------------------------------------------
# The committed tables in docs/results/ against the committed runs
# ---------------------------------------------------------------------------------------------------

def _code_table(doc: Path, after: str) -> list[list[str]]:
    """The rows of the first code block after the line holding `after` that prints a `study table`."""
    text = doc.read_text()
    i = text.index(after)
    block = text[text.index("```\n", i) + 4:]
    block = block[:block.index("```")]
    rows = [ln.split() for ln in block.strip().splitlines()]
    assert rows[0][0] == "method", rows[0]
    return rows


def _summary(study: str, profile: str, cache: Path, methods=None):
    from moisac.runner.results import load, summarize
    from moisac.runner.schema import load_study

    spec = load_study(ROOT / "studies" / f"{study}.toml").spec(profile)
    df = load(spec, cache=cache, stale=True)
    if methods:
        df = df[df["method"].isin(methods)]
    return summarize(df, metrics=spec.metrics)


@pytest.mark.parametrize("doc, study, profile, rel, after", [
    ("fig6_power.md", "fig6_power", "quick", "quick/fig6_power", "The table,"),
    ("fig3_methods.md", "fig3_methods", "converge", "converge/fig3_methods",
     "As `study table --profile converge --stale` prints it"),
])
def test_a_committed_study_table_is_that_of_its_committed_runs(doc, study, profile, rel, after):
    """The deterministic rows of a `study table` printed in docs/results/ are those of the committed runs,
    to every printed digit (`study table` prints %.4g)."""
    cache = COMMITTED / rel
    if not is_committed(rel):
        pytest.skip(f"paper_figs/results/{rel} is not committed")
    rows = _code_table(ROOT / "docs" / "results" / doc, after)
    head = rows[0]
    t = _summary(study, profile, cache)
    checked = 0
    for row in rows[1:]:
        if not deterministic(row[0]):
            continue
        sweep = head[1:head.index("n")]
        sel = t["method"] == row[0]
        for j, k in enumerate(sweep, 1):
            sel &= t[k].astype(float) == float(row[j])
        got = t[sel]
        assert len(got) == 1, (doc, row)
        for col, cell in zip(head[1:], row[1:]):
            v = got.iloc[0][col]
            want = str(int(v)) if col == "n" else f"{float(v):.4g}"
            if col not in sweep:
                assert want == cell, f"docs/results/{doc}: {row[0]} {dict(zip(sweep, row[1:]))} {col}: printed {cell}, runs {want}"
        checked += 1
    assert checked >= 3


def _md_table(doc: Path, after: str) -> dict[str, list[str]]:
    """The first markdown table after `after`: first word of the first cell -> the other cells."""
    text = doc.read_text()
    lines = text[text.index(after):].splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith("| method"))
    out = {}
    for ln in lines[start + 2:]:
        if not ln.startswith("|"):
            break
        cells = [c.strip() for c in ln.strip().strip("|").split("|")]
        out[cells[0].split()[0]] = cells[1:]
    return out


def _printed(cell: str, value: float, ci: float, what: str) -> None:
    """`cell` ("4.355 +- 0.306") is `value` +- `ci` to its printed digits (half a unit of the last one)."""
    for text, v in zip(cell.split("+-"), (value, ci)):
        text = text.strip()
        places = len(text.split(".")[1]) if "." in text else 0
        assert abs(float(text) - v) <= 0.5 * 10 ** -places + 1e-9, f"{what}: printed {cell}, runs {value:.6g} +- {ci:.6g}"


def test_the_quick_fig3_table_is_that_of_the_code(tmp_path):
    """docs/results/fig3_methods.md's quick table (the README's quick Fig. 3): its convex and
    sensing-optimal rows are the committed quick runs of fig6_power at 30 dBm (the same run keys as
    fig3_methods' quick runs, and rerun above), and its random row is what the code gives now (its job of
    K = 3 rerun here, 3 s)."""
    import dataclasses

    from moisac.runner.schema import load_study
    from moisac.runner.study import run_study

    fig6 = COMMITTED / "quick" / "fig6_power"
    if not is_committed("quick/fig6_power"):
        pytest.skip("paper_figs/results/quick/fig6_power is not committed")
    table = _md_table(ROOT / "docs" / "results" / "fig3_methods.md", "## Quick profile")
    metrics = ["rate", "gain_db", "energy", "return"]  # the table's columns
    spec = load_study(ROOT / "studies" / "fig3_methods.toml").spec("quick")
    committed = _summary("fig3_methods", "quick", fig6, ["ao-hover", "ao-greedy", "sensing-optimal"])
    assert sorted(committed["method"]) == ["ao-greedy", "ao-hover", "sensing-optimal"]
    assert (committed["n"] == 3).all()
    run_study(dataclasses.replace(spec, methods=("random",)), tmp_path / "c", progress=False)
    fresh = _summary("fig3_methods", "quick", tmp_path / "c", ["random"])
    for t in (committed, fresh):
        for _, row in t.iterrows():
            for m, cell in zip(metrics, table[row["method"]]):
                _printed(cell, row[m], row[f"{m}_ci"], f"fig3_methods quick {row['method']} {m}")


# ---------------------------------------------------------------------------------------------------
# study status marks results of an older code version; reproduce remakes them
# ---------------------------------------------------------------------------------------------------

TINY = """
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
panels = ["rate"]
[profiles.quick]
[profiles.paper]
"""


def test_status_marks_stale_results_and_reproduce_remakes_them(tmp_path, monkeypatch, capsys):
    from moisac.cli import main
    from moisac.runner import expand as expand_mod
    from moisac.runner.schema import load_study
    from moisac.runner.study import plan_study

    studies = tmp_path / "studies"
    studies.mkdir()
    (studies / "tiny.toml").write_text(TINY)
    cache = tmp_path / "cache" / "tiny"
    real = expand_mod.code_version
    # both runs computed by an "older" code version of sensing-optimal
    monkeypatch.setattr(expand_mod, "code_version", lambda m: "0" * 12)
    assert main(["study", "run", str(studies / "tiny.toml"), "--cache", str(cache), "--quiet"]) == 0
    monkeypatch.setattr(expand_mod, "code_version", real)
    capsys.readouterr()
    assert main(["study", "status", str(studies / "tiny.toml"), "--cache", str(cache)]) == 0
    out = capsys.readouterr().out
    line = next(ln for ln in out.splitlines() if ln.strip().startswith("sensing-optimal"))
    assert "0/2" in line and "2 stale" in line, out
    assert "moisac reproduce" in out and f"--only tiny" in out, out
    spec = load_study(studies / "tiny.toml").spec("quick")
    old = {d.name for d in (cache / "runs").iterdir()}
    assert main(["reproduce", "--studies", str(studies), "--cache", str(tmp_path / "cache"), "--out",
                 str(tmp_path / "figs"), "--quiet"]) == 0
    p = plan_study(spec, cache)
    assert len(p.done) == 2 and not p.pending and not ({r.key for r in p.done} & old)
    capsys.readouterr()
    assert main(["study", "status", str(studies / "tiny.toml"), "--cache", str(cache)]) == 0
    out = capsys.readouterr().out
    assert " stale" not in out and "run(s) stale" not in out and "2/2" in out, out


if __name__ == "__main__":
    _main(sys.argv[1:])
