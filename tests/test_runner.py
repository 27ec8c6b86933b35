"""The study runner: schema checks, expansion, hashing, batching, caching, resume, results, figures, CLI."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from moisac.cli import main
from moisac.runner import expand as expand_mod
from moisac.runner import study as study_mod
from moisac.runner.expand import expand, group, unique
from moisac.runner.results import ci95, curves, load, summarize, trajectories
from moisac.runner.schema import load_study
from moisac.runner.study import plan_study, run_study
from solvers import api

ROOT = Path(__file__).resolve().parents[1]
TINY_HP = 'hp = { hidden = 8, learning_starts = 4, batch_size = 4, buffer_size = 200, f_min = 4, diffusion_steps = 2 }'

BASE = f"""
title = "tiny"
methods = ["ddpg", "sensing-optimal"]
seeds = [0, 1]
metrics = ["return", "rate", "gain_db", "energy"]
[scenario]
"horizon.slots" = 3
[run]
episodes = 2
eval_episodes = 1
[sweep.grid]
"scenario.bs.power_dbm" = [25, 30]
[plot]
kind = "lines"
x = "scenario.bs.power_dbm"
[profiles.quick]
{TINY_HP}
[profiles.paper]
run = {{ episodes = 4500 }}
"""


def write(tmp_path: Path, text: str, name: str = "tiny") -> Path:
    f = tmp_path / f"{name}.toml"
    f.write_text(textwrap.dedent(text))
    return f


def results_of(cache: Path, where: bool = True) -> dict[str, dict]:
    """Every done run's result; without `where` (the job and agent index that made it), only the numbers."""
    out = {d.name: json.loads((d / "result.json").read_text()) for d in sorted((cache / "runs").iterdir())
           if (d / "done").exists()}
    for r in out.values():
        r.pop("job_wall_s")  # a measurement of the machine, not a result
        if not where:
            del r["job"], r["agent"], r["job_runs"]
    return out


# ----------------------------------------------------------------------------------------------
# Schema
# ----------------------------------------------------------------------------------------------

BAD = [
    (("title = \"tiny\"", "title = \"tiny\"\nmetods = [\"ddpg\"]"), "metods"),
    (("episodes = 2", "episdes = 2"), "run.episdes"),
    (("episodes = 2", "episodes = \"two\""), "run.episodes"),
    (("methods = [\"ddpg\", \"sensing-optimal\"]", "methods = [\"ddpg\", \"gdmdpg\"]"), "methods[1]"),
    (("metrics = [\"return\", \"rate\"", "metrics = [\"return\", \"rat\""), "metrics[1]"),
    (("\"horizon.slots\" = 3", "\"horizon.slot\" = 3"), "scenario.horizon.slot"),
    (("\"horizon.slots\" = 3", "\"horizon.slots\" = 3.5"), "scenario.horizon.slots"),
    (("\"scenario.bs.power_dbm\" = [25, 30]", "\"scenario.bs.antenas\" = [2, 4]"), "sweep.grid.scenario.bs.antenas"),
    (("\"scenario.bs.power_dbm\" = [25, 30]", "\"scenario.bs.power_dbm\" = [25, \"x\"]"),
     "sweep.grid.scenario.bs.power_dbm[1]"),
    (("\"scenario.bs.power_dbm\" = [25, 30]", "\"hq.hidden\" = [8, 16]"), "sweep.grid.hq.hidden"),
    (("hidden = 8", "hiden = 8"), "profiles.quick.hp.hiden"),
    (("x = \"scenario.bs.power_dbm\"", "x = \"scenario.bs.antennas\""), "plot.x"),
    (("kind = \"lines\"", "kind = \"line\""), "plot.kind"),
    (("seeds = [0, 1]", "seeds = [0, \"1\"]"), "seeds[1]"),
    (("episodes = 4500", "episodes = 0"), "profiles.paper.run.episodes"),
    (("[plot]", "[plot\n"), "<toml>"),
]


@pytest.mark.parametrize("edit,key", BAD, ids=[k for _, k in BAD])
def test_schema_error_names_file_and_key_exits_2_and_writes_nothing(edit, key, tmp_path, capsys):
    old, new = edit
    assert old in BASE
    f = write(tmp_path, BASE.replace(old, new, 1))
    cache = tmp_path / "cache"
    for verb in (["study", "run", str(f), "--cache", str(cache)], ["study", "run", str(f), "--dry-run"]):
        assert main(verb) == 2
        err = capsys.readouterr().err
        assert str(f) in err and key in err and ("expected" in err or "did you mean" in err) and "Traceback" not in err
        assert len(err.strip().splitlines()) == 1
    assert not cache.exists() and not (tmp_path / "results").exists()


