"""What the learners' fixes (docs/drl.md) compute: the critic's decoded view of the action, the split
critic's targets, the structured action head, and the reward terms the environment reports."""

import dataclasses
import math

import numpy as np
import pytest
import torch

from moisac import Scenario
from moisac.mdp import decode_action
from moisac.vec import BatchedIRSISACEnv
from solvers.drl.common import HParams
from solvers.drl.gdmddpg import GDMDDPG
from solvers.drl.nets import ActionFeatures, ActionHead, SplitCritic, make_critic
from solvers.drl.replay import ReplayBuffer, ReplayConfig
from solvers.drl.sac import SAC

M, N, L = 4, 3, 16
A = 2 * M * N + L + 2


def test_decoded_features_are_what_the_environment_decodes():
    """phi(a) against moisac.mdp.decode_action: the W direction, cos/sin of every phase and of the yaw."""
    rng = np.random.default_rng(0)
    a = rng.uniform(-1, 1, size=(5, A))
    W, theta, v, yaw = decode_action(a, M, N, L, p_max=1.0, v_max=30.0)
    f = ActionFeatures((M, N, L)).__call__(torch.tensor(a)).numpy()
    mn = M * N
    w_dir = np.concatenate([W.real.reshape(5, -1), W.imag.reshape(5, -1)], axis=-1) * math.sqrt(mn)  # ||W||_F = 1
    np.testing.assert_allclose(f[:, :2 * mn], w_dir, atol=1e-9)
    np.testing.assert_allclose(f[:, 2 * mn:2 * mn + L], np.cos(theta), atol=1e-12)
    np.testing.assert_allclose(f[:, 2 * mn + L:2 * mn + 2 * L], np.sin(theta), atol=1e-12)
    # The velocity in units of V_max, then the speed fraction.
    np.testing.assert_allclose(f[:, -3:], np.stack([v * np.cos(yaw), v * np.sin(yaw), v], -1) / 30.0, atol=1e-12)
    # Invariances the decoding has: the length of W_raw, and a phase or yaw entry of -1 or +1.
    b = a.copy()
    b[:, :2 * mn] *= 0.3
    b[:, 2 * mn] = -1.0
    c = b.copy()
    c[:, 2 * mn] = 1.0
    fb, fc = (ActionFeatures((M, N, L))(torch.tensor(x)).numpy() for x in (b, c))
    np.testing.assert_allclose(fb, fc, atol=1e-12)
    np.testing.assert_allclose(fb[:, :2 * mn], f[:, :2 * mn], atol=1e-9)
    assert ActionFeatures((M, N, L), "raw")(torch.tensor(a)).numpy().tolist() == a.tolist()


