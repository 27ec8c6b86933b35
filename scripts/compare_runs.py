"""Final greedy evaluations of `moisac train` / `bench learn` run directories, as one table, and a
claim test of one run against another.

    .venv/bin/python scripts/compare_runs.py paper_figs/paper_config_runs/*_50k \
        --csv paper_figs/paper_config_runs/final_50k.csv \
        --versus gdmddpg-paper_50k ddpg-paper_50k

Each RUN_DIR holds the spec.json and eval.csv that the training loop writes. A run's final evaluation
is its last evaluated episode: per seed, the mean over its greedy evaluation episodes. Printed per run
(one markdown row): the mean +- the 95% Student-t half-width over seeds of rate (bit/s/Hz), G (dB),
energy (J/slot), boundary penalties per episode and return, and the per-seed returns. ``--csv`` writes
the per-seed rows (run, method, seed, slots, metrics).

``--versus A B`` (run folder names) tests the paper's Fig. 3 claims of A against B (GDMDDPG against
DDPG: +50% rate, +32.9% G, -19.3% energy): per metric the difference of the means with its Welch 95%
interval (scipy's ``ttest_ind(equal_var=False).confidence_interval``), relative to B's mean (G: in dB
and relative to B's mean linear G). The verdict: "holds" when the interval excludes 0 on the claimed
side, "does not hold" when it excludes 0 on the other side, else "inside the CIs" (the data cannot
tell); whether the paper's size lies inside the interval is said beside it.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

from moisac.atomic import atomic_write
from moisac.runner.results import ci95

METRICS = ("rate", "gain_db", "energy", "penalties", "return")
# the paper's Fig. 3 claims, GDMDDPG against DDPG: metric -> (relative change, better direction)
CLAIMS = {"rate": (0.50, +1), "gain": (0.329, +1), "energy": (-0.193, -1)}


def final(run: Path) -> pd.DataFrame:
    """Per-seed means of a run's last evaluated episode, with its method and training slots."""
    spec = json.loads((run / "spec.json").read_text())
    T = int(spec["scenarios"][0]["horizon"]["slots"])
    ev = pd.read_csv(run / "eval.csv")
    last = ev[ev["episode"] == ev["episode"].max()]
    per_seed = last.groupby("seed", as_index=False)[list(METRICS)].mean()
    per_seed.insert(0, "run", run.name)
    per_seed.insert(1, "method", spec["method"])
    per_seed.insert(3, "slots", int(ev["episode"].max()) * T)
    return per_seed


def _cell(v: np.ndarray, fmt: str) -> str:
    return f"{format(v.mean(), fmt)} +- {format(ci95(v), fmt)}"


def row(df: pd.DataFrame) -> str:
    fmts = {"rate": ".2f", "gain_db": ".2f", "energy": ".1f", "penalties": ".1f", "return": ".0f"}
    cells = [_cell(df[m].to_numpy(), fmts[m]) for m in METRICS]
    seeds = " / ".join(f"{x:+.0f}" for x in df["return"])
    return f"| {df['run'].iloc[0]} | {df['slots'].iloc[0]:,} | {len(df)} | " + " | ".join(cells) + f" | {seeds} |"


def versus(a: pd.DataFrame, b: pd.DataFrame) -> list[str]:
    """The three claims of a against b, one line each."""
    lines = []
    for claim, (size, side) in CLAIMS.items():
        if claim == "gain":
            xa, xb = 10 ** (a["gain_db"].to_numpy() / 10), 10 ** (b["gain_db"].to_numpy() / 10)
            ddb = a["gain_db"].mean() - b["gain_db"].mean()
        else:
            xa, xb = a[claim].to_numpy(), b[claim].to_numpy()
        with warnings.catch_warnings():  # a run whose seeds agree exactly (hovering: one energy) warns
            warnings.simplefilter("ignore", RuntimeWarning)
            res = stats.ttest_ind(xa, xb, equal_var=False)
            lo, hi = res.confidence_interval(0.95)
        ref = xb.mean()
        d, lo, hi = (xa.mean() - ref) / ref, lo / ref, hi / ref
        if (lo > 0 and side > 0) or (hi < 0 and side < 0):
            verdict = "holds"
        elif (hi < 0 and side > 0) or (lo > 0 and side < 0):
            verdict = "does not hold"
        else:
            verdict = "inside the CIs"
        inside = "inside" if lo <= size <= hi else "outside"
        extra = f" ({ddb:+.2f} dB)" if claim == "gain" else ""
        lines.append(f"- {claim}: {d:+.1%}{extra}, 95% interval [{lo:+.1%}, {hi:+.1%}] (paper {size:+.1%}, "
                     f"{inside} it): **{verdict}**")
    return lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+", type=Path, help="run directories (spec.json, eval.csv)")
    p.add_argument("--csv", type=Path, default=None, help="write the per-seed final rows here")
    p.add_argument("--versus", nargs=2, metavar=("A", "B"), default=None,
                   help="test the paper's Fig. 3 claims of run A against run B (folder names)")
    a = p.parse_args(argv)
    for d in a.runs:
        for f in ("spec.json", "eval.csv"):
            if not (d / f).is_file():
                print(f"compare_runs: {d}: no {f}", file=sys.stderr)
                return 2
    frames = {d.name: final(d) for d in a.runs}
    print("| run | slots | seeds | rate | G (dB) | energy (J/slot) | penalties | return | returns per seed |")
    print("|---|---|---|---|---|---|---|---|---|")
    for df in frames.values():
        print(row(df))
    if a.csv is not None:
        table = pd.concat(frames.values(), ignore_index=True)
        atomic_write(a.csv, lambda f: f.write(table.to_csv(index=False).encode()))
        print(a.csv)
    if a.versus:
        missing = [n for n in a.versus if n not in frames]
        if missing:
            print(f"compare_runs: --versus: no run named {missing[0]!r}: expected one of {sorted(frames)}",
                  file=sys.stderr)
            return 2
        print(f"\n{a.versus[0]} against {a.versus[1]}:")
        print("\n".join(versus(frames[a.versus[0]], frames[a.versus[1]])))
    return 0


if __name__ == "__main__":
    sys.exit(main())
