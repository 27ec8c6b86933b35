"""A study's results as two compact tables that pandas reads: the form committed to paper_figs/.

A study cache (`moisac.runner.cache`) keeps one folder per run with its config and result as JSON; the
converge caches of three studies came to 1,000 files and 127 MB, most of it the per-episode training
curves spelled out as JSON. An archive holds the same runs in two files:

    <archive>/runs.csv        one row per run: key, base_key, method, family, seed, the sweep point
                              (``point``, JSON), the final evaluation (one column per metric: episode,
                              return, rate, gain_db, energy, penalties, rate_bound, gain_bound_db), the
                              job it was made in (job, agent, job_runs, job_wall_s), ``written`` (when
                              the run was written, to pick the newest of two runs of one config),
                              ``layout`` (JSON: the fields of its curves and the length of its lists) and
                              ``config`` (the run's resolved config, the text its key is the hash of);
    <archive>/series.csv.gz   one row per point of a run's lists: key, series ("curve": training
                              episodes; "eval_curve": greedy evaluations during training; "trajectory":
                              UAV positions x, y, z; "front": a reference front's rate, gain_db, energy),
                              i (the row's index in its list) and the values.

    pd.read_csv("paper_figs/results/converge/fig3_methods/runs.csv")          # the per-run table
    pd.read_csv("paper_figs/results/converge/fig3_methods/series.csv.gz")     # every curve

Every number is kept exactly (written as Python's shortest repr, read back with
``float_precision="round_trip"``) except the training curves ("curve"), which are rounded to 7
significant digits (`CURVE_DIGITS`, about float32's precision): they are 90% of the data and only drawn.
runs.csv records the SHA-256 of the series file it was written with (column ``series_sha256``), and each
run's config must hash to its key, so an archive that was edited, truncated or half-replaced is refused
(`ArchiveError`, naming the file and the row) rather than read.

`Archive` is a read-only cache: the results API (`results.load`, `curves`, ...), `study table`,
`study plot` and `study status` read an archive folder given as ``--cache`` as they read a cache.
`write_archive` makes one from a cache (``moisac study archive CACHE OUT``) and `unpack` turns one back
into a cache that `study run` extends (``moisac study unpack ARCHIVE CACHE``) without recomputing a run.
"""

from __future__ import annotations

import gzip
import hashlib
import io
import json
import math
from pathlib import Path
from typing import Any, Iterator

from moisac.atomic import atomic_write
from moisac.scenario import ConfigError

from .cache import Broken, Cache
from .expand import base_key, run_key

__all__ = ["Archive", "ArchiveError", "write_archive", "unpack", "is_archive", "open_cache", "RUNS", "SERIES",
           "CURVE_DIGITS"]

RUNS, SERIES = "runs.csv", "series.csv.gz"
CURVE_DIGITS = 7
EVAL_FIELDS = ("episode", "return", "rate", "gain_db", "energy", "penalties", "rate_bound", "gain_bound_db")
JOB_FIELDS = ("job", "agent", "job_runs", "job_wall_s")
LIST_FIELDS = ("curve", "eval_curve", "trajectory", "front")
XYZ = ("x", "y", "z")
FRONT = ("rate", "gain_db", "energy")
RESULT_FIELDS = {"key", "method", "family", "point", "seed", "eval", *JOB_FIELDS, *LIST_FIELDS}


def _exact() -> dict[str, str]:
    """read_csv's argument for floats read back to the bit: pandas 3 does so by default (and deprecates the
    argument); pandas 2's default parser may miss the last bit."""
    import pandas as pd

    return {} if int(pd.__version__.split(".")[0]) >= 3 else {"float_precision": "round_trip"}


_EXACT = _exact()


class ArchiveError(ConfigError):
    """An archive that cannot be read as one: the file, the row or column and what is wrong."""

    def __init__(self, path: Path, where: str, why: str):
        super().__init__(where, "", why, source=str(path))

    def _text(self) -> str:
        return f"{self.source}: {self.field}: {self.expected}"


def is_archive(root: str | Path) -> bool:
    """Whether folder `root` is an archive (it holds runs.csv and no runs/ folder of a cache)."""
    root = Path(root)
    return (root / RUNS).is_file() and not (root / "runs").is_dir()


