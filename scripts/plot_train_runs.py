"""Learning curves of `moisac train` run directories, against reference runs, as one PNG and PDF.

    .venv/bin/python scripts/plot_train_runs.py --out paper_figs/converge_train_runs \
        paper_figs/converge_runs/sac_chan paper_figs/converge_runs/gdm-ddpg_chan ... \
        --ref paper_figs/converge_runs/ao-hover-los --ref paper_figs/converge_runs/random

Each RUN_DIR holds the spec.json and eval.csv that `moisac train` writes. A learning run is drawn as
the mean over its seeds (each seed: the mean of its greedy evaluation episodes) against training slots
(episode x T), with a 95% Student-t band over seeds; a --ref run (a method that does not train, or
any run) is a horizontal line at the mean of its last evaluation. Panels: sum rate, beampattern gain
(dB), return (``--panels`` picks others of eval.csv's columns, as rate,gain_db,energy,return). Colours, labels and line styles come from `solvers.api.REGISTRY`, as in the study
figures (`moisac.runner.plots`).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from moisac.atomic import atomic_write
from moisac.runner.plots import METRIC_LABELS, WIDTHS, _rc
from moisac.runner.results import ci95
from solvers import api

PANELS = ("rate", "gain_db", "return")


def _load(run: Path) -> tuple[str, int, pd.DataFrame]:
    """(method, T, per-seed eval means): one row per (episode, seed)."""
    spec = json.loads((run / "spec.json").read_text())
    scenario = spec["scenarios"][0] if "scenarios" in spec else spec["scenario"]  # DRL runs / the others
    T = int(scenario["horizon"]["slots"])
    method = spec["method"]
    if spec.get("knowledge") == "los" and f"{method}-los" in api.REGISTRY:
        method = f"{method}-los"  # `--algo ao-hover --knowledge los` is the registered ao-hover-los
    ev = pd.read_csv(run / "eval.csv")
    per_seed = ev.groupby(["episode", "seed"], as_index=False).mean(numeric_only=True)
    return method, T, per_seed


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+", type=Path, help="`moisac train` run directories (spec.json, eval.csv)")
    p.add_argument("--ref", action="append", type=Path, default=[], help="reference run: a horizontal line")
    p.add_argument("--out", type=Path, required=True, help="output path without suffix (.png and .pdf)")
    p.add_argument("--panels", default=",".join(PANELS),
                   help=f"comma-separated eval.csv columns, one panel each (default {','.join(PANELS)})")
    a = p.parse_args(argv)
    for d in [*a.runs, *a.ref]:
        for f in ("spec.json", "eval.csv"):
            if not (d / f).is_file():
                print(f"plot_train_runs: {d}: no {f}", file=sys.stderr)
                return 2
    runs, refs = [_load(d) for d in a.runs], [_load(d) for d in a.ref]
    panels = [c.strip() for c in a.panels.split(",") if c.strip()]
    bad = [c for c in panels if any(c not in df.columns for _, _, df in runs + refs)]
    if not panels or bad:
        print(f"plot_train_runs: --panels: {bad[0] if bad else a.panels!r}: expected eval.csv columns such as "
              f"{','.join(PANELS)},energy,penalties", file=sys.stderr)
        return 2
    plt = _rc()
    fig, axes = plt.subplots(1, len(panels), figsize=(WIDTHS["double"], 2.2), squeeze=False)
    axes = axes[0]
    for ax, m in zip(axes, panels):
        shown: list[float] = []  # the means and reference lines: the axis limits (a 3-seed band can be wide)
        for method, T, df in runs:
            rec = api.method(method)
            ep = np.sort(df["episode"].unique())
            Y = [df[df["episode"] == e][m].to_numpy() for e in ep]
            mean = np.array([y.mean() for y in Y])
            ci = np.array([ci95(y) if len(y) > 1 else 0.0 for y in Y])
            x = ep * T
            shown += [mean.min(), mean.max()]
            ax.plot(x, mean, color=rec.color, linestyle=rec.linestyle, label=f"{rec.label} ({df['seed'].nunique()} seeds)")
            ax.fill_between(x, mean - ci, mean + ci, color=rec.color, alpha=0.15, linewidth=0)
        for method, T, df in refs:
            rec = api.method(method)
            last = df[df["episode"] == df["episode"].max()]
            shown.append(last[m].mean())
            ax.axhline(last[m].mean(), color=rec.color, linestyle=rec.linestyle or "--", label=f"{rec.label} (eval.)")
        ax.set_xlabel("Training slots")
        ax.set_ylabel(METRIC_LABELS.get(m, m))
        pad = 0.08 * (max(shown) - min(shown))
        ax.set_ylim(min(shown) - pad, max(shown) + pad)
    h, lab = axes[0].get_legend_handles_labels()
    fig.legend(h, lab, loc="lower center", ncol=4, bbox_to_anchor=(0.5, 1.0), frameon=False)
    fig.tight_layout()
    a.out.parent.mkdir(parents=True, exist_ok=True)
    for suf, fmt in ((".png", "png"), (".pdf", "pdf")):  # atomic, as the study figures (moisac.runner.plots)
        atomic_write(a.out.with_suffix(suf), lambda f: fig.savefig(f, format=fmt, dpi=300))
        print(a.out.with_suffix(suf))
    return 0


if __name__ == "__main__":
    sys.exit(main())
