"""Figures from results, at IEEE column widths (single 3.5 in, double 7.16 in), as PNG and PDF.

One figure per study (`plot_study`), one panel per metric (the paper's panel groups: Fig. 6(a)-(c) are
rate, gain and energy), the kind chosen in the study's [plot] table:

* ``bars``: one bar per method (grouped by sweep point when there is a sweep), 95% CI error bars.
* ``lines``: the metric against a sweep key (``plot.x``), one line per method, 95% CI error bars.
* ``curves``: learning curves against the training episode, one curve per method or per value of
  ``plot.hue``, 95% CI bands over seeds; the methods that do not learn are horizontal reference lines at
  their evaluation mean. ``plot.source`` "eval" draws the greedy evaluations during training (no
  exploration noise; the default when the profile has ``run.eval_every``), "train" the training
  episodes themselves (with exploration noise, moving average ``plot.smooth``; the default otherwise).
  The legend's title says which.
* ``trajectory``: UAV paths of evaluation episode 0, one panel per value of ``plot.x``.
* ``pareto``: (a)-(c) each method's non-dominated front in each pair of objectives (a weighted-sum
  method's mean over seeds per weight, a reference method's fronts pooled over seeds), (d) each
  method's hypervolume (`results.pareto_table`: pymoo's HV in the shared normalisation of
  `solvers.pareto`) as bars with 95% CIs over seeds.

Long-tailed CIs do not squash a panel: the y range is the bulk of the data (the means, and the
references; for curves the means after the first tenth of training) plus at most `TAIL_REACH` of its
span on either side; an error bar that reaches past it ends in a triangle on the axis and the panel
notes how far it goes (`_clip_tails`). A figure drawn from a partial study says so below the panels
("partial: n of m runs").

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

from .results import curves, eval_curves, fronts, load, pareto_table, summarize, trajectories
from .schema import Spec

__all__ = ["plot_study", "figure", "run_counts", "curve_source", "clip_curves", "draw_pareto", "WIDTHS", "LABELS",
           "METRIC_LABELS", "TAIL_REACH"]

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
TAIL_REACH = 0.3  # how far past the bulk of a panel's data (a fraction of its span) the y axis reaches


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


def _legend(fig, axes, ncol=None, title: str | None = None):
    handles, labels = {}, []
    for ax in axes:
        for h, l in zip(*ax.get_legend_handles_labels()):
            if l not in handles:
                handles[l] = h
                labels.append(l)
    if labels and fig.get_figwidth() <= WIDTHS["single"] + 0.01:  # single column: inside, not wider
        axes[0].legend([handles[l] for l in labels], labels, fontsize=5, ncol=1 if len(labels) < 5 else 2,
                       framealpha=0.7, loc="best", title=title, title_fontsize=5)
    elif labels:
        fig.legend([handles[l] for l in labels], labels, loc="lower center", ncol=ncol or min(len(labels), 6),
                   bbox_to_anchor=(0.5, 1.0), frameon=False, title=title, title_fontsize=6)


def _other_keys(spec: Spec, used: set[str]) -> list[str]:
    return [k for k in spec.sweep_keys if k not in used]


def _series_label(method: str, row: pd.Series | dict, keys: list[str]) -> str:
    extra = ", ".join(f"{k.split('.')[-1]}={_fmt(row[k])}" for k in keys)
    return _label(method) + (f" ({extra})" if extra else "")


# ----------------------------------------------------------------------------------------------


def _fmt_num(v: float) -> str:
    a = abs(v)
    return f"{v:,.0f}" if a >= 100 else f"{v:.1f}" if a >= 10 else f"{v:.2f}"


def _clip_tails(ax, core, ends, reach: float = TAIL_REACH, floor: float | None = None, what: str = "CI",
                marks: bool = True, note: bool = True) -> tuple[bool, bool]:
    """Set the y range of `ax` to the bulk of its data and mark what it leaves out.

    `core`: the values that must be seen (means, bar tops, reference lines); `ends`: (x, low, high,
    colour) of every error bar or band (low/high may be NaN). The y range is the span of `core` plus at
    most `reach` of that span on either side: the error bars beyond it end in a triangle (``^`` above,
    ``v`` below) on the axis edge, and the panel notes how far the furthest one goes. Without such a
    tail the range is the usual one (everything, a small margin). `floor`: the bars' base, where the axis
    starts (an error bar below it is clipped there). Returns (clipped below, clipped above)."""
    core = np.asarray([v for v in np.ravel(np.asarray(core, float)) if np.isfinite(v)])
    if not len(core):
        return False, False
    lo_all = np.array([e[1] for e in ends], float) if ends else np.array([])
    hi_all = np.array([e[2] for e in ends], float) if ends else np.array([])
    a, b = float(core.min()), float(core.max())
    span = (b - a) or max(abs(a) * 0.1, 1e-9)
    A = float(np.nanmin(np.r_[lo_all, hi_all, a])) if len(lo_all) else a
    B = float(np.nanmax(np.r_[lo_all, hi_all, b])) if len(hi_all) else b
    wlo, whi = a - reach * span, b + reach * span
    if floor is not None:  # bars rise from their base: the axis starts there, a CI below it is clipped
        wlo = floor
    below, above = A < wlo - 1e-9 * span, B > whi
    y0, y1 = (wlo if below else A), (whi if above else B)
    pad = 0.05 * (y1 - y0)
    y0 = y0 if below or floor is not None else y0 - pad
    y1 = y1 if above else y1 + pad
    if y1 <= y0:  # one value: a range around it
        y0, y1 = (y0 if floor is not None else y0 - span), y1 + span
    ax.set_ylim(y0, y1)
    notes = []
    for clipped, edge, sign, tri, far in ((above, y1, 1, "^", B), (below, y0, -1, "v", A)):
        if not clipped:
            continue
        if marks:
            for x, lo, hi, c in ends:
                v = hi if sign > 0 else lo
                if v == v and (v > edge if sign > 0 else v < edge):
                    ax.plot([x], [edge], marker=tri, color=c, ms=3.5, clip_on=False, zorder=6, linestyle="none")
        arrow = "\u25b2" if sign > 0 else "\u25bc"
        notes.append((sign, f"{arrow} {what} to {_fmt_num(far)}"))
    for sign, text in notes if note else ():
        _edge_note(ax, sign, text)
    return below, above


def _edge_note(ax, sign: int, text: str) -> None:
    """A note of what the y range leaves out, above the panel's top-right corner (beside its "(a)"), off
    the data; the note of the upper edge first."""
    notes = getattr(ax, "_moisac_notes", [])
    notes = sorted([*notes, (sign, text)], key=lambda t: -t[0])
    ax._moisac_notes = notes
    for t in [t for t in ax.texts if t.get_gid() == "clip-note"]:
        t.remove()
    ax.text(1.0, 1.01, "clipped: " + "   ".join(t for _, t in notes), transform=ax.transAxes, ha="right", va="bottom",
            fontsize=5, color="0.25", gid="clip-note")


def _clip_curves(ax, means, refs, ends) -> None:
    """The y range of a curves panel: the bulk of the curves' means (those within half the 5-95% range
    beyond it: an early dip or spike is left out), the reference lines, and bands up to 15% of that
    span beyond it; the note names the clipped curve values (how far, and the episode) or bands.
    `means`: (x, mean) of every curve point; `refs`: reference line values; `ends`: (x, low, high,
    colour) of the bands. Public as `clip_curves` (scripts/plot_train_runs.py can use it)."""
    mv = np.array([v for _, v in means], float)
    mv = mv[np.isfinite(mv)]
    bulk = mv
    if len(mv) > 4:
        q5, q95 = np.quantile(mv, [0.05, 0.95])
        r = (q95 - q5) or 1.0
        bulk = mv[(mv >= q5 - 0.5 * r) & (mv <= q95 + 0.5 * r)]
    below, above = _clip_tails(ax, [*bulk, *refs], ends, reach=0.15, marks=False, note=False)
    y0, y1 = ax.get_ylim()
    for clipped, sign in ((above, 1), (below, -1)):
        if not clipped:
            continue
        out = [(e, v) for e, v in means if (v > y1 if sign > 0 else v < y0)]
        arrow = "\u25b2" if sign > 0 else "\u25bc"
        if out:
            e, v = max(out, key=lambda t: sign * t[1])
            text = f"{arrow} curve to {_fmt_num(v)} (episode {int(e):,})"
        else:
            edges = np.array([hi if sign > 0 else lo for _, lo, hi, _ in ends], float)
            far = float(np.nanmax(edges) if sign > 0 else np.nanmin(edges))
            text = f"{arrow} CI band to {_fmt_num(far)}"
        _edge_note(ax, sign, text)


def _bars(spec: Spec, df: pd.DataFrame, panels: list[str]):
    plt, fig, axes = _panels(spec, len(panels))
    s = summarize(df, metrics=panels)
    keys = spec.sweep_keys
    methods = list(dict.fromkeys(s["method"]))
    cats = [()] if not keys else list(dict.fromkeys(tuple(r[k] for k in keys) for _, r in s.iterrows()))
    width = 0.8 / (len(methods) if len(cats) > 1 else 1)
    for ax, m in zip(axes, panels):
        base = _bar_base(s, m)
        core, ends = [base], []
        for j, meth in enumerate(methods):
            sub = s[s["method"] == meth]
            for c, cat in enumerate(cats):
                row = sub if not keys else sub[[tuple(r[k] for k in keys) == cat for _, r in sub.iterrows()]]
                if row.empty:
                    continue
                x = (c + (j - (len(methods) - 1) / 2) * width) if len(cats) > 1 else j
                mean, err = row[m].iloc[0], row[f"{m}_ci"].iloc[0]
                ax.bar(x, mean - base, bottom=base, width=width * 0.9, color=_color(meth, j),
                       hatch=None if _trains(meth) else "//", edgecolor="white", linewidth=0.3,
                       yerr=None if err != err else err, capsize=2, error_kw={"elinewidth": 0.7},
                       label=_label(meth) if c == 0 else None)
                core.append(mean)
                if err == err:
                    ends.append((x, mean - err, mean + err, _color(meth, j)))
        if len(cats) > 1:
            ax.set_xticks(range(len(cats)), [", ".join(_fmt(v) for v in cat) for cat in cats])
            ax.set_xlabel(", ".join(_key_label(k) for k in keys))
        else:
            ax.set_xticks(range(len(methods)), [_label(x) for x in methods], rotation=45, ha="right")
        ax.set_ylabel(METRIC_LABELS[m])
        _clip_tails(ax, core, ends, floor=base)
    if len(cats) > 1:
        _legend(fig, axes)
    return fig


def _bar_base(s: pd.DataFrame, m: str) -> float:
    """0, or for metrics that are all negative (dB) a floor below the lowest CI, so bars rise from it."""
    lo = (s[m] - s[f"{m}_ci"].fillna(0)).min()
    hi = (s[m] + s[f"{m}_ci"].fillna(0)).max()
    if lo < 0 and hi <= 0:
        lo = max(lo, s[m].min() - TAIL_REACH * ((s[m].max() - s[m].min()) or 1))  # not below a clipped tail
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
        core, ends = [], []
        for j, ((meth, *rest), g) in enumerate(s.groupby(["method", *others], sort=False, dropna=False)):
            g = g.sort_values(x, key=lambda c: c.map(pos)) if numeric else g.assign(_p=g[x].map(pos)).sort_values("_p")
            xv = [pos[v] for v in g[x]]
            err = g[f"{m}_ci"].to_numpy()
            ax.errorbar(xv, g[m], yerr=None if np.all(np.isnan(err)) else np.nan_to_num(err), capsize=2,
                        marker="o", linestyle=_style(meth), color=_color(meth, j),
                        label=_series_label(meth, dict(zip(others, rest)), others), elinewidth=0.7)
            core += list(g[m])
            ends += [(xx, mu - e, mu + e, _color(meth, j)) for xx, mu, e in zip(xv, g[m], err) if e == e]
        ax.set_xlabel(spec.plot.get("xlabel") or _key_label(x))
        ax.set_ylabel(METRIC_LABELS[m])
        if spec.plot.get("xscale") == "log":
            ax.set_xscale("log")
        if not numeric:
            ax.set_xticks(range(len(xs)), [_fmt(v) for v in xs], rotation=30 if len(xs) > 3 else 0)
        elif len(xs) <= 8:
            ax.set_xticks(xs)
        _clip_tails(ax, core, ends)
    _legend(fig, axes)
    return fig


clip_curves = _clip_curves


def _smooth(y: np.ndarray, w: int) -> np.ndarray:
    return pd.Series(y).rolling(w, min_periods=1).mean().to_numpy()


def curve_source(spec: Spec) -> str:
    """What a curves figure draws: ``plot.source``, else the greedy evaluations during training when the
    profile makes them (``run.eval_every`` > 0), else the training episodes."""
    return spec.plot.get("source") or ("eval" if spec.run.get("eval_every") else "train")


def _curves(spec: Spec, df: pd.DataFrame, panels: list[str], cache, stale: bool = False):
    from .results import ci95

    plt, fig, axes = _panels(spec, len(panels))
    src = curve_source(spec)
    c = curves(spec, cache=cache, stale=stale) if src == "train" else eval_curves(spec, cache=cache, stale=stale)
    hue = spec.plot.get("hue", "method")
    others = _other_keys(spec, {hue})
    w = spec.plot.get("smooth", 1 if src == "eval" else max(1, spec.run["episodes"] // 20))
    groups = ["method", *others] if hue == "method" else ["method", hue, *others]
    drl = c[c["method"].map(_trains).astype(bool)] if not c.empty else c  # the methods that train
    n_seeds = 0
    for ax, m in zip(axes, panels):
        core, ends, means = [], [], []  # references; band edges; (episode, mean) of every curve
        for j, (keys, g) in enumerate(drl.groupby(groups, sort=False, dropna=False) if not drl.empty else []):
            d = dict(zip(groups, keys))
            per_run = {run: _smooth(gg.sort_values("episode")[m].to_numpy(), w) for run, gg in g.groupby("key")}
            ep = np.sort(g["episode"].unique())
            Y = np.array([v for v in per_run.values() if len(v) == len(ep)])
            if not len(Y):
                continue
            n_seeds = max(n_seeds, len(Y))
            mean = Y.mean(axis=0)
            ci = np.array([ci95(Y[:, t]) for t in range(Y.shape[1])]) if len(Y) > 1 else np.zeros_like(mean)
            ci = np.nan_to_num(ci)
            label = _series_label(d["method"], d, others) if hue == "method" else \
                f"{_label(d['method'])}, {_key_label(hue).lower()} {_fmt(d[hue])}"
            color = _color(d["method"], j) if hue == "method" else plt.get_cmap("viridis")(j / max(1, drl.groupby(groups).ngroups - 1))
            ax.plot(ep, mean, color=color, label=label, gid=f"curve:{src}")
            ax.fill_between(ep, mean - ci, mean + ci, color=color, alpha=0.15, linewidth=0)
            means += list(zip(ep, mean))
            ends += [(e, mu - h, mu + h, color) for e, mu, h in zip(ep, mean, ci)]
        if spec.plot.get("baselines", True):
            base = df[~df["method"].map(_trains).astype(bool)]
            for j, (meth, g) in enumerate(base.groupby("method", sort=False)):
                ax.axhline(g[m].mean(), color=_color(meth, j), linestyle=_style(meth), label=_label(meth) + " (reference)")
                core.append(g[m].mean())
        ax.set_xlabel("Training episode")
        ax.set_ylabel(METRIC_LABELS[m])
        _clip_curves(ax, means, core, ends)
    if src == "eval":
        every, n_ev = spec.run.get("eval_every"), spec.run.get("eval_episodes")
        title = (f"Curves: greedy evaluation during training (no exploration noise): every {every} training "
                 f"episodes, mean of {n_ev} evaluation episodes")
    else:
        title = ("Curves: training episodes (with exploration noise)"
                 + (f", moving average over {w} episodes" if w > 1 else ""))
    title += (f";\nbands: 95% CI over {n_seeds} seeds. Horizontal lines: methods that do not learn "
              "(mean of their final evaluation).")
    _legend(fig, axes, ncol=4, title=title)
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


_PAIRS = [("rate", "gain_db"), ("rate", "energy"), ("gain_db", "energy")]
_SENSE = {"rate": 1.0, "gain_db": 1.0, "energy": -1.0}  # maximised, maximised, minimised (solvers.pareto)
_MARKERS = ["o", "s", "D", "^", "v", "P", "X", "*", "h", "<", ">", "p"]


def _method_points(pts: pd.DataFrame, keys: list[str]) -> dict[str, np.ndarray]:
    """Method -> its points (n, 3) in natural units: a weighted-sum method's mean over seeds at each sweep
    point, a reference method's fronts pooled over the seeds."""
    OBJ = list(api.OBJECTIVES)
    out = {}
    for meth in dict.fromkeys(pts["method"]):
        g = pts[pts["method"] == meth]
        if bool((g["source"] == "front").all()):
            out[meth] = g[OBJ].to_numpy(float)
        else:
            s = summarize(g.drop(columns=["source"]), by=["method", *keys], metrics=OBJ)
            out[meth] = s[OBJ].to_numpy(float)
    return out


