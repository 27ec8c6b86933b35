"""A trained agent at every weight of a das-dennis sweep: what it does and how well its critic knows it.

    .venv/bin/python scripts/diagnose_weights.py RUN_DIR [--partitions 4] [--episodes 2] [--csv OUT]

RUN_DIR is a `moisac train` run folder (not a `moisac export` file: an export keeps no critic to
diagnose). For each weight zeta of the sweep
(`solvers.pareto` das-dennis, 15 weights at 4 partitions) the agents are evaluated and diagnosed with
reward.zeta = zeta (a weight-conditioned agent, `gdmddpg-cond`, is shown that weight; any other agent
acts as it always does and only the scoring changes):
- the greedy evaluation (`solvers.api.evaluate_policy`, the run's evaluation episodes): rate, G, energy,
  penalties and the return under zeta;
- `moisac diagnose`'s critic numbers on held-out greedy episodes under zeta (`solvers.api.diagnose`):
  the mean Q against the Monte-Carlo return, the bias, the RMSE relative to the spread of the returns,
  their correlation, and for the split critic the beam head's R^2 and the flight head's bias.
One printed row per weight (means over the agents); ``--csv`` writes them.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from moisac.atomic import atomic_write
from solvers import api


def per_weight(spec, agent, zetas, episodes: int) -> pd.DataFrame:
    rows = []
    for z in zetas:
        z = tuple(float(v) for v in z)
        ev = api.evaluate_policy(spec, agent, zeta=z)
        scs = tuple(s.with_overrides({"reward.zeta": list(z)}) for s in spec.scenarios)
        d = api.diagnose(dataclasses.replace(spec, scenarios=scs), agent, episodes=episodes)["mean"]
        q, split = d["q"]["all"], d.get("split") or {}
        rows.append({"zeta": z, **{k: float(np.mean([r[k] for r in ev])) for k in
                                   ("return", "rate", "gain_db", "energy", "penalties")},
                     "q": q["q"], "mc": q["mc"], "q_bias": q["bias"], "q_rmse": q["rmse"], "q_corr": q["corr"],
                     "beam_r2": split.get("beam_r2", np.nan), "flight_bias": split.get("flight_bias", np.nan)})
    return pd.DataFrame(rows)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run", type=Path, help="a run folder of `moisac train` (spec.json, checkpoint.pt)")
    p.add_argument("--partitions", type=int, default=4, help="das-dennis partitions (4: 15 weights)")
    p.add_argument("--episodes", type=int, default=2, help="held-out episodes per agent for the critic (default 2)")
    p.add_argument("--csv", type=Path, default=None, help="also write the rows here")
    a = p.parse_args(argv)
    if not a.run.is_dir():
        print(f"diagnose_weights: {a.run}: expected a run folder of `moisac train` (an exported policy keeps no "
              f"critic to diagnose)", file=sys.stderr)
        return 2
    try:
        spec, agent = api.load_policy(a.run)
    except api.CheckpointError as e:
        print(f"diagnose_weights: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    df = per_weight(spec, agent, api.weights(a.partitions), a.episodes)
    print(f"{spec.method}: {spec.K} agent(s), {spec.episodes} training episodes; means over the agents")
    print("| zeta | rate | G (dB) | energy | penalties | return | mean Q | MC return | Q - G | corr(Q, G) | beam R^2 | flight bias |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for _, r in df.iterrows():
        z = "(" + ", ".join(f"{v:g}" for v in r["zeta"]) + ")"
        print(f"| {z} | {r['rate']:.2f} | {r['gain_db']:.1f} | {r['energy']:.1f} | {r['penalties']:.1f} | {r['return']:.0f} "
              f"| {r['q']:.0f} | {r['mc']:.0f} | {r['q_bias']:+.0f} | {r['q_corr']:+.2f} | {r['beam_r2']:.2f} "
              f"| {r['flight_bias']:+.0f} |")
    if a.csv is not None:
        atomic_write(a.csv, df.to_csv(index=False).encode())
        print(a.csv)
    return 0


if __name__ == "__main__":
    sys.exit(main())
