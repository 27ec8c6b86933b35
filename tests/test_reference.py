"""The NSGA-II/III reference front (solvers/pareto/reference.py): the flight rule's geometry, the energy
objective against an independent propulsion formula, batch == loop, determinism and non-dominance of the
front, and the beam weight's physics. Short horizons and tiny populations."""

from __future__ import annotations

import math

import numpy as np
import pytest

from moisac import Scenario
from solvers.api import eval_seed
from solvers.pareto import non_dominated
from solvers.pareto.reference import (EpisodeProblem, ReferenceConfig, beam_level, flight_actions, orbit,
                                      reference_front, rollout, search_seed)

SC = Scenario().with_overrides({"horizon.slots": 6})
V_MAX = SC.uav.v_max


def _fly(params, start, sc=SC, slots=40, sides=8):
    """Pure kinematics of Eq. 15 (no clipping) under the rule: positions (slots + 1, K, 2), speeds (slots, K),
    actions (slots, K, 2)."""
    params = np.atleast_2d(np.asarray(params, float))
    q = np.tile(np.asarray(start, float), (len(params), 1))
    out, vs, acts = [q.copy()], [], []
    for _ in range(slots):
        a = flight_actions(params, q, sc, sides)
        v, yaw = (a[:, 0] + 1) / 2 * sc.uav.v_max, np.pi * a[:, 1]
        q = q + (v * sc.horizon.slot_duration)[:, None] * np.stack([np.cos(yaw), np.sin(yaw)], -1)
        out.append(q.copy())
        vs.append(v)
        acts.append(a)
    return np.array(out), np.array(vs), np.array(acts)


def _power(v: float) -> float:
    """Rotary-wing propulsion power written out from docs/model.md's formula and Table I's constants
    (independent of moisac.physics): blade profile + induced + parasite."""
    Pa, Pb, Vtip, va, d0, rho, s, A = 79.85, 88.63, 120.0, 4.03, 0.6, 1.225, 0.05, 0.503
    blade = Pa * (1 + 3 * v * v / Vtip ** 2)
    induced = Pb * math.sqrt(math.sqrt(1 + v ** 4 / (4 * va ** 4)) - v * v / (2 * va * va))
    parasite = 0.5 * d0 * rho * s * A * v ** 3
    return blade + induced + parasite


# --- config -----------------------------------------------------------------------------------------

@pytest.mark.parametrize("bad", [{"algorithm": "moead"}, {"pop_size": 2}, {"generations": 0},
                                 {"train_episodes": 0}, {"beam_levels": 1}, {"loiter_sides": 2},
                                 {"knowledge": "perfect"}, {"pop_size": 8.0}])
def test_config_rejects_bad_values(bad):
    with pytest.raises(ValueError):
        ReferenceConfig(**bad)


def test_beam_levels_and_seeds():
    np.testing.assert_allclose(beam_level([0.0, 0.04, 0.06, 0.5, 0.97, 1.0], 11), [0, 0, 0.1, 0.5, 1.0, 1.0])
    assert search_seed(3, 1) == 2_003_004
    # Search and evaluation episodes are disjoint for every seed and episode the studies use.
    search = {search_seed(s, e) for s in range(50) for e in range(20)}
    assert not search & {eval_seed(s, e) for s in range(50) for e in range(20)}


# --- the flight rule --------------------------------------------------------------------------------

def test_flight_reaches_the_orbit_then_stays_on_the_polygon():
    sides, va, vl = 8, 20.0, 10.21
    p = np.array([[150.0, 150.0, va, vl, 0.5]])
    centre, R = orbit(p, SC, sides)
    np.testing.assert_allclose(centre[0], (150, 150))
    assert R[0] == pytest.approx(vl / (2 * math.sin(math.pi / sides)))
    start = np.array(SC.uav.start)
    pos, v, a = _fly(p, start, slots=40, sides=sides)
    r = np.linalg.norm(pos[:, 0] - centre[0], axis=-1)
    n_app = math.ceil((np.linalg.norm(start - centre[0]) - R[0]) / va)  # slots to the entry vertex
    assert r[n_app] == pytest.approx(R[0], abs=1e-9) and np.all(r[:n_app] > R[0] + 1e-3)
    np.testing.assert_allclose(v[:n_app - 1, 0], va)  # full approach speed, the last step shortened
    assert v[n_app - 1, 0] < va
    # On the orbit: within the circumradius, never inside the inscribed circle, vertices every slot at R,
    # the heading turning by 2 pi / sides, period `sides`, at the loiter speed.
    after = pos[n_app:, 0]
    assert np.all(r[n_app:] <= R[0] + 1e-9)
    np.testing.assert_allclose(r[n_app:], R[0], atol=1e-9)  # every slot ends on a vertex
    np.testing.assert_allclose(v[n_app:, 0], vl, rtol=1e-12)
    np.testing.assert_allclose(after[sides:], after[:-sides], atol=1e-8)
    steps = np.diff(after, axis=0)
    turn = np.diff(np.unwrap(np.arctan2(steps[:, 1], steps[:, 0])))
    np.testing.assert_allclose(turn, 2 * np.pi / sides, atol=1e-9)
    chord_mid = after[:-1] + steps / 2  # the polygon's edges stay outside the inscribed circle
    assert np.all(np.linalg.norm(chord_mid - centre[0], axis=-1) >= R[0] * math.cos(math.pi / sides) - 1e-9)
    assert np.all(np.abs(a) <= 1)


