"""Results of a study as pandas DataFrames, and the mean with a Student-t confidence interval over seeds.

    df = load("fig6_power", profile="quick")     # one row per (method, sweep point, seed)
    summarize(df)                                 # mean, 95% CI half-width and n per method and point
    curves("fig5_convergence")                    # training curves, one row per (run, episode)
    trajectories("fig10_trajectory")              # UAV paths, one row per (run, slot)
    fronts("pareto")                              # objective vectors: one per run, or a reference front
    pareto_table("pareto")                        # hypervolume / expected utility per method, with cost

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

from solvers import api

from .archive import ArchiveError
from .schema import METRICS, Spec, load_study
from .study import default_cache, plan_study, stale_index

__all__ = ["load", "curves", "eval_curves", "eval_table", "trajectories", "fronts", "pareto_table", "costs", "summarize",
           "ci95", "to_csv", "resolve_spec", "require_results", "NoResults"]

CURVE_METRICS = ("return", "rate", "gain_db", "energy", "penalties", "critic_loss", "actor_loss")


def resolve_spec(study: str | Path | Spec, profile: str = "quick") -> Spec:
    return study if isinstance(study, Spec) else load_study(study).spec(profile)


class NoResults(FileNotFoundError):
    """The cache folder of a study holds no run at all (not even of an older version of the code)."""


def require_results(spec: Spec, cache: str | Path | None = None) -> Path:
    """The study's cache folder (`default_cache`: ``results/<study>`` under the working directory unless
    `cache` is given) if it holds at least one run; else `NoResults`, naming the folder it looked in."""
    from .archive import is_archive

    root = default_cache(spec, cache)
    runs = root / "runs"
    if not (is_archive(root) or (runs.is_dir() and any(runs.iterdir()))):
        where = "" if cache is not None else f" (the default, results/{spec.name} under {Path.cwd()})"
        raise NoResults(f"no results of study {spec.name!r} [{spec.profile}] in {root.resolve()}{where}: run "
                        f"`moisac study run {spec.name} --profile {spec.profile}` there, or pass cache= the folder "
                        f"that holds them")
    return root


def _rows(spec: Spec, cache: str | Path | None, stale: bool = False):
    p = plan_study(spec, cache)
    index = stale_index(p.cache) if stale and p.pending else {}
    for r in p.runs:
        key = r.key if p.cache.done(r.key) else index.get(r.base_key)
        try:
            res = p.cache.read(key) if key else None
        except ArchiveError:  # an archive that is not one: refused, not read as missing runs
            raise
        except (OSError, ValueError):  # a stale run whose result does not parse: left out
            res = None
        base = {"method": r.method, "family": r.family, **{k: v for k, v in r.point}, "seed": r.seed, "key": r.key,
                "stale": key is not None and key != r.key}
        yield r, base, res


def load(study: str | Path | Spec, profile: str = "quick", cache: str | Path | None = None,
         include_pending: bool = False, stale: bool = False) -> pd.DataFrame:
    """One row per run: method, family, the sweep values, seed, key, stale, done, episodes and the final
    evaluation metrics (return, rate, gain_db, energy, penalties).

    With `stale`, a run not done under the current code version takes the result of the same config
    computed by an older version of the code, if the cache holds one (column stale = True).

    A cache folder that holds no run at all is refused (`NoResults`, naming the folder), unless
    `include_pending` asks for the runs that are not done: a study read from the wrong folder is an
    error, not an empty table."""
    spec = resolve_spec(study, profile)
    if not include_pending:
        require_results(spec, cache)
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


def eval_table(study: str | Path | Spec, profile: str = "quick", cache: str | Path | None = None,
               stale: bool = False, runs: bool = False) -> pd.DataFrame:
    """The learning curve as a table: the evaluations during training (`eval_curves`), with ``slots`` (the
    training slots before the evaluation: episode x T of the run's scenario), summarised per method,
    sweep point and episode (mean, 95% CI and n over seeds; `runs`: one row per run and evaluation)."""
    spec = resolve_spec(study, profile)
    c = eval_curves(spec, cache=cache, stale=stale)
    T = {r.key: r.scenario.horizon.slots for r in plan_study(spec, cache).runs}
    c.insert(c.columns.get_loc("episode") + 1, "slots", [e * T[k] for e, k in zip(c["episode"], c["key"])])
    if runs or c.empty:
        return c
    return summarize(c, by=["method", *spec.sweep_keys, "episode", "slots"], metrics=spec.metrics)


def trajectories(study: str | Path | Spec, profile: str = "quick", cache: str | Path | None = None,
                 stale: bool = False) -> pd.DataFrame:
    """UAV positions of evaluation episode 0 (slot 0 is the start): one row per (run, slot)."""
    spec = resolve_spec(study, profile)
    out = []
    for _, base, res in _rows(spec, cache, stale):
        for t, (x, y, z) in enumerate((res or {}).get("trajectory") or []):
            out.append({**base, "t": t, "x": x, "y": y, "z": z})
    return pd.DataFrame(out, columns=["method", "family", *spec.sweep_keys, "seed", "key", "stale", "t", "x", "y", "z"])


def fronts(study: str | Path | Spec, profile: str = "quick", cache: str | Path | None = None,
           stale: bool = False) -> pd.DataFrame:
    """The objective vectors (rate, gain_db, energy) behind the Pareto analysis, one row per point.

    A weighted-sum method (any DRL or convex method run at a sweep point) gives one point per run
    (source "run", its sweep values filled in). A reference method (NSGA) gives its whole front per
    seed (source "front", the sweep columns NaN): every run of one seed carries the same front, which
    is listed once."""
    OBJECTIVES = api.OBJECTIVES
    spec = resolve_spec(study, profile)
    out, seen = [], set()
    for r, base, res in _rows(spec, cache, stale):
        if res is None:
            continue
        if res.get("front") is not None:
            tag = (r.method, r.seed, res.get("job"))
            if tag in seen:
                continue
            seen.add(tag)
            row0 = {**base, **{k: None for k in spec.sweep_keys}, "source": "front"}
            out += [{**row0, "rate": f[0], "gain_db": f[1], "energy": f[2]} for f in res["front"]]
        else:
            ev = res["eval"]
            out.append({**base, "source": "run", **{m: float(ev[m]) for m in OBJECTIVES}})
    return pd.DataFrame(out, columns=["method", "family", *spec.sweep_keys, "seed", "key", "stale", "source", "rate",
                                      "gain_db", "energy"])


def costs(study: str | Path | Spec, profile: str = "quick", cache: str | Path | None = None,
          stale: bool = False) -> pd.DataFrame:
    """What each method's results cost: per method, the number of runs, of batched jobs, of trained
    agents (DRL: a weight-conditioned preset trains one agent per seed, a weighted-sum preset one per
    run) and the jobs' summed wall-clock seconds (`job_wall_s`, as measured by the worker; NaN for
    results of a cache written before it was recorded). A job's `job_wall_s` is its whole cost across
    resumes: a DRL job killed and resumed counts each killed attempt's training up to its last
    checkpoint (which carries the time) and all of the attempt that finished it, evaluation included;
    results computed before checkpoints carried it count only the attempt after the last resume."""
    spec = resolve_spec(study, profile)
    acc: dict[str, dict[str, Any]] = {}
    for r, _, res in _rows(spec, cache, stale):
        if res is None:
            continue
        a = acc.setdefault(r.method, {"method": r.method, "runs": 0, "jobs": {}, "agents": set()})
        a["runs"] += 1
        a["jobs"][res.get("job")] = res.get("job_wall_s")
        m = api.method(r.method)
        if m.trains:  # one agent per run, or per (job, seed) when one agent answers every weight
            a["agents"].add((res.get("job"), r.seed) if m.answers_all_weights else r.key)
    rows = []
    for a in acc.values():
        walls = [w for w in a["jobs"].values()]
        wall = math.nan if any(w is None for w in walls) else float(sum(walls))
        rows.append({"method": a["method"], "runs": a["runs"], "jobs": len(a["jobs"]),
                     "trained_agents": len(a["agents"]), "wall_s": wall})
    return pd.DataFrame(rows, columns=["method", "runs", "jobs", "trained_agents", "wall_s"])


def pareto_table(study: str | Path | Spec, profile: str = "quick", cache: str | Path | None = None,
                 stale: bool = False, n_partitions: int = 4, level: float = 0.95) -> pd.DataFrame:
    """Per method: the hypervolume and expected utility (`solvers.api`: shared normalisation and
    reference point) of each seed's point set (a weighted-sum method: its runs over the sweep; a
    reference method: its front), as the mean and CI half-width over seeds; the hypervolume of the
    method's pooled points over all seeds; the points and how many are non-dominated; and the cost
    (`costs`: trained_agents, and wall_s, the jobs' summed `job_wall_s`, each job's whole cost across
    resumes). Sorted by mean hypervolume, best first."""
    OBJECTIVES, expected_utility, hypervolume = api.OBJECTIVES, api.expected_utility, api.hypervolume
    non_dominated, weights = api.non_dominated, api.weights
    df = fronts(study, profile, cache, stale)
    cols = ["method", "n_seeds", "hypervolume", "hypervolume_ci", "expected_utility", "expected_utility_ci",
            "pooled_hypervolume", "n_points", "n_nondominated", "trained_agents", "wall_s"]
    if df.empty:
        return pd.DataFrame(columns=cols)
    W = weights(n_partitions)
    cost = costs(study, profile, cache, stale).set_index("method")
    rows = []
    for m, g in df.groupby("method", sort=False):
        by_seed = [gs[list(OBJECTIVES)].to_numpy(float) for _, gs in g.groupby("seed")]
        hv = [hypervolume(F) for F in by_seed]
        eu = [expected_utility(F, W) for F in by_seed]
        pts = g[list(OBJECTIVES)].to_numpy(float)
        rows.append({"method": m, "n_seeds": len(by_seed), "hypervolume": float(np.mean(hv)),
                     "hypervolume_ci": ci95(hv, level), "expected_utility": float(np.mean(eu)),
                     "expected_utility_ci": ci95(eu, level), "pooled_hypervolume": hypervolume(pts),
                     "n_points": len(pts), "n_nondominated": int(non_dominated(pts).sum()),
                     "trained_agents": int(cost.loc[m, "trained_agents"]) if m in cost.index else 0,
                     "wall_s": float(cost.loc[m, "wall_s"]) if m in cost.index else math.nan})
    return pd.DataFrame(rows, columns=cols).sort_values("hypervolume", ascending=False, ignore_index=True)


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