def _front2(P: np.ndarray, a: str, b: str) -> np.ndarray:
    """The points of P (n, 2) that no other point of P beats in both objectives a, b; sorted by a."""
    if not len(P):
        return P
    F = P[api.non_dominated(P, (_SENSE[a], _SENSE[b]))]
    F = np.unique(F, axis=0)
    return F[np.argsort(F[:, 0])]


def draw_pareto(pts: pd.DataFrame, table: pd.DataFrame, keys: list[str], height: float = 4.9):
    """(a)-(c): each method's non-dominated front in one pair of objectives; (d): the hypervolume per
    method (mean and 95% CI over seeds, from `table`: `results.pareto_table`) as bars. `pts`:
    `results.fronts`."""
    plt = _rc()
    OBJ = list(api.OBJECTIVES)
    fig, axs = plt.subplots(2, 2, figsize=(WIDTHS["double"], height))
    axes = list(axs.ravel())
    P = _method_points(pts, keys)
    used, style = set(), {}
    for meth in P:  # the registry's marker, or the next free one where two methods would share it
        mk = api.method(meth).marker
        if mk in used:
            mk = next(x for x in _MARKERS if x not in used)
        used.add(mk)
        style[meth] = (api.method(meth).color, mk, api.method(meth).linestyle)
    for i, (ax, (a, b)) in enumerate(zip(axes[:3], _PAIRS)):
        ia, ib = OBJ.index(a), OBJ.index(b)
        for meth, F in P.items():
            c, mk, ls = style[meth]
            Q = _front2(F[:, [ia, ib]], a, b)
            ax.plot(Q[:, 0], Q[:, 1], color=c, marker=mk, ms=3.2, lw=0.9, linestyle=ls, label=_label(meth),
                    markeredgewidth=0.4, markeredgecolor="white" if mk not in ("x", "+") else c, gid="front")
        ax.set_xlabel(METRIC_LABELS[a])
        ax.set_ylabel(METRIC_LABELS[b])
        arrow = "\u2197" if _SENSE[b] > 0 else "\u2198"  # both objectives maximised: up-right; energy: down
        ax.set_title(f"({chr(97 + i)}) {_SHORT[a]} vs {_SHORT[b]} (better: {arrow})", fontsize=7, loc="left")
    ax = axes[3]
    t = table[table["method"].isin(list(P))].sort_values("hypervolume", ascending=True)
    y = np.arange(len(t))
    hv, ci = t["hypervolume"].to_numpy(float), np.nan_to_num(t["hypervolume_ci"].to_numpy(float))
    ax.barh(y, hv, xerr=ci, color=[style[m][0] for m in t["method"]], height=0.7, capsize=1.5,
            error_kw={"elinewidth": 0.7}, edgecolor="white", linewidth=0.3, gid="hv")
    for yy, v, e in zip(y, hv, ci):
        ax.text(v + e + 0.01 * max(1e-9, np.nanmax(hv + ci)), yy, f"{v:.3f}", va="center", fontsize=5.5)
    ax.set_yticks(y, [_label(m) for m in t["method"]])
    ax.set_xlim(0, 1.2 * float(np.nanmax(hv + ci)) if len(t) else 1)
    ax.set_xlabel("Hypervolume (normalised objective space, higher is better)")
    ax.set_title("(d) hypervolume per method", fontsize=7, loc="left")
    ax.grid(axis="y", visible=False)
    n_seeds = int(table["n_seeds"].max()) if len(table) else 0
    _legend(fig, axes[:3], ncol=5)
    fig.tight_layout()
    fig.text(0.5, 0.0, "(a)-(c): each method's points that no other point of the same method beats in both "
             "objectives of the panel; a weighted-sum method's points are its means over the seeds at each "
             "weight $\\zeta$,\na reference method's fronts are pooled over the seeds. (d): pymoo's HV of each "
             "seed's point set in the shared normalisation and reference point of solvers.pareto, "
             f"mean and 95% CI over {n_seeds} seeds.", ha="center", va="top", fontsize=5.5, color="0.25")
    fig._moisac_below = 2  # lines of text below the panels (`_mark_runs` goes under them)
    return fig


