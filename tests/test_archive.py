"""Archives (moisac.runner.archive): a study cache as two compact tables, read as a cache.

A tiny study (DDPG with training curves and evaluations during training, and the closed-form
sensing-optimal) is run into a cache, archived and read back: every result is the cache's (the training
curves to 7 significant digits), `study table` and `study plot` give the same output from both, the
archive is read-only, `study unpack` turns it back into a cache that `study run` finds complete, and an
edited or half-replaced archive is refused with exit 2 naming the file. Then one committed figure is
redrawn from its committed archive and compared with the committed PNG.
"""

from __future__ import annotations

import gzip
import json
import math
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from moisac.cli import main
from moisac.runner.archive import CURVE_DIGITS, Archive, ArchiveError, is_archive, write_archive
from moisac.runner.cache import Cache
from moisac.runner.schema import load_study
from moisac.runner.study import plan_study, run_study

ROOT = Path(__file__).resolve().parents[1]

TINY = """
title = "tiny"
methods = ["ddpg", "sensing-optimal"]
seeds = [0, 1]
metrics = ["return", "rate", "gain_db", "energy"]
[scenario]
"horizon.slots" = 3
[run]
episodes = 4
eval_episodes = 1
eval_every = 2
trajectory = true
[sweep.grid]
"scenario.bs.power_dbm" = [25, 30]
[plot]
kind = "lines"
x = "scenario.bs.power_dbm"
[profiles.quick]
hp = { hidden = 8, batch_size = 4, learning_starts = 3, buffer_size = 64, diffusion_steps = 2 }
"""


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """(study file, cache, archive) of the tiny study, run once for the module."""
    tmp = tmp_path_factory.mktemp("arc")
    f = tmp / "tiny.toml"
    f.write_text(textwrap.dedent(TINY))
    cache = tmp / "cache"
    run_study(load_study(f).spec("quick"), cache, progress=False)
    out, n = write_archive(cache, tmp / "archive")
    assert n == 8
    return f, cache, out


def _same(a, b, path: str, curve: bool = False) -> None:
    if isinstance(a, dict):
        assert isinstance(b, dict) and list(a) == list(b), path
        for k in a:
            _same(a[k], b[k], f"{path}.{k}", curve or k == "curve")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _same(x, y, f"{path}[{i}]", curve)
    elif isinstance(a, float) and not math.isnan(a):
        tol = 0.5 * 10 ** (1 - CURVE_DIGITS) if curve else 0.0
        assert type(b) in (float, int) and abs(a - b) <= tol * abs(a), (path, a, b)
    elif isinstance(a, float):
        assert isinstance(b, float) and math.isnan(b), path
    else:
        assert a == b and type(a) is type(b), (path, a, b)


def test_every_result_reads_back_from_the_archive(made):
    _, cache, out = made
    c, a = Cache(cache), Archive(out)
    keys = sorted(d.name for d in (cache / "runs").iterdir())
    assert sorted(a.keys()) == keys and is_archive(out) and not is_archive(cache)
    curves = 0
    for k in keys:
        old, new = c.read(k), a.read(k)
        _same(old, new, k)
        assert a.config(k) == (cache / "runs" / k / "config.json").read_text().strip()
        curves += len(old.get("curve") or [])
    assert curves == 4 * 4  # 4 DDPG runs of 4 episodes: the curves were archived, not dropped
    # pandas reads the tables as they are
    runs = pd.read_csv(out / "runs.csv")
    assert len(runs) == 8 and {"rate", "gain_db", "energy", "return", "config"} <= set(runs.columns)
    ser = pd.read_csv(out / "series.csv.gz")
    assert set(ser["series"]) == {"curve", "eval_curve", "trajectory"}


def test_archiving_is_deterministic(made, tmp_path):
    _, cache, out = made
    again, _ = write_archive(cache, tmp_path / "again")
    for name in ("runs.csv", "series.csv.gz"):
        assert (again / name).read_bytes() == (out / name).read_bytes(), name


def test_table_plot_and_status_read_an_archive_as_the_cache(made, tmp_path, capsys):
    f, cache, out = made
    for argv in (["study", "table", str(f)], ["study", "table", str(f), "--eval-curve"],
                 ["study", "table", str(f), "--runs"]):
        assert main([*argv, "--cache", str(cache)]) == 0
        want = capsys.readouterr().out
        assert main([*argv, "--cache", str(out)]) == 0
        assert capsys.readouterr().out == want and want.strip(), argv
    assert main(["study", "plot", str(f), "--cache", str(cache), "--out", str(tmp_path / "a")]) == 0
    assert main(["study", "plot", str(f), "--cache", str(out), "--out", str(tmp_path / "b")]) == 0
    capsys.readouterr()
    assert (tmp_path / "a" / "tiny.png").read_bytes() == (tmp_path / "b" / "tiny.png").read_bytes()
    assert main(["study", "status", str(f), "--cache", str(out)]) == 0
    assert "8/8 distinct runs done" in capsys.readouterr().out


