"""DRL solvers: diffusion closed forms, ablation switches, K batched agents == K single runs,
checkpoint/resume == uninterrupted, divergence and corrupt checkpoints."""

import math

import numpy as np
import pytest
import torch

from solvers.drl.common import HParams
from solvers.drl.diffusion import Schedule, betas, reverse_chain
from solvers.drl.gdmddpg import GDMDDPG, DiffusionActor
from solvers.drl.nets import MLPActor
from solvers.drl.presets import PRESETS, preset
from solvers.drl.train import CheckpointError, TrainingDiverged, load_agent, make_spec, rollout, train

TINY_HP = {"learning_starts": 16, "batch_size": 8, "f_min": 10, "buffer_size": 200, "hidden": 16}
TINY_SC = {"horizon.slots": 6}


# ---------------------------------------------------------------------------------------------
# Schedules and the reverse chain (Eqs. 32, 36, 39, 41)
# ---------------------------------------------------------------------------------------------


def test_schedules_by_hand():
    G = 5
    vp = betas("vp", G)
    for g in range(1, G + 1):  # Eq. 32
        assert math.isclose(vp[g - 1], 1 - math.exp(-0.1 / G - (2 * g - 1) / (2 * G * G) * (10 - 0.1)), rel_tol=1e-12)
    lin = betas("linear", G)
    assert math.isclose(lin[0], 1e-4) and math.isclose(lin[-1], 2e-2)
    cos = betas("cosine", G)
    f = lambda t: math.cos((t / G + 0.008) / 1.008 * math.pi / 2) ** 2  # noqa: E731
    for g in range(1, G + 1):
        assert math.isclose(cos[g - 1], min(1 - f(g) / f(g - 1), 0.999), rel_tol=1e-10)
    with pytest.raises(ValueError):
        betas("sigmoid", G)


def test_posterior_variance_and_no_noise_at_last_step():
    s = Schedule.make("vp", 5)
    abar = torch.cumprod(1 - s.beta, 0)
    for g in range(2, 6):
        assert math.isclose(s.beta_tilde[g - 1], s.beta[g - 1] * (1 - abar[g - 2]) / (1 - abar[g - 1]), rel_tol=1e-12)
    assert s.beta_tilde[0] == 0


@pytest.mark.parametrize("kind", ["vp", "linear", "cosine"])
def test_reverse_step_mean_and_variance_match_closed_forms(kind):
    """One reverse step from a fixed x_g with a fixed denoiser output: the sample mean is
    kappa = (x_g - beta/sqrt(1-abar) tanh(eps))/sqrt(alpha) and the variance beta~ (Eqs. 36, 39, 41)."""
    sched = Schedule.make(kind, 2)  # the chain's first step is g = 2, which adds noise
    n = 200_000
    x2 = torch.full((n, 3), 0.3, dtype=torch.float64)
    c = torch.tensor([0.5, -2.0, 0.0], dtype=torch.float64)
    eps_calls = []

    def eps(x, g):
        eps_calls.append(g)
        return c.expand_as(x) if g == 2 else torch.zeros_like(x) + 50.0  # step 1: a huge eps, tanh -> 1

    gen = torch.Generator().manual_seed(0)
    noise = torch.randn(2, n, 3, generator=gen, dtype=torch.float64)
    noise[0] = x2  # x_G is the fixed starting point
    # Stop after the first step: reproduce it by hand from the same noise.
    alpha, beta, abar, bt = sched.alpha[1], sched.beta[1], sched.abar[1], sched.beta_tilde[1]
    kappa = (0.3 - beta / torch.sqrt(1 - abar) * torch.tanh(c)) / torch.sqrt(alpha)
    x1 = kappa + torch.sqrt(bt) * noise[1]
    se = torch.sqrt(bt / n)
    assert torch.all((x1.mean(0) - kappa).abs() < 5 * se + 1e-15)
    assert torch.allclose(x1.var(0), bt.expand(3), rtol=0.02)
    # The chain itself gives exactly x_0 = clip((x1 - beta_1/sqrt(1-abar_1) * tanh(50)) / sqrt(alpha_1)).
    out = reverse_chain(eps, sched, noise)
    expect = ((x1 - sched.beta[0] / torch.sqrt(1 - sched.abar[0]) * math.tanh(50.0)) / torch.sqrt(sched.alpha[0])).clamp(-1, 1)
    assert torch.allclose(out, expect, rtol=0, atol=1e-12) and eps_calls == [2, 1]