def test_schema_error_from_the_command_line_has_no_traceback(tmp_path):
    f = write(tmp_path, BASE.replace("\"horizon.slots\" = 3", "\"bs.antenas\" = 3"))
    r = subprocess.run([sys.executable, "-m", "moisac", "study", "run", str(f)], capture_output=True, text=True,
                       cwd=tmp_path, timeout=120)
    assert r.returncode == 2 and "scenario.bs.antenas" in r.stderr and str(f) in r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "results").exists()


def test_every_study_file_validates_and_quick_is_small():
    from moisac.runner.schema import study_files

    files = study_files(ROOT / "studies")
    names = {f.stem for f in files}
    assert {"fig3_methods", "fig4a_learning_rate", "fig4b_noise_schedule", "fig5_convergence", "fig6_power",
            "fig7_height", "fig8_antennas", "fig9_weights", "fig10_trajectory", "pareto"} <= names
    for f in files:
        st = load_study(f)
        assert {"quick", "paper"} <= set(st.profiles), f
        q, p = st.spec("quick"), st.spec("paper")
        assert p.run["episodes"] == 4500 and p.scenario.get("horizon.slots", 100) == 100
        assert q.run["episodes"] * q.scenario["horizon.slots"] <= 2000 and len(q.seeds) == 3
        assert expand(q)


# ----------------------------------------------------------------------------------------------
# Expansion, hashing, grouping
# ----------------------------------------------------------------------------------------------


def test_expansion_counts_grid_zip_and_dedup(tmp_path, capsys):
    f = write(tmp_path, BASE.replace('"scenario.bs.power_dbm" = [25, 30]',
                                     '"scenario.bs.power_dbm" = [25, 30, 35]\n"scenario.uav.altitude" = [30, 50]'))
    spec = load_study(f).spec("quick")
    assert len(spec.points()) == 6 and len(expand(spec)) == 2 * 6 * 2
    f = write(tmp_path, BASE.replace('[sweep.grid]\n"scenario.bs.power_dbm" = [25, 30]',
                                     '[sweep.grid]\n"scenario.bs.power_dbm" = [25, 30]\n[sweep.zip]\n'
                                     '"scenario.uav.altitude" = [30, 50, 70]\n"hp.hidden" = [8, 16, 8]'))
    spec = load_study(f).spec("quick")
    pts = spec.points()
    assert len(pts) == 2 * 3 and pts[1] == {"scenario.bs.power_dbm": 25, "scenario.uav.altitude": 50, "hp.hidden": 16}
    runs = expand(spec)
    assert len(runs) == 2 * 6 * 2
    # the hidden width means nothing to sensing-optimal: points 0 and 2 of the zip are one run for it
    so = [r for r in unique(runs) if r.method == "sensing-optimal"]
    assert len(so) == 2 * 3 * 2
    bars = BASE.replace('kind = "lines"\nx = "scenario.bs.power_dbm"', 'kind = "bars"')
    f = write(tmp_path, bars.replace('"scenario.bs.power_dbm" = [25, 30]', 'lr = [1e-3, 5e-4, [1e-4, 2e-4]]'))
    runs = expand(load_study(f).spec("quick"))
    assert len(runs) == 2 * 3 * 2 and len(unique(runs)) == 3 * 2 + 2
    assert {(r.hp_dict["actor_lr"], r.hp_dict["critic_lr"]) for r in runs if r.method == "ddpg"} == \
        {(1e-3, 1e-3), (5e-4, 5e-4), (1e-4, 2e-4)}
    bad = write(tmp_path, bars.replace('[sweep.grid]\n"scenario.bs.power_dbm" = [25, 30]',
                                       '[sweep.zip]\nlr = [1e-3, 5e-4]\nschedule = ["vp"]'), "badzip")
    assert main(["study", "run", str(bad), "--dry-run"]) == 2
    assert "sweep.zip" in capsys.readouterr().err


