"""The environment core: the step on the fused evaluator against a frozen copy of the step
composed from the public physics functions, the random-state API and the block draws, action and
observation coding, the wrappers in moisac.

`_FrozenMDP` is the algorithm of `BatchMDP.step` before the fused evaluator (kept here as the
reference): decode, Eq. 15's move, the users' random walk, then `physics.draw_nlos` per copy, then
`channels` / `composite_channel` / `sum_rate` / `beampattern_gain`. The new step must draw exactly the
same numbers (generator states equal after every step) and give the same obs, rewards and infos to
1e-10 relative.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from moisac import Scenario, physics
from moisac.env import IRSISACEnv
from moisac.mdp import BatchMDP, decode_action, decode_observation, encode_action, energy_bounds, move_uav
from moisac.vec import BatchedIRSISACEnv
from moisac.wrappers import FlightOnlyWrapper, ZetaConditionedVecEnv

ROOT = Path(__file__).resolve().parents[1]
RTOL = 1e-10


class _FrozenMDP:
    """The step of `BatchMDP` as it was before the fused evaluator (same draws, same order)."""

    def __init__(self, scs):
        self.scs, self.K = scs, len(scs)
        s0 = scs[0]
        self.M, self.N, self.L, self.T = s0.M, s0.N, s0.L, s0.horizon.slots
        col = lambda get: np.array([get(s) for s in scs], dtype=float)  # noqa: E731
        self.link = physics.LinkParams.of(scs)
        self.p_max, self.noise = col(lambda s: s.bs.p_max), col(lambda s: s.channel.noise_power)
        self.v_max, self.t_d = col(lambda s: s.uav.v_max), col(lambda s: s.horizon.slot_duration)
        self.altitude, self.start = col(lambda s: s.uav.altitude), col(lambda s: s.uav.start)
        self.area = col(lambda s: (s.geometry.x_max, s.geometry.y_max))
        self.weights = col(lambda s: np.multiply(s.reward.zeta, s.reward.eta))
        self.penalty = col(lambda s: s.reward.penalty)
        self.gain_floor = 10 ** (col(lambda s: s.reward.gain_floor_db) / 10)
        self.after_move = np.array([s.mdp.evaluate_at == "after_move" for s in scs])
        self.random_users = np.array([s.users.placement == "random" for s in scs])
        self.walk = col(lambda s: s.users.walk_speed if s.users.mobility == "random_walk" else 0.0)
        scale = np.maximum(self.area[:, 0], self.area[:, 1])
        self.obs_scale = np.stack([self.area[:, 0], self.area[:, 1], scale], axis=-1)
        bounds = np.array([energy_bounds(s.uav, s.horizon.slot_duration) for s in scs])
        self.e_min, self.e_max = bounds[:, 0], bounds[:, 1]
        self.q_r = np.zeros((self.K, 3))
        self.q_u = np.array(self.link.q_u, dtype=float).copy()
        self.q_g = np.array(self.link.q_g, dtype=float).copy()

    def reset(self, rngs):
        self.rngs = rngs
        for k in range(self.K):
            self.q_r[k] = (*self.start[k], self.altitude[k])
            if self.random_users[k]:
                xy = self.rngs[k].uniform(0.0, 1.0, size=(self.N, 2)) * self.area[k]
                self.q_u[k, :, :2] = xy
                self.q_u[k, :, 2] = 0.0
            else:
                self.q_u[k] = self.scs[k].users.positions
        self.t = 0
        return self.observation()

    def observation(self):
        sc = self.obs_scale
        parts = [np.full((self.K, 1), self.t / self.T), self.q_r / sc,
                 (self.q_u / sc[:, None, :]).reshape(self.K, -1), self.q_g / sc]
        return np.concatenate(parts, axis=-1)

    def step(self, actions):
        W, theta, v, yaw = decode_action(actions, self.M, self.N, self.L, self.p_max, self.v_max)
        q_old = self.q_r.copy()
        xy = q_old[:, :2] + (v * self.t_d)[:, None] * np.stack([np.cos(yaw), np.sin(yaw)], axis=-1)
        clipped = np.clip(xy, 0.0, self.area)
        violation = np.any(clipped != xy, axis=-1)
        self.q_r[:, :2] = clipped
        for k in np.flatnonzero(self.walk > 0):
            ang = self.rngs[k].uniform(-np.pi, np.pi, size=self.N)
            d = self.walk[k] * self.t_d[k]
            self.q_u[k, :, 0] = np.clip(self.q_u[k, :, 0] + d * np.cos(ang), 0, self.area[k, 0])
            self.q_u[k, :, 1] = np.clip(self.q_u[k, :, 1] + d * np.sin(ang), 0, self.area[k, 1])
        q_eval = np.where(self.after_move[:, None], self.q_r, q_old)
        nlos = np.stack([physics.draw_nlos(r, (self.N, self.M)) for r in self.rngs])
        ch = physics.channels(self.link, q_eval, None, q_u=self.q_u, q_g=self.q_g, nlos=nlos)
        H = physics.composite_channel(ch.h_bu, ch.h_ru, theta, ch.H_br)
        rate = physics.sum_rate(H, W, self.noise)
        gain = physics.beampattern_gain(ch.b, theta, ch.H_br, W)
        gain_db = 10.0 * np.log10(np.maximum(gain, self.gain_floor))
        energy = np.array([physics.propulsion_power(v[k], s.uav) for k, s in enumerate(self.scs)]) * self.t_d
        energy_n = (self.e_max - energy) / (self.e_max - self.e_min)
        vec = np.stack([rate, gain_db, energy_n], axis=-1)
        reward = (self.weights * vec).sum(axis=-1) - self.penalty * violation
        terms = np.concatenate([self.weights * vec, -(self.penalty * violation)[:, None]], axis=-1)
        self.t += 1
        info = {"rate": rate, "gain": gain, "gain_db": gain_db, "energy": energy, "energy_norm": energy_n,
                "position": self.q_r.copy(), "speed": v, "yaw": yaw, "violation": violation,
                "vector_reward": vec, "reward_terms": terms}
        return self.observation(), reward, np.full(self.K, self.t >= self.T), info


BASE = Scenario().with_overrides({"horizon.slots": 6})
VARIANTS = {
    "paper": [BASE],
    "variants": [BASE, BASE.with_overrides({"bs.power_dbm": 36, "channel.rician_factor": 2.0}),
                 BASE.with_overrides({"uav.altitude": 70, "mdp.evaluate_at": "before_move"}),
                 BASE.with_overrides({"reward.zeta": [0.2, 0.5, 0.3], "users.placement": "random",
                                      "bs.position": [60.0, 200.0, 15.0]})],
    "walking": [BASE.with_overrides({"users.mobility": "random_walk", "users.walk_speed": 8.0}),
                BASE.with_overrides({"users.mobility": "random_walk", "mdp.evaluate_at": "before_move",
                                     "users.placement": "random", "channel.noise_dbm": -80}),
                BASE.with_overrides({"uav.start": [300.0, 0.0]})],
}


def _actions(rng, K, sc, t):
    """Random actions with the edge cases: out of [-1, 1], an all-zero W, full speed out of the area."""
    a = rng.uniform(-1.3, 1.3, (K, sc.action_dim))
    if t == 1:
        a[0, :2 * sc.M * sc.N] = 0.0  # W_raw = 0: equal power on every entry
    if t == 2:
        a[-1, -2:] = (1.0, 0.75)  # full speed north-west: clipped at the boundary
    return a


def _assert_step_equal(res, ref_out, k=slice(None)):
    obs, reward, term, info = ref_out
    np.testing.assert_allclose(res.obs, obs[k], rtol=1e-12, atol=0)
    np.testing.assert_allclose(res.reward, reward[k], rtol=RTOL, atol=1e-12)
    np.testing.assert_array_equal(res.terminated, term[k])
    assert set(res.info) == set(info)
    for key, val in info.items():
        if val.dtype == bool:
            np.testing.assert_array_equal(res.info[key], val[k], err_msg=key)
        else:
            np.testing.assert_allclose(res.info[key], val[k], rtol=RTOL, atol=1e-300, err_msg=key)
    np.testing.assert_allclose(res.vector_reward, info["vector_reward"][k], rtol=RTOL)


@pytest.mark.parametrize("draw_ahead", [False, True])
@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_step_equals_the_frozen_composed_step(variant, draw_ahead):
    """Three episodes (one cut short at t = 3, which the block draws must rewind), every step: the same
    obs, reward, termination and every info key to 1e-10, and the same generator states."""
    scs = VARIANTS[variant]
    K = len(scs)
    new, ref = BatchMDP(scs, draw_ahead=draw_ahead), _FrozenMDP(scs)
    seeds = [11 + k for k in range(K)]
    g_new = [np.random.default_rng(s) for s in seeds]
    g_ref = [np.random.default_rng(s) for s in seeds]
    rng = np.random.default_rng(5)
    new.set_rngs(g_new)
    for episode, steps in enumerate([6, 3, 6]):
        o_new, o_ref = new.reset(), ref.reset(g_ref)
        np.testing.assert_array_equal(o_new, o_ref)
        for t in range(steps):
            a = _actions(rng, K, scs[0], t)
            _assert_step_equal(new.step(a), ref.step(a))
            assert new.rng_states() == [g.bit_generator.state for g in g_ref]
    new.set_rngs(g_new)  # the block drawn ahead is rewound: the objects are where the frozen step left its own
    assert [g.bit_generator.state for g in g_new] == [g.bit_generator.state for g in g_ref]


def test_copies_in_a_batch_equal_single_copies_bit_for_bit():
    scs = VARIANTS["variants"] + VARIANTS["walking"]
    K, A = len(scs), scs[0].action_dim
    batch = BatchMDP(scs, draw_ahead=True)
    batch.set_rngs([np.random.default_rng(k) for k in range(K)])
    ones = [BatchMDP([s]) for s in scs]
    for k, m in enumerate(ones):
        m.set_rngs([np.random.default_rng(k)])
    acts = np.random.default_rng(0).uniform(-1, 1, (6, K, A))
    ob = batch.reset()
    for k, m in enumerate(ones):
        np.testing.assert_array_equal(m.reset()[0], ob[k])
    for a in acts:
        rb = batch.step(a)
        for k, m in enumerate(ones):
            r1 = m.step(a[k:k + 1])
            np.testing.assert_array_equal(r1.obs[0], rb.obs[k])
            assert r1.reward[0] == rb.reward[k]
            for key in rb.info:
                np.testing.assert_array_equal(r1.info[key][0], rb.info[key][k], err_msg=key)


# ----------------------------------------------------------------------------------------------
# The fused evaluator against the public functions
# ----------------------------------------------------------------------------------------------


def _random_slots(scs, rng, B):
    link = physics.LinkParams.of(scs)
    q_r = np.stack([rng.uniform(0, 300, B), rng.uniform(0, 300, B), rng.uniform(20, 120, B)], -1)
    q_u = np.concatenate([rng.uniform(0, 300, (B, scs[0].N, 2)), rng.uniform(0, 5, (B, scs[0].N, 1))], -1)
    W = rng.standard_normal((B, scs[0].M, scs[0].N)) + 1j * rng.standard_normal((B, scs[0].M, scs[0].N))
    theta = rng.uniform(0, 2 * np.pi, (B, scs[0].L))
    nlos = physics.draw_nlos(rng, (B, scs[0].N, scs[0].M))
    noise = np.array([s.channel.noise_power for s in scs])
    return link, q_r, q_u, W, theta, nlos, noise


def _composed(link, q_r, q_u, q_g, W, theta, nlos, noise):
    ch = physics.channels(link, q_r, None, q_u=q_u, q_g=q_g, nlos=nlos)
    H = physics.composite_channel(ch.h_bu, ch.h_ru, theta, ch.H_br)
    return physics.sum_rate(H, W, noise), physics.beampattern_gain(ch.b, theta, ch.H_br, W)


@pytest.mark.parametrize("K", [1, 5, 8, 9, 300])
def test_evaluator_equals_the_public_functions(K):
    """Random slots of per-copy scenario variants (BS, exponents, Rician factor, noise, P_max; users
    anywhere, as after a random walk), with and without NLoS: (R^U, G) to 1e-10 relative."""
    rng = np.random.default_rng(K)
    pool = [Scenario(), Scenario().with_overrides({"channel.iota_bu": 3.5, "channel.rician_factor": 4.0}),
            Scenario().with_overrides({"bs.position": [20.0, 40.0, 25.0], "channel.noise_dbm": -70,
                                       "channel.iota_ru": 2.6, "geometry.target": [250.0, 60.0, 3.0]})]
    scs = [pool[i % len(pool)] for i in range(K)]
    link, q_r, q_u, W, theta, nlos, noise = _random_slots(scs, rng, K)
    q_g = np.array(link.q_g)
    for g in (nlos, None):
        want = _composed(link, q_r, q_u, q_g, W, theta, g, noise)
        got = physics.slot_objectives(link, q_r, None, theta, W, noise, q_u=q_u, q_g=q_g, nlos=g)
        for x, y in zip(got, want):
            np.testing.assert_allclose(x, y, rtol=RTOL, atol=0)
        # The evaluator itself, batch last, with a power scale.
        ev = physics.SlotEvaluator(physics.LinkParams(link.M, link.Lx, link.Ly, link.q_b, q_u, link.q_g, link.L0,
                                                      link.iota_bu, link.iota_br, link.iota_ru, link.rician),
                                   noise, K)
        scale = rng.uniform(0.5, 2.0, K)
        ev.q_r[:, :K], ev.theta[:, :K], ev.W[..., :K] = q_r.T, theta.T, W.transpose(1, 2, 0)
        ev.w_power[:K] = scale
        if g is not None:
            ev.nlos[:K] = g
        rate, gain = ev(nlos=g is not None)
        want = _composed(link, q_r, q_u, q_g, W * np.sqrt(scale)[:, None, None], theta, g, noise)
        np.testing.assert_allclose(rate, want[0], rtol=RTOL, atol=0)
        np.testing.assert_allclose(gain, want[1], rtol=RTOL, atol=0)


def test_evaluator_copy_depends_on_its_own_inputs_only_across_blocks():
    """The compiled evaluation runs blocks of copies, vectorised across them (`kernels._NB`): 150 random
    slots of mixed scenarios (three blocks, the last one partial) give, bit for bit, what each slot gives
    alone and what a reversed batch gives in reverse."""
    from moisac import kernels
    B = 2 * kernels._NB + 22
    rng = np.random.default_rng(11)
    pool = [Scenario(), Scenario().with_overrides({"channel.iota_bu": 3.5, "channel.rician_factor": 4.0,
                                                   "channel.L0": 2e-3, "channel.iota_br": 2.5}),
            Scenario().with_overrides({"bs.position": [20.0, 40.0, 25.0], "channel.noise_dbm": -70,
                                       "channel.iota_ru": 2.6, "geometry.target": [250.0, 60.0, 3.0]})]
    scs = [pool[i % 3] for i in range(B)]
    link, q_r, q_u, W, theta, nlos, noise = _random_slots(scs, rng, B)
    q_g = np.broadcast_to(np.array(link.q_g, dtype=float), (B, 3)).copy()
    full = physics.LinkParams(link.M, link.Lx, link.Ly, link.q_b, q_u, q_g, link.L0, link.iota_bu, link.iota_br,
                              link.iota_ru, link.rician)
    rate, gain = physics.slot_objectives(full, q_r, None, theta, W, noise, q_u=q_u, q_g=q_g, nlos=nlos)
    r = slice(None, None, -1)
    rev = physics.LinkParams(link.M, link.Lx, link.Ly, np.asarray(link.q_b)[r], q_u[r], q_g[r], np.asarray(link.L0)[r],
                             np.asarray(link.iota_bu)[r], np.asarray(link.iota_br)[r], np.asarray(link.iota_ru)[r],
                             np.asarray(link.rician)[r])
    rate_r, gain_r = physics.slot_objectives(rev, q_r[r], None, theta[r], W[r], noise[r], q_u=q_u[r], q_g=q_g[r],
                                             nlos=nlos[r])
    np.testing.assert_array_equal(rate_r[r], rate)
    np.testing.assert_array_equal(gain_r[r], gain)
    for b in (0, kernels._NB - 1, kernels._NB, B - 1):
        one = physics.LinkParams(link.M, link.Lx, link.Ly, np.asarray(link.q_b)[b], q_u[b], q_g[b],
                                 np.asarray(link.L0)[b], np.asarray(link.iota_bu)[b], np.asarray(link.iota_br)[b],
                                 np.asarray(link.iota_ru)[b], np.asarray(link.rician)[b])
        r1, g1 = physics.slot_objectives(one, q_r[b], None, theta[b], W[b], noise[b], q_u=q_u[b], q_g=q_g[b],
                                         nlos=nlos[b])
        assert r1 == rate[b] and g1 == gain[b]


def test_slot_objectives_broadcasts_draws_like_channels_and_wraps_wide_phases():
    sc = Scenario()
    rng = np.random.default_rng(3)
    q_r = np.stack([rng.uniform(0, 300, (2, 5)), rng.uniform(0, 300, (2, 5)), np.full((2, 5), 40.0)], -1)
    W = rng.standard_normal((5, sc.M, sc.N)) + 0j
    theta = rng.uniform(-40, 40, (2, 5, sc.L))  # beyond the evaluator's range: wrapped
    got = physics.slot_objectives(sc, q_r, np.random.default_rng(9), theta, W)
    want = _composed(sc, q_r, None, None, W, theta, physics.draw_nlos(np.random.default_rng(9), (2, 5, sc.N, sc.M)),
                     sc.channel.noise_power)
    for x, y in zip(got, want):
        assert x.shape == (2, 5)
        np.testing.assert_allclose(x, y, rtol=1e-9)


def test_evaluator_numbers_do_not_depend_on_the_batch():
    scs = [Scenario(), Scenario().with_overrides({"bs.power_dbm": 36})] * 7
    link, q_r, q_u, W, theta, nlos, noise = _random_slots(scs, np.random.default_rng(0), len(scs))
    full = physics.slot_objectives(link, q_r, None, theta, W, noise, q_u=q_u, nlos=nlos)
    for k in (0, 5, 13):
        one = physics.slot_objectives(physics.LinkParams.of(scs[k]), q_r[k], None, theta[k], W[k], noise[k],
                                      q_u=q_u[k], nlos=nlos[k])
        assert one[0] == full[0][k] and one[1] == full[1][k]


# ----------------------------------------------------------------------------------------------
# Actions and observations
# ----------------------------------------------------------------------------------------------


def test_encode_then_decode_is_the_identity_at_full_power():
    rng = np.random.default_rng(2)
    sc = Scenario()
    K = 50
    W = rng.standard_normal((K, sc.M, sc.N)) + 1j * rng.standard_normal((K, sc.M, sc.N))
    W *= np.sqrt(sc.bs.p_max / (np.abs(W) ** 2).sum(axis=(-2, -1)))[:, None, None]
    theta = rng.uniform(0, 2 * np.pi, (K, sc.L))
    v, yaw = rng.uniform(0, sc.uav.v_max, K), rng.uniform(-np.pi, np.pi, K)
    a = encode_action(W, theta, v, yaw, sc.uav.v_max)
    assert a.shape == (K, sc.action_dim) and np.all(np.abs(a) <= 1)
    W2, th2, v2, yaw2 = decode_action(a, sc.M, sc.N, sc.L, sc.bs.p_max, sc.uav.v_max)
    np.testing.assert_allclose(W2, W, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(np.exp(1j * th2), np.exp(1j * theta), atol=1e-12)
    np.testing.assert_allclose(v2, v, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(yaw2, yaw, rtol=1e-12, atol=1e-12)


def test_decode_observation_inverts_the_observation():
    scs = [Scenario().with_overrides({"horizon.slots": 5, "users.placement": "random"}),
           Scenario().with_overrides({"horizon.slots": 5, "geometry.x_max": 500.0, "uav.altitude": 90})]
    m = BatchMDP(scs)
    m.reset()
    a = np.random.default_rng(0).uniform(-1, 1, (2, scs[0].action_dim))
    m.step(a)
    obs = m.step(a).obs
    st = decode_observation(obs, scs)
    assert st["t"].dtype == np.int64 and list(st["t"]) == [2, 2]
    np.testing.assert_allclose(st["q_r"], m.q_r, rtol=1e-14)
    np.testing.assert_allclose(st["q_u"], m.q_u, rtol=1e-14)
    np.testing.assert_allclose(st["q_g"], m.q_g, rtol=1e-14)
    one = decode_observation(obs[1], scs[1])
    assert one["t"] == 2 and one["q_u"].shape == (scs[1].N, 3)
    np.testing.assert_allclose(one["q_r"], m.q_r[1], rtol=1e-14)
    from solvers.convex.bounds import users_from_obs
    np.testing.assert_array_equal(users_from_obs(scs[1], obs[1]), one["q_u"])


# ----------------------------------------------------------------------------------------------
# Random state: the public API, block draws, peek
# ----------------------------------------------------------------------------------------------


def test_rng_states_are_exact_mid_block_and_restore_a_run_exactly():
    sc = Scenario().with_overrides({"horizon.slots": 9, "users.mobility": "random_walk"})
    venv = BatchedIRSISACEnv([sc, Scenario().with_overrides({"horizon.slots": 9})])
    with pytest.raises(RuntimeError):
        venv.rng_states()
    assert venv.needs_reset
    single = [IRSISACEnv(sc), IRSISACEnv(Scenario().with_overrides({"horizon.slots": 9}))]
    venv.reset(seed=[4, 5])
    for e, s in zip(single, (4, 5)):
        e.reset(seed=s)
    assert not venv.needs_reset
    acts = np.random.default_rng(1).uniform(-1, 1, (9, 2, sc.action_dim))
    for t in range(4):
        venv.step(acts[t])
        for k, e in enumerate(single):
            e.step(acts[t, k])
    states = venv.rng_states()
    assert states == [e.np_random.bit_generator.state for e in single]  # exact, mid-block
    assert [json.loads(json.dumps(s)) for s in states] == states  # the checkpoint format
    rest = [venv.step(a)[1] for a in acts[4:]]
    assert venv.needs_reset
    venv.set_rng_states(states)
    other = BatchedIRSISACEnv([sc, Scenario().with_overrides({"horizon.slots": 9})])
    other.reset(seed=[4, 5])
    for t in range(4):
        other.step(acts[t])
    other.set_rng_states(states)
    np.testing.assert_array_equal(np.array([other.step(a)[1] for a in acts[4:]]), np.array(rest))


def test_peek_draws_are_what_the_steps_draw():
    for draw_ahead in (False, True):
        sc = Scenario().with_overrides({"horizon.slots": 5, "users.mobility": "random_walk"})
        m = BatchMDP([sc, Scenario().with_overrides({"horizon.slots": 5})], draw_ahead=draw_ahead)
        m.set_rngs([np.random.default_rng(3), np.random.default_rng(4)])
        m.reset()
        a = np.zeros((2, sc.action_dim))
        m.step(a)  # t = 1: the block (if any) is mid-way
        ref = [np.random.default_rng(3), np.random.default_rng(4)]
        for g, st in zip(ref, m.rng_states()):
            g.bit_generator.state = st
        peek = [m.peek_draws(k, slots=7) for k in range(2)]  # beyond the horizon: from the generator
        before = m.rng_states()
        for k, g in enumerate(ref):
            q = m.q_u[k].copy()
            for i in range(7):
                if k == 0:
                    ang = g.uniform(-np.pi, np.pi, size=sc.N)
                    q[:, 0] = np.clip(q[:, 0] + sc.users.walk_speed * np.cos(ang), 0, 300)
                    q[:, 1] = np.clip(q[:, 1] + sc.users.walk_speed * np.sin(ang), 0, 300)
                np.testing.assert_array_equal(peek[k]["nlos"][i], physics.draw_nlos(g, (sc.N, sc.M)))
                np.testing.assert_array_equal(peek[k]["q_u"][i], q)
        assert m.rng_states() == before  # peeking draws nothing
        for i in range(4):
            m.step(a)
            np.testing.assert_array_equal(m.q_u[0], peek[0]["q_u"][i])


def test_wrappers_random_state_api():
    sc = Scenario().with_overrides({"horizon.slots": 3})
    z = ZetaConditionedVecEnv(BatchedIRSISACEnv([sc] * 2))
    with pytest.raises(RuntimeError):
        z.rng_states()
    z.reset(seed=7)
    st = z.rng_states()
    assert len(st) == 4 and st[:2] == z.env.rng_states()
    z.step(np.zeros((2, sc.action_dim)))
    z.set_rng_states(st)
    assert z.rng_states() == st
    with pytest.raises(ValueError):
        z.set_rng_states(st[:2])


class _AlongAlphaB:
    """A toy beamformer: the sensing closed form (every beam along alpha_b, sensing-optimal phases)."""

    def __init__(self, p_max, N):
        self.p_max, self.N, self.resets, self.calls = p_max, N, 0, 0

    def reset(self):
        self.resets += 1

    def __call__(self, ch):
        self.calls += 1
        W = np.repeat(ch.alpha_b[:, :, None], self.N, axis=-1)
        W *= np.sqrt(self.p_max / (np.abs(W) ** 2).sum(axis=(-2, -1)))[:, None, None]
        return {"W": W, "theta": physics.sensing_optimal_phases(ch.b, ch.alpha_br),
                "bound": physics.sensing_gain_bound(ch.beta_br, ch.b.shape[-1], W.shape[-2], self.p_max)}


def test_flight_only_wrapper_takes_any_beamformer():
    sc = Scenario().with_overrides({"horizon.slots": 3})
    bf = _AlongAlphaB(sc.bs.p_max, sc.N)
    env = FlightOnlyWrapper(BatchedIRSISACEnv(sc, 2), bf, knowledge="full")
    env.reset(seed=1)
    assert bf.resets == 1 and env.rng_states() == env.env.rng_states()
    for t in range(3):
        _, _, term, _, info = env.step(np.array([[0.2, -0.5], [1.0, 0.75]]))
        np.testing.assert_allclose(info["gain"], env.last_solution["bound"], rtol=1e-9)  # the closed form's G
        np.testing.assert_allclose(env.last_solution["position"], info["position"])
    assert term.all() and env.needs_reset
    env.step(np.zeros((2, 2)))  # NEXT_STEP autoreset: a new episode, the beamformer reset
    assert bf.resets == 2 and bf.calls == 3 and not env.needs_reset


def test_move_uav_is_the_steps_move_bit_for_bit():
    # The planners' Eq. 15 (mdp.move_uav) and the step's must agree exactly, clipping and violation too.
    sc = Scenario().with_overrides({"horizon.slots": 6})
    K = 5
    m = BatchMDP([sc] * K)
    m.reset()
    acts = np.random.default_rng(3).uniform(-1.0, 1.0, (6, K, sc.action_dim))
    acts[:, 0, -2:] = [1.0, 0.5]  # full speed out of the top edge from the start corner
    for a in acts:
        q = m.q_r.copy()
        _, _, v, yaw = decode_action(a, sc.M, sc.N, sc.L, sc.bs.p_max, sc.uav.v_max)
        want, viol = move_uav(q, v, yaw, sc)
        np.testing.assert_array_equal(m.scored_positions(v, yaw), want)
        info = m.step(a).info
        np.testing.assert_array_equal(info["position"], want)
        np.testing.assert_array_equal(info["violation"], viol)
    assert viol[0] and move_uav(np.zeros(3), 0.0, 0.0, sc)[0].tolist() == [0.0, 0.0, 0.0]


def test_moisac_core_imports_no_solver_and_solvers_touch_no_private_env_state():
    code = ("import sys, moisac.wrappers, moisac.vec, moisac.mdp; "
            "bad = [m for m in sys.modules if m.split('.')[0] in ('solvers', 'cvxpy')]; assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)
    private = re.compile(r"\._rngs\b|_needs_reset|\._mdp\b")
    hits = [f"{p.relative_to(ROOT)}:{i + 1}" for p in (ROOT / "solvers").rglob("*.py")
            for i, line in enumerate(p.read_text().splitlines()) if private.search(line)]
    assert not hits, hits


def test_bench_physics_times_the_env_step_beside_the_loop(capsys):
    from moisac.bench import main

    assert main(["physics", "--batch", "64", "--loop", "8", "--repeat", "1", "--copies", "8"]) == 0
    out = capsys.readouterr().out
    assert "env step, K = 1 (BatchMDP.step)" in out and "env step, K = 8 (BatchMDP.step)" in out
    assert "per-slot loop (public functions)" in out and "fused batched (slot_objectives)" in out
    assert "MISMATCH" not in out