def open_cache(root: str | Path) -> "Cache | Archive":
    """The cache at `root`: an `Archive` if it is one, else a `Cache`."""
    return Archive(root) if is_archive(root) else Cache(root)


# -- writing ---------------------------------------------------------------------------------------

def _num(v: Any, digits: int | None = None) -> Any:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return v
    if digits is not None and isinstance(v, float) and math.isfinite(v):
        return float(f"{v:.{digits}g}")
    return v


def _intact_runs(cache: Cache) -> Iterator[tuple[str, str, dict[str, Any], float]]:
    """(key, config text, result, written) of every intact done run of `cache`, in key order."""
    runs = cache.root / "runs"
    if not runs.is_dir():
        return
    for d in sorted(runs.iterdir()):
        if not cache.done(d.name):
            continue
        yield d.name, (d / "config.json").read_text(), cache.read(d.name), (d / "done").stat().st_mtime


def _frames(items) -> tuple["pd.DataFrame", "pd.DataFrame"]:
    import pandas as pd

    rows, series = [], []
    eval_cols: list[str] = list(EVAL_FIELDS)
    for key, config, res, written in items:
        extra = set(res) - RESULT_FIELDS
        if extra:
            raise ValueError(f"run {key}: result fields {sorted(extra)} that an archive does not keep")
        ev = res.get("eval") or {}
        eval_cols += [m for m in ev if m not in eval_cols]
        layout: dict[str, Any] = {"fields": list(res),
                                  "eval": list(ev) if "eval" in res and res["eval"] is not None else None}
        for name in LIST_FIELDS:
            if name not in res:
                continue
            lst = res[name]
            if lst is None:
                layout[name] = None
                continue
            if name in ("curve", "eval_curve"):
                fields = list(lst[0]) if lst else []
                layout[name] = fields
                digits = CURVE_DIGITS if name == "curve" else None
                for i, row in enumerate(lst):
                    if list(row) != fields:
                        raise ValueError(f"run {key}: {name}[{i}] has fields {list(row)}, not {fields}")
                    series.append({"key": key, "series": name, "i": i, **{f: _num(row[f], digits) for f in fields}})
            else:
                cols = XYZ if name == "trajectory" else FRONT
                layout[name] = len(lst)
                for i, row in enumerate(lst):
                    series.append({"key": key, "series": name, "i": i, **dict(zip(cols, row))})
        rows.append({"key": key, "base_key": base_key(json.loads(config)), "method": res["method"],
                     "family": res.get("family"), "seed": res["seed"], "point": json.dumps(res.get("point")),
                     **{m: ev.get(m) for m in eval_cols},
                     **{f: res.get(f) for f in JOB_FIELDS}, "written": written,
                     "layout": json.dumps(layout), "config": config.strip()})
    runs = pd.DataFrame(rows, columns=["key", "base_key", "method", "family", "seed", "point", *eval_cols,
                                       *JOB_FIELDS, "written", "layout", "config"])
    ser = pd.DataFrame(series)
    if ser.empty:
        ser = pd.DataFrame(columns=["key", "series", "i"])
    return runs, ser


def write_archive(cache_root: str | Path, out: str | Path) -> tuple[Path, int]:
    """Write every intact done run of the cache at `cache_root` as an archive into folder `out`; returns
    (out, the number of runs). The series file is written first and runs.csv, which names its hash, last,
    each atomically: a kill leaves the old archive or the new one. Deterministic: the same runs give the
    same bytes (the gzip header carries no time)."""
    cache, out = Cache(cache_root), Path(out)
    if is_archive(cache.root):
        raise ArchiveError(cache.root, "CACHE", "is an archive already, not a cache (its runs/ folder is missing)")
    if not (cache.root / "runs").is_dir():
        raise ArchiveError(cache.root, "CACHE", "is not a study cache: it has no runs/ folder")
    runs, ser = _frames(_intact_runs(cache))
    if runs.empty:
        raise ArchiveError(cache.root, "CACHE", "holds no done run to archive")
    buf = io.BytesIO()
    with gzip.GzipFile(fileobj=buf, mode="wb", mtime=0, filename="") as gz:
        gz.write(ser.to_csv(index=False).encode())
    blob = buf.getvalue()
    runs.insert(len(runs.columns) - 2, "series_sha256", hashlib.sha256(blob).hexdigest())
    atomic_write(out / SERIES, blob)
    atomic_write(out / RUNS, runs.to_csv(index=False).encode())
    return out, len(runs)


