"""The MDP: decoding, transition, penalty, reward, termination; Gymnasium conformance; batch == loop."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import moisac  # noqa: F401  (registers the environments)
from moisac import Scenario, physics
from moisac.env import IRSISACEnv, IRSISACMOEnv
from moisac.mdp import decode_action, energy_bounds
from moisac.vec import BatchedIRSISACEnv, BatchedIRSISACMOEnv


def test_check_env_passes_on_both():
    check_env(gym.make("moisac/IRSISAC-v0").unwrapped, skip_render_check=True)
    # A vector reward is what MO-Gymnasium expects; Gymnasium's checker warns on it and nothing else.
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(gym.make("moisac/IRSISAC-MO-v0").unwrapped, skip_render_check=True)
    assert all("reward returned by `step()` must be a float" in str(w.message) for w in caught)


def test_make_passes_scenario_and_make_vec_uses_the_batched_env():
    env = gym.make("moisac/IRSISAC-v0", scenario=Scenario().with_overrides({"bs.antennas": 6}))
    assert env.action_space.shape == (2 * 6 * 3 + 16 + 2,)
    venv = gym.make_vec("moisac/IRSISAC-MO-v0", num_envs=3, vectorization_mode="vector_entry_point")
    assert isinstance(venv, BatchedIRSISACMOEnv) and venv.num_envs == 3
    venv.reset(seed=0)
    _, r, *_ = venv.step(venv.action_space.sample())
    assert r.shape == (3, 4) and r.dtype == np.float32


def test_decoded_w_meets_power_budget_and_ranges():
    rng = np.random.default_rng(1)
    M, N, L = 4, 3, 16
    a = rng.uniform(-1, 1, size=(500, 2 * M * N + L + 2))
    a[0, : 2 * M * N] = 0.0  # no direction at all
    a[1] = -1.0
    a[2] = 1.0
    p_max = 10 ** ((rng.uniform(10, 40, 500) - 30) / 10)
    W, theta, v, yaw = decode_action(a, M, N, L, p_max, 30.0)
    power = np.sum(np.abs(W) ** 2, axis=(-2, -1))
    np.testing.assert_allclose(power, p_max, rtol=1e-9, atol=0)
    assert np.all((theta >= 0) & (theta <= 2 * np.pi)) and np.all((v >= 0) & (v <= 30))
    assert np.all((yaw >= -np.pi) & (yaw <= np.pi))
    # Column n is w_n; entry m*N + n of the Re block is Re w_n[m].
    k = 7
    assert np.isclose(W[k, 2, 1], np.sqrt(p_max[k]) * (a[k, 2 * N + 1] + 1j * a[k, M * N + 2 * N + 1])
                      / np.linalg.norm(a[k, : 2 * M * N]))
    assert v[1] == 0 and v[2] == 30 and yaw[2] == np.pi and theta[1, 0] == 0


def test_transition_penalty_reward_and_termination_by_hand():
    sc = Scenario().with_overrides({"horizon.slots": 3})
    env = IRSISACEnv(sc)
    obs, info = env.reset(seed=5)
    np.testing.assert_allclose(info["position"], [0, 300, 40])
    assert obs[0] == 0 and np.allclose(obs[1:4], [0, 1, 40 / 300])
    e_min, e_max = energy_bounds(sc.uav, 1.0)
    assert np.isclose(e_max, 356.28, atol=0.01) and np.isclose(e_min, 125.997, atol=1e-3)

    a = np.zeros(sc.action_dim, dtype=np.float32)
    a[-2] = 0.0  # v = 15 m/s
    a[-1] = -0.25  # yaw = -pi/4: towards +x, -y, stays inside
    obs, r, term, trunc, info = env.step(a)
    step = 15 / np.sqrt(2)
    np.testing.assert_allclose(info["position"], [step, 300 - step, 40])
    assert not info["violation"] and not term and not trunc and np.isclose(obs[0], 1 / 3)
    e = float(physics.propulsion_power(15.0))
    assert np.isclose(info["energy"], e)
    assert np.isclose(info["energy_norm"], (e_max - e) / (e_max - e_min))
    assert np.isclose(info["gain_db"], 10 * np.log10(info["gain"]))
    assert np.isclose(r, 1 * info["rate"] + 0.1 * info["gain_db"] + 2 * info["energy_norm"])

    a[-1] = 0.5  # yaw = pi/2: north, out of the area -> clipped to y = 300 and penalised
    _, r, term, _, info = env.step(a)
    np.testing.assert_allclose(info["position"], [step, 300, 40])
    assert info["violation"]
    assert np.isclose(r, info["rate"] + 0.1 * info["gain_db"] + 2 * info["energy_norm"] - 50)
    _, _, term, _, _ = env.step(a)
    assert term
    with pytest.raises(RuntimeError):
        env.step(a)


def test_importance_weights_and_gain_floor():
    sc = Scenario().with_overrides({"reward.zeta": [0.0, 1.0, 0.0], "reward.gain_floor_db": -120})
    env = IRSISACEnv(sc)
    env.reset(seed=0)
    a = np.zeros(sc.action_dim, dtype=np.float32)  # v = 15 m/s, yaw = 0: to (15, 300, 40)
    _, r, _, _, info = env.step(a)
    assert np.isclose(r, 0.1 * info["gain_db"]) and info["gain_db"] > -120
    # Every w_n orthogonal to alpha_b (alpha_b^H w_n = 0) gives G = 0; G' is floored, not -inf.
    env.reset(seed=0)
    alpha_b = physics.channels(sc, np.array([15.0, 300.0, 40.0]), None).alpha_b
    w = 0.5 * np.array([alpha_b[0], -alpha_b[1], 0, 0])
    MN = sc.M * sc.N
    W_raw = np.repeat(w[:, None], sc.N, axis=1)
    a[:MN], a[MN:2 * MN] = W_raw.real.ravel(), W_raw.imag.ravel()
    _, r, _, _, info = env.step(a)
    assert info["gain"] < 1e-18 and info["gain_db"] == -120 and np.isclose(r, -12.0)


def test_same_seed_same_episode_and_different_seed_differs():
    def episode(seed):
        env = IRSISACEnv()
        env.reset(seed=seed)
        rs = np.random.default_rng(123)
        out = []
        for _ in range(20):
            _, r, _, _, info = env.step(rs.uniform(-1, 1, env.action_space.shape).astype(np.float32))
            out.append((r, info["rate"], info["gain"]))
        return np.array(out)

    np.testing.assert_array_equal(episode(4), episode(4))
    assert not np.allclose(episode(4)[:, 1], episode(5)[:, 1])  # the NLoS draw differs


def test_batched_equals_looped_with_scenario_variants():
    base = Scenario().with_overrides({"horizon.slots": 12, "users.mobility": "random_walk"})
    scs = [base, base.with_overrides({"bs.power_dbm": 36}), base.with_overrides({"uav.altitude": 70}),
           base.with_overrides({"reward.zeta": [0.2, 0.5, 0.3], "users.placement": "random"})]
    seeds = [11, 12, 13, 14]
    rs = np.random.default_rng(7)
    actions = rs.uniform(-1, 1, size=(12, len(scs), scs[0].action_dim))

    venv = BatchedIRSISACEnv(scs)
    obs_b, _ = venv.reset(seed=seeds)
    obs_list = [obs_b]
    rew_b, info_b = [], []
    for t in range(12):
        o, r, term, trunc, info = venv.step(actions[t])
        obs_list.append(o)
        rew_b.append(r)
        info_b.append(info)
    assert term.all() and not trunc.any()

    for k, (sc, seed) in enumerate(zip(scs, seeds)):
        env = IRSISACEnv(sc)
        o, _ = env.reset(seed=seed)
        np.testing.assert_array_equal(o, obs_list[0][k])
        for t in range(12):
            o, r, term, _, info = env.step(actions[t, k])
            np.testing.assert_array_equal(o, obs_list[t + 1][k])
            assert r == rew_b[t][k]
            assert info["rate"] == info_b[t]["rate"][k] and info["gain"] == info_b[t]["gain"][k]
            np.testing.assert_array_equal(info["position"], info_b[t]["position"][k])
        assert term


def test_vector_env_int_seed_convention_and_autoreset():
    sc = Scenario().with_overrides({"horizon.slots": 2})
    venv = BatchedIRSISACEnv(sc, num_envs=2)
    venv.reset(seed=10)
    single = IRSISACEnv(sc)
    single.reset(seed=11)
    a = np.zeros((2, sc.action_dim))
    _, r, _, _, _ = venv.step(a)
    _, r1, _, _, _ = single.step(a[1])
    assert r[1] == r1
    venv.step(a)
    obs, r, term, _, _ = venv.step(a)  # NEXT_STEP autoreset: this step only resets
    assert not term.any() and np.all(r == 0) and np.all(obs[:, 0] == 0)


def test_mo_reward_is_float32_vector_inside_reward_space():
    sc = Scenario()
    env = IRSISACMOEnv(sc)
    env.reset(seed=0)
    rs = np.random.default_rng(0)
    # Fly straight to the BS and point everything at the IRS: the largest G' the scenario allows.
    a = rs.uniform(-1, 1, sc.action_dim).astype(np.float32)
    for _ in range(sc.horizon.slots):
        r_vec = env.step(a)[1]
        assert r_vec.dtype == np.float32 and r_vec.shape == (4,)
        assert env.reward_space.contains(r_vec)
    # The bound on G' is attained with the UAV straight above the BS and the closed-form optimum.
    q = np.array([*sc.bs.position[:2], sc.uav.altitude])
    ch = physics.channels(sc, q, None)
    th = physics.sensing_optimal_phases(ch.b, ch.alpha_br)
    W = np.zeros((sc.M, sc.N), complex)
    W[:, 0] = ch.alpha_b / np.linalg.norm(ch.alpha_b)
    g_db = 10 * np.log10(physics.beampattern_gain(ch.b, th, ch.H_br, W))
    assert env.reward_space.contains(np.array([1.0, g_db, 0.5, 0.0], np.float32))
    assert g_db > env.reward_space.high[1] - 1e-3