def test_hash_is_stable_and_sensitive(tmp_path, monkeypatch):
    spec = load_study(write(tmp_path, BASE)).spec("quick")
    keys = [r.key for r in expand(spec)]
    assert keys == [r.key for r in expand(load_study(write(tmp_path, BASE)).spec("quick"))]
    assert len(set(keys)) == len(keys)
    # the same config written differently, and things that do not change numbers: same keys
    same = BASE.replace("[25, 30]", "[25.0, 30.0]").replace('title = "tiny"', 'title = "other"').replace(
        'kind = "lines"', 'kind = "bars"').replace("[profiles.paper]", '[profiles.paper]\nseeds = [7]')
    assert keys == [r.key for r in expand(load_study(write(tmp_path, same, "renamed")).spec("quick"))]
    # in another process too
    code = ("from moisac.runner.schema import load_study; from moisac.runner.expand import expand; "
            f"print(' '.join(r.key for r in expand(load_study({str(tmp_path / 'tiny.toml')!r}).spec('quick'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120).stdout.split()
    assert out == keys
    # everything that changes numbers changes the key
    for old, new in [("seeds = [0, 1]", "seeds = [0, 2]"), ("episodes = 2", "episodes = 3"),
                     ("eval_episodes = 1", "eval_episodes = 2"), ('"horizon.slots" = 3', '"horizon.slots" = 4'),
                     ("[25, 30]", "[25, 31]"), ("hidden = 8", "hidden = 9")]:
        other = [r.key for r in expand(load_study(write(tmp_path, BASE.replace(old, new), "o")).spec("quick"))]
        changed = {a for a, b in zip(keys, other) if a != b}
        assert changed, (old, new)
    ddpg = [r for r in expand(spec) if r.method == "ddpg"]
    other = [r for r in expand(load_study(write(tmp_path, BASE.replace("hidden = 8", "hidden = 9"), "o")).spec("quick"))]
    assert all(a.key != b.key for a, b in zip(ddpg, other[:len(ddpg)]))
    assert [r.key for r in other[len(ddpg):]] == keys[len(ddpg):]  # sensing-optimal has no hyperparameters
    cfg = json.loads(ddpg[0].config)
    assert cfg["version"] == expand_mod.code_version("ddpg") and cfg["hp"]["hidden"] == 8 and cfg["seed"] == 0
    monkeypatch.setattr(expand_mod, "code_version", lambda fam: "changed")
    assert not set(keys) & {r.key for r in expand(spec)}


def test_code_version_ignores_comments_and_docstrings(tmp_path):
    a, b = tmp_path / "a.py", tmp_path / "b.py"
    a.write_text('"""doc"""\ndef f(x):\n    """doc"""\n    return x + 1  # note\n')
    b.write_text('def f(x):\n\n    return (x +\n            1)\n')
    assert expand_mod._normalised_source(a) == expand_mod._normalised_source(b)
    b.write_text('def f(x):\n    return x + 2\n')
    assert expand_mod._normalised_source(a) != expand_mod._normalised_source(b)


def test_grouping_into_batched_jobs(tmp_path):
    text = BASE.replace('methods = ["ddpg", "sensing-optimal"]', 'methods = ["ddpg", "sac", "ao-greedy"]').replace(
        '"scenario.bs.power_dbm" = [25, 30]', '"scenario.bs.power_dbm" = [25, 30]\n"scenario.bs.antennas" = [2, 4]\nlr = [1e-3, 5e-4]')
    spec = load_study(write(tmp_path, text)).spec("quick")
    runs = expand(spec)
    plans = group(runs)
    drl = [p for p in plans if p.family == "drl"]
    # per DRL method: one job per antenna count (shape), holding both powers, both lrs and both seeds
    assert sorted((p.method, len(p.runs), p.runs[0].scenario.M) for p in drl) == \
        [("ddpg", 8, 2), ("ddpg", 8, 4), ("sac", 8, 2), ("sac", 8, 4)]
    job = drl[0].job()
    assert job.lrs is not None and len(set(job.lrs)) == 2 and job.schedules is None and len(job.seeds) == 8
    assert {sc.bs.power_dbm for sc in job.scenarios} == {25.0, 30.0}
    # the convex runs (lr does not matter to them) are 2 x 2 x 2 distinct runs
    conv = [p for p in plans if p.family == "convex"]
    assert sum(len(p.runs) for p in conv) == 8 and len(group(runs, workers=2)) == len(plans) + 2
    assert [len(p.runs) for p in group(runs, max_agents=3) if p.method == "ddpg"] == [3, 3, 2, 3, 3, 2]
    # only what is not done is submitted
    assert sum(len(p.runs) for p in group(runs[1:4])) == 3


# ----------------------------------------------------------------------------------------------
# Running: caching, resume after a kill
# ----------------------------------------------------------------------------------------------


@pytest.fixture
def counting(monkeypatch):
    calls = []
    real = api.run

    def run(job, out, progress=True):
        calls.append((job.method, len(job.seeds)))
        return real(job, out, progress=False)

    monkeypatch.setattr(api, "run", run)
    return calls


def test_second_run_computes_nothing(tmp_path, counting):
    spec = load_study(write(tmp_path, BASE)).spec("quick")
    s = run_study(spec, tmp_path / "c", progress=False)
    assert (s.total, s.cached, s.computed, s.failed) == (8, 0, 8, [])
    assert sorted(counting) == [("ddpg", 4), ("sensing-optimal", 4)]
    d = tmp_path / "c" / "runs" / expand(spec)[0].key
    assert {p.name for p in d.iterdir()} == {"config.json", "result.json", "done"}
    assert json.loads((d / "config.json").read_text())["method"] == "ddpg"
    counting.clear()
    s = run_study(spec, tmp_path / "c", progress=False)
    assert (s.cached, s.computed, counting) == (8, 0, [])
    # one more seed: only its runs are computed, as one batch per method
    more = load_study(write(tmp_path, BASE.replace("seeds = [0, 1]", "seeds = [0, 1, 2]"))).spec("quick")
    s = run_study(more, tmp_path / "c", progress=False)
    assert (s.cached, s.computed) == (8, 4) and sorted(counting) == [("ddpg", 2), ("sensing-optimal", 2)]


STUDY3 = BASE.replace('methods = ["ddpg", "sensing-optimal"]', 'methods = ["ddpg", "sac", "sensing-optimal", "random"]')


def test_resume_after_simulated_crash_equals_uninterrupted(tmp_path, monkeypatch, counting):
    spec = load_study(write(tmp_path, STUDY3)).spec("quick")
    run_study(spec, tmp_path / "full", progress=False)
    full = results_of(tmp_path / "full")
    assert len(full) == 16

    # crash 1: between two run writes of a finished job (the job's rows are on disk in job.json)
    real = study_mod.Cache.write_run
    n = {"writes": 0}

    def flaky(self, key, cfg, res):
        n["writes"] += 1
        if n["writes"] == 6:
            raise KeyboardInterrupt("killed")
        real(self, key, cfg, res)

    monkeypatch.setattr(study_mod.Cache, "write_run", flaky)
    with pytest.raises(KeyboardInterrupt):
        run_study(spec, tmp_path / "part", progress=False)
    monkeypatch.setattr(study_mod.Cache, "write_run", real)
    assert len(results_of(tmp_path / "part")) == 5
    counting.clear()
    # crash 2: after the next job
    def stop(jp):
        raise KeyboardInterrupt("killed")

    with pytest.raises(KeyboardInterrupt):
        run_study(spec, tmp_path / "part", progress=False, on_job=stop)
    assert len(counting) == 1
    counting.clear()
    s = run_study(spec, tmp_path / "part", progress=False)
    assert s.recovered == 0 and s.cached == 12 and s.computed == 4 and len(counting) == 1
    assert results_of(tmp_path / "part") == full
    # recovered runs: nothing recomputed
    part2 = tmp_path / "part2"
    monkeypatch.setattr(study_mod.Cache, "write_run", flaky)
    n["writes"] = 0
    with pytest.raises(KeyboardInterrupt):
        run_study(spec, part2, progress=False)
    monkeypatch.setattr(study_mod.Cache, "write_run", real)
    counting.clear()
    s = run_study(spec, part2, progress=False)
    assert s.recovered == 3 and s.computed == 8 and len(counting) == 2
    assert results_of(part2) == full


@pytest.mark.parametrize("workers", [1, 2])
def test_kill_9_mid_study_resumes_to_identical_results(workers, tmp_path):
    f = write(tmp_path, STUDY3.replace("episodes = 2", "episodes = 6").replace("seeds = [0, 1]", "seeds = [0, 1, 2]"))
    cmd = [sys.executable, "-m", "moisac", "study", "run", str(f), "--quiet", "--workers", str(workers)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    full = tmp_path / "full"
    assert subprocess.run(cmd + ["--cache", str(full)], env=env, capture_output=True, timeout=300).returncode == 0
    part = tmp_path / "part"
    p = subprocess.Popen(cmd + ["--cache", str(part)], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    t0 = time.time()
    while time.time() - t0 < 120 and p.poll() is None and not list((part / "runs").glob("*/done")):
        time.sleep(0.02)
    killed = p.poll() is None
    p.send_signal(signal.SIGKILL)
    p.wait()
    assert killed, "the study finished before it could be killed"
    n_before = len(results_of(part))
    assert 0 < n_before < len(results_of(full))
    r = subprocess.run(cmd + ["--cache", str(part)], env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and f"{n_before} cached" in r.stdout
    # the same numbers; the pending runs may be cut into other jobs than in the uninterrupted study
    assert results_of(part, where=False) == results_of(full, where=False)


def test_process_pool_equals_inline(tmp_path):
    spec = load_study(write(tmp_path, STUDY3)).spec("quick")
    run_study(spec, tmp_path / "inline", progress=False)
    s = run_study(spec, tmp_path / "pool", workers=2, progress=False)
    assert s.computed == 16 and not s.failed
    # the non-learning runs are cut into one job per worker: other job folders, the same numbers
    assert results_of(tmp_path / "pool", where=False) == results_of(tmp_path / "inline", where=False)


def test_ray_backend_equals_inline(tmp_path):
    ray = pytest.importorskip("ray")
    spec = load_study(write(tmp_path, BASE)).spec("quick")
    run_study(spec, tmp_path / "inline", progress=False)
    try:
        s = run_study(spec, tmp_path / "ray", workers=2, backend="ray", progress=False)
    finally:
        ray.shutdown()
    assert s.computed == 8 and not s.failed
    assert results_of(tmp_path / "ray", where=False) == results_of(tmp_path / "inline", where=False)


# ----------------------------------------------------------------------------------------------
# Results and figures
# ----------------------------------------------------------------------------------------------


def test_ci95_is_student_t():
    from scipy import stats

    assert ci95([1.0, 2.0, 3.0]) == pytest.approx(stats.t.ppf(0.975, 2) * 1.0 / math.sqrt(3))
    assert ci95([1.0, 2.0, 3.0]) == pytest.approx(2.4841, abs=1e-4)
    assert math.isnan(ci95([1.0]))
    import pandas as pd

    df = pd.DataFrame({"method": ["a"] * 3 + ["b"] * 2, "family": "drl", "x": [1, 1, 1, 2, 2],
                       "seed": [0, 1, 2, 0, 1], "rate": [1.0, 2.0, 3.0, 5.0, 5.0]})
    s = summarize(df, metrics=["rate"])
    assert list(s.columns) == ["method", "x", "n", "rate", "rate_ci"]
    assert s["rate"].tolist() == [2.0, 5.0] and s["rate_ci"].tolist() == pytest.approx([2.4841, 0.0], abs=1e-4)


def test_results_dataframe_and_csv(tmp_path, capsys):
    import moisac.runner.results

    f = write(tmp_path, BASE)
    cache = tmp_path / "c"
    assert main(["study", "run", str(f), "--cache", str(cache), "--quiet"]) == 0
    df = moisac.runner.results.load(f, profile="quick", cache=cache)
    assert len(df) == 8 and df["done"].all()
    assert {"method", "scenario.bs.power_dbm", "seed", "rate", "gain_db", "energy", "return", "penalties"} <= set(df)
    assert np.isfinite(df[["rate", "gain_db", "energy", "return"]].to_numpy()).all()
    so = df[df["method"] == "sensing-optimal"]
    assert (so.groupby("scenario.bs.power_dbm")["gain_db"].mean().diff().dropna() > 4.9).all()  # +5 dB power
    c = moisac.runner.results.curves(f, cache=cache)
    assert len(c) == 4 * 2 and set(c["episode"]) == {0, 1}  # DRL runs x episodes
    s = moisac.runner.results.summarize(df)
    assert len(s) == 4 and (s["n"] == 2).all() and "rate_ci" in s
    capsys.readouterr()
    assert main(["study", "table", str(f), "--cache", str(cache), "--csv", str(tmp_path / "t.csv")]) == 0
    import pandas as pd

    t = pd.read_csv(tmp_path / "t.csv")
    assert len(t) == 4 and "gain_db_ci" in t
    assert main(["study", "status", str(f), "--cache", str(cache)]) == 0
    assert "8/8" in capsys.readouterr().out
    pend = load(f, cache=tmp_path / "empty", include_pending=True)
    assert len(pend) == 8 and not pend["done"].any()


@pytest.mark.parametrize("kind,extra", [
    ("lines", 'x = "scenario.bs.power_dbm"'), ("bars", ""), ("curves", 'hue = "method"'), ("pareto", ""),
    ("trajectory", 'x = "scenario.uav.start"'),
])
def test_tiny_study_end_to_end_png_and_pdf(kind, extra, tmp_path, capsys):
    text = BASE.replace('kind = "lines"\nx = "scenario.bs.power_dbm"', f'kind = "{kind}"\n{extra}')
    if kind == "trajectory":
        text = text.replace('"scenario.bs.power_dbm" = [25, 30]', '"scenario.uav.start" = [[0.0, 300.0], [300.0, 0.0]]')
        text = text.replace("eval_episodes = 1", "eval_episodes = 1\ntrajectory = true")
    f = write(tmp_path, text)
    cache, out = tmp_path / "c", tmp_path / "figs"
    assert main(["study", "run", str(f), "--cache", str(cache), "--quiet"]) == 0
    assert main(["study", "plot", str(f), "--cache", str(cache), "--out", str(out)]) == 0
    for ext in ("png", "pdf"):
        p = out / f"tiny.{ext}"
        assert p.is_file() and p.stat().st_size > 1000
    from PIL import Image

    w, h = Image.open(out / "tiny.png").size
    assert w / 300 <= 7.16 + 0.5
    if kind == "trajectory":
        tr = trajectories(f, cache=cache)
        assert len(tr) == 2 * 2 * 2 * 4  # methods x starts x seeds x (start + 3 slots)
        first = tr[tr["t"] == 0]
        assert {(round(x), round(y)) for x, y in zip(first["x"], first["y"])} == {(0, 300), (300, 0)}


def test_help_and_dry_run(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["study", "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert all(v in out for v in ("run", "status", "plot", "--dry-run"))
    with pytest.raises(SystemExit):
        main(["reproduce", "--help"])
    assert "every study" in capsys.readouterr().out.lower()
    f = write(tmp_path, BASE)
    cache = tmp_path / "c"
    assert main(["study", "run", str(f), "--dry-run", "--cache", str(cache)]) == 0
    out = capsys.readouterr().out
    assert "8 runs" in out and "2 batched job(s)" in out and out.count(" run ") == 8
    assert not cache.exists()
    assert main(["reproduce", "--dry-run", "--results", str(tmp_path / "r")]) == 0
    assert "fig6_power" in capsys.readouterr().out and not (tmp_path / "r").exists()


def test_results_of_an_older_code_version_are_used_only_when_asked(tmp_path, monkeypatch, capsys):
    f = write(tmp_path, BASE)
    spec = load_study(f).spec("quick")
    cache = tmp_path / "c"
    run_study(spec, cache, progress=False)
    real = expand_mod.code_version
    monkeypatch.setattr(expand_mod, "code_version", lambda fam: real(fam) + "-edited")
    assert load(spec, cache=cache).empty and len(plan_study(spec, cache).pending) == 8
    old = load(spec, cache=cache, stale=True)
    assert len(old) == 8 and old["stale"].all()
    assert main(["study", "plot", str(f), "--cache", str(cache), "--out", str(tmp_path / "figs")]) == 1
    assert "--stale" in capsys.readouterr().err
    assert main(["study", "plot", str(f), "--cache", str(cache), "--out", str(tmp_path / "figs"), "--stale"]) == 0
    assert (tmp_path / "figs" / "tiny.pdf").is_file()


# ----------------------------------------------------------------------------------------------
# Shared profiles (studies/profiles.toml) and extends
# ----------------------------------------------------------------------------------------------

SHARED = """
[quick]
hp = { hidden = 8, learning_starts = 4, batch_size = 4, buffer_size = 200, f_min = 4, diffusion_steps = 2 }
[paper]
run = { episodes = 4500 }
"""

NO_PROFILES = BASE[:BASE.index("[profiles.quick]")]


def test_shared_profiles_equal_the_pasted_ones(tmp_path):
    """A study that takes its profiles from profiles.toml beside it resolves to the same spec (and the
    same keys) as one that pastes them; its own [profiles.<name>] is merged over the shared one."""
    pasted = load_study(write(tmp_path, BASE))
    shared_dir = tmp_path / "shared"
    shared_dir.mkdir()
    (shared_dir / "profiles.toml").write_text(textwrap.dedent(SHARED))
    f = write(shared_dir, NO_PROFILES)
    st = load_study(f)
    assert st.profiles == ("quick", "paper")
    for p in ("quick", "paper"):
        a, b = pasted.spec(p), st.spec(p)
        assert {**vars(a), "path": ""} == {**vars(b), "path": ""}
        assert [r.key for r in expand(a)] == [r.key for r in expand(b)]
    # a study's own profile of a shared name is merged over it; extends starts a new one from another
    f.write_text(f.read_text() + '[profiles.quick]\nhp = { hidden = 16 }\n[profiles.long]\nextends = "quick"\n'
                                 'run = { episodes = 20 }\nseeds = [5]\n')
    st = load_study(f)
    assert st.profiles == ("quick", "paper", "long")
    q, long = st.spec("quick"), st.spec("long")
    assert q.hp["hidden"] == 16 and q.hp["batch_size"] == 4 and q.run["episodes"] == 2
    assert long.hp == q.hp and long.run["episodes"] == 20 and long.run["eval_episodes"] == 1 and long.seeds == (5,)
    # the shared file is not a study: reproduce and the study list skip it
    from moisac.runner.schema import study_files

    assert study_files(shared_dir) == [f]


@pytest.mark.parametrize("shared,extra,key,where", [
    (SHARED.replace("hidden = 8", "hiden = 8"), "", "quick.hp.hiden", "profiles.toml"),
    (SHARED.replace("episodes = 4500", "episodes = 0"), "", "paper.run.episodes", "profiles.toml"),
    (SHARED, '[profiles.quick]\nhp = { hiden = 8 }\n', "profiles.quick.hp.hiden", "tiny.toml"),
    (SHARED, '[profiles.long]\nextends = "quik"\n', "profiles.long.extends", "tiny.toml"),
    (SHARED, '[profiles.a]\nextends = "b"\n[profiles.b]\nextends = "a"\n', "extends", "tiny.toml"),
])
def test_bad_shared_profiles_name_their_file_and_key(shared, extra, key, where, tmp_path, capsys):
    (tmp_path / "profiles.toml").write_text(textwrap.dedent(shared))
    f = write(tmp_path, NO_PROFILES + extra)
    assert main(["study", "run", str(f), "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert key in err and where in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert main(["study", "run", str(tmp_path / "profiles.toml"), "--dry-run"]) == 2
    assert "shared profiles" in capsys.readouterr().err


def test_the_repository_studies_share_their_profiles():
    """quick, paper and converge are defined once (studies/profiles.toml), not pasted into each study."""
    from moisac.runner.schema import study_files

    shared = (ROOT / "studies" / "profiles.toml").read_text()
    assert all(f"[{p}]" in shared for p in ("quick", "paper", "converge"))
    for f in study_files(ROOT / "studies"):
        st = load_study(f)
        assert {"quick", "paper", "converge"} <= set(st.profiles), f
        assert "episodes = 4500" not in f.read_text() and "hidden = 64" not in f.read_text(), f


def test_table_eval_curve_is_the_learning_curve(tmp_path, capsys):
    """`study table --eval-curve`: the evaluations during training, per method and episode, with the training
    slots (episode x T) beside them; equal to the mean of the runs' own eval_curve rows. A profile that does
    not evaluate during training is a usage error (exit 2) naming the field."""
    import pandas as pd

    import moisac.runner.results

    f = write(tmp_path, BASE.replace("episodes = 2\n", "episodes = 4\neval_every = 2\n"))
    cache = tmp_path / "c"
    assert main(["study", "run", str(f), "--cache", str(cache), "--quiet"]) == 0
    capsys.readouterr()
    assert main(["study", "table", str(f), "--cache", str(cache), "--eval-curve", "--csv", str(tmp_path / "e.csv")]) == 0
    t = pd.read_csv(tmp_path / "e.csv")
    assert set(t["method"]) == {"ddpg"}  # only the methods that train have a learning curve
    assert sorted(set(t["episode"])) == [2, 4] and (t["slots"] == 3 * t["episode"]).all() and (t["n"] == 2).all()
    assert len(t) == 2 * 2  # two power levels x two evaluations
    runs = moisac.runner.results.eval_table(f, cache=cache, runs=True)
    row = t[(t["episode"] == 4) & (t["scenario.bs.power_dbm"] == 30)].iloc[0]
    by_hand = [r["rate"] for d in sorted((cache / "runs").iterdir())
               for res in [json.loads((d / "result.json").read_text())] if res["method"] == "ddpg"
               and dict(res["point"])["scenario.bs.power_dbm"] == 30
               for r in res["eval_curve"] if r["episode"] == 4]
    assert len(by_hand) == 2 and row["rate"] == pytest.approx(np.mean(by_hand))
    assert len(runs) == 2 * 2 * 2 and set(runs["slots"]) == {6, 12}
    g = write(tmp_path, BASE, name="noeval")
    r = subprocess.run([sys.executable, "-m", "moisac", "study", "table", str(g), "--cache", str(cache),
                        "--eval-curve"], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 2 and "run.eval_every" in r.stderr and "noeval.toml" in r.stderr
    assert "Traceback" not in r.stderr


def test_the_committed_converge_caches_are_runs_of_their_study():
    """paper_figs/results/converge/<study>/ keeps the converge-profile results the docs cite, as an archive.
    Each run there is intact (its config hashes to its key, its result names it, its final evaluation is
    finite) and is a run of that study's converge profile: its config, the code version aside, is one the
    runner plans for `--profile converge` (so `--stale` finds it if the solver code has changed since)."""
    from moisac.runner.archive import Archive, is_archive
    from moisac.runner.expand import base_key, run_key

    root = ROOT / "paper_figs" / "results" / "converge"
    caches = sorted(d for d in root.iterdir() if is_archive(d)) if root.is_dir() else []
    if not caches:
        pytest.skip("no committed converge archive")
    for cache in caches:
        spec = load_study(ROOT / "studies" / f"{cache.name}.toml").spec("converge")
        planned = {r.base_key: r for r in plan_study(spec, cache).runs}
        a = Archive(cache)
        assert a.keys(), cache
        for key, text, res in a.runs():
            cfg = json.loads(text)
            d = f"{cache} run {key}"
            assert run_key(cfg) == key == res["key"], d
            r = planned.get(base_key(cfg))
            assert r is not None, f"{d}: not a run of {cache.name} --profile converge"
            assert (res["method"], res["seed"]) == (r.method, r.seed), d
            assert all(math.isfinite(res["eval"][m]) for m in ("rate", "gain_db", "energy")), d
            # a reference search's row is a front point picked for the weight, not an episode: no return
            assert math.isfinite(res["eval"]["return"]) != (api.method(r.method).family == "reference"), d
            if spec.run["eval_every"] and r.episodes:
                assert [e["episode"] for e in res["eval_curve"]] == list(
                    range(spec.run["eval_every"], r.episodes + 1, spec.run["eval_every"])), d


def test_run_methods_computes_only_those_with_the_whole_profiles_keys(tmp_path, capsys):
    f = write(tmp_path, BASE)
    cache = tmp_path / "c"
    assert main(["study", "run", str(f), "--cache", str(cache), "--methods", "sensing-optimal", "--quiet"]) == 0
    capsys.readouterr()
    whole = plan_study(load_study(f).spec("quick"), cache)
    done = {r.key for r in whole.done}
    assert done and done == {r.key for r in whole.unique if r.method == "sensing-optimal"}
    assert {d.name for d in (cache / "runs").iterdir()} == done
    assert main(["study", "run", str(f), "--cache", str(cache), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert f"{len(done)} done" in out and "ddpg" in out and "sensing-optimal " not in out
    assert main(["study", "run", str(f), "--cache", str(cache), "--methods", "ddpg,sac", "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert "--methods" in err and "Traceback" not in err and "ddpg, sensing-optimal" in err


def test_run_jobs_computes_only_the_named_jobs_and_rejects_an_unknown_key(tmp_path, capsys):
    f = write(tmp_path, BASE)
    cache = tmp_path / "c"
    spec = load_study(f).spec("quick")
    plans = group(plan_study(spec, cache).pending, spec.run["max_agents"], 1)
    assert len(plans) >= 2
    pick = next(jp for jp in plans if jp.method == "sensing-optimal")
    other = next(jp for jp in plans if jp is not pick)
    assert main(["study", "run", str(f), "--cache", str(cache), "--dry-run", "--jobs", pick.key]) == 0
    out = capsys.readouterr().out
    assert f"job {pick.key}" in out and sum(line.lstrip().startswith("job ") for line in out.splitlines()) == 1
    assert main(["study", "run", str(f), "--cache", str(cache), "--jobs", pick.key, "--quiet"]) == 0
    capsys.readouterr()
    after = plan_study(spec, cache)
    assert {r.key for r in after.done} == {r.key for r in pick.runs}
    # a key that is not a pending job (a typo, or a job now done) is a clear error, exit 2, nothing computed
    for bad in ("deadbeefdeadbeef", pick.key):
        assert main(["study", "run", str(f), "--cache", str(cache), "--jobs", bad, "--quiet"]) == 2
        err = capsys.readouterr().err
        listed = err.split("lists them): ")[1].split(", got ")[0].split(", ")
        assert "--jobs" in err and "Traceback" not in err and other.key in listed and pick.key not in listed
    assert {d.name for d in (cache / "runs").iterdir()} == {r.key for r in pick.runs}


def test_run_max_agents_recuts_the_jobs_and_keeps_the_run_keys(tmp_path, capsys):
    f = write(tmp_path, BASE)
    cache = tmp_path / "c"
    spec = load_study(f).spec("quick")
    pending = plan_study(spec, cache).pending
    whole = [jp for jp in group(pending, spec.run["max_agents"], 1) if jp.method == "ddpg"]
    assert len(whole) == 1 and len(whole[0].runs) == 4  # 2 seeds x 2 powers in one batched job
    assert main(["study", "run", str(f), "--cache", str(cache), "--dry-run", "--max-agents", "1"]) == 0
    out = capsys.readouterr().out
    jobs = [line.split() for line in out.splitlines() if line.lstrip().startswith("job ")]
    ddpg = [j for j in jobs if j[2] == "ddpg"]
    assert len(ddpg) == 4 and all(j[3] == "K=1" for j in ddpg)
    listed = {line.split()[1] for line in out.splitlines() if line.lstrip().startswith("run ")}
    assert {r.key for r in whole[0].runs} <= listed  # the same runs, cut into four jobs
    one = ddpg[0][1]
    assert one not in {jp.key for jp in whole}
    # the job key of a K = 1 job is only known with the same --max-agents
    assert main(["study", "run", str(f), "--cache", str(cache), "--jobs", one, "--quiet"]) == 2
    err = capsys.readouterr().err  # naming only what was set: no "max_agents 0" (issue 38)
    assert "--jobs" in err and "max_agents 0" not in err and "] (`study run --dry-run` with the same flags" in err
    assert main(["study", "run", str(f), "--cache", str(cache), "--jobs", one, "--max-agents", "1", "--quiet"]) == 0
    capsys.readouterr()
    assert len(plan_study(spec, cache).done) == 1
    for bad in ("0", "-2"):
        assert main(["study", "run", str(f), "--cache", str(cache), "--dry-run", "--max-agents", bad]) == 2
        err = capsys.readouterr().err
        assert "--max-agents" in err and "Traceback" not in err