def unpack(archive: str | Path, cache_root: str | Path) -> int:
    """Write the runs of `archive` into the cache at `cache_root` (runs already there are kept); returns
    the number written. The cache's `study run` then computes only what the archive lacks."""
    arc, cache = Archive(archive), Cache(cache_root)
    if is_archive(cache.root):
        raise ArchiveError(cache.root, "CACHE", "is an archive, not a cache to unpack into")
    n = 0
    for key, config, res in arc.runs():
        if not cache.done(key):
            cache.write_run(key, config, res)
            n += 1
    return n


# -- reading ---------------------------------------------------------------------------------------

class Archive:
    """A read-only study cache made of an archive's two tables (module docstring). It answers what the
    results API asks of a `Cache` (`done`, `read`, `fault`, `broken`, `stale_index`, ...); running a
    study into it is refused."""

    read_only = True

    def __init__(self, root: str | Path):
        import pandas as pd

        self.root = Path(root)
        self.broken: dict[str, Broken] = {}
        f = self.root / RUNS
        try:
            runs = pd.read_csv(f, dtype={"key": str, "base_key": str, "job": str}, keep_default_na=False,
                               na_values=[""], **_EXACT)
        except (OSError, ValueError, UnicodeDecodeError) as e:
            raise ArchiveError(f, "runs.csv", f"does not parse as CSV ({type(e).__name__}: {e})") from None
        need = {"key", "base_key", "method", "seed", "point", "layout", "config", "written", "series_sha256"}
        missing = sorted(need - set(runs.columns))
        if missing:
            raise ArchiveError(f, "columns", f"missing {', '.join(missing)}: not a moisac archive")
        self._runs = runs
        self._eval_cols = [c for c in runs.columns[runs.columns.get_loc("point") + 1:runs.columns.get_loc("job")]]
        self._row: dict[str, int] = {}
        for i, (key, cfg) in enumerate(zip(runs["key"], runs["config"])):
            where = f"row {i + 2} (run {key})"
            try:
                got = run_key(json.loads(cfg))
            except (TypeError, ValueError):
                raise ArchiveError(f, where, "its config does not parse as JSON") from None
            if got != key:
                raise ArchiveError(f, where, f"its config hashes to {got}, not to its key: edited or corrupt")
            if key in self._row:
                raise ArchiveError(f, where, "is listed twice")
            self._row[key] = i
        sha = set(runs["series_sha256"])
        if len(sha) > 1:
            raise ArchiveError(f, "series_sha256", "differs between rows: not one archive")
        self._sha = sha.pop() if sha else None
        s = self.root / SERIES
        try:
            self._blob: bytes | None = s.read_bytes()
        except OSError as e:
            raise ArchiveError(s, "series.csv.gz", f"cannot be read ({e.strerror or e})") from None
        if hashlib.sha256(self._blob).hexdigest() != self._sha:
            raise ArchiveError(s, "series.csv.gz", f"is not the series file {RUNS} was written with (its SHA-256 "
                                                   f"differs): edited, truncated or from another archive")
        self._series: dict[tuple[str, str], Any] | None = None
        self._cache: dict[str, dict[str, Any]] = {}

    # -- the Cache interface ---------------------------------------------------------------------
    def run_dir(self, key: str) -> Path:
        return self.root / RUNS

    def done(self, key: str) -> bool:
        return key in self._row

    def fault(self, key: str) -> Broken | None:
        return None  # the whole archive is checked when it is opened

    def keys(self) -> list[str]:
        return list(self._row)

    def read(self, key: str) -> dict[str, Any]:
        """The run's result, as its cache's result.json held it (training curves to `CURVE_DIGITS`)."""
        if key not in self._cache:
            self._cache[key] = self._result(key)
        return self._cache[key]

    def config(self, key: str) -> str:
        return str(self._runs.at[self._row[key], "config"])

    def runs(self) -> Iterator[tuple[str, str, dict[str, Any]]]:
        """(key, config text, result) of every run, in the archive's order."""
        for key in self._row:
            yield key, self.config(key), self.read(key)

    def stale_index(self) -> dict[str, str]:
        """Version-free key -> key of the newest run of that config (as `study.stale_index`)."""
        out: dict[str, tuple[float, str]] = {}
        for k, b, t in zip(self._runs["key"], self._runs["base_key"], self._runs["written"]):
            if b not in out or out[b][0] < t:
                out[b] = (float(t), k)
        return {b: k for b, (_, k) in out.items()}

    def started_jobs(self) -> list[Path]:
        return []

    def finished_jobs(self):
        return iter(())

    def lock(self, job_key: str):
        raise ArchiveError(self.root, "--cache", "is a read-only archive of results: run the study into a cache "
                                                 "folder (`moisac study unpack ARCHIVE CACHE` copies these runs "
                                                 "into one first, so none is recomputed)")

    def job_dir(self, key: str) -> Path:
        return self.root / "jobs" / key

    def write_run(self, *a, **k):
        self.lock("")

    # -- decoding --------------------------------------------------------------------------------
    def _load_series(self) -> dict[tuple[str, str], Any]:
        if self._series is None:
            import pandas as pd

            f, blob, self._blob = self.root / SERIES, self._blob, None
            try:
                ser = pd.read_csv(io.BytesIO(gzip.decompress(blob)), dtype={"key": str}, **_EXACT)
            except (OSError, ValueError, EOFError) as e:
                raise ArchiveError(f, "series.csv.gz", f"does not parse ({type(e).__name__}: {e})") from None
            self._series = {k: g for k, g in ser.groupby(["key", "series"], sort=False)}
        return self._series

    def _result(self, key: str) -> dict[str, Any]:
        row = self._runs.iloc[self._row[key]]
        layout = json.loads(row["layout"])
        res: dict[str, Any] = {"key": key, "method": row["method"], "family": _val(row.get("family")),
                               "point": json.loads(row["point"]), "seed": int(row["seed"])}
        if layout.get("eval") is not None:
            res["eval"] = {m: _number(m, row[m]) for m in layout["eval"]}
        for name in LIST_FIELDS:
            if name not in layout:
                continue
            spec = layout[name]
            if spec is None:
                res[name] = None
                continue
            if (spec == [] or spec == 0):
                res[name] = []
                continue
            g = self._load_series().get((key, name))
            n = len(g) if g is not None else 0
            want = spec if isinstance(spec, int) else None
            if g is None or (want is not None and n != want):
                raise ArchiveError(self.root / SERIES, f"run {key} {name}", f"has {n} rows, runs.csv says {want}")
            g = g.sort_values("i")
            if name in ("curve", "eval_curve"):
                ints = [f for f in spec if f in _INTS and g[f].notna().all()]
                res[name] = g[list(spec)].astype({f: "int64" for f in ints}).to_dict("records")
            else:
                cols3 = XYZ if name == "trajectory" else FRONT
                res[name] = [list(r) for r in zip(*(g[c].tolist() for c in cols3))]
        for f in JOB_FIELDS:
            if f in row.index:
                res[f] = _cast(f, row[f])
        order = layout.get("fields") or list(res)
        return {f: res[f] for f in order if f in res}


def _val(v: Any) -> Any:
    v = v.item() if hasattr(v, "item") else v  # a numpy scalar
    return None if isinstance(v, float) and math.isnan(v) else v


_INTS = {"episode", "agent", "job_runs", "seed", "i"}


def _number(name: str, v: Any) -> Any:
    """A value of an evaluation or a curve: NaN stays NaN (a reference method's return is one)."""
    v = v.item() if hasattr(v, "item") else v  # a numpy scalar
    if name in _INTS and isinstance(v, (int, float)) and math.isfinite(v):
        return int(v)
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v


def _cast(name: str, v: Any) -> Any:
    v = _val(v)
    if v is None:
        return None
    if name in _INTS:
        return int(v)
    if name == "job":
        return str(v)
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v
