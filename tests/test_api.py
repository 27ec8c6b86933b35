"""solvers.api: one row format for every family, with the per-slot bounds that no method can beat."""

import pytest

from moisac import Scenario
from solvers import api


@pytest.mark.parametrize("method", ["random", "ddpg", "ao-greedy", "sensing-optimal"])
def test_every_family_reports_metrics_below_its_per_slot_bounds(method, tmp_path):
    sc = Scenario().with_overrides({"horizon.slots": 4})
    job = api.Job(method, (sc, sc), (0, 1), episodes=1, eval_episodes=1,
                  hp={"learning_starts": 2, "batch_size": 2, "hidden": 8, "f_min": 2})
    rows = api.run(job, tmp_path, progress=False)["eval"]
    assert [r["seed"] for r in rows] == [0, 1]
    for r in rows:
        assert 0 <= r["rate"] <= r["rate_bound"] + 1e-9
        assert r["gain_db"] <= r["gain_bound_db"] + 1e-9


def test_sensing_optimum_reaches_the_gain_bound(tmp_path):
    """The closed form attains beta_br L^2 M P_max in every slot, so its G equals the bound."""
    sc = Scenario().with_overrides({"horizon.slots": 3})
    (row,) = api.run(api.Job("sensing-optimal", (sc,), (0,), eval_episodes=1), tmp_path, progress=False)["eval"]
    assert row["gain_db"] == pytest.approx(row["gain_bound_db"], abs=1e-9)


def test_unknown_method_is_a_clear_error():
    with pytest.raises(KeyError, match="unknown method"):
        api.family("td3")