_SHORT = {"rate": "rate", "gain_db": "gain", "energy": "energy"}


def _pareto(spec: Spec, df: pd.DataFrame, cache, stale: bool):
    pts = fronts(spec, cache=cache, stale=stale)
    table = pareto_table(spec, cache=cache, stale=stale)
    return draw_pareto(pts, table, list(spec.sweep_keys), height=spec.plot.get("height") or 4.9)


def run_counts(spec: Spec, cache: str | Path | None = None, stale: bool = False) -> tuple[int, int, int]:
    """(runs the figure is drawn from, runs of the study, how many of the former are results of an older
    code version): the study's unique runs, done under the current code or (with `stale`) before."""
    from .study import plan_study, stale_index

    p = plan_study(spec, cache)
    idx = stale_index(p.cache) if stale and p.pending else {}
    old = sum(r.base_key in idx for r in p.pending)
    return len(p.done) + old, len(p.unique), old


def _mark_runs(fig, n: int, m: int, old: int) -> None:
    """'partial: n of m runs', in red below the panels, when the figure is drawn from part of the study's
    runs (`old`, the runs from an older code version taken with --stale, count as drawn: the CLI warns)."""
    if n < m:
        below = getattr(fig, "_moisac_below", 0) * 5.5 * 1.25 / 72 / fig.get_figheight()
        fig.text(0.0, -below - 0.01, f"partial: {n} of {m} runs", ha="left", va="top", fontsize=6.5,
                 color="#b00000", fontweight="bold", gid="runs-mark")


def figure(spec: Spec, cache: str | Path | None = None, stale: bool = False):
    """The study's figure (a matplotlib Figure) from its done runs; see `plot_study`."""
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
    if kind != "pareto":
        fig.tight_layout()
    _mark_runs(fig, *run_counts(spec, cache, stale))
    return fig


def plot_study(spec: Spec, cache: str | Path | None = None, out_dir: str | Path = "paper_figs",
               stale: bool = False) -> list[Path]:
    """Draw the study's figure from its done runs (with `stale`, also results of older code versions,
    see results.load); writes <out_dir>/<name>.png and .pdf."""
    fig = figure(spec, cache, stale)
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