def test_structured_head_stays_in_the_box_wraps_phases_and_keeps_the_beam_direction():
    head = ActionHead("structured", "tanh", (M, N, L))
    u = torch.randn(2, 7, A, dtype=torch.float64) * 5
    a = head(u)
    assert a.shape == u.shape and a.abs().max() <= 1.0
    mn2 = 2 * M * N
    # The beam: the direction of u_W (what decode_action keeps).
    d = u[..., :mn2] / u[..., :mn2].norm(dim=-1, keepdim=True)
    np.testing.assert_allclose(a[..., :mn2].numpy(), d.numpy(), atol=1e-12)
    Wa = decode_action(a.numpy(), M, N, L, 1.0, 30.0)[0]  # full power, the direction of u_W
    Wd = (d[..., :M * N] + 1j * d[..., M * N:]).numpy().reshape(Wa.shape)
    np.testing.assert_allclose(Wa, Wd, atol=1e-12)
    # Phases and yaw: theta = pi (u + 1) mod 2 pi, the same angle as the unbounded output.
    th_a = np.pi * (a[..., mn2:mn2 + L].numpy() + 1)
    th_u = np.pi * (u[..., mn2:mn2 + L].numpy() + 1)
    np.testing.assert_allclose(np.exp(1j * th_a), np.exp(1j * th_u), atol=1e-9)
    # The flight: the last two outputs are a velocity vector; speed fraction tanh(|u|), heading its angle.
    _, _, v, yaw = decode_action(a.numpy(), M, N, L, 1.0, 30.0)
    ux, uy = u[..., -2].numpy(), u[..., -1].numpy()
    np.testing.assert_allclose(v / 30.0, np.tanh(np.hypot(ux, uy)), atol=1e-12)
    np.testing.assert_allclose(np.exp(1j * yaw), (ux + 1j * uy) / np.hypot(ux, uy), atol=1e-9)
    # The gradient through a wrapped entry is 1: nothing to saturate against.
    x = torch.tensor([[[0.0] * (A - 3) + [7.3, 0.2, -5.1]]], requires_grad=True)
    head(x)[..., -3].sum().backward()
    assert x.grad[0, 0, -3] == 1.0
    # Exploration noise moves the velocity vector; the phases wrap.
    eps = torch.zeros_like(a)
    eps[..., -2:] = torch.tensor([0.2, -0.1], dtype=torch.float64)
    eps[..., mn2] = 0.5
    b = head.perturb(a, eps)
    assert b.abs().max() <= 1.0
    _, th_b, vb, yb = decode_action(b.numpy(), M, N, L, 1.0, 30.0)
    vel_a = v * np.exp(1j * yaw) / 30.0 + 0.5 * (0.2 - 0.1j)
    vel_a = np.where(np.abs(vel_a) > 1, vel_a / np.abs(vel_a), vel_a)
    np.testing.assert_allclose(vb * np.exp(1j * yb) / 30.0, vel_a, atol=1e-9)
    np.testing.assert_allclose(np.exp(1j * th_b[..., 0]), np.exp(1j * (th_a[..., 0] + 0.5 * np.pi)), atol=1e-9)
    # "box" is the paper's tanh; the diffusion chain's box is the clip, with the excess penalised.
    np.testing.assert_allclose(ActionHead("box", "tanh", (M, N, L))(u).numpy(), np.tanh(u.numpy()))
    clip = ActionHead("box", "clip", (M, N, L))
    z = torch.tensor([[[2.0, -0.5, -3.0]]])
    assert clip.penalty(z).item() == pytest.approx((1.0 ** 2 + 0 + 2.0 ** 2) / 3)


def test_split_critic_targets_sum_to_the_one_critic_target():
    """Q = r^ + C with r^ -> r_beam and C -> r_flight + gamma Q'(s', mu'(s')): the two targets add up to
    the paper's y = r + gamma Q'(s', mu'(s')), and the flight head does not see the beam entries."""
    hp = HParams(hidden=16, actor="mlp")
    agent = GDMDDPG(16, A, hp, [0, 1], layout=(M, N, L))
    assert isinstance(agent.critic, SplitCritic)
    s = torch.rand(2, 5, 16)
    a = torch.rand(2, 5, A) * 2 - 1
    rb, c = agent.critic.parts(s, a)
    b = a.clone()
    b[..., :-2] = torch.rand(2, 5, A - 2)  # another beam, the same flight
    assert torch.equal(agent.critic.parts(s, b)[1], c)
    assert not torch.equal(agent.critic.parts(s, b)[0], rb)
    torch.testing.assert_close(agent.critic(s, a), rb + c)

    buf = ReplayBuffer(2, 16, A, ReplayConfig(capacity=50))
    for _ in range(20):
        r = np.random.rand(2)
        buf.add(np.random.rand(2, 16), np.random.rand(2, A), r, np.random.rand(2, 16), np.zeros(2), rew_beam=0.3 * r)
    batch = buf.sample(8, [torch.Generator().manual_seed(k) for k in range(2)])
    torch.testing.assert_close(batch.rew_beam, 0.3 * batch.rew)
    with torch.no_grad():
        q_next = agent.critic_t(batch.next_obs, agent._policy(agent.actor_t, batch.next_obs))
        y_c = (batch.rew - batch.rew_beam) + hp.gamma * (1 - batch.done) * q_next
        rb, c = agent.critic.parts(batch.obs, batch.act)
        loss = ((rb - batch.rew_beam) ** 2 + (c - y_c) ** 2).mean(-1)
    out = agent.update(batch)
    torch.testing.assert_close(out["critic_loss"], loss)
    y = batch.rew + hp.gamma * (1 - batch.done) * q_next
    torch.testing.assert_close(out["td"], (rb + c - y).abs())
    # The replay buffer keeps the beam reward across a checkpoint.
    buf2 = ReplayBuffer(2, 16, A, ReplayConfig(capacity=50))
    buf2.load_state_dict(buf.state_dict())
    assert torch.equal(buf2.rew_beam, buf.rew_beam)