def test_eq39_equals_eq37_with_eq38_when_nothing_is_clipped():
    """Eq. 39 is Eq. 37 with x_0 from Eq. 38: the clip_denoised form agrees wherever no clip binds."""
    sched = Schedule.make("linear", 5)
    gen = torch.Generator().manual_seed(1)
    noise = 0.05 * torch.randn(5, 64, 4, generator=gen, dtype=torch.float64)
    eps = lambda x, g: 0.01 * x  # noqa: E731  (small x, small eps: every x^_0 stays inside [-1, 1])
    a = reverse_chain(eps, sched, noise, clip_denoised=False)
    b = reverse_chain(eps, sched, noise, clip_denoised=True)
    assert torch.allclose(a, b, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# Switches and presets
# ---------------------------------------------------------------------------------------------


def test_presets_are_the_papers_methods():
    assert set(PRESETS) == {"ddpg", "sac", "gdm-ddpg", "gdm-ddpg+np", "gdmddpg", "comm-only", "sens-only", "random",
                            "hybrid-sac", "hybrid-gdmddpg", "gdmddpg-cond", "ddpg-paper", "gdmddpg-paper"}
    assert preset("ddpg")["hp"] == {"algo": "gdmddpg", "actor": "mlp", "exploration_noise": True, "replay": "uniform",
                                    "beam_head": "channel"}
    assert preset("gdmddpg")["hp"]["replay"] == "rper" and preset("gdm-ddpg")["hp"]["exploration_noise"] is False
    assert preset("comm-only")["scenario"] == {"reward.zeta": [1.0, 0.0, 0.0]}
    assert preset("sens-only")["scenario"] == {"reward.zeta": [0.0, 1.0, 0.0]}
    # (choice, docs/drl.md) every preset with a beam uses the channel beam head; the flight-only hybrids
    # (no beam to score) keep HParams' MLP head
    heads = {m: make_spec(m, 1, [0]).hp.beam_head for m in PRESETS if m != "random"}
    assert heads == {"ddpg": "channel", "gdm-ddpg": "channel", "gdm-ddpg+np": "channel", "gdmddpg": "channel",
                     "comm-only": "channel", "sens-only": "channel", "gdmddpg-cond": "channel", "sac": "channel",
                     "hybrid-sac": "mlp", "hybrid-gdmddpg": "mlp", "ddpg-paper": "mlp", "gdmddpg-paper": "mlp"}
    with pytest.raises(KeyError):
        preset("td3")


def test_each_switch_changes_the_algorithm():
    obs = torch.rand(2, 16)
    base = HParams(hidden=16)
    mlp = GDMDDPG(16, 42, base.with_overrides({"actor": "mlp"}), [0, 1])
    dif = GDMDDPG(16, 42, base, [0, 1])
    assert isinstance(mlp.actor, MLPActor) and isinstance(dif.actor, DiffusionActor)
    # Noise perturbation: on adds clipped noise of at most noise_clip to the actor's action.
    off = GDMDDPG(16, 42, base.with_overrides({"actor": "mlp", "exploration_noise": False}), [0, 1])
    on = GDMDDPG(16, 42, base.with_overrides({"actor": "mlp", "noise_sigma": 5.0, "noise_clip": 0.1}), [0, 1])
    a_off, a_on = off.act(obs, explore=True), on.act(obs, explore=True)
    assert torch.equal(off.act(obs, explore=True), off.act(obs, explore=False))
    assert not torch.allclose(a_off, a_on) and (a_on - a_off).abs().max() <= 0.1 + 1e-6
    # Schedules differ: the same seed and noise give different actions.
    lin = GDMDDPG(16, 42, base.with_overrides({"schedule": "linear"}), [0, 1])
    assert not torch.allclose(dif.act(obs, False), lin.act(obs, False))
    # Replay: the spec's buffer scheme follows the switch (the sampling itself is tested in test_replay).
    from solvers.drl.replay import ReplayBuffer, ReplayConfig

    for scheme in ("uniform", "per", "ere", "rper"):
        assert ReplayBuffer(1, 16, 42, ReplayConfig(scheme=scheme, capacity=100, f_min=10)).cfg.scheme == scheme


def test_actions_stay_in_the_box_and_chain_is_differentiable():
    agent = GDMDDPG(16, 42, HParams(hidden=16), [3])
    s = torch.rand(1, 5, 16)
    a = agent._policy(agent.actor, s)
    assert a.shape == (1, 5, 42) and a.abs().max() <= 1
    a.sum().backward()
    assert all(p.grad is not None for p in agent.actor.parameters())  # trained through all G steps


# ---------------------------------------------------------------------------------------------
# Many agents == single agents; checkpoints
# ---------------------------------------------------------------------------------------------


def _rows(res):
    return np.array([[r["return"], r["rate"], r["gain_db"], r["critic_loss"]] for r in res["episodes"]])


@pytest.mark.parametrize("method", ["gdmddpg", "sac", "ddpg"])
def test_k_batched_agents_equal_k_single_runs(method, tmp_path):
    kw = dict(scenario_overrides=TINY_SC, hp_overrides=TINY_HP, eval_every=2, eval_episodes=1,
              checkpoint_every=100, dtype="float64")
    batched = train(make_spec(method, 4, [5, 6, 7], **kw), tmp_path / "b", progress=False)
    rb = _rows(batched)
    for k, seed in enumerate([5, 6, 7]):
        single = train(make_spec(method, 4, [seed], **kw), tmp_path / f"s{seed}", progress=False)
        rs = _rows(single)
        np.testing.assert_allclose(rb[k::3], rs, rtol=1e-9, atol=1e-9)
        assert [r["return"] for r in single["eval"]] == pytest.approx(
            [r["return"] for r in batched["eval"] if r["agent"] == k], rel=1e-9)


def test_scenario_variants_train_in_one_job(tmp_path):
    from moisac import Scenario

    base = Scenario().with_overrides(TINY_SC)
    scs = [base.with_overrides({"bs.power_dbm": p}) for p in (20, 40)]
    res = train(make_spec("ddpg", 2, [0, 0], scenarios=scs, hp_overrides=TINY_HP, eval_every=0, eval_episodes=1),
                tmp_path, progress=False)
    ev = res["eval"]
    assert ev[1]["gain_db"] > ev[0]["gain_db"] + 10  # 20 dB more power, same seed and network


def test_checkpoint_then_resume_equals_uninterrupted(tmp_path):
    spec = make_spec("gdmddpg", 6, [1, 2], scenario_overrides=TINY_SC, hp_overrides=TINY_HP, eval_every=3,
                     eval_episodes=1, checkpoint_every=2)
    full = train(spec, tmp_path / "full", progress=False)

    class Killed(Exception):
        pass

    def kill_at(done):
        if done == 3:  # dies one episode after the checkpoint at 2: episode 3 must be redone
            raise Killed

    with pytest.raises(Killed):
        train(spec, tmp_path / "cut", progress=False, on_episode=kill_at)
    resumed = train(spec, tmp_path / "cut", progress=False)
    np.testing.assert_array_equal(_rows(resumed), _rows(full))
    assert resumed["eval"] == full["eval"]
    # The run directory can be loaded and rolled out (for the trajectory figure).
    spec2, agent = load_agent(tmp_path / "cut")
    traj = rollout(agent, spec2)
    assert traj["position"].shape == (6, 2, 3) and np.all(np.abs(traj["position"][..., :2]) <= 300)


def test_nan_loss_stops_with_clear_error_and_keeps_last_checkpoint(tmp_path, monkeypatch):
    spec = make_spec("ddpg", 4, [0], scenario_overrides=TINY_SC, hp_overrides=TINY_HP, eval_every=0,
                     eval_episodes=1, checkpoint_every=1)
    real = GDMDDPG.update
    calls = {"n": 0}

    def poisoned(self, batch):
        out = real(self, batch)
        calls["n"] += 1
        if calls["n"] > 3:  # updates start in episode 3 (2 of them); episode 4 diverges
            out["critic_loss"] = out["critic_loss"] * float("nan")
        return out

    monkeypatch.setattr(GDMDDPG, "update", poisoned)
    with pytest.raises(TrainingDiverged, match="agent"):
        train(spec, tmp_path, progress=False)
    ck = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    assert 1 <= ck["episode"] < 4 and all(math.isfinite(r["critic_loss"]) for r in ck["episodes"])


def test_corrupt_or_foreign_checkpoint_is_refused(tmp_path):
    spec = make_spec("ddpg", 1, [0], scenario_overrides=TINY_SC, hp_overrides=TINY_HP, eval_episodes=1)
    (tmp_path / "checkpoint.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="checkpoint.pt"):
        train(spec, tmp_path, progress=False)
    other = tmp_path / "o"
    train(make_spec("ddpg", 1, [1], scenario_overrides=TINY_SC, hp_overrides=TINY_HP, eval_episodes=1), other,
          progress=False)
    with pytest.raises(CheckpointError, match="another job"):
        train(spec, other, progress=False)


def test_a_resumed_run_may_change_checkpoint_every(tmp_path):
    """How often a run is checkpointed does not change its numbers, so it is not part of the job's key;
    checkpoints that hold the older key (with checkpoint_every) are still taken."""
    mk = lambda every: make_spec("ddpg", 3, [0], scenario_overrides=TINY_SC, hp_overrides=TINY_HP,  # noqa: E731
                                 eval_every=0, eval_episodes=1, checkpoint_every=every)
    assert mk(1).key() == mk(7).key() and mk(1).key(legacy=True) != mk(7).key(legacy=True)
    train(mk(1), tmp_path, progress=False)
    files = {f: (tmp_path / f).read_bytes() for f in ("eval.csv", "episodes.csv")}
    train(mk(5), tmp_path, progress=False)  # the finished job, found under another checkpoint_every
    assert {f: (tmp_path / f).read_bytes() for f in files} == files
    ck = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    for key, ok in ((mk(1).key(legacy=True), True), (mk(5).key(legacy=True), False)):
        ck["key"] = key
        torch.save(ck, tmp_path / "checkpoint.pt")
        if ok:
            train(mk(1), tmp_path, progress=False)
        else:
            with pytest.raises(CheckpointError, match="another job"):
                train(mk(1), tmp_path, progress=False)


# ---------------------------------------------------------------------------------------------
# Real (short) training
# ---------------------------------------------------------------------------------------------

LEARN_SC = {"horizon.slots": 10, "bs.antennas": 1, "irs.lx": 1, "irs.ly": 2, "users.positions": [[180, 190, 0]]}
LEARN_HP = {"learning_starts": 100, "batch_size": 32, "f_min": 100, "buffer_size": 2000, "hidden": 32,
            "actor_lr": 1e-3, "critic_lr": 1e-3}


@pytest.fixture(scope="module")
def one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny networks: one thread is faster, and the numbers do not depend on the core count
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def random_returns(tmp_path_factory, one_thread):
    spec = make_spec("random", 1, [0, 1, 2], scenario_overrides=LEARN_SC, eval_every=0, eval_episodes=3)
    return [r["return"] for r in train(spec, tmp_path_factory.mktemp("rand"), progress=False)["eval"]]


@pytest.mark.parametrize("method", ["ddpg", "sac", "gdm-ddpg", "gdm-ddpg+np", "gdmddpg"])
def test_short_training_beats_random(method, tmp_path, random_returns, one_thread):
    """3000 slots of real training (a 1-antenna, 1-user, 2-element task, from the corner (0, 300)) on
    3 seeds; each trained policy's evaluation return beats the random policy's on the same evaluation
    episodes by more than 10% of its magnitude. The random policy loses most to the boundary penalty
    (about 5 of 10 slots), which any learner must learn to avoid. Measured when written (2 cores):
    DDPG and SAC beat random by 80-85% on every seed, the diffusion variants by 13-84% (they keep the
    chain's sampling noise at evaluation, as the paper's actor does)."""
    spec = make_spec(method, 300, [0, 1, 2], scenario_overrides=LEARN_SC, hp_overrides=LEARN_HP,
                     eval_every=0, eval_episodes=3, checkpoint_every=1000)
    res = train(spec, tmp_path, progress=False)
    trained = [r["return"] for r in res["eval"]]
    for k, (t, r) in enumerate(zip(trained, random_returns)):
        assert t > r + 0.1 * abs(r), f"{method} seed {k}: trained {t:.1f} vs random {r:.1f}"


def test_short_training_beats_random_on_the_compiled_path(tmp_path, random_returns, one_thread):
    """The CI learning task of `test_short_training_beats_random` with DDPG's gradient steps compiled
    (HParams.update = "compiled", inductor): it learns as the eager path does (the same function to
    float rounding; the trajectories part ways only by that rounding)."""
    spec = make_spec("ddpg", 300, [0, 1, 2], scenario_overrides=LEARN_SC, hp_overrides={**LEARN_HP, "update": "compiled"},
                     eval_every=0, eval_episodes=3, checkpoint_every=1000)
    res = train(spec, tmp_path, progress=False)
    for k, (t, r) in enumerate(zip([r["return"] for r in res["eval"]], random_returns)):
        assert t > r + 0.1 * abs(r), f"ddpg (compiled) seed {k}: trained {t:.1f} vs random {r:.1f}"


def test_per_agent_learning_rates_and_schedules_equal_single_runs(tmp_path):
    """Fig. 4(a)/(b) sweeps as one job: K agents with K learning rates and K noise schedules."""
    kw = dict(scenario_overrides=TINY_SC, hp_overrides=TINY_HP, eval_every=0, eval_episodes=1, dtype="float64")
    lrs, scheds = ((1e-4, 1e-4), (1e-3, 5e-4)), ("vp", "cosine")
    batched = train(make_spec("gdmddpg", 4, [3, 3], lrs=lrs, schedules=scheds, **kw), tmp_path / "b", progress=False)
    for k in range(2):
        single = train(make_spec("gdmddpg", 4, [3], lrs=(lrs[k],), schedules=(scheds[k],), **kw),
                       tmp_path / f"s{k}", progress=False)
        np.testing.assert_allclose(_rows(batched)[k::2], _rows(single), rtol=1e-9, atol=1e-9)
    assert not np.allclose(_rows(batched)[0::2], _rows(batched)[1::2])


def test_batched_adam_equals_torch_adam_per_agent():
    """K agents' parameters with K learning rates: each slice follows torch.optim.Adam with its own rate."""
    from solvers.drl.optim import BatchedAdam

    gen = torch.Generator().manual_seed(0)
    w = torch.randn(3, 5, 4, dtype=torch.float64, generator=gen)
    lrs = [1e-3, 1e-2, 5e-4]
    p = torch.nn.Parameter(w.clone())
    opt = BatchedAdam([p], lrs)
    ref = [torch.nn.Parameter(w[k].clone()) for k in range(3)]
    ropt = [torch.optim.Adam([ref[k]], lr=lrs[k]) for k in range(3)]
    for _ in range(20):
        g = torch.randn(3, 5, 4, dtype=torch.float64, generator=gen)
        p.grad = g.clone()
        opt.step()
        for k in range(3):
            ref[k].grad = g[k].clone()
            ropt[k].step()
    for k in range(3):
        assert torch.allclose(p[k], ref[k], rtol=0, atol=1e-14)


def test_hybrid_agent_flies_and_solver_beamforms(tmp_path):
    """The flight-only hybrid: the agent's action is (speed, yaw) only; it trains, resumes and rolls out."""
    spec = make_spec("hybrid-sac", 2, [0], scenario_overrides=TINY_SC, hp_overrides=TINY_HP, eval_every=0,
                     eval_episodes=1)
    assert spec.action_mode == "flight"
    res = train(spec, tmp_path, progress=False)
    spec2, agent = load_agent(tmp_path)
    assert spec2 == spec and agent.act_dim == 2
    traj = rollout(agent, spec2)
    assert traj["position"].shape == (6, 1, 3) and res["eval"][0]["rate"] > 0
