"""The hybrid method (solvers/convex/hybrid.py): a flight-only vector env whose W and theta come from a
per-slot solver. Kept small: short horizons, a few copies."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_space_limit, data_equivalence
from gymnasium.utils.passive_env_checker import check_obs

from moisac import Scenario, physics
from moisac.vec import BatchedIRSISACEnv
from solvers.convex import ao
from solvers.convex.closed_forms import sensing_closed_form
from solvers.convex.hybrid import FastConfig, FlightOnlyVecEnv, fast_weighted, wmmse_weighted
from solvers.convex.slot import SlotWeights, power, slot_from_scenario
from solvers.heuristic import encode_action, min_power_speed

BASE = Scenario().with_overrides({"horizon.slots": 8})


def _flight_to_bs(env, sc: Scenario) -> np.ndarray:
    """(K, 2) flight actions: straight towards the BS at the least-power speed, then hover."""
    q = env.mdp.q_r[:, :2]
    d = env.mdp.link.q_b[..., :2] - q
    dist = np.linalg.norm(d, axis=-1)
    v = np.minimum(min_power_speed(sc), dist / sc.horizon.slot_duration)
    return np.stack([2 * v / sc.uav.v_max - 1, np.arctan2(d[:, 1], d[:, 0]) / np.pi], axis=-1)


def _rollout(env, seed, actions):
    out = [env.reset(seed=seed)]
    for a in actions:
        out.append(env.step(a))
    return out


def test_spaces_and_api():
    env = FlightOnlyVecEnv(BASE, 2)
    plain = BatchedIRSISACEnv(BASE, 2)
    assert env.single_observation_space == plain.single_observation_space
    assert env.observation_space == plain.observation_space
    assert env.single_action_space.shape == (2,) and env.single_action_space.dtype == np.float32
    assert np.all(env.single_action_space.low == -1) and np.all(env.single_action_space.high == 1)
    assert env.action_space.shape == (2, 2)
    with warnings.catch_warnings():  # gymnasium's checks warn on a bad space or observation
        warnings.simplefilter("error")
        check_space_limit(env.single_action_space, "action")
        check_space_limit(env.single_observation_space, "observation")
        obs, info = env.reset(seed=3)
        for o in obs:
            check_obs(o, env.single_observation_space, "reset")
    assert obs.shape == (2, BASE.obs_dim) and set(info) == {"position"}
    assert env.rng_states() == env.env.rng_states() and len(env.rng_states()) == 2
    assert env.mdp is env.env.mdp
    _, info_plain = plain.reset(seed=3)
    plain_keys = set(plain.step(plain.action_space.sample())[4])
    env.action_space.seed(0)
    for t in range(BASE.horizon.slots):
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            for o in obs:
                check_obs(o, env.single_observation_space, "step")
        assert r.shape == (2,) and term.shape == (2,) and trunc.shape == (2,)
        assert set(info) == plain_keys and all(np.shape(v)[0] == 2 for v in info.values())
        assert term.all() == (t == BASE.horizon.slots - 1)
    # NEXT_STEP autoreset: the step after the last slot only resets.
    obs, r, term, trunc, info = env.step(np.zeros((2, 2)))
    assert np.all(obs[:, 0] == 0) and np.all(r == 0) and not term.any() and env.last_solution is None
    with pytest.raises(ValueError):
        env.step(np.zeros((2, 3)))
    with pytest.raises(ValueError):
        FlightOnlyVecEnv(BASE, knowledge="perfect")


@pytest.mark.parametrize("over", [{}, {"users.mobility": "random_walk", "mdp.evaluate_at": "before_move"}])
def test_full_knowledge_prediction_is_what_the_env_scores(over):
    sc = BASE.with_overrides(over)
    env = FlightOnlyVecEnv(sc, 2, knowledge="full")
    _, info0 = env.reset(seed=11)
    prev = info0["position"]
    rng = np.random.default_rng(0)
    for t in range(5):
        a = rng.uniform(-1, 1, (2, 2))
        a[0] = (1.0, 0.75)  # full speed out of the area: clipped at the boundary
        _, _, _, _, info = env.step(a)
        s = env.last_solution
        np.testing.assert_allclose(info["rate"], s["pred_rate"], rtol=1e-9)
        np.testing.assert_allclose(info["gain"], s["pred_gain"], rtol=1e-9)
        scored = info["position"] if sc.mdp.evaluate_at == "after_move" else prev
        np.testing.assert_allclose(s["position"], scored, atol=1e-12)
        prev = info["position"]
        # The power budget, full power (the decoded action is at full power anyway).
        np.testing.assert_allclose(power(s["W"]), sc.bs.p_max, rtol=1e-9)
        assert np.all(power(s["W"]) <= sc.bs.p_max * (1 + 1e-9))
        # v and yaw are the agent's.
        np.testing.assert_allclose(info["speed"], (np.clip(a[:, 0], -1, 1) + 1) / 2 * sc.uav.v_max)
    assert info["violation"][0]


def test_hybrid_beats_random_beamforming_on_the_same_flight():
    sc = Scenario().with_overrides({"horizon.slots": 30})
    K = 2
    hyb = FlightOnlyVecEnv(sc, K, knowledge="los")
    plain = BatchedIRSISACEnv(sc, K)
    hyb.reset(seed=5)
    plain.reset(seed=5)
    rng = np.random.default_rng(1)
    w = SlotWeights.of(sc)
    f_h, f_r = [], []
    for _ in range(sc.horizon.slots):
        fl = _flight_to_bs(hyb, sc)
        np.testing.assert_allclose(fl, _flight_to_bs(plain, sc))
        _, _, _, _, ih = hyb.step(fl)
        a = rng.uniform(-1, 1, (K, sc.action_dim))
        a[:, -2:] = fl
        _, _, _, _, ip = plain.step(a)
        np.testing.assert_allclose(ih["position"], ip["position"])
        f_h.append(w.rate * ih["rate"] + w.gain_db * ih["gain_db"])
        f_r.append(w.rate * ip["rate"] + w.gain_db * ip["gain_db"])
    f_h, f_r = np.mean(f_h), np.mean(f_r)
    # Random W/theta: R about 1 bit/s/Hz and G some 10-20 dB below the sensing optimum (docs/model.md).
    assert f_h > f_r + 2.0, (f_h, f_r)


def test_reset_seed_is_deterministic():
    env1, env2 = FlightOnlyVecEnv(BASE, 2, knowledge="full"), FlightOnlyVecEnv(BASE, 2, knowledge="full")
    acts = [np.random.default_rng(t).uniform(-1, 1, (2, 2)) for t in range(4)]
    a = _rollout(env1, 7, acts)
    assert data_equivalence(a, _rollout(env2, 7, acts))
    assert data_equivalence(a, _rollout(env1, 7, acts))  # the same env again: warm starts forgotten
    assert not data_equivalence(a, _rollout(env2, 8, acts))


@pytest.mark.parametrize("knowledge", ["los", "full"])
def test_batched_copies_equal_single_copies(knowledge):
    base = BASE.with_overrides({"horizon.slots": 4, "users.mobility": "random_walk"})
    scs = [base, base.with_overrides({"bs.power_dbm": 34}), base.with_overrides({"uav.altitude": 60})]
    batch = FlightOnlyVecEnv(scs, knowledge=knowledge)
    seeds = [3, 4, 5]
    acts = [np.random.default_rng(t).uniform(-1, 1, (3, 2)) for t in range(4)]
    got = _rollout(batch, seeds, acts)
    for k, (sc, s) in enumerate(zip(scs, seeds)):
        one = _rollout(FlightOnlyVecEnv(sc, 1, knowledge=knowledge), s, [a[k:k + 1] for a in acts])
        for (rb, r1) in zip(got[1:], one[1:]):
            np.testing.assert_allclose(rb[1][k], r1[1][0], rtol=1e-12, atol=1e-12)
            for key in rb[4]:
                np.testing.assert_allclose(rb[4][key][k], r1[4][key][0], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(got[-1][0][k], one[-1][0][0])


def test_fast_solver_is_good_and_its_steps_never_lower_f():
    rng = np.random.default_rng(2)
    sc = Scenario()
    w = SlotWeights.of(sc)
    q = np.concatenate([rng.uniform(0, 300, (4, 2)), np.full((4, 1), sc.uav.altitude)], axis=1)
    slot = slot_from_scenario(sc, q, nlos=physics.draw_nlos(rng, (4, sc.N, sc.M)))
    sol = fast_weighted(slot, w)
    np.testing.assert_allclose(sol.value, w.value(slot.rate(sol.W, sol.theta), slot.gain(sol.W, sol.theta)))
    np.testing.assert_allclose(power(sol.W), sc.bs.p_max, rtol=1e-9)
    # Never below the sensing closed form, and close to (mostly above) the full trade-off sweep.
    Ws, ths = sensing_closed_form(slot)
    assert np.all(sol.value >= w.value(slot.rate(Ws, ths), slot.gain(Ws, ths)) - 1e-12)
    ref = np.array([ao.tradeoff(slot[i], w, taus=(0.5,), max_iter=2).best.value for i in range(2)])
    assert np.mean(sol.value[:2] - ref) > -0.1, (sol.value[:2], ref)
    # The weighted W step does not lower f from any start (here MRT-like random beams).
    th = rng.uniform(0, 2 * np.pi, (4, sc.L))
    W0 = rng.standard_normal((4, sc.M, sc.N)) + 1j * rng.standard_normal((4, sc.M, sc.N))
    W0 *= np.sqrt(sc.bs.p_max / power(W0))[:, None, None]
    f0 = w.value(slot.rate(W0, th), slot.gain(W0, th))
    W1 = wmmse_weighted(slot, th, W0, w, 10)
    f1 = w.value(slot.rate(W1, th), slot.gain(W1, th))
    assert np.all(f1 >= f0) and np.mean(f1 - f0) > 0.5
    # Sensing only: the closed form, which reaches the sensing bound.
    sw = SlotWeights(0.0, 0.1, w.gain_floor)
    s2 = fast_weighted(slot, sw, config=FastConfig(rounds=1))
    np.testing.assert_allclose(s2.gain, physics.sensing_gain_bound(slot.beta_br, sc.L, sc.M, sc.bs.p_max),
                               rtol=1e-9)


def test_encode_keeps_the_agent_flight_entries():
    """The hybrid's full action decodes to the solver's W (up to rounding) and the agent's (v, yaw)."""
    env = FlightOnlyVecEnv(BASE, 1, knowledge="full")
    env.reset(seed=0)
    a = np.array([[0.3, -0.6]], np.float32)
    _, _, _, _, info = env.step(a)
    s = env.last_solution
    full = encode_action(s["W"], s["theta"], np.zeros(1), np.zeros(1), 1.0)
    assert full.shape == (1, BASE.action_dim)
    assert info["speed"][0] == pytest.approx((float(a[0, 0]) + 1) / 2 * BASE.uav.v_max, rel=1e-12)
    assert info["yaw"][0] == pytest.approx(np.pi * float(a[0, 1]), rel=1e-12)
