"""Replay buffers for K lockstep agents: ERE windows, PER/RPER probabilities and weights by hand,
batched == per-agent sampling, circular overwrite, checkpoints."""

import io

import numpy as np
import pytest
import torch

from solvers.drl.replay import Batch, ReplayBuffer, ReplayConfig


def fill(buf: ReplayBuffer, n: int, t0: int = 0) -> None:
    """Add n steps; transition t of agent k has rew = t and obs[0] = 1000 k + t (an identity tag)."""
    K, S, A = buf.K, buf.obs_dim, buf.act_dim
    for t in range(t0, t0 + n):
        obs = np.zeros((K, S))
        obs[:, 0] = 1000 * np.arange(K) + t
        buf.add(obs, np.full((K, A), 0.5), np.full(K, float(t)), obs + 1, np.zeros(K))


def gens(*seeds):
    return [torch.Generator().manual_seed(s) for s in seeds]


def counts(buf, n_draws, batch, g, **kw):
    """Histogram over physical slots of agent 0's samples."""
    c = np.zeros(buf.cfg.capacity)
    for _ in range(n_draws // batch):
        idx = buf.sample(batch, g, **kw).idx[0].numpy()
        c += np.bincount(idx, minlength=buf.cfg.capacity)
    return c


def assert_frequencies(c, P, tol_sigma=5.0):
    """Every bin's count within tol_sigma binomial standard errors of N P_i; P_i = 0 bins empty."""
    N = c.sum()
    se = np.sqrt(N * P * (1 - P))
    assert np.all(c[P == 0] == 0)
    z = np.abs(c - N * P)[P > 0] / se[P > 0]
    assert z.max() < tol_sigma, z.max()


# ---------------------------------------------------------------------------------- 1. ERE window
def test_ere_window_sizes_floor_and_cap():
    buf = ReplayBuffer(1, 2, 1, ReplayConfig(scheme="ere", capacity=1000, f_min=30, rho=0.996))
    fill(buf, 1000)
    # F_u = max(floor(1000 * 0.996**(u * 1000 / U)), 30), values computed by hand.
    expected = {(1, 1000): 996, (2, 1000): 992, (1, 2): 134, (1, 4): 367, (3, 10): 300,
                (1, 1): 30, (10, 10): 30, (900, 1000): 30}  # the last three hit the F_min floor
    for (u, U), F in expected.items():
        assert buf.window(u, U) == F, (u, U)
    small = ReplayBuffer(1, 2, 1, ReplayConfig(scheme="rper", capacity=1000, f_min=30, rho=0.996))
    fill(small, 200)  # cap at the current size
    assert small.window(1, 1000) == 200 and small.window(1, 4) == 200 and small.window(1, 2) == 134
    fill(small, 5, t0=200)
    assert small.window(1, 1) == 30
    # uniform / per: all stored transitions
    for scheme in ("uniform", "per"):
        b = ReplayBuffer(1, 2, 1, ReplayConfig(scheme=scheme, capacity=1000, f_min=30))
        fill(b, 321)
        assert b.window(1, 1) == 321 == b.window(7, 10)


def test_ere_samples_only_the_newest_slots_and_uniformly_after_wraparound():
    cfg = ReplayConfig(scheme="ere", capacity=100, f_min=40, rho=0.996)
    buf = ReplayBuffer(2, 3, 2, cfg)
    fill(buf, 237)  # wrapped twice; ptr = 37
    assert buf.ptr == 37 and buf.size == 100
    F = buf.window(1, 1)
    assert F == 40
    newest = [(buf.ptr - F + j) % 100 for j in range(F)]  # slots 97, 98, 99, 0, ..., 36
    g = gens(0, 1)
    for _ in range(20):
        b = buf.sample(256, g, u=1, U=1)
        assert set(b.idx.flatten().tolist()) <= set(newest)
        assert torch.all(b.rew >= 237 - F)  # the transitions themselves are the newest ones
        assert torch.all(b.weights == 1)
        # data belongs to the right agent and slot
        assert torch.equal(b.obs[..., 0] - 1000 * torch.arange(2)[:, None], b.rew)
    P = np.zeros(100)
    P[newest] = 1 / F
    assert_frequencies(counts(buf, 100_000, 5000, g), P)
    # a wider window (u = 1 of U = 10): F = max(floor(100 * 0.996**100), 40) = 66
    assert buf.window(1, 10) == 66
    newest66 = [(buf.ptr - 66 + j) % 100 for j in range(66)]
    P = np.zeros(100)
    P[newest66] = 1 / 66
    assert_frequencies(counts(buf, 100_000, 5000, g, u=1, U=10), P)


def test_uniform_is_uniform_over_all_stored():
    buf = ReplayBuffer(1, 2, 1, ReplayConfig(scheme="uniform", capacity=64))
    fill(buf, 50)
    P = np.zeros(64)
    P[:50] = 1 / 50
    assert_frequencies(counts(buf, 100_000, 5000, gens(3)), P)


# ---------------------------------------------------------------------------------- 2. PER
def test_per_probabilities_weights_and_priorities_by_hand():
    cfg = ReplayConfig(scheme="per", capacity=8, beta1=0.6, beta2_start=0.4, beta2_end=1.0, eps_p=1e-6)
    buf = ReplayBuffer(1, 2, 1, cfg, dtype=torch.float64)
    fill(buf, 8)
    assert torch.equal(buf.prio, torch.ones(1, 8, dtype=torch.float64))  # max priority 1.0 initially
    td = torch.tensor([[0.1, -2.0, 0.5, 0.0, 3.0, -1.0, 0.05, 0.7]], dtype=torch.float64)
    buf.update_priorities(torch.arange(8)[None], td)
    p = np.abs(td.numpy()[0]) + 1e-6
    assert np.array_equal(buf.prio.numpy()[0], p)
    P = p**0.6 / np.sum(p**0.6)
    g = gens(11)
    assert_frequencies(counts(buf, 200_000, 10_000, g), P)
    # weights: c_i = (1 / (n P_i))**beta2 / max over the batch, n = 8 stored, beta2(0.5) = 0.7
    b = buf.sample(64, g, progress=0.5)
    i = b.idx[0].numpy()
    c = (1.0 / (8 * P[i])) ** 0.7
    np.testing.assert_allclose(b.weights[0].numpy(), c / c.max(), rtol=1e-12, atol=0)
    assert b.weights.max() == 1.0
    # a new transition gets the running max priority (3 + eps) and overwrites slot 0
    fill(buf, 1, t0=8)
    assert buf.prio[0, 0].item() == 3.0 + 1e-6 and buf.rew[0, 0].item() == 8.0


def test_per_ignores_unfilled_slots_and_tracks_max_per_agent():
    buf = ReplayBuffer(2, 2, 1, ReplayConfig(scheme="per", capacity=16))
    fill(buf, 5)
    g = gens(0, 1)
    for _ in range(10):
        assert buf.sample(100, g).idx.max() < 5
    # agent 1's big TD error does not raise agent 0's max priority
    buf.update_priorities(torch.tensor([[0, 1], [0, 1]]), torch.tensor([[0.5, 0.2], [7.0, 0.1]]))
    fill(buf, 1, t0=5)
    np.testing.assert_allclose(buf.prio[:, 5].numpy(), [1.0, 7.0 + 1e-6], rtol=1e-6)
    np.testing.assert_allclose(buf.prio[:, :2].numpy(), [[0.5, 0.2], [7.0, 0.1]], rtol=1e-5)


# ---------------------------------------------------------------------------------- 3. RPER
def test_rper_restricted_to_window_with_weights_over_F():
    cfg = ReplayConfig(scheme="rper", capacity=20, f_min=5, rho=0.996, beta1=0.6)
    buf = ReplayBuffer(1, 2, 1, cfg, dtype=torch.float64)
    fill(buf, 23)  # ptr = 3: newest 5 slots are 18, 19, 0, 1, 2
    F = buf.window(1, 1)
    assert F == 5 and buf.ptr == 3
    window = [18, 19, 0, 1, 2]
    td = torch.linspace(0.1, 4.0, 20, dtype=torch.float64)[None]  # every slot gets a priority
    buf.update_priorities(torch.arange(20)[None], td)
    p = np.abs(td.numpy()[0]) + 1e-6
    P = np.zeros(20)
    P[window] = p[window] ** 0.6 / np.sum(p[window] ** 0.6)  # Eq. (45) over D_{F_u}; 0 outside
    g = gens(5)
    c = counts(buf, 200_000, 10_000, g)
    assert_frequencies(c, P)
    assert c[[3, 10, 17]].sum() == 0 and c[18] > 0
    b = buf.sample(128, g, progress=1.0)  # beta2 = 1
    i = b.idx[0].numpy()
    assert set(i) <= set(window) and set(b.rew[0].tolist()) <= {18.0, 19.0, 20.0, 21.0, 22.0}
    w = 1.0 / (F * P[i])
    np.testing.assert_allclose(b.weights[0].numpy(), w / w.max(), rtol=1e-12, atol=0)
    # u = 1 of U = 1000 widens the window to floor(20 * 0.996) = 19 newest slots (all but slot 3)
    assert buf.window(1, 1000) == 19
    idx = buf.sample(20_000, g, u=1, U=1000).idx
    assert 3 not in set(idx.flatten().tolist()) and len(set(idx.flatten().tolist())) == 19


# ---------------------------------------------------------------------------------- 4. batched
@pytest.mark.parametrize("scheme", ["uniform", "per", "ere", "rper"])
def test_batched_K3_equals_three_single_agent_buffers(scheme):
    cfg = ReplayConfig(scheme=scheme, capacity=64, f_min=10, rho=0.99)
    K, S, A = 3, 4, 2
    big = ReplayBuffer(K, S, A, cfg)
    singles = [ReplayBuffer(1, S, A, cfg) for _ in range(K)]
    rng = np.random.default_rng(0)
    seeds = (101, 202, 303)
    g_big, g_single = gens(*seeds), gens(*seeds)

    def step(n):
        for _ in range(n):
            o, a, r, o2, d = (rng.normal(size=(K, S)), rng.uniform(-1, 1, (K, A)), rng.normal(size=K),
                              rng.normal(size=(K, S)), (rng.uniform(size=K) < 0.1).astype(float))
            big.add(o, a, r, o2, d)
            for k, s in enumerate(singles):
                s.add(o[k:k + 1], a[k:k + 1], r[k:k + 1], o2[k:k + 1], d[k:k + 1])

    step(40)
    for rnd, (u, U, n_add) in enumerate([(1, 5, 10), (3, 5, 30), (5, 5, 1), (2, 7, 0), (1, 1, 20)]):
        b = big.sample(32, g_big, u=u, U=U, progress=rnd / 4)
        for k, s in enumerate(singles):
            bk = s.sample(32, [g_single[k]], u=u, U=U, progress=rnd / 4)
            for name, x, y in zip(Batch._fields, b, bk):
                if x is None:  # the discount of a one-step batch
                    assert y is None, name
                    continue
                assert torch.equal(x[k], y[0]), (scheme, rnd, k, name)
        td = torch.as_tensor(rng.normal(size=(K, 32)), dtype=torch.float32)
        big.update_priorities(b.idx, td)
        for k, s in enumerate(singles):
            s.update_priorities(b.idx[k:k + 1], td[k:k + 1])
        step(n_add)
    # the agents do not all draw the same indices
    assert not torch.equal(b.idx[0], b.idx[1])


# ---------------------------------------------------------------------------------- 5. circular
def test_circular_overwrite():
    cap = 50
    buf = ReplayBuffer(2, 3, 1, ReplayConfig(scheme="uniform", capacity=cap))
    fill(buf, cap + 7)
    assert buf.size == cap == len(buf) and buf.ptr == 7
    assert sorted(buf.rew[0].tolist()) == list(map(float, range(7, cap + 7)))
    assert buf.rew[1, 0].item() == cap and buf.rew[1, 6].item() == cap + 6 and buf.rew[1, 7].item() == 7
    b = buf.sample(1000, gens(0, 1))
    assert b.rew.min() >= 7 and torch.all(b.weights == 1)


# ---------------------------------------------------------------------------------- 6. checkpoints
@pytest.mark.parametrize("scheme", ["per", "rper"])
def test_state_dict_round_trip(scheme):
    cfg = ReplayConfig(scheme=scheme, capacity=40, f_min=8)
    a = ReplayBuffer(2, 3, 2, cfg)
    fill(a, 55)
    b0 = a.sample(16, gens(1, 2))
    a.update_priorities(b0.idx, torch.randn(2, 16, generator=torch.Generator().manual_seed(9)) * 5)
    f = io.BytesIO()
    torch.save(a.state_dict(), f)
    f.seek(0)
    b = ReplayBuffer(2, 3, 2, cfg)
    b.load_state_dict(torch.load(f))
    assert b.size == a.size and b.ptr == a.ptr and torch.equal(b.max_prio, a.max_prio)
    ga, gb = gens(7, 8), gens(7, 8)
    for u in (1, 2, 3):
        x, y = a.sample(32, ga, u=u, U=3, progress=0.3), b.sample(32, gb, u=u, U=3, progress=0.3)
        for xf, yf in zip(x, y):
            assert (xf is None and yf is None) or torch.equal(xf, yf)
    # a later add goes to the same slot with the same (restored) max priority
    fill(a, 1, t0=55)
    fill(b, 1, t0=55)
    assert torch.equal(a.prio, b.prio) and a.ptr == b.ptr
    # the state dict is a snapshot, not a view
    sd = a.state_dict()
    fill(a, 3, t0=56)
    assert sd["ptr"] != a.ptr and not torch.equal(sd["rew"], a.rew)


# ---------------------------------------------------------------------------------- 7. misc
def test_uniform_weights_beta2_anneal_and_noop_priorities():
    buf = ReplayBuffer(3, 2, 1, ReplayConfig(scheme="uniform", capacity=30, beta2_start=0.4, beta2_end=1.0))
    fill(buf, 30)
    b = buf.sample(17, gens(0, 1, 2), progress=0.5)
    assert b.weights.shape == (3, 17) and torch.all(b.weights == 1) and b.idx.dtype == torch.long
    assert b.obs.shape == (3, 17, 2) and b.act.shape == (3, 17, 1) and b.rew.shape == (3, 17)
    assert b.obs.dtype == torch.float32
    before = buf.prio.clone()
    buf.update_priorities(b.idx, torch.full((3, 17), 9.0))
    assert torch.equal(buf.prio, before)
    assert buf.beta2(0.0) == 0.4 and buf.beta2(1.0) == 1.0
    assert buf.beta2(0.5) == pytest.approx(0.7) and buf.beta2(-1) == 0.4 and buf.beta2(2) == 1.0
    with pytest.raises(ValueError):
        ReplayBuffer(1, 2, 1, ReplayConfig()).sample(4, gens(0))  # empty
    with pytest.raises(ValueError):
        buf.sample(4, gens(0))  # one generator for three agents
    with pytest.raises(ValueError):
        ReplayConfig(scheme="sumtree")
