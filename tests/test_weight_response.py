"""scripts/weight_response.py: ranges and own-weight correlations from a weight sweep's table."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]


def _mod():
    spec = importlib.util.spec_from_file_location("weight_response", ROOT / "scripts" / "weight_response.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_a_policy_that_follows_its_weight_and_one_that_ignores_it():
    wr = _mod()
    W = [(1.0, 0.0, 0.0), (0.5, 0.5, 0.0), (0.0, 0.5, 0.5), (0.0, 0.0, 1.0), (0.25, 0.25, 0.5)]
    rows = []
    for z in W:
        rows.append({"method": "follows", "scenario.reward.zeta": str(z), "rate": 1 + 4 * z[0],
                     "gain_db": -70 + 30 * z[1], "energy": 200 - 60 * z[2]})
        rows.append({"method": "ignores", "scenario.reward.zeta": str(z), "rate": 2.5, "gain_db": -55.0, "energy": 165.0})
    r = wr.response(pd.DataFrame(rows)).set_index("method")
    assert r.loc["follows", "rate_range"] == 4.0 and r.loc["follows", "gain_db_range"] == 15.0
    assert r.loc["follows", "energy_range"] == 60.0
    assert np.allclose(r.loc["follows", ["rate_corr", "gain_db_corr", "energy_corr"]].to_numpy(float), [1, 1, -1])
    assert r.loc["ignores", "rate_range"] == 0.0 and math.isnan(r.loc["ignores", "energy_corr"])


def test_dirichlet_coverage_of_a_corner_and_the_centre():
    """Dirichlet(1, 1, 1) is uniform on the simplex. The L1 ball of radius 0.25 around a corner is the
    triangle z1 >= 0.875 (|z - e1|_1 = 2 (1 - z1)): (1/8)^2 = 1/64 of the simplex. Around the centre it is
    a regular hexagon of circumradius 0.25 / sqrt(2): (3 sqrt(3) / 4) 0.25^2 against the simplex's
    sqrt(3) / 2, that is 3 x 0.25^2 / 2 = 9.375%."""
    wr = _mod()
    c = wr.coverage(np.array([[1.0, 0.0, 0.0], [1 / 3, 1 / 3, 1 / 3]]), 10_000)
    assert abs(c[0] - 156.25) < 6  # 10,000 x 1/64, Monte Carlo error about 1.2
    assert abs(c[1] - 937.5) < 20