def test_loiter_speed_zero_lands_and_stays_put():
    p = np.array([[120.0, 200.0, 30.0, 0.0, 1.0]])
    pos, v, _ = _fly(p, SC.uav.start, slots=12)
    d = np.linalg.norm(pos[:, 0] - p[0, :2], axis=-1)
    k = math.ceil(np.linalg.norm(np.subtract(SC.uav.start, p[0, :2])) / 30.0)
    assert np.all(d[k:] < 1e-9) and np.all(v[k:, 0] == 0)
    # Approach speed 0: hovers at the start.
    pos, v, _ = _fly([[120.0, 200.0, 0.0, 10.0, 1.0]], SC.uav.start, slots=5)
    assert np.all(v == 0) and np.all(pos == np.asarray(SC.uav.start))


def test_random_plans_respect_speed_actions_and_area():
    rng = np.random.default_rng(0)
    sc = SC.with_overrides({"horizon.slots": 30})
    lo, hi = np.zeros(5), np.array([300, 300, V_MAX, V_MAX, 1])
    P = rng.uniform(lo, hi, (40, 5))
    P[:5, :2] = [[0, 0], [300, 300], [0, 150], [300, 0], [5, 295]]  # orbits that would leave the area
    P[:5, 3] = V_MAX
    _, v, a = _fly(P, sc.uav.start, sc, slots=30)
    assert np.all(np.abs(a) <= 1) and np.all(v <= V_MAX + 1e-12) and np.all(v >= 0)
    centre, R = orbit(P, sc)
    assert np.all(centre >= R[:, None] - 1e-12) and np.all(centre <= 300 - R[:, None] + 1e-12)
    # In the environment: no boundary violation, and the positions are the pure kinematics'.
    r = rollout(sc, P[:6], [1])
    assert np.all(r["violations"] == 0)
    np.testing.assert_allclose(r["positions"][:, 0], _fly(P[:6], sc.uav.start, sc, 30)[0][1:].swapaxes(0, 1),
                               atol=1e-9)


# --- the objectives ---------------------------------------------------------------------------------

def test_propulsion_formula_check_values():
    assert _power(0.0) == pytest.approx(168.48, abs=0.01)
    assert _power(30.0) == pytest.approx(356.28, abs=0.01)
    assert _power(10.21) == pytest.approx(125.997, abs=0.01)


@pytest.mark.parametrize("v", [0.0, 10.21, 30.0])
def test_energy_of_a_constant_speed_plan_is_the_propulsion_energy(v):
    # The orbit (around the far corner) is never reached in 6 slots: every slot at speed v.
    p = np.array([[300.0, 0.0, v, 5.0, 0.5]])
    r = rollout(SC, p, [eval_seed(0, 0)])
    assert r["energy"][0, 0] == pytest.approx(_power(v) * SC.horizon.slot_duration, rel=1e-9)


def test_energy_of_approach_then_hover():
    # 45 m (a 27-36-45 triangle from the start (0, 300)) at 20 m/s: 20, 20, 5 m/s, then hovering: 0, 0, 0.
    p = np.array([[27.0, 264.0, 20.0, 0.0, 0.3]])
    r = rollout(SC, p, [7])
    expected = (2 * _power(20.0) + _power(5.0) + 3 * _power(0.0)) / 6
    assert r["energy"][0, 0] == pytest.approx(expected, rel=1e-9)
    np.testing.assert_allclose(r["positions"][0, 0, 2:], [(27.0, 264.0)] * 4, atol=1e-9)
    assert r["violations"][0, 0] == 0


