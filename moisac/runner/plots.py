"""Figures from results, at IEEE column widths (single 3.5 in, double 7.16 in), as PNG and PDF.

One figure per study (`plot_study`), one panel per metric (the paper's panel groups: Fig. 6(a)-(c) are
rate, gain and energy), the kind chosen in the study's [plot] table:

* ``bars``: one bar per method (grouped by sweep point when there is a sweep), 95% CI error bars.
* ``lines``: the metric against a sweep key (``plot.x``), one line per method, 95% CI error bars.
* ``curves``: training curves against the episode (``plot.source`` "train" or "eval"), one curve per
  method or per value of ``plot.hue``, moving average ``plot.smooth``, 95% CI bands over seeds; the
  methods that do not learn are horizontal reference lines at their evaluation mean.
* ``trajectory``: UAV paths of evaluation episode 0, one panel per value of ``plot.x``.
* ``pareto``: every method's objective vectors (a weighted-sum method's mean per weight, a reference
  method's front) as three 2-D projections and a 3-D view, non-dominated points filled, hypervolumes
  in the legend.

Every method's label, colour, marker and line style come from its record in `solvers.api.REGISTRY`
(convex baselines dashed, the closed-form heuristic dotted, DRL methods solid, NSGA dash-dotted);
methods that train are drawn as curves, the others as reference lines and hatched bars.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import pandas as pd

from solvers import api

from .results import curves, eval_curves, load, summarize, trajectories
from .schema import Spec

__all__ = ["plot_study", "WIDTHS", "LABELS", "METRIC_LABELS"]

WIDTHS = {"single": 3.5, "double": 7.16}
class _Labels(Mapping):
    """Method name -> legend label, as registered now (`solvers.api.Method.label`)."""

    def __getitem__(self, m: str) -> str:
        return api.REGISTRY[m].label

    def __iter__(self):
        return iter(api.REGISTRY)

    def __len__(self) -> int:
        return len(api.REGISTRY)


LABELS: Mapping[str, str] = _Labels()
METRIC_LABELS = {"return": "Episode return", "rate": r"Sum rate $R^U$ (bit/s/Hz)",
                 "gain_db": r"Beampattern gain $G$ (dB)", "energy": r"UAV energy $E$ (J/slot)",
                 "penalties": "Boundary penalties"}
KEY_LABELS = {"scenario.bs.power_dbm": r"$P_{\max}$ (dBm)", "scenario.uav.altitude": r"UAV height $z_r$ (m)",
              "scenario.bs.antennas": "BS antennas $M$", "scenario.reward.zeta": r"Weights $\zeta$",
              "lr": "Learning rate", "schedule": "Noise schedule", "scenario.uav.start": "UAV start"}


def _rc():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 7, "axes.labelsize": 7, "legend.fontsize": 6, "xtick.labelsize": 6,
                         "ytick.labelsize": 6, "lines.linewidth": 1.0, "lines.markersize": 3,
                         "axes.grid": True, "grid.alpha": 0.3, "pdf.fonttype": 42, "savefig.bbox": "tight"})
    return plt


def _color(m: str, i: int) -> str:
    return api.method(m).color


def _label(m: str) -> str:
    return api.method(m).label


def _style(m: str) -> str:
    return api.method(m).linestyle


def _trains(m: str) -> bool:
    return api.method(m).trains


def _fmt(v: Any) -> str:
    if isinstance(v, tuple) and len(v) == 2 and v[0] == v[1] and isinstance(v[0], float):
        return _fmt(v[0])  # an lr sweep value (actor, critic) with both equal
    if isinstance(v, tuple):
        return "(" + ", ".join(_fmt(x) for x in v) + ")"
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def _key_label(k: str) -> str:
    return KEY_LABELS.get(k, k.split(".")[-1])


def _panels(spec: Spec, n: int, width: str | None = None, height: float | None = None):
    plt = _rc()
    width = width or spec.plot.get("width") or ("double" if n > 1 else "single")
    if width == "double":
        ncols = 2 if n == 4 else min(n, 3)
    else:
        ncols = 1
    nrows = math.ceil(n / ncols)
    w = WIDTHS[width]
    h = spec.plot.get("height") or (2.1 if width == "double" else 2.3) * nrows + (0.3 if width == "double" else 0)
    fig, axes = plt.subplots(nrows, ncols, figsize=(w, h), squeeze=False)
    axes = axes.ravel()
    for ax in axes[n:]:
        ax.set_visible(False)
    if n > 1:
        for i, ax in enumerate(axes[:n]):
            ax.set_title(f"({chr(97 + i)})", fontsize=7, loc="left")
    return plt, fig, list(axes[:n])


def _legend(fig, axes, ncol=None):
    handles, labels = {}, []
    for ax in axes:
        for h, l in zip(*ax.get_legend_handles_labels()):
            if l not in handles:
                handles[l] = h
                labels.append(l)
    if labels and fig.get_figwidth() <= WIDTHS["single"] + 0.01:  # single column: inside, not wider
        axes[0].legend([handles[l] for l in labels], labels, fontsize=5, ncol=1 if len(labels) < 5 else 2,
                       framealpha=0.7, loc="best")
    elif labels:
        fig.legend([handles[l] for l in labels], labels, loc="lower center", ncol=ncol or min(len(labels), 6),
                   bbox_to_anchor=(0.5, 1.0), frameon=False)


def _other_keys(spec: Spec, used: set[str]) -> list[str]:
    return [k for k in spec.sweep_keys if k not in used]


def _series_label(method: str, row: pd.Series | dict, keys: list[str]) -> str:
    extra = ", ".join(f"{k.split('.')[-1]}={_fmt(row[k])}" for k in keys)
    return _label(method) + (f" ({extra})" if extra else "")


# ----------------------------------------------------------------------------------------------


def _bars(spec: Spec, df: pd.DataFrame, panels: list[str]):
    plt, fig, axes = _panels(spec, len(panels))
    s = summarize(df, metrics=panels)
    keys = spec.sweep_keys
    methods = list(dict.fromkeys(s["method"]))
    cats = [()] if not keys else list(dict.fromkeys(tuple(r[k] for k in keys) for _, r in s.iterrows()))
    width = 0.8 / (len(methods) if len(cats) > 1 else 1)
    for ax, m in zip(axes, panels):
        base = _bar_base(s, m)
        for j, meth in enumerate(methods):
            sub = s[s["method"] == meth]
            for c, cat in enumerate(cats):
                row = sub if not keys else sub[[tuple(r[k] for k in keys) == cat for _, r in sub.iterrows()]]
                if row.empty:
                    continue
                x = (c + (j - (len(methods) - 1) / 2) * width) if len(cats) > 1 else j
                err = row[f"{m}_ci"].iloc[0]
                ax.bar(x, row[m].iloc[0] - base, bottom=base, width=width * 0.9, color=_color(meth, j),
                       hatch=None if _trains(meth) else "//", edgecolor="white", linewidth=0.3,
                       yerr=None if err != err else err, capsize=2, error_kw={"elinewidth": 0.7},
                       label=_label(meth) if c == 0 else None)
        if len(cats) > 1:
            ax.set_xticks(range(len(cats)), [", ".join(_fmt(v) for v in cat) for cat in cats])
            ax.set_xlabel(", ".join(_key_label(k) for k in keys))
        else:
            ax.set_xticks(range(len(methods)), [_label(x) for x in methods], rotation=45, ha="right")
        ax.set_ylabel(METRIC_LABELS[m])
        if base:
            ax.set_ylim(bottom=base)
    if len(cats) > 1:
        _legend(fig, axes)
    return fig


def _bar_base(s: pd.DataFrame, m: str) -> float:
    """0, or for metrics that are all negative (dB) a floor below the lowest CI, so bars rise from it."""
    lo = (s[m] - s[f"{m}_ci"].fillna(0)).min()
    hi = (s[m] + s[f"{m}_ci"].fillna(0)).max()
    if lo < 0 and hi <= 0:
        return float(np.floor((lo - 0.1 * (hi - lo or 1)) / 5) * 5)
    return 0.0


def _lines(spec: Spec, df: pd.DataFrame, panels: list[str]):
    plt, fig, axes = _panels(spec, len(panels))
    x = spec.plot["x"]
    others = _other_keys(spec, {x})
    s = summarize(df, by=["method", *spec.sweep_keys], metrics=panels)
    xs = list(dict.fromkeys(df[x]))
    numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in xs)
    pos = {v: (v if numeric else i) for i, v in enumerate(xs)}
    for ax, m in zip(axes, panels):
        for j, ((meth, *rest), g) in enumerate(s.groupby(["method", *others], sort=False, dropna=False)):
            g = g.sort_values(x, key=lambda c: c.map(pos)) if numeric else g.assign(_p=g[x].map(pos)).sort_values("_p")
            xv = [pos[v] for v in g[x]]
            err = g[f"{m}_ci"].to_numpy()
            ax.errorbar(xv, g[m], yerr=None if np.all(np.isnan(err)) else np.nan_to_num(err), capsize=2,
                        marker="o", linestyle=_style(meth), color=_color(meth, j),
                        label=_series_label(meth, dict(zip(others, rest)), others), elinewidth=0.7)
        ax.set_xlabel(spec.plot.get("xlabel") or _key_label(x))
        ax.set_ylabel(METRIC_LABELS[m])
        if spec.plot.get("xscale") == "log":
            ax.set_xscale("log")
        if not numeric:
            ax.set_xticks(range(len(xs)), [_fmt(v) for v in xs], rotation=30 if len(xs) > 3 else 0)
        elif len(xs) <= 8:
            ax.set_xticks(xs)
    _legend(fig, axes)
    return fig


def _smooth(y: np.ndarray, w: int) -> np.ndarray:
    return pd.Series(y).rolling(w, min_periods=1).mean().to_numpy()


def _curves(spec: Spec, df: pd.DataFrame, panels: list[str], cache, stale: bool = False):
    from .results import ci95

    plt, fig, axes = _panels(spec, len(panels))
    src = spec.plot.get("source", "train")
    c = curves(spec, cache=cache, stale=stale) if src == "train" else eval_curves(spec, cache=cache, stale=stale)
    hue = spec.plot.get("hue", "method")
    others = _other_keys(spec, {hue})
    w = spec.plot.get("smooth", 1 if src == "eval" else max(1, spec.run["episodes"] // 20))
    groups = ["method", *others] if hue == "method" else ["method", hue, *others]
    drl = c[c["method"].map(_trains).astype(bool)] if not c.empty else c  # the methods that train
    for ax, m in zip(axes, panels):
        for j, (keys, g) in enumerate(drl.groupby(groups, sort=False, dropna=False) if not drl.empty else []):
            d = dict(zip(groups, keys))
            per_run = {run: _smooth(gg.sort_values("episode")[m].to_numpy(), w) for run, gg in g.groupby("key")}
            ep = np.sort(g["episode"].unique())
            Y = np.array([v for v in per_run.values() if len(v) == len(ep)])
            if not len(Y):
                continue
            mean = Y.mean(axis=0)
            ci = np.array([ci95(Y[:, t]) for t in range(Y.shape[1])]) if len(Y) > 1 else np.zeros_like(mean)
            label = _series_label(d["method"], d, others) if hue == "method" else \
                f"{_label(d['method'])}, {_key_label(hue).lower()} {_fmt(d[hue])}"
            color = _color(d["method"], j) if hue == "method" else plt.get_cmap("viridis")(j / max(1, drl.groupby(groups).ngroups - 1))
            ax.plot(ep, mean, color=color, label=label)
            ax.fill_between(ep, mean - ci, mean + ci, color=color, alpha=0.2, linewidth=0)
        if spec.plot.get("baselines", True):
            base = df[~df["method"].map(_trains).astype(bool)]
            for j, (meth, g) in enumerate(base.groupby("method", sort=False)):
                ax.axhline(g[m].mean(), color=_color(meth, j), linestyle=_style(meth), label=_label(meth) + " (eval.)")
        ax.set_xlabel("Training episode" if src == "train" else "Training episode (evaluation)")
        ax.set_ylabel(METRIC_LABELS[m])
    _legend(fig, axes, ncol=3)
    return fig


def _trajectory(spec: Spec, df: pd.DataFrame, cache, stale: bool = False):
    from moisac.scenario import Scenario

    tr = trajectories(spec, cache=cache, stale=stale)
    x = spec.plot.get("x") or (spec.sweep_keys[0] if spec.sweep_keys else None)
    vals = list(dict.fromkeys(tr[x])) if x else [None]
    plt, fig, axes = _panels(spec, len(vals), width=spec.plot.get("width", "double" if len(vals) > 1 else "single"),
                             height=None)
    sc = Scenario().with_overrides(spec.scenario)
    seed0 = min(spec.seeds)
    for ax, v in zip(axes, vals):
        sub = tr if x is None else tr[tr[x].map(lambda a: a == v)]
        ax.add_patch(plt.Rectangle((0, 0), sc.geometry.x_max, sc.geometry.y_max, fill=False, lw=0.6, color="grey"))
        bs, tg = sc.bs.position, sc.geometry.target
        ax.plot(bs[0], bs[1], "k^", ms=5, label="BS")
        ax.plot(*zip(*[(q[0], q[1]) for q in sc.users.positions]), "bo", ms=3, linestyle="none", label="Users")
        ax.plot(tg[0], tg[1], "r*", ms=6, label="Target")
        for j, (meth, g) in enumerate(sub[sub["seed"] == seed0].groupby("method", sort=False)):
            g = g.sort_values("t")
            ax.plot(g["x"], g["y"], color=_color(meth, j), linestyle=_style(meth), marker=".",
                    ms=2, label=_label(meth))
            ax.plot(g["x"].iloc[-1], g["y"].iloc[-1], marker="s", color=_color(meth, j), ms=3)
        if v is not None:
            ax.plot(v[0], v[1], "kx", ms=5)
            ax.set_title(f"start {_fmt(v)}", fontsize=7)
        ax.set_xlim(-10, sc.geometry.x_max + 10)
        ax.set_ylim(-10, sc.geometry.y_max + 10)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    _legend(fig, axes)
    return fig


def _pareto(spec: Spec, df: pd.DataFrame, cache, stale: bool):
    """Three 2-D projections and a 3-D view of every method's objective vectors: a weighted-sum
    method's mean over seeds at each weight (95% CI bars in the projections), a reference method's
    fronts pooled over seeds. Filled markers are non-dominated within the method, hollow ones
    dominated; the legend gives each method's hypervolume (mean and 95% CI over seeds, shared
    normalisation and reference point of `solvers.pareto`)."""
    from .results import fronts, pareto_table

    OBJ, non_dominated = api.OBJECTIVES, api.non_dominated

    pts = fronts(spec, cache=cache, stale=stale)
    table = pareto_table(spec, cache=cache, stale=stale).set_index("method")
    pairs = [("rate", "gain_db"), ("rate", "energy"), ("gain_db", "energy")]
    plt, fig, axes = _panels(spec, 4, width="double", height=spec.plot.get("height") or 4.6)
    axes[3].remove()
    ax3 = fig.add_subplot(2, 2, 4, projection="3d")
    ax3.set_title("(d)", fontsize=7, loc="left")
    keys = [k for k in spec.sweep_keys]
    for j, meth in enumerate(dict.fromkeys(pts["method"])):
        g = pts[pts["method"] == meth]
        front = bool((g["source"] == "front").all())  # a reference front: points without CIs
        if front:
            F = g[list(OBJ)].to_numpy(float)
            ci = np.zeros_like(F)
        else:
            s = summarize(g.drop(columns=["source"]), by=["method", *keys], metrics=list(OBJ))
            F = s[list(OBJ)].to_numpy(float)
            ci = np.nan_to_num(s[[f"{m}_ci" for m in OBJ]].to_numpy(float))
        nd = non_dominated(F)
        c, mk = _color(meth, j), api.method(meth).marker
        hv = table.loc[meth, "hypervolume"] if meth in table.index else math.nan
        hci = table.loc[meth, "hypervolume_ci"] if meth in table.index else math.nan
        label = f"{_label(meth)} (HV {hv:.3f}" + (f" $\\pm$ {hci:.3f})" if hci == hci else ")")
        for ax, (a, b) in zip(axes[:3], pairs):
            ia, ib = OBJ.index(a), OBJ.index(b)
            if not front:
                ax.errorbar(F[:, ia], F[:, ib], xerr=ci[:, ia], yerr=ci[:, ib], linestyle="none", color=c,
                            elinewidth=0.4, capsize=1.0, alpha=0.6)
            ax.scatter(F[nd, ia], F[nd, ib], marker=mk, s=9, color=c, label=label, zorder=3)
            ax.scatter(F[~nd, ia], F[~nd, ib], marker=mk, s=9, facecolors="none", edgecolors=c, linewidths=0.6,
                       zorder=3)
            ax.set_xlabel(METRIC_LABELS[a])
            ax.set_ylabel(METRIC_LABELS[b])
        ax3.scatter(F[nd, 0], F[nd, 1], F[nd, 2], marker=mk, s=7, color=c, depthshade=False)
        ax3.scatter(F[~nd, 0], F[~nd, 1], F[~nd, 2], marker=mk, s=7, facecolors="none", edgecolors=c,
                    linewidths=0.5, depthshade=False)
    ax3.set_xlabel("rate", fontsize=6, labelpad=-6)
    ax3.set_ylabel("G (dB)", fontsize=6, labelpad=-6)
    ax3.set_zlabel("E (J)", fontsize=6, labelpad=-6)
    ax3.tick_params(labelsize=5, pad=-2)
    _legend(fig, axes[:3], ncol=3)
    return fig



def plot_study(spec: Spec, cache: str | Path | None = None, out_dir: str | Path = "paper_figs",
               stale: bool = False) -> list[Path]:
    """Draw the study's figure from its done runs (with `stale`, also results of older code versions,
    see results.load); writes <out_dir>/<name>.png and .pdf."""
    df = load(spec, cache=cache, stale=stale)
    if df.empty:
        raise RuntimeError(f"{spec.name} [{spec.profile}]: no run is done yet; run `moisac study run` first")
    panels = list(spec.plot.get("panels") or spec.metrics)
    kind = spec.plot["kind"]
    if kind == "bars":
        fig = _bars(spec, df, panels)
    elif kind == "lines":
        fig = _lines(spec, df, panels)
    elif kind == "curves":
        fig = _curves(spec, df, panels, cache, stale)
    elif kind == "trajectory":
        fig = _trajectory(spec, df, cache, stale)
    else:
        fig = _pareto(spec, df, cache, stale)
    if spec.plot.get("title"):
        fig.suptitle(spec.plot["title"], fontsize=8, y=1.08)
    fig.tight_layout()
    from moisac.atomic import atomic_write

    out = Path(out_dir)
    paths = [out / f"{spec.name}.png", out / f"{spec.name}.pdf"]
    import matplotlib.pyplot as plt

    try:  # atomic writes: a read-only or missing --out is one StorageError naming the path
        atomic_write(paths[0], lambda f: fig.savefig(f, format="png", dpi=300))
        atomic_write(paths[1], lambda f: fig.savefig(f, format="pdf"))
    finally:
        plt.close(fig)
    return paths