@pytest.mark.parametrize("critic", ["split", "mlp"])
def test_twin_critic_target_is_the_minimum_of_both_targets(critic):
    """hp.twin_critic (TD3): y uses min(Q1', Q2')(s', mu'(s')), both critics regress on it, the priorities
    are Q1's TD errors; a checkpoint round-trips both critics."""
    hp = HParams(hidden=16, actor="mlp", twin_critic=True, critic=critic)
    agent = GDMDDPG(16, A, hp, [0, 1], layout=(M, N, L))
    assert agent.critic2 is not None
    buf = ReplayBuffer(2, 16, A, ReplayConfig(capacity=50))
    for _ in range(20):
        r = np.random.rand(2)
        buf.add(np.random.rand(2, 16), np.random.rand(2, A), r, np.random.rand(2, 16), np.zeros(2), rew_beam=0.3 * r)
    batch = buf.sample(8, [torch.Generator().manual_seed(k) for k in range(2)])
    with torch.no_grad():
        a2 = agent._policy(agent.actor_t, batch.next_obs)
        q1, q2 = agent.critic_t(batch.next_obs, a2), agent.critic2_t(batch.next_obs, a2)
        assert not torch.equal(q1, q2)  # two different critics
        q_next = torch.minimum(q1, q2)
        y = batch.rew + hp.gamma * (1 - batch.done) * q_next
        if critic == "split":
            y_c = (batch.rew - batch.rew_beam) + hp.gamma * (1 - batch.done) * q_next
            loss = sum(((rb - batch.rew_beam) ** 2 + (c - y_c) ** 2).mean(-1)
                       for rb, c in (q.parts(batch.obs, batch.act) for q in (agent.critic, agent.critic2)))
        else:
            loss = sum(((q(batch.obs, batch.act) - y) ** 2).mean(-1) for q in (agent.critic, agent.critic2))
        td = (agent.critic(batch.obs, batch.act) - y).abs()
    c2_before = [p.clone() for p in agent.critic2.parameters()]
    out = agent.update(batch)
    torch.testing.assert_close(out["critic_loss"], loss)
    torch.testing.assert_close(out["td"], td)
    assert all(not torch.equal(p, q) for p, q in zip(agent.critic2.parameters(), c2_before))  # it learns too
    other = GDMDDPG(16, A, hp, [5, 6], layout=(M, N, L))
    other.load_state_dict(agent.state_dict())
    with torch.no_grad():
        assert torch.equal(other.critic2_t(batch.obs, batch.act), agent.critic2_t(batch.obs, batch.act))
    assert GDMDDPG(16, A, HParams(hidden=16, actor="mlp"), [0], layout=(M, N, L)).critic2 is None


def test_papers_critic_and_head_are_selectable():
    hp = HParams(hidden=8, critic="mlp", critic_input="raw", actor_out="box", actor="mlp")
    agent = GDMDDPG(16, A, hp, [0], layout=(M, N, L))
    assert not hasattr(agent.critic, "parts") and agent.critic.feats is None
    assert agent.actor.head.kind == "box"
    sac = SAC(16, A, HParams(hidden=8, algo="sac"), [0], layout=(M, N, L))
    assert isinstance(sac.q1, SplitCritic)
    assert not hasattr(make_critic(1, 3, 1, [torch.Generator()], HParams(hidden=4), None), "parts")  # no layout


