"""How each objective moves as the importance weight zeta moves around the simplex (issue 37, item 3).

    .venv/bin/python scripts/weight_path.py --cache paper_figs/results/converge/pareto \
        --methods gdmddpg,gdmddpg-cond,ddpg,ao-hover-los \
        --policy "gdmddpg-cond 50k=paper_figs/pareto_diagnosis/gdmddpg-cond_50k/policy.pt" \
        --out paper_figs/pareto_weight_path.png --csv paper_figs/pareto_diagnosis/weight_path.csv

The path is the simplex's boundary, (1, 0, 0) -> (0, 1, 0) -> (0, 0, 1) -> (1, 0, 0), so it runs from
the rate corner through the sensing corner to the energy corner and back. Two kinds of lines:

* **the study's runs** (`--cache`, `--methods`): each method's seed mean and 95% CI at the weights of
  the Pareto study's lattice that lie on the path (12 of its 15), read from the study's committed
  results. A per-weight method is a different agent at each point; a conditioned one (`gdmddpg-cond`)
  is one agent per seed shown each weight.
* **trained policies** (`--policy LABEL=FILE`, a `moisac export` file or run directory of a
  weight-conditioned agent): rolled out at `--points` weights per edge (`solvers.api.evaluate_policy`
  with ``zeta``, as `moisac rollout --zeta` does), seed mean and 95% CI over the file's agents.

A policy that follows its weight moves each objective towards its own corner: rate highest at (1, 0, 0),
G at (0, 1, 0), energy lowest at (0, 0, 1). One that ignores it draws flat lines.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

OBJECTIVES = (("rate", "sum rate (bit/s/Hz)"), ("gain_db", "beampattern gain G (dB)"), ("energy", "energy (J/slot)"))
CORNERS = np.eye(3)
CORNER_NAMES = ("rate\n(1, 0, 0)", "sensing\n(0, 1, 0)", "energy\n(0, 0, 1)", "rate\n(1, 0, 0)")


def boundary_path(per_edge: int) -> tuple[np.ndarray, np.ndarray]:
    """(s, Z): `3 * per_edge + 1` weights Z (rows sum to 1) around the simplex's boundary, from (1, 0, 0)
    back to it, and their positions s in [0, 3] (edge e spans [e, e + 1])."""
    if per_edge < 1:
        raise ValueError("per_edge >= 1")
    s = np.linspace(0.0, 3.0, 3 * per_edge + 1)
    return s, np.array([position_weight(x) for x in s])


def position_weight(s: float) -> np.ndarray:
    e = min(int(np.floor(s)), 2)
    t = s - e
    return (1 - t) * CORNERS[e] + t * CORNERS[(e + 1) % 3]


def path_position(z) -> float | None:
    """The position s of weight z on the boundary path, or None if z is not on it (all three > 0).
    (1, 0, 0) is s = 0 (the path's start; its end, s = 3, is the same weight)."""
    z = np.asarray(z, float)
    if z.min() > 1e-12:
        return None
    if z[2] <= 1e-12:  # edge 0: (1, 0, 0) -> (0, 1, 0)
        return float(z[1])
    if z[0] <= 1e-12:  # edge 1: (0, 1, 0) -> (0, 0, 1)
        return 1.0 + float(z[2])
    return 2.0 + float(z[0])  # edge 2: (0, 0, 1) -> (1, 0, 0)


def study_points(cache: str, methods: list[str], profile: str = "converge", study: str = "pareto",
                 stale: bool = True) -> pd.DataFrame:
    """The study's seed means and CIs per method at the weights on the path: columns method, s, zeta and
    <objective>, <objective>_ci, n (the weight (1, 0, 0) twice: at s = 0 and s = 3)."""
    from moisac.runner.results import load, summarize
    from moisac.runner.schema import load_study

    spec = load_study(ROOT / "studies" / f"{study}.toml").spec(profile)
    df = load(spec, cache=cache, stale=stale)
    df = df[df["method"].isin(methods)]
    missing = sorted(set(methods) - set(df["method"]))
    if missing:
        raise SystemExit(f"weight_path: {cache}: no runs of {', '.join(missing)} in {study} [{profile}]")
    t = summarize(df, by=["method", "scenario.reward.zeta"], metrics=[m for m, _ in OBJECTIVES])
    rows = []
    for _, r in t.iterrows():
        s = path_position(r["scenario.reward.zeta"])
        if s is None:
            continue
        for pos in ((0.0, 3.0) if s == 0.0 else (s,)):
            rows.append({**r.to_dict(), "s": pos, "zeta": tuple(r["scenario.reward.zeta"])})
    return pd.DataFrame(rows).sort_values(["method", "s"], ignore_index=True)


def policy_points(label: str, path: str, per_edge: int, episodes: int | None) -> pd.DataFrame:
    """A conditioned policy rolled out at every weight of `boundary_path(per_edge)`: seed mean and 95% CI
    per weight (columns as `study_points`, method = `label`)."""
    from moisac.runner.results import ci95
    from solvers import api

    spec, agent = api.load_policy(path)
    s, Z = boundary_path(per_edge)
    rows = []
    for pos, z in zip(s, Z):
        per_seed = api.evaluate_policy(spec, agent, episodes=episodes, zeta=tuple(float(v) for v in z))
        row = {"method": label, "s": float(pos), "zeta": tuple(round(float(v), 6) for v in z), "n": len(per_seed)}
        for m, _ in OBJECTIVES:
            v = [r[m] for r in per_seed]
            row[m], row[f"{m}_ci"] = float(np.mean(v)), ci95(v)
        rows.append(row)
    return pd.DataFrame(rows)


def plot(points: pd.DataFrame, out: Path, title: str) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2), sharex=True)
    for ax, (m, label) in zip(axes, OBJECTIVES):
        for method, g in points.groupby("method", sort=False):
            g = g.sort_values("s")
            x, y, ci = g["s"].to_numpy(), g[m].to_numpy(float), np.nan_to_num(g[f"{m}_ci"].to_numpy(float))
            line, = ax.plot(x, y, marker="o" if len(g) <= 13 else None, ms=4, label=method)
            ax.fill_between(x, y - ci, y + ci, color=line.get_color(), alpha=0.15, lw=0)
        ax.set_xticks([0, 1, 2, 3], CORNER_NAMES)
        for e in (1, 2):
            ax.axvline(e, color="0.85", lw=0.8, zorder=0)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    paths = []
    for ext in (".png", ".pdf"):
        p = out.with_suffix(ext)
        fig.savefig(p, dpi=130)
        paths.append(p)
    plt.close(fig)
    return paths


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cache", default=None, help="the Pareto study's results (a cache or archive folder)")
    p.add_argument("--profile", default="converge", help="the study profile those results are of (default converge)")
    p.add_argument("--methods", default="gdmddpg,gdmddpg-cond", help="the study's methods to draw (comma-separated)")
    p.add_argument("--policy", action="append", default=[], metavar="LABEL=FILE",
                   help="a weight-conditioned policy (export file or run directory) to roll out along the path")
    p.add_argument("--points", type=int, default=8, help="weights per edge for --policy (default 8: 25 weights)")
    p.add_argument("--episodes", type=int, default=None, help="evaluation episodes per weight (default the run's)")
    p.add_argument("--out", type=Path, default=Path("paper_figs/pareto_weight_path.png"))
    p.add_argument("--csv", type=Path, default=None, help="also write the drawn points as CSV")
    a = p.parse_args(argv)
    parts = []
    if a.cache:
        parts.append(study_points(a.cache, [m for m in a.methods.split(",") if m], a.profile))
    for item in a.policy:
        label, _, path = item.rpartition("=")
        if not path:
            p.error(f"--policy {item!r}: expected LABEL=FILE")
        parts.append(policy_points(label, path, a.points, a.episodes))
    if not parts:
        p.error("nothing to draw: give --cache and/or --policy")
    points = pd.concat(parts, ignore_index=True)
    if a.csv:
        a.csv.parent.mkdir(parents=True, exist_ok=True)
        points.drop(columns=["scenario.reward.zeta"], errors="ignore").to_csv(a.csv, index=False)
    for path in plot(points, a.out, "objectives along the simplex's boundary: rate corner -> sensing corner -> "
                                    "energy corner -> rate corner (seed mean, 95% CI)"):
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
