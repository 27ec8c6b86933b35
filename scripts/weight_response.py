"""How each method's objectives move with the importance weights zeta, from a weight sweep's table.

    .venv/bin/moisac study table studies/pareto.toml --profile converge \
        --cache paper_figs/results/converge/pareto --stale --csv pareto.csv
    .venv/bin/python scripts/weight_response.py pareto.csv

The table is `study table`'s summary (one row per method and weight, columns ``method``,
``scenario.reward.zeta`` and the seed means ``rate``, ``gain_db``, ``energy``). Per method and objective
it prints the range over the weights (max - min of the seed means) and the Pearson correlation of the
objective with its own weight (rate with zeta1, G in dB with zeta2, energy with zeta3: a policy that
follows the weight has a positive, positive and negative one). A weight-conditioned agent that ignores
its weight has ranges near 0.

``--coverage N`` also prints how often N training episodes of Dirichlet(alpha) weights (the conditioned
agent's draws, `moisac.wrappers.ZetaConditionedVecEnv`) fall within L1 distance 0.25 of each weight of
the table: the expected count, N times the Dirichlet probability of that ball (by Monte Carlo,
1,000,000 draws, seed 0).
"""

from __future__ import annotations

import argparse
import ast
import sys
from pathlib import Path

import numpy as np
import pandas as pd

OBJECTIVES = (("rate", 0), ("gain_db", 1), ("energy", 2))


def response(table: pd.DataFrame) -> pd.DataFrame:
    """One row per method: ``<objective>_range`` and ``<objective>_corr`` for rate, gain_db, energy."""
    rows = []
    for method, x in table.groupby("method", sort=False):
        Z = np.array([ast.literal_eval(z) if isinstance(z, str) else tuple(z) for z in x["scenario.reward.zeta"]], float)
        row = {"method": method, "weights": len(x)}
        for name, j in OBJECTIVES:
            v = x[name].to_numpy(float)
            row[f"{name}_range"] = float(v.max() - v.min())
            row[f"{name}_corr"] = float(np.corrcoef(Z[:, j], v)[0, 1]) if v.std() > 0 and Z[:, j].std() > 0 else float("nan")
        rows.append(row)
    return pd.DataFrame(rows)


def coverage(weights: np.ndarray, episodes: int, alpha: float = 1.0, radius: float = 0.25) -> np.ndarray:
    """Expected number of `episodes` Dirichlet(alpha) draws within L1 `radius` of each weight."""
    draws = np.random.default_rng(0).dirichlet([alpha] * 3, size=1_000_000)
    return np.array([episodes * np.mean(np.abs(draws - w).sum(axis=1) <= radius) for w in weights])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("table", type=Path, help="`study table --csv` of a weight sweep (scenario.reward.zeta)")
    p.add_argument("--coverage", type=int, default=0, metavar="N",
                   help="also the expected Dirichlet(1) training draws of N episodes near each weight")
    a = p.parse_args(argv)
    try:
        table = pd.read_csv(a.table)
        missing = [c for c in ("method", "scenario.reward.zeta", "rate", "gain_db", "energy") if c not in table]
    except (OSError, pd.errors.ParserError) as e:
        print(f"weight_response: {a.table}: {e}", file=sys.stderr)
        return 2
    if missing:
        print(f"weight_response: {a.table}: no column {missing[0]!r}: expected `study table --csv` of a zeta sweep",
              file=sys.stderr)
        return 2
    r = response(table)
    print("| method | weights | rate range | corr(rate, zeta1) | G range (dB) | corr(G, zeta2) | energy range (J/slot) "
          "| corr(energy, zeta3) |")
    print("|---|---|---|---|---|---|---|---|")
    for _, x in r.iterrows():
        print(f"| {x['method']} | {x['weights']} | {x['rate_range']:.2f} | {x['rate_corr']:+.2f} | {x['gain_db_range']:.1f} "
              f"| {x['gain_db_corr']:+.2f} | {x['energy_range']:.1f} | {x['energy_corr']:+.2f} |")
    if a.coverage:
        zs = sorted({z for z in table["scenario.reward.zeta"]}, key=str)
        W = np.array([ast.literal_eval(z) for z in zs], float)
        for z, c in zip(zs, coverage(W, a.coverage)):
            print(f"{z}: {c:.0f} of {a.coverage} training episodes within L1 0.25")
    return 0


if __name__ == "__main__":
    sys.exit(main())
