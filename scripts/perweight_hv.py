"""Hypervolume of one agent per weight at a given budget, per seed (issue 37: the per-weight side of the
50,000-slot ablation, beside scripts/conditioned_hv.py's conditioned agents).

    OMP_NUM_THREADS=1 .venv/bin/python scripts/perweight_hv.py --method gdmddpg --episodes 500 --seeds 3 \
        --hp hidden=64 --hp batch_size=64 --out RUN [--partitions 4] [--csv OUT]

Trains one agent per (weight, seed) of the das-dennis lattice (`solvers.api.weights`: 15 at 4 partitions)
as one batched job of K = weights x seeds agents (`solvers.drl.train.train`, resumable: the same command
goes on from the job's checkpoint in RUN), then scores each seed's points (its agents' final greedy
evaluation at their own weights, on the runner's evaluation episodes: the episodes scripts/conditioned_hv.py
rolls a conditioned agent out on) as the Pareto study scores a method's: `solvers.api.hypervolume` and
`expected_utility` in the study's fixed normalisation. Prints, and writes with --csv, the rows of
conditioned_hv.py's format (and the per-(weight, seed) rows beside them).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))  # conditioned_hv.summarise


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--method", default="gdmddpg", help="an unconditioned DRL method (default gdmddpg)")
    p.add_argument("--episodes", type=int, default=500, help="training episodes per agent (default 500: 50,000 slots)")
    p.add_argument("--seeds", type=int, default=3, help="seeds 0..n-1 per weight (default 3)")
    p.add_argument("--partitions", type=int, default=4, help="das-dennis partitions (default 4: 15 weights)")
    p.add_argument("--hp", action="append", default=[], metavar="NAME=VALUE", help="hyperparameter (repeatable)")
    p.add_argument("--eval-episodes", type=int, default=3, help="evaluation episodes per agent (default 3, as moisac train)")
    p.add_argument("--out", type=Path, required=True, help="the job's run directory (resumed if it exists)")
    p.add_argument("--label", default=None, help="the row's label (default 'METHOD per weight')")
    p.add_argument("--csv", type=Path, default=None, help="write the summary row as CSV (and the per-seed rows beside it)")
    a = p.parse_args(argv)

    import torch

    from conditioned_hv import summarise
    from moisac.scenario import Scenario
    from solvers import api
    from solvers.drl.train import make_spec, train

    from moisac.cli import parse_overrides

    hp = parse_overrides(a.hp)  # NAME=VALUE, the values parsed as `moisac train --hp` parses them
    W = api.weights(a.partitions)
    zetas = [tuple(round(float(v), 6) for v in z) for z in W]
    seeds = list(range(a.seeds))
    scenarios = [Scenario().with_overrides({"reward.zeta": list(z)}) for z in zetas for _ in seeds]
    spec = make_spec(a.method, a.episodes, [s for _ in zetas for s in seeds], scenarios=scenarios, hp_overrides=hp,
                     eval_every=0, eval_episodes=a.eval_episodes)
    torch.set_num_threads(max(1, torch.get_num_threads()))
    res = train(spec, a.out, progress=True)
    last = [r for r in res["eval"] if r["episode"] == a.episodes]
    label = a.label or f"{a.method} per weight"
    rows = [{"label": label, "zeta": zetas[r["agent"] // len(seeds)], "seed": r["seed"],
             **{m: r[m] for m in ("return", "rate", "gain_db", "energy", "penalties")}} for r in last]
    df = pd.DataFrame(rows)
    out = pd.DataFrame([summarise(label, df, W)])  # scored as scripts/conditioned_hv.py scores its rows
    with pd.option_context("display.width", 200, "display.max_columns", 30):
        print(out.to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    if a.csv:
        a.csv.parent.mkdir(parents=True, exist_ok=True)
        out.to_csv(a.csv, index=False)
        df.to_csv(a.csv.with_name(a.csv.stem + "_seeds.csv"), index=False)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
