"""Per-slot convex baselines (solvers/convex): feasibility, optimality checks, monotone AO, episodes."""

from __future__ import annotations

import numpy as np
import pytest

from moisac import Scenario, physics
from solvers.convex import ao, bounds, bs_step, closed_forms, irs_step, trajectories
from solvers.convex.slot import Slot, SlotWeights, power, slot_from_scenario

SC = Scenario()
RTOL_SINR = 1e-6  # SINR targets are met to this relative tolerance (bs_step._FEAS_RTOL)


def _slots(n: int, seed: int = 0, sc: Scenario = SC) -> list[Slot]:
    """n slots at random UAV positions with their random NLoS parts."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        q = np.array([rng.uniform(0, sc.geometry.x_max), rng.uniform(0, sc.geometry.y_max), sc.uav.altitude])
        out.append(slot_from_scenario(sc, q, nlos=physics.draw_nlos(rng, (sc.N, sc.M))))
    return out


def _assert_feasible(slot: Slot, W, theta, Gamma):
    assert power(W) == pytest.approx(slot.p_max, rel=1e-6)
    assert np.all(slot.sinr(W, theta) >= np.asarray(Gamma) * (1 - RTOL_SINR))


@pytest.fixture(scope="module")
def rate_points():
    """(slot, W, theta, SINR) of the sum-rate AO on four random slots (a feasible start for any tau <= 1)."""
    out = []
    for s in _slots(4, seed=1):
        W, th, hist = ao.ao_sum_rate(s, physics.sensing_optimal_phases(s.b, s.alpha_br))
        assert np.all(np.diff(hist) >= -1e-12 * np.abs(hist[1:]))
        out.append((s, W, th, s.sinr(W, th)))
    return out


# ----------------------------------------------------------------------------------------------
# BS step
# ----------------------------------------------------------------------------------------------


def test_bs_problem_is_dpp():
    assert bs_step.BSProblem(4, 3).problem.is_dcp(dpp=True)
    assert irs_step.IRSProblem(16, 3).problem.is_dcp(dpp=True)


def test_sensing_closed_form_equals_sdr_optimum_and_is_rank_one():
    for s in _slots(3, seed=2):
        W, th = closed_forms.sensing_closed_form(s)
        bound = physics.sensing_gain_bound(s.beta_br, s.L, s.M, s.p_max)
        assert s.gain(W, th) == pytest.approx(bound, rel=1e-12)
        assert power(W) == pytest.approx(s.p_max, rel=1e-12)
        r = bs_step.bs_sdr(s, th, 0.0)
        assert r.status in ("optimal", "optimal_inaccurate")
        assert r.sdr_value == pytest.approx(bound, rel=1e-6)
        assert r.gain == pytest.approx(bound, rel=1e-6)
        assert r.rank_one and r.randomised == 0
        _assert_feasible(s, r.W, th, 0.0)


def test_bs_sdr_meets_constraints_and_reports_the_gap(rate_points):
    for s, _, th, sinr in rate_points:
        for tau in (0.9, 0.5, 0.1):
            Gamma = np.where(tau * sinr >= 1e-3, tau * sinr, 0.0)
            r = bs_step.bs_sdr(s, th, Gamma)
            assert r.ok, r.status
            _assert_feasible(s, r.W, th, Gamma)
            assert r.gain == pytest.approx(float(s.gain(r.W, th)), rel=1e-12)
            assert np.isfinite(r.gap) and r.gap >= -1e-5  # the SDR value bounds every extracted G
            if not r.rank_one:
                assert r.randomised > 0  # the randomisation ran, and its gap is the one reported
    # Force the randomisation path (rank_tol < 0: never "rank one"): still feasible, gap reported.
    s, _, th, sinr = rate_points[0]
    Gamma = np.where(0.5 * sinr >= 1e-3, 0.5 * sinr, 0.0)
    r = bs_step.bs_sdr(s, th, Gamma, rank_tol=-1.0, n_random=8)
    assert r.ok and not r.rank_one and r.randomised == 8 and np.isfinite(r.gap) and r.gap >= -1e-5
    _assert_feasible(s, r.W, th, Gamma)


def test_single_user_sdr_is_rank_one():
    sc1 = SC.with_overrides({"users.positions": [[180.0, 190.0, 0.0]]})
    for s in _slots(3, seed=3, sc=sc1):
        th = physics.sensing_optimal_phases(s.b, s.alpha_br)
        snr_max = s.p_max * np.sum(np.abs(s.H(th)) ** 2) / s.noise
        r = bs_step.bs_sdr(s, th, 0.5 * snr_max)
        assert r.ok and r.rank_one, (r.status, r.rank_ratio)
        assert abs(r.gap) < 1e-5
        _assert_feasible(s, r.W, th, 0.5 * snr_max)


def test_cached_resolve_equals_fresh_problem(rate_points):
    s, _, th, sinr = rate_points[0]
    Gamma = 0.5 * sinr
    cached = bs_step.bs_sdr(s, th, Gamma)
    fresh = bs_step.bs_sdr(s, th, Gamma, fresh=True)
    assert cached.sdr_value == pytest.approx(fresh.sdr_value, rel=1e-6)
    assert cached.gain == pytest.approx(fresh.gain, rel=1e-6)
    W = cached.W
    c_irs = irs_step.irs_sdr(s, W, Gamma, theta_fallback=th)
    f_irs = irs_step.irs_sdr(s, W, Gamma, theta_fallback=th, fresh=True)
    assert c_irs.sdr_value == pytest.approx(f_irs.sdr_value, rel=1e-6)


def test_infeasible_targets_give_an_infeasible_result():
    s = _slots(1, seed=4)[0]
    th = physics.sensing_optimal_phases(s.b, s.alpha_br)
    r = bs_step.bs_sdr(s, th, 1e9)  # above every user's single-user SNR: the certificate
    assert r.status == "infeasible" and r.W is None and not r.ok
    # Two users with the same channel cannot both reach SINR 1 (p1 g >= p2 g + s^2 and p2 g >= p1 g + s^2),
    # though each alone could: the solver itself must report infeasibility.
    sc2 = SC.with_overrides({"users.positions": [[180.0, 190.0, 0.0], [180.0, 190.0, 0.0]]})
    g = physics.draw_nlos(np.random.default_rng(0), (1, sc2.M))
    s2 = slot_from_scenario(sc2, np.array([170.0, 185.0, 40.0]), nlos=np.repeat(g, 2, axis=0))
    W = closed_forms.mrt(s2.H(np.zeros(s2.L)), s2.p_max)
    th2, _ = irs_step.irs_elementwise_weighted(s2, W, np.zeros(s2.L), 1.0, 0.0)
    assert s2.p_max * np.sum(np.abs(s2.H(th2)[0]) ** 2) / s2.noise > 1.0
    r2 = bs_step.bs_sdr(s2, th2, 1.0)
    assert r2.status == "infeasible" and r2.W is None
    res = ao.ao_gain(s2, 1.0, th2)
    assert res.status == "infeasible" and not res.ok


# ----------------------------------------------------------------------------------------------
# IRS step and AO
# ----------------------------------------------------------------------------------------------


def test_irs_steps_keep_feasibility_and_never_lower_g(rate_points):
    for s, W, th, sinr in rate_points[:2]:
        Gamma = np.where(0.7 * sinr >= 1e-3, 0.7 * sinr, 0.0)
        G0 = float(s.gain(W, th))
        fast = irs_step.irs_elementwise_gain(s, W, th, Gamma, keep=ao.FAST_KEEP)
        assert fast.ok and fast.gain >= G0
        assert np.all(np.diff(fast.history) >= -1e-12 * fast.history[1:])
        _assert_feasible(s, W, fast.theta, Gamma)
        sdr = irs_step.irs_sdr(s, W, Gamma, theta_fallback=th)
        assert sdr.ok and sdr.gain >= G0 and sdr.gain <= sdr.sdr_value * (1 + 1e-5)
        assert np.isfinite(sdr.rank_ratio) and sdr.gap == pytest.approx(1 - sdr.gain / sdr.sdr_value)
        _assert_feasible(s, W, sdr.theta, Gamma)
    assert irs_step.irs_elementwise_gain(s, W, th, 10 * sinr + 1).status == "infeasible"


def test_ao_objective_never_decreases_and_solution_is_feasible(rate_points):
    for s, W, th, sinr in rate_points:
        for tau in (0.8, 0.3):
            Gamma = np.where(tau * sinr >= 1e-3, tau * sinr, 0.0)
            res = ao.ao_gain(s, Gamma, th, W0=W, max_iter=4)
            assert res.ok
            h = np.array(res.history)
            assert np.all(np.diff(h) >= 0), h
            assert res.gain == pytest.approx(float(s.gain(res.W, res.theta)), rel=1e-9)
            _assert_feasible(s, res.W, res.theta, Gamma)


def test_weighted_polish_never_decreases_f(rate_points):
    w = SlotWeights.of(SC)
    s, W, th, _ = rate_points[1]
    p = ao._point(s, W, th, w, "sum-rate")
    q, hist = ao.ao_weighted(s, p, w, rounds=3)
    assert np.all(np.diff(hist) >= 0) and q.value >= p.value
    assert power(q.W) == pytest.approx(s.p_max, rel=1e-6)


def test_tradeoff_points_are_feasible_and_best_is_best():
    w = SlotWeights.of(SC)
    s = _slots(1, seed=5)[0]
    tr = ao.tradeoff(s, w, taus=(0.6, 0.2))
    assert [p.label for p in tr.points[:2]] == ["sensing", "sum-rate"]
    for p in tr.points:
        assert power(p.W) == pytest.approx(s.p_max, rel=1e-6)
        if p.Gamma is not None:
            assert np.all(s.sinr(p.W, p.theta) >= p.Gamma * (1 - RTOL_SINR))
        assert p.value <= tr.best.value + 1e-12
    assert tr.curve().shape == (len(tr.points), 2)
    assert tr.points[0].gain == pytest.approx(float(physics.sensing_gain_bound(s.beta_br, s.L, s.M, s.p_max)))
    assert tr.points[1].rate == max(p.rate for p in tr.points)  # the sum-rate end of the curve


def test_single_objective_weights_pick_the_closed_form_ends():
    s = _slots(1, seed=6)[0]
    comm = SlotWeights.of(SC.with_overrides({"reward.zeta": [1.0, 0.0, 0.0]}))
    tr = ao.tradeoff(s, comm, taus=(0.5,))
    assert tr.best.rate == max(p.rate for p in tr.points) and tr.best.label == "sum-rate"
    sens = SlotWeights.of(SC.with_overrides({"reward.zeta": [0.0, 1.0, 0.0]}))
    tr = ao.tradeoff(s, sens)
    assert tr.best.label == "sensing"
    assert tr.best.gain == pytest.approx(float(physics.sensing_gain_bound(s.beta_br, s.L, s.M, s.p_max)))


# ----------------------------------------------------------------------------------------------
# Closed forms and bounds
# ----------------------------------------------------------------------------------------------


def test_wmmse_beats_mrt_and_zero_forcing_on_random_channels():
    rng = np.random.default_rng(0)
    M, N, P, noise = 4, 3, 1.0, 0.1
    H = (rng.standard_normal((20, N, M)) + 1j * rng.standard_normal((20, N, M))) * np.sqrt(0.5)
    r_mrt = physics.sum_rate(H, closed_forms.mrt(H, P), noise)
    r_zf = physics.sum_rate(H, closed_forms.zero_forcing(H, P, noise), noise)
    res = closed_forms.wmmse(H, P, noise, init="mrt")  # started from MRT, batched over the 20 draws
    assert np.all(np.diff(res.history, axis=0) >= -1e-12)
    assert np.allclose(power(res.W), P)
    assert res.rate.mean() > r_mrt.mean() and res.rate.mean() > r_zf.mean()
    best = closed_forms.wmmse(H, P, noise)  # default start: the better of MRT and ZF, never below either
    assert np.all(best.rate >= np.maximum(r_mrt, r_zf) - 1e-12)


def test_bounds_hold(rate_points):
    w = SlotWeights.of(SC)
    for s, W, th, _ in rate_points[:2]:
        tr = ao.tradeoff(s, w, taus=())
        rb = bounds.sum_rate_bound_slot(s)
        assert all(p.rate <= rb for p in tr.points + [tr.best])
        # g_n is the maximum over theta of ||h~_n||^2: element-wise ascent for one user cannot beat it.
        g = bounds.best_channel_gain(s)
        for n in range(s.N):
            assert np.sum(np.abs(s.H(th)[n]) ** 2) <= g[n] * (1 + 1e-12)
    q = np.array([[100.0, 150.0, 40.0], [0.0, 300.0, 40.0]])
    gb = bounds.sensing_bound(SC, q)
    d = np.linalg.norm(q - np.array(SC.bs.position), axis=-1)
    assert np.allclose(gb, SC.channel.L0 / d ** SC.channel.iota_br * SC.L ** 2 * SC.M * SC.bs.p_max)


# ----------------------------------------------------------------------------------------------
# Episodes
# ----------------------------------------------------------------------------------------------

KEYS = {"position": (3,), "rate": (), "gain": (), "gain_db": (), "energy": (), "violation": (), "reward": ()}
FAST = trajectories.EpisodeConfig(taus=(0.5,), max_iter=2, hover_grid=5, hover_top=2, greedy_yaws=6)


@pytest.mark.parametrize("flight", ["hover", "greedy"])
def test_episodes_run_and_meet_the_power_budget(flight):
    sc = SC.with_overrides({"horizon.slots": 4})
    T = 4
    for ck in ("full", "los"):
        ep = trajectories.run_episode(flight, sc, seed=3, channel_knowledge=ck, config=FAST)
        for k, shape in KEYS.items():
            assert ep[k].shape == (T,) + shape, k
        assert ep["start"].shape == (3,) and np.allclose(ep["start"], [0.0, 300.0, 40.0])
        assert np.allclose(power(ep["W"]), sc.bs.p_max, rtol=1e-6)
        assert np.all(ep["rate"] <= ep["rate_bound"] + 1e-9)
        assert np.all(ep["gain"] <= ep["gain_bound"] * (1 + 1e-9))
        if ck == "full":  # the solver saw exactly the channel the environment scored
            assert np.allclose(ep["pred_rate"], ep["rate"], rtol=1e-9, atol=1e-12)
            assert np.allclose(ep["pred_gain"], ep["gain"], rtol=1e-9)
    assert not ep["violation"].any()


def test_hover_flies_straight_at_least_power_speed():
    from solvers.heuristic import min_power_speed
    sc = SC.with_overrides({"horizon.slots": 3})
    ep = trajectories.run_episode("hover", sc, seed=0, channel_knowledge="los", config=FAST)
    steps = np.diff(np.vstack([ep["start"], ep["position"]])[:, :2], axis=0)
    assert np.allclose(np.linalg.norm(steps, axis=-1), min_power_speed(sc) * sc.horizon.slot_duration)
    assert abs(steps[0, 0] * steps[1, 1] - steps[0, 1] * steps[1, 0]) < 1e-9  # collinear


def test_full_knowledge_reproduces_random_walk_and_random_placement():
    sc = SC.with_overrides({"horizon.slots": 3, "users.mobility": "random_walk", "users.placement": "random"})
    ep = trajectories.run_episode("greedy", sc, seed=7, channel_knowledge="full", config=FAST)
    assert np.allclose(ep["pred_rate"], ep["rate"], rtol=1e-9, atol=1e-12)
    b = bounds.episode_bounds(sc, 7, ep["position"])
    assert np.allclose(b["rate_bound"], ep["rate_bound"]) and np.allclose(b["gain_bound"], ep["gain_bound"])


def test_unknown_method_or_knowledge_is_refused():
    with pytest.raises(ValueError):
        trajectories.run_episode("spiral", SC, 0)
    with pytest.raises(ValueError):
        trajectories.run_episode("hover", SC, 0, channel_knowledge="partial")