@pytest.mark.parametrize("zeta", [(1.0, 1.0, 1.0), (0.2, 0.5, 0.3)])
def test_reward_terms_add_up_to_the_reward(zeta):
    sc = Scenario().with_overrides({"reward.zeta": list(zeta), "horizon.slots": 5})
    env = BatchedIRSISACEnv([sc] * 3)
    env.reset(seed=[0, 1, 2])
    rng = np.random.default_rng(1)
    for _ in range(5):
        _, r, _, _, info = env.step(rng.uniform(-1, 1, size=(3, A)))
        t = info["reward_terms"]
        np.testing.assert_allclose(t.sum(-1), r, atol=1e-12)
        np.testing.assert_allclose(t[:, 3], -sc.reward.penalty * info["violation"])
        np.testing.assert_allclose(t[:, 0], zeta[0] * sc.reward.eta[0] * info["rate"], atol=1e-12)


def test_conditioned_env_reports_its_own_reward_terms():
    from moisac.wrappers import ZetaConditionedVecEnv

    sc = Scenario().with_overrides({"horizon.slots": 4})
    env = ZetaConditionedVecEnv(BatchedIRSISACEnv([sc] * 2), mode="draw")
    env.reset(seed=[0, 1])
    _, r, _, _, info = env.step(np.random.default_rng(0).uniform(-1, 1, size=(2, A)))
    np.testing.assert_allclose(info["reward_terms"].sum(-1), r, atol=1e-12)


def test_n_step_returns_by_hand():
    """R = sum_{j<m} gamma^j r_{i+j} up to the first terminal transition and never past the newest one."""
    buf = ReplayBuffer(1, 1, 1, ReplayConfig(capacity=8))
    rews = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0]
    done = [0, 0, 1, 0, 0, 0, 0, 0, 0, 0]
    for t, (r, d) in enumerate(zip(rews, done)):
        buf.add([[t]], [[0.0]], [r], [[t + 1]], [float(d)])
    g = 0.5
    # Ten writes into 8 slots: slots hold t = 8, 9, 2, 3, ..., 7 (slot = t mod 8); the newest is t = 9.
    R, last, disc = buf._n_step(torch.tensor([[2, 3, 7, 0, 1]]), 3, g)
    # t=2 is terminal: m = 1. t=3: 4 + g 5 + g^2 6. t=7: 8 + g 9 + g^2 10 (wrapping). t=8: 9 + g 10, then
    # the newest ends it. t=9: 10 alone.
    np.testing.assert_allclose(R[0].numpy(), [3, 4 + g * 5 + g * g * 6, 8 + g * 9 + g * g * 10, 9 + g * 10, 10])
    np.testing.assert_allclose(disc[0].numpy(), [g, g ** 3, g ** 3, g ** 2, g])
    assert last[0].tolist() == [2, 5, 1, 1, 1]
    b = buf.sample(4, [torch.Generator().manual_seed(0)], n_step=3, gamma=g)
    b1 = buf.sample(4, [torch.Generator().manual_seed(0)])
    assert b.discount is not None and b1.discount is None and torch.equal(b.idx, b1.idx)
    # The bootstrap state is the next state of the last step taken: t_last + 1.
    assert buf.next_obs[0, last[0], 0].tolist() == [3, 6, 10, 10, 10]


