"""Results of a study as pandas DataFrames, and the mean with a Student-t confidence interval over seeds.

    df = load("fig6_power", profile="quick")     # one row per (method, sweep point, seed)
    summarize(df)                                 # mean, 95% CI half-width and n per method and point
    curves("fig5_convergence")                    # training curves, one row per (run, episode)
    trajectories("fig10_trajectory")              # UAV paths, one row per (run, slot)

Sweep values are columns named by their sweep key (``scenario.bs.power_dbm``, ``lr``, ...); list values
(``reward.zeta``) are tuples. A run that is not done yet has done = False and NaN metrics (``load``
drops such rows unless ``include_pending=True``).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import pandas as pd

from .schema import METRICS, Spec, load_study
from .study import plan_study, stale_index

__all__ = ["load", "curves", "eval_curves", "trajectories", "summarize", "ci95", "to_csv", "resolve_spec"]

CURVE_METRICS = ("return", "rate", "gain_db", "energy", "penalties", "critic_loss", "actor_loss")


def resolve_spec(study: str | Path | Spec, profile: str = "quick") -> Spec:
    return study if isinstance(study, Spec) else load_study(study).spec(profile)


def _rows(spec: Spec, cache: str | Path | None, stale: bool = False):
    p = plan_study(spec, cache)
    index = stale_index(p.cache) if stale and p.pending else {}
    for r in p.runs:
        key = r.key if p.cache.done(r.key) else index.get(r.base_key)
        res = p.cache.read(key) if key else None
        base = {"method": r.method, "family": r.family, **{k: v for k, v in r.point}, "seed": r.seed, "key": r.key,
                "stale": key is not None and key != r.key}
        yield r, base, res


def load(study: str | Path | Spec, profile: str = "quick", cache: str | Path | None = None,
         include_pending: bool = False, stale: bool = False) -> pd.DataFrame:
    """One row per run: method, family, the sweep values, seed, key, stale, done, episodes and the final
    evaluation metrics (return, rate, gain_db, energy, penalties).

    With `stale`, a run not done under the current code version takes the result of the same config
    computed by an older version of the code, if the cache holds one (column stale = True)."""
    spec = resolve_spec(study, profile)
    out = []
    for r, base, res in _rows(spec, cache, stale):
        if res is None and not include_pending:
            continue
        ev = res["eval"] if res else {}
        out.append({**base, "done": res is not None, "episodes": r.episodes,
                    **{m: float(ev[m]) if m in ev else math.nan for m in METRICS}})
    cols = ["method", "family", *spec.sweep_keys, "seed", "key", "stale", "done", "episodes", *METRICS]
    return pd.DataFrame(out, columns=cols)


def _long(spec: Spec, cache, field: str, metrics: Sequence[str], stale: bool = False) -> pd.DataFrame:
    out = []
    for _, base, res in _rows(spec, cache, stale):
        for row in (res or {}).get(field) or []:
            out.append({**base, "episode": int(row["episode"]), **{m: float(row[m]) for m in metrics if m in row}})
    return pd.DataFrame(out, columns=["method", "family", *spec.sweep_keys, "seed", "key", "stale", "episode", *metrics])


def curves(study: str | Path | Spec, profile: str = "quick", cache: str | Path | None = None,
           stale: bool = False) -> pd.DataFrame:
    """Training curves of the DRL runs: one row per (run, training episode)."""
    return _long(resolve_spec(study, profile), cache, "curve", CURVE_METRICS, stale)


def eval_curves(study: str | Path | Spec, profile: str = "quick", cache: str | Path | None = None,
                stale: bool = False) -> pd.DataFrame:
    """Evaluations during training (every run.eval_every episodes): one row per (run, evaluation)."""
    return _long(resolve_spec(study, profile), cache, "eval_curve", METRICS, stale)


def trajectories(study: str | Path | Spec, profile: str = "quick", cache: str | Path | None = None,
                 stale: bool = False) -> pd.DataFrame:
    """UAV positions of evaluation episode 0 (slot 0 is the start): one row per (run, slot)."""
    spec = resolve_spec(study, profile)
    out = []
    for _, base, res in _rows(spec, cache, stale):
        for t, (x, y, z) in enumerate((res or {}).get("trajectory") or []):
            out.append({**base, "t": t, "x": x, "y": y, "z": z})
    return pd.DataFrame(out, columns=["method", "family", *spec.sweep_keys, "seed", "key", "stale", "t", "x", "y", "z"])


def ci95(values: Sequence[float], level: float = 0.95) -> float:
    """Half-width of the Student-t confidence interval of the mean (NaN for fewer than two values)."""
    from scipy import stats

    v = np.asarray([x for x in values if x == x], float)
    if len(v) < 2:
        return math.nan
    return float(stats.t.ppf(0.5 + level / 2, len(v) - 1) * v.std(ddof=1) / math.sqrt(len(v)))


def summarize(df: pd.DataFrame, by: Sequence[str] | None = None, metrics: Sequence[str] | None = None,
              level: float = 0.95) -> pd.DataFrame:
    """Mean, CI half-width (column ``<metric>_ci``) and number of seeds ``n`` per group.

    `by` defaults to the method and every sweep column of `df` (the columns between family and seed)."""
    if by is None:
        cols = list(df.columns)
        by = ["method", *cols[cols.index("family") + 1:cols.index("seed")]] if "family" in cols else ["method"]
    metrics = [m for m in (metrics or METRICS) if m in df.columns]
    out = []
    for keys, g in df.groupby(list(by), sort=False, dropna=False):
        keys = keys if isinstance(keys, tuple) else (keys,)
        row: dict[str, Any] = dict(zip(by, keys))
        row["n"] = int(g["seed"].nunique()) if "seed" in g else len(g)
        for m in metrics:
            row[m] = float(g[m].mean())
            row[f"{m}_ci"] = ci95(g[m].tolist(), level)
        out.append(row)
    return pd.DataFrame(out, columns=[*by, "n", *[c for m in metrics for c in (m, f"{m}_ci")]])


def to_csv(study: str | Path | Spec, path: str | Path, profile: str = "quick", cache: str | Path | None = None,
           summary: bool = True, stale: bool = False) -> Path:
    """Write the per-run table (or its summary with CIs when `summary`) as CSV; returns the path."""
    df = load(study, profile, cache, stale=stale)
    table = summarize(df) if summary else df
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    table.to_csv(path, index=False)
    return path