def test_batch_equals_loop():
    sc = SC.with_overrides({"horizon.slots": 4, "users.mobility": "random_walk"})
    cfg = ReferenceConfig(beam_levels=5)
    prob = EpisodeProblem(sc, [5, 6], cfg)
    rng = np.random.default_rng(3)
    X = rng.uniform(prob.xl, prob.xu, (5, 5))
    X[:, 4] = [0.0, 0.3, 0.3, 0.8, 1.0]  # repeated and distinct beam levels
    F = prob.evaluate(X, return_values_of=["F"])
    assert F.shape == (5, 3) and prob.n_candidates == 5
    for i in range(len(X)):
        np.testing.assert_allclose(F[i], prob.evaluate(X[i:i + 1], return_values_of=["F"])[0],
                                   rtol=1e-10, atol=1e-10)
    # Minimisation form, and the mean over the seeds of the per-seed objectives.
    nat = prob.objectives(X)
    np.testing.assert_allclose(F, nat * [-1, -1, 1])
    per = [EpisodeProblem(sc, [s], cfg).objectives(X) for s in (5, 6)]
    np.testing.assert_allclose(nat, (per[0] + per[1]) / 2, rtol=1e-10)


def test_beam_weight_trades_rate_for_gain():
    flight = [150.0, 170.0, 15.0, 10.0]
    X = np.array([flight + [1.0], flight + [0.0], flight + [0.5]])
    F = EpisodeProblem(SC, [eval_seed(0, 0), eval_seed(0, 1)]).objectives(X)
    rate, gain, energy = F.T
    assert rate[0] > rate[1] + 1.0, rate  # w = 1: the rate ...
    assert gain[1] > gain[0] + 3.0, gain  # ... w = 0: the sensing optimum's gain
    assert rate[1] <= rate[2] <= rate[0] and gain[0] <= gain[2] <= gain[1]
    np.testing.assert_allclose(energy, energy[0])  # the same flight


# --- the front --------------------------------------------------------------------------------------

TINY = ReferenceConfig(pop_size=8, generations=3)


def test_reference_front_is_deterministic_non_dominated_and_re_evaluated():
    ev = [eval_seed(0, 0)]
    a = reference_front(SC, 0, ev, TINY)
    b = reference_front(SC, 0, ev, TINY)
    assert a["F"].ndim == 2 and a["F"].shape[1] == 3 and a["X"].shape == (len(a["F"]), 5) and len(a["F"]) >= 1
    np.testing.assert_array_equal(a["F"], b["F"])
    np.testing.assert_array_equal(a["X"], b["X"])
    assert non_dominated(a["F"]).all()
    assert TINY.pop_size <= a["n_evals"] <= TINY.pop_size * TINY.generations
    assert a["search_seeds"] == [search_seed(0, 0)] and not set(a["search_seeds"]) & set(ev)
    prob = EpisodeProblem(SC, ev, TINY)
    assert np.all(a["X"] >= prob.xl) and np.all(a["X"] <= prob.xu)
    np.testing.assert_allclose(a["X"][:, 4], beam_level(a["X"][:, 4], TINY.beam_levels))
    # F is X re-evaluated on the eval episodes; F_search is X on the search episodes (not the same).
    np.testing.assert_allclose(a["F"], prob.objectives(a["X"]), rtol=1e-10)
    np.testing.assert_allclose(a["F_search"], EpisodeProblem(SC, a["search_seeds"], TINY).objectives(a["X"]),
                               rtol=1e-10)
    assert not np.allclose(a["F"][:, 0], a["F_search"][:, 0])
    c = reference_front(SC, 1, ev, TINY)
    assert not (c["X"].shape == a["X"].shape and np.allclose(c["X"], a["X"]))


def test_reference_front_nsga3_and_seed_overlap():
    cfg = ReferenceConfig(algorithm="nsga3", pop_size=6, generations=2, knowledge="los", beam_levels=3)
    r = reference_front(SC, 2, [eval_seed(2, 0)], cfg)
    assert non_dominated(r["F"]).all() and r["X"].shape[1] == 5
    assert set(np.unique(r["X"][:, 4])) <= {0.0, 0.5, 1.0}
    with pytest.raises(ValueError):
        reference_front(SC, 0, [search_seed(0, 0)], cfg)
