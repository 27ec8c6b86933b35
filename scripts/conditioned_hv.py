"""Hypervolume of weight-conditioned policies over the Pareto study's weights, per seed (issue 37 ablations).

    .venv/bin/python scripts/conditioned_hv.py "learned=paper_figs/pareto_diagnosis/gdmddpg-cond_50k/policy.pt" \
        "zeta_alpha=0.3=RUN_DIR" [--partitions 4] [--episodes N] [--csv OUT]

Each LABEL=FILE is a `moisac export` file or a run directory of a weight-conditioned agent. Its agents
(one per seed) are rolled out at every weight of the das-dennis lattice (`solvers.api.weights`, 15 at 4
partitions; `solvers.api.evaluate_policy` with ``zeta``, the run's evaluation episodes), and each seed's
15 points (rate, G, energy) are scored as the Pareto study scores a method's points
(`solvers.api.hypervolume` and `expected_utility`: the same fixed normalisation and reference point as
`study table`'s Pareto analysis, so the numbers sit beside docs/results/pareto.md's). Printed per
label: HV and EU as the mean and 95% CI over seeds, the ranges of each objective over the weights
(seed means) and the boundary penalties per episode averaged over the weights.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def score(label: str, path: str, partitions: int = 4, episodes: int | None = None) -> tuple[dict, pd.DataFrame]:
    """(summary row, per (weight, seed) rows) of one conditioned policy."""
    from solvers import api

    spec, agent = api.load_policy(path)
    W = api.weights(partitions)
    rows = []
    for z in W:
        for r in api.evaluate_policy(spec, agent, episodes=episodes, zeta=tuple(float(v) for v in z)):
            rows.append({"label": label, "zeta": tuple(round(float(v), 6) for v in z), "seed": r["seed"],
                         **{m: r[m] for m in ("return", "rate", "gain_db", "energy", "penalties")}})
    df = pd.DataFrame(rows)
    return summarise(label, df, W), df


def summarise(label: str, df: pd.DataFrame, W) -> dict:
    """The summary row of per-(weight, seed) rows `df` (columns zeta, seed, return and the objectives):
    each seed's points scored as the Pareto study scores a method's (HV and EU at the weights W), the
    mean and 95% CI over seeds, the ranges of the seed means over the weights and the mean penalties."""
    from moisac.runner.results import ci95
    from solvers import api

    hv, eu = [], []
    for _, g in df.groupby("seed"):
        F = g[list(api.OBJECTIVES)].to_numpy(float)
        hv.append(api.hypervolume(F))
        eu.append(api.expected_utility(F, W))
    means = df.groupby("zeta")[["rate", "gain_db", "energy"]].mean()
    return {"label": label, "seeds": len(hv), "hypervolume": float(np.mean(hv)), "hypervolume_ci": ci95(hv),
            "expected_utility": float(np.mean(eu)), "expected_utility_ci": ci95(eu),
            **{f"{m}_range": float(means[m].max() - means[m].min()) for m in ("rate", "gain_db", "energy")},
            "penalties": float(df["penalties"].mean()), "mean_return": float(df["return"].mean())}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("policies", nargs="+", metavar="LABEL=FILE")
    p.add_argument("--partitions", type=int, default=4, help="das-dennis partitions (default 4: 15 weights)")
    p.add_argument("--episodes", type=int, default=None, help="evaluation episodes per weight (default the run's)")
    p.add_argument("--csv", type=Path, default=None, help="write the summary rows as CSV (and the per-seed rows beside it)")
    a = p.parse_args(argv)
    summary, detail = [], []
    for item in a.policies:
        label, _, path = item.rpartition("=")
        if not label or not path:
            p.error(f"{item!r}: expected LABEL=FILE")
        s, d = score(label, path, a.partitions, a.episodes)
        summary.append(s)
        detail.append(d)
    table = pd.DataFrame(summary)
    with pd.option_context("display.width", 200, "display.max_columns", 30):
        print(table.to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    if a.csv:
        a.csv.parent.mkdir(parents=True, exist_ok=True)
        table.to_csv(a.csv, index=False)
        pd.concat(detail, ignore_index=True).to_csv(a.csv.with_name(a.csv.stem + "_seeds.csv"), index=False)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
