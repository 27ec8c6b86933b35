"""solvers.api: one typed, validated result for every family, with the per-slot bounds no method can beat."""

import math

import numpy as np
import pytest

from moisac import Scenario
from solvers import api

TINY = {"learning_starts": 2, "batch_size": 2, "hidden": 8, "f_min": 2}


@pytest.mark.parametrize("method", ["random", "ddpg", "ao-greedy", "sensing-optimal"])
def test_every_family_reports_metrics_below_its_per_slot_bounds(method, tmp_path):
    sc = Scenario().with_overrides({"horizon.slots": 4})
    job = api.Job(method, (sc, sc), (0, 1), episodes=1, eval_episodes=1, hp=TINY, trajectory=True)
    res = api.run(job, tmp_path, progress=False)
    assert isinstance(res, api.Result)
    rows = res.eval
    assert [r["seed"] for r in rows] == [0, 1] and [r["agent"] for r in rows] == [0, 1]
    for r in rows:
        assert set(api.EVAL_FIELDS) <= set(r)
        assert 0 <= r["rate"] <= r["rate_bound"] + 1e-9
        assert r["gain_db"] <= r["gain_bound_db"] + 1e-9
    # every method that flies one path per run returns it: start, then after each of the T slots
    assert len(res.trajectories) == 2 and all(np.asarray(p).shape == (5, 3) for p in res.trajectories)
    assert res.fronts is None
    m = api.method(method)
    assert bool(res.episodes) == m.trains and bool(res.eval_curve) == m.trains


def test_sensing_optimum_reaches_the_gain_bound(tmp_path):
    """The closed form attains beta_br L^2 M P_max in every slot, so its G equals the bound."""
    sc = Scenario().with_overrides({"horizon.slots": 3})
    (row,) = api.run(api.Job("sensing-optimal", (sc,), (0,), eval_episodes=1), tmp_path, progress=False).eval
    assert row["gain_db"] == pytest.approx(row["gain_bound_db"], abs=1e-9)


def test_trajectory_is_evaluation_episode_0(tmp_path):
    """The path returned is the one evaluation episode 0 flew (the same episode as the first eval row's)."""
    sc = Scenario().with_overrides({"horizon.slots": 3})
    res = api.run(api.Job("sensing-optimal", (sc,), (4,), eval_episodes=1, trajectory=True), tmp_path, progress=False)
    ep = api.policy_episode(api.Job("sensing-optimal", (sc,), (4,)), sc, api.eval_seed(4, 0))
    np.testing.assert_array_equal(res.trajectories[0], np.vstack([ep["start"][None], ep["position"]]))
    assert api.run(api.Job("sensing-optimal", (sc,), (4,), eval_episodes=1), tmp_path).trajectories is None


def test_unknown_method_is_a_clear_error():
    with pytest.raises(KeyError, match="unknown method"):
        api.family("td3")
    with pytest.raises(KeyError, match="unknown method"):
        api.run(api.Job("td3", (Scenario(),), (0,)), "unused")


def _row(k, seed, **kw):
    return {"episode": 0, "agent": k, "seed": seed, **{m: 1.0 for m in api.METRICS}, **kw}


@pytest.mark.parametrize("bad,match", [
    (lambda: {"eval": []}, "evaluation rows"),
    (lambda: {"eval": [{"agent": 0, "seed": 0, "rate": 1.0}]}, "lacks"),
    (lambda: {"eval": [_row(0, 5)]}, "seed 0"),
    (lambda: {"eval": [_row(0, 0, rate=math.nan)]}, "eval\\[0\\].rate"),
    (lambda: {"eval": [_row(0, 0, gain_bound_db=math.inf)]}, "gain_bound_db"),
    (lambda: {"eval": [_row(0, 0)], "fronts": [[[1.0, 2.0]]]}, "fronts"),
    (lambda: {"eval": [_row(0, 0)], "trajectories": [[[0.0, 0.0, 0.0]]]}, "did not ask"),
    (lambda: {"eval": [_row(0, 0)], "eval_curve": [_row(3, 0)]}, "agent 3"),
])
def test_run_validates_what_a_solver_returns(bad, match, monkeypatch):
    """`api.run` checks the solver's Result against the job: one row per run in order, every column,
    the objectives finite and nothing infinite, fronts and trajectories of the right shape."""
    import dataclasses

    out = bad()
    toy = dataclasses.replace(api.method("sensing-optimal"), name="toy", solve=lambda job, o, p: api.Result(**out))
    monkeypatch.setitem(api.REGISTRY, "toy", toy)
    with pytest.raises(api.InvalidResult, match=match):
        api.run(api.Job("toy", (Scenario(),), (0,)), "unused")
    NaN_ok = api.Result(eval=[_row(0, 0, **{"return": math.nan, "rate_bound": math.nan})])
    monkeypatch.setitem(api.REGISTRY, "toy", dataclasses.replace(toy, solve=lambda job, o, p: NaN_ok))
    assert api.run(api.Job("toy", (Scenario(),), (0,)), "unused") is NaN_ok  # a metric it cannot measure: NaN


def test_ao_hover_los_is_ao_hover_with_los_knowledge_whatever_the_job_says(tmp_path):
    """The like-for-like reference for DRL: ao-hover-los fixes its channel knowledge to the LoS part, so it
    equals ao-hover run with knowledge "los" (and differs from ao-hover with full knowledge), and a study's
    run.knowledge = "full" does not change it (its expanded run carries "los" in its key)."""
    from moisac.runner.expand import resolve_run
    from moisac.runner.schema import load_study

    sc = Scenario().with_overrides({"horizon.slots": 3})
    run = lambda m, k: api.run(api.Job(m, (sc,), (0,), eval_episodes=1, knowledge=k), tmp_path / f"{m}-{k}",  # noqa: E731
                               progress=False).eval[0]
    los, fixed, full = run("ao-hover", "los"), run("ao-hover-los", "full"), run("ao-hover", "full")
    keys = ("return", "rate", "gain_db", "energy")
    assert [los[k] for k in keys] == [fixed[k] for k in keys]
    assert full["rate"] != los["rate"]
    f = tmp_path / "s.toml"
    f.write_text('title = "t"\nmethods = ["ao-hover", "ao-hover-los"]\nseeds = [0]\nmetrics = ["rate"]\n'
                 '[run]\nknowledge = "full"\n[plot]\nkind = "bars"\n[profiles.quick]\n')
    spec = load_study(f).spec("quick")
    assert resolve_run(spec, "ao-hover", {}, 0).knowledge == "full"
    assert resolve_run(spec, "ao-hover-los", {}, 0).knowledge == "los"


def test_train_command_reports_the_knowledge_ao_hover_los_uses(tmp_path, capsys):
    import json

    from moisac.cli import main

    out = tmp_path / "r"
    assert main(["train", "--algo", "ao-hover-los", "--set", "horizon.slots=2", "--eval-episodes", "1",
                 "--out", str(out), "--quiet"]) == 0
    assert json.loads((out / "spec.json").read_text())["knowledge"] == "los"
    assert "(los channel knowledge)" in capsys.readouterr().out
