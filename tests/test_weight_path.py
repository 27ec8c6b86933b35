"""scripts/weight_path.py: the path around the simplex and the study's points on it (issue 37, item 3)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("weight_path", ROOT / "scripts" / "weight_path.py")
wp = importlib.util.module_from_spec(spec)
spec.loader.exec_module(wp)


def test_the_boundary_path_runs_corner_to_corner_on_the_simplex():
    s, Z = wp.boundary_path(4)
    assert len(s) == 13 and np.allclose(Z.sum(axis=1), 1.0) and (Z >= 0).all() and Z.min(axis=1).max() == 0
    assert np.allclose(Z[[0, 4, 8, 12]], [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 0, 0]])
    assert np.allclose(Z[1], [0.75, 0.25, 0]) and np.allclose(Z[6], [0, 0.5, 0.5]) and np.allclose(Z[9], [0.25, 0, 0.75])
    for x, z in zip(s[:-1], Z[:-1]):  # position and weight are inverse maps (the end is the start again)
        assert wp.path_position(z) == pytest.approx(x)
    assert wp.path_position((0.25, 0.25, 0.5)) is None  # inside the simplex: not on the path
    # the 15 lattice weights of the Pareto study (partition 4): 12 on the boundary, 3 inside
    from solvers import api

    W = api.weights(4)
    assert sum(wp.path_position(w) is not None for w in W) == 12


def test_the_study_points_come_from_the_committed_archive():
    arc = ROOT / "paper_figs" / "results" / "converge" / "pareto"
    if not (arc / "runs.csv").is_file():
        pytest.skip("the Pareto study's converge results are not committed")
    pts = wp.study_points(str(arc), ["ao-hover-los", "gdmddpg-cond"])
    assert set(pts["method"]) == {"ao-hover-los", "gdmddpg-cond"}
    for _, g in pts.groupby("method"):
        assert len(g) == 13 and (g["n"] == 3).all()  # 12 weights, (1, 0, 0) at both ends
        ends = g[g["s"].isin([0.0, 3.0])]
        assert len(ends) == 2 and ends["rate"].nunique() == 1
    committed = ROOT / "paper_figs" / "pareto_diagnosis" / "weight_path.csv"
    if committed.is_file():  # the committed figure's table holds these numbers
        import pandas as pd

        old = pd.read_csv(committed)
        for m in ("ao-hover-los", "gdmddpg-cond"):
            a = old[old["method"] == m].sort_values("s")
            b = pts[pts["method"] == m].sort_values("s")
            assert np.allclose(a["rate"], b["rate"]) and np.allclose(a["energy"], b["energy"])


def test_conditioned_hv_scores_each_seed_as_the_pareto_study_does():
    """scripts/conditioned_hv.py on a committed conditioned policy, at the 3 corners, 1 episode: one
    point per (weight, seed), and each seed's HV is `solvers.api.hypervolume` of its own 3 points."""
    pol = ROOT / "paper_figs" / "pareto_diagnosis" / "gdmddpg-cond_50k" / "policy.pt"
    if not pol.is_file():
        pytest.skip("the conditioned policy is not committed")
    hv_spec = importlib.util.spec_from_file_location("conditioned_hv", ROOT / "scripts" / "conditioned_hv.py")
    ch = importlib.util.module_from_spec(hv_spec)
    hv_spec.loader.exec_module(ch)
    from solvers import api

    row, df = ch.score("learned", str(pol), partitions=1, episodes=1)
    assert len(df) == 3 * 3 and sorted(set(df["zeta"])) == [(0.0, 0.0, 1.0), (0.0, 1.0, 0.0), (1.0, 0.0, 0.0)]
    hv = [api.hypervolume(g[list(api.OBJECTIVES)].to_numpy(float)) for _, g in df.groupby("seed")]
    assert row["seeds"] == 3 and row["hypervolume"] == pytest.approx(np.mean(hv))
    assert 0.0 <= row["hypervolume"] <= 1.0 and row["rate_range"] >= 0


def test_perweight_hv_scores_each_seeds_agents_at_their_own_weights(tmp_path):
    """scripts/perweight_hv.py on a one-episode job (3 corner weights x 2 seeds): each row is its agent's
    final evaluation at its own weight, and each seed's HV is the study's hypervolume of its 3 points."""
    import pandas as pd

    from solvers import api

    pw_spec = importlib.util.spec_from_file_location("perweight_hv", ROOT / "scripts" / "perweight_hv.py")
    pw = importlib.util.module_from_spec(pw_spec)
    pw_spec.loader.exec_module(pw)
    out = tmp_path / "hv.csv"
    assert pw.main(["--episodes", "1", "--seeds", "2", "--partitions", "1", "--hp", "hidden=8", "--eval-episodes", "1",
                    "--out", str(tmp_path / "run"), "--csv", str(out)]) == 0
    summary, rows = pd.read_csv(out), pd.read_csv(tmp_path / "hv_seeds.csv")
    assert sorted(rows["zeta"]) == sorted(["(0.0, 0.0, 1.0)", "(0.0, 1.0, 0.0)", "(1.0, 0.0, 0.0)"] * 2)
    ev = pd.read_csv(tmp_path / "run" / "eval.csv")
    assert sorted(ev["return"]) == pytest.approx(sorted(rows["return"]))
    hv = [api.hypervolume(g[list(api.OBJECTIVES)].to_numpy(float)) for _, g in rows.groupby("seed")]
    assert summary["seeds"][0] == 2 and summary["hypervolume"][0] == pytest.approx(np.mean(hv))


def test_weight_cross_q_scores_each_corners_action_with_the_critic_at_every_corner(tmp_path):
    """scripts/weight_cross_q.py on a tiny trained conditioned run: a 3 x 3 table of critic gaps with a
    zero diagonal (an action against itself), and finite action spreads."""
    import torch

    from solvers.drl.spec import make_spec
    from solvers.drl.train import train

    torch.set_num_threads(1)
    sc = {"horizon.slots": 5, "bs.antennas": 2, "irs.lx": 1, "irs.ly": 2, "users.positions": [[180, 190, 0]]}
    spec = make_spec("gdmddpg-cond", 3, [0, 1], scenario_overrides=sc, eval_every=0, eval_episodes=1,
                     hp_overrides={"hidden": 16, "batch_size": 8, "learning_starts": 5, "f_min": 5, "update": "eager"})
    train(spec, tmp_path / "run", progress=False)
    xq_spec = importlib.util.spec_from_file_location("weight_cross_q", ROOT / "scripts" / "weight_cross_q.py")
    xq = importlib.util.module_from_spec(xq_spec)
    xq_spec.loader.exec_module(xq)
    out = xq.cross_q(str(tmp_path / "run"), n=16)
    assert out["Q"].shape == (3, 3) and np.allclose(np.diag(out["Q"]), 0.0) and np.isfinite(out["Q"]).all()
    assert out["K"] == 2 and all(b >= 0 and w >= 0 for b, w in out["spread"].values())
    assert np.abs(out["Q"]).sum() > 0  # the actions for different weights differ, and so do their values