def test_bench_learn_prints_one_line_per_method(capsys):
    """`python -m moisac.bench learn` on a tiny budget: the documented line for random, ao-hover (LoS), ddpg."""
    import re

    from moisac.bench import main

    assert main(["learn", "--methods", "ddpg", "--seeds", "1", "--slots", "40", "--horizon", "4",
                 "--eval-episodes", "1", "--hp", "hidden=8", "--hp", "learning_starts=8", "--hp", "batch_size=4"]) == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if "rate=" in ln]
    pat = r"^(\S+) rate=[-0-9.]+ gain_db=[-0-9.]+ energy=[0-9.]+ penalties=[0-9.]+ saturated=(n/a|[0-9.]+) return=[-0-9.]+$"
    assert [re.match(pat, ln).group(1) for ln in lines] == ["random", "ao-hover(los)", "ddpg"]
    assert re.match(pat, lines[2]).group(2) != "n/a"


def test_bench_learn_defaults_are_the_converge_profile():
    """`bench learn`'s defaults are what studies/profiles.toml [converge] trains: its training slots per agent
    (episodes x T) and its hp (a run of the bench is a run of the profile, not a differently sized agent)."""
    import tomllib
    from pathlib import Path

    from solvers.drl.learn_bench import CONVERGE_HP, CONVERGE_SLOTS

    conv = tomllib.loads((Path(__file__).resolve().parents[1] / "studies" / "profiles.toml").read_text())["converge"]
    assert conv["run"]["episodes"] * conv["scenario"]["horizon.slots"] == CONVERGE_SLOTS
    assert conv["hp"] == CONVERGE_HP


def test_bench_learn_workers_print_the_same_lines(capsys):
    """--workers 2 trains the methods in separate processes: the same jobs, so the same lines, in order."""
    from moisac.bench import main

    argv = ["learn", "--methods", "ddpg", "--seeds", "1", "--slots", "24", "--horizon", "4", "--eval-episodes", "1",
            "--hp", "hidden=8", "--hp", "learning_starts=8", "--hp", "batch_size=4"]
    got = []
    for extra in ([], ["--workers", "2"]):
        assert main(argv + extra) == 0
        got.append([ln for ln in capsys.readouterr().out.splitlines() if "rate=" in ln])
    assert len(got[0]) == 3 and got[0] == got[1]
    for bad in (["--workers", "0"], ["--eval-every", "-1"]):
        with pytest.raises(SystemExit) as e:
            main(argv + bad)
        assert e.value.code == 2