def test_an_archive_is_read_only_and_unpacks_into_a_cache(made, tmp_path, capsys):
    f, _, out = made
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    # a run of a method the archive does not hold is refused, naming unpack; nothing is written there
    more = tmp_path / "more.toml"
    more.write_text(f.read_text().replace('methods = ["ddpg", "sensing-optimal"]',
                                          'methods = ["ddpg", "sensing-optimal", "random"]'))
    r = subprocess.run([sys.executable, "-m", "moisac", "study", "run", str(more), "--cache", str(out), "--quiet"],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 2 and "read-only archive" in r.stderr and "study unpack" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    cache = tmp_path / "cache"
    assert main(["study", "unpack", str(out), str(cache)]) == 0
    p = plan_study(load_study(f).spec("quick"), cache)
    assert len(p.done) == 8 and not p.pending  # nothing of the archive is recomputed
    assert main(["study", "unpack", str(out), str(cache)]) == 0
    assert "0 runs written" in capsys.readouterr().out


def _copy(out: Path, dst: Path) -> Path:
    dst.mkdir()
    for p in out.iterdir():
        (dst / p.name).write_bytes(p.read_bytes())
    return dst


def _refused(f: Path, arc: Path, *words: str) -> None:
    r = subprocess.run([sys.executable, "-m", "moisac", "study", "table", str(f), "--cache", str(arc)],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    for w in words:
        assert w in r.stderr, (w, r.stderr)


def test_an_edited_or_half_replaced_archive_is_refused(made, tmp_path):
    f, _, out = made
    # a result edited by hand: its config no longer hashes to its key
    bad = _copy(out, tmp_path / "edited")
    runs = pd.read_csv(bad / "runs.csv", dtype=str, keep_default_na=False)
    cfg = json.loads(runs.at[3, "config"])
    cfg["seed"] = 7
    runs.at[3, "config"] = json.dumps(cfg)
    runs.to_csv(bad / "runs.csv", index=False)
    _refused(f, bad, str(bad / "runs.csv"), "row 5", "hashes to")
    # a series file from another archive (or truncated)
    half = _copy(out, tmp_path / "half")
    blob = gzip.decompress((half / "series.csv.gz").read_bytes()).decode().splitlines()
    (half / "series.csv.gz").write_bytes(gzip.compress("\n".join(blob[:-3]).encode()))
    with pytest.raises(ArchiveError, match="SHA-256"):
        [Archive(half).read(k) for k in Archive(half).keys()]
    _refused(f, half, str(half / "series.csv.gz"), "SHA-256")
    # not a CSV at all
    junk = _copy(out, tmp_path / "junk")
    (junk / "runs.csv").write_bytes(b"\x00\xff not a table")
    _refused(f, junk, str(junk / "runs.csv"))


def test_archiving_what_is_not_a_cache_is_refused(made, tmp_path):
    _, _, out = made
    for src, why in ((out, "is an archive already"), (tmp_path / "nothing", "no runs/ folder")):
        r = subprocess.run([sys.executable, "-m", "moisac", "study", "archive", str(src), str(tmp_path / "o")],
                           capture_output=True, text=True, cwd=ROOT, timeout=300)
        assert r.returncode == 2 and why in r.stderr and "Traceback" not in r.stderr, r.stderr
        assert not (tmp_path / "o").exists()


def test_a_committed_figure_redraws_from_its_committed_table(tmp_path):
    """paper_figs/fig6_power.png (the quick profile's Fig. 6) is drawn again from the committed archive
    paper_figs/results/quick/fig6_power and compared with the committed PNG: the same size and, pixel by
    pixel, the same image (a tolerance for another matplotlib's antialiasing; a changed line moves far
    more pixels than it allows)."""
    import matplotlib.image as mpimg

    arc = ROOT / "paper_figs" / "results" / "quick" / "fig6_power"
    if not is_archive(arc):
        pytest.skip("paper_figs/results/quick/fig6_power is not committed")
    assert main(["study", "plot", "fig6_power", "--profile", "quick", "--cache", str(arc), "--stale",
                 "--out", str(tmp_path)]) == 0
    new = mpimg.imread(tmp_path / "fig6_power.png")
    old = mpimg.imread(ROOT / "paper_figs" / "fig6_power.png")
    assert new.shape == old.shape
    differ = np.abs(new - old).max(axis=-1) > 0.1
    assert differ.mean() < 0.002, f"{differ.mean():.2%} of the pixels differ"