def test_channel_beam_head_is_the_models_rate_and_gain_on_its_channels():
    """beam_head = "channel": given the true LoS channels of a slot (scaled by sqrt(P_max / sigma^2)), the
    head's R^ is the environment's sum rate (Eq. 11, 17) and G^ its beampattern gain over sigma^2 (Eq. 14),
    for the decoded beam of random actions; its gradient in the action flows; the critic trains and the
    field stays out of the spec key at "mlp" (so runs from before it keep their keys)."""
    from solvers.convex.slot import slot_from_scenario
    from solvers.drl.nets import ChannelBeamHead
    from solvers.drl.spec import TrainSpec
    from solvers.drl.train import make_spec

    sc = Scenario()
    M, N, L = sc.M, sc.N, sc.L
    slot = slot_from_scenario(sc, np.array([120.0, 200.0, sc.uav.altitude]))
    k = math.sqrt(slot.p_max / slot.noise)
    t = lambda x: torch.as_tensor(np.asarray(x), dtype=torch.complex128)[None, None]  # noqa: E731
    chans = [t(slot.h_bu.conj() * k), t(slot.h_ru.conj()), t(slot.H_br * k), t(slot.b.conj())]
    head = ChannelBeamHead(1, 5, (M, N, L), [torch.Generator().manual_seed(0)], hidden=8, dtype=torch.float64)
    head._channels = lambda o: (chans, torch.ones(1, 1), torch.full((1, 1), 0.1), torch.zeros(1, 1))  # from its output
    rng = np.random.default_rng(4)
    for _ in range(5):
        a = rng.uniform(-1, 1, 2 * M * N + L + 2)
        W, th, _, _ = decode_action(a, M, N, L, slot.p_max, sc.uav.v_max)
        at = torch.tensor(a[None, None], requires_grad=True)
        R, G, *_ = head.terms(torch.zeros(1, 1, 5, dtype=torch.float64), at)
        assert R.item() == pytest.approx(float(slot.rate(W, th)), rel=1e-9)
        assert G.item() == pytest.approx(float(slot.gain(W, th)) / slot.noise, rel=1e-9)
        (g,) = torch.autograd.grad(head(torch.zeros(1, 1, 5, dtype=torch.float64), at).sum(), at)
        assert torch.isfinite(g).all() and g[..., : 2 * M * N + L].abs().sum() > 0 and g[..., -2:].abs().sum() == 0
    hp = HParams().with_overrides({"beam_head": "channel", "hidden": 16})
    critic = make_critic(2, 7, 2 * M * N + L + 2, [torch.Generator().manual_seed(s) for s in (0, 1)], hp, (M, N, L))
    s, a = torch.randn(2, 64, 7), torch.rand(2, 64, 2 * M * N + L + 2) * 2 - 1
    y = torch.randn(2, 64)
    opt = torch.optim.Adam(critic.parameters(), lr=1e-2)
    first = None
    for _ in range(200):
        loss = (critic.parts(s, a)[0] - y).pow(2).mean()
        first = loss.item() if first is None else first
        opt.zero_grad(), loss.backward(), opt.step()
    assert loss.item() < 0.5 * first  # it fits (a random target on 64 points: a capacity check, not physics)
    assert hp.with_overrides({"critic": "mlp"}).beam_head == "mlp"  # the paper's one critic has no beam head
    with pytest.raises(ValueError, match="needs critic = 'split'"):  # and one built by hand is refused
        make_critic(1, 7, 2 * M * N + L + 2, [torch.Generator()], dataclasses.replace(hp, critic="mlp"), (M, N, L))
    # the MLP head keeps the key runs had before beam_head existed; "channel" (ddpg's preset) gets its own
    assert make_spec("hybrid-sac", 3, [0], hp_overrides={"beam_head": "mlp"}).key() == make_spec(
        "hybrid-sac", 3, [0]).key()
    assert make_spec("ddpg", 3, [0], hp_overrides={"beam_head": "channel"}).key() == make_spec("ddpg", 3, [0]).key()
    old = make_spec("ddpg", 3, [0], hp_overrides={"beam_head": "mlp"})
    d = old.to_dict()
    d["hp"].pop("beam_head")  # a spec.json written before the field: reads back as the MLP head, same key
    assert TrainSpec.from_dict(d).key() == old.key() != make_spec("ddpg", 3, [0]).key()
    # the paper's one critic has no beam head: a preset's (or anyone's) "channel" becomes "mlp" there
    paper = make_spec("ddpg", 3, [0], hp_overrides={"critic": "mlp"})
    assert paper.hp.beam_head == "mlp" and paper.key() == make_spec(
        "ddpg", 3, [0], hp_overrides={"critic": "mlp", "beam_head": "mlp"}).key()


@pytest.mark.parametrize("method", ["ddpg", "sac", "gdmddpg"])
def test_every_learner_trains_and_reloads_with_the_channel_beam_head(method, tmp_path):
    from solvers.drl.train import load_agent, make_spec, rollout, train

    hp = {"beam_head": "channel", "learning_starts": 16, "batch_size": 8, "f_min": 10, "buffer_size": 200,
          "hidden": 16}
    spec = make_spec(method, 4, [0, 1], scenario_overrides={"horizon.slots": 8}, hp_overrides=hp, eval_every=0,
                     eval_episodes=1)
    res = train(spec, tmp_path, progress=False)
    assert all(np.isfinite(r["critic_loss"]) for r in res["episodes"] if r["episode"] > 2)
    spec2, agent = load_agent(tmp_path)
    assert spec2.hp.beam_head == "channel" and spec2.key() == spec.key()
    out = rollout(agent, spec2, seeds=[5, 6])
    assert np.isfinite(out["reward"]).all()
