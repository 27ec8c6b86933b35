"""The compiled update path (HParams.update = "compiled") against the baseline ("eager"): the same
function to float rounding, piece by piece and over whole gradient steps, and keys that do not
depend on the path."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from solvers.drl import nets
from solvers.drl.agent import compiles, make_agent
from solvers.drl.common import COMPILE_MIN_UPDATES, KEYLESS_HP, Compiled
from solvers.drl.replay import ReplayBuffer, ReplayConfig
from solvers.drl.spec import make_env, make_spec

SMALL = {"hidden": 32, "batch_size": 16, "buffer_size": 512, "learning_starts": 0}


def _gens(K, base=0):
    return [torch.Generator().manual_seed(base + k) for k in range(K)]


def test_real_channel_head_is_the_complex_one_values_and_gradients():
    """`_terms_real` (two real block products) equals `_terms_complex` (the model's complex form), and
    so do the gradients of the head's output in the network's weights and in the action."""
    K, B, S, layout = 2, 8, 16, (4, 3, 16)
    head = nets.ChannelBeamHead(K, S, layout, _gens(K), hidden=32)
    g = torch.Generator().manual_seed(5)
    s = torch.randn(K, B, S, generator=g)
    a0 = torch.rand(K, B, 2 * 12 + 16 + 2, generator=g) * 2 - 1
    out, grads = {}, {}
    for real in (False, True):
        head.real = real
        a = a0.clone().requires_grad_(True)
        y = head(s, a)
        (y * torch.linspace(0.5, 1.5, B)).sum().backward()
        out[real] = [t.detach() for t in head.terms(s, a0)]
        grads[real] = [a.grad] + [p.grad.clone() for p in head.parameters()]
        head.zero_grad()
    for x, y in zip(out[False], out[True]):
        torch.testing.assert_close(x, y, rtol=1e-5, atol=1e-6)
    for x, y in zip(grads[False], grads[True]):
        torch.testing.assert_close(x, y, rtol=1e-4, atol=1e-5)


def test_frozen_view_follows_the_module_and_takes_no_gradient():
    K = 2
    mlp = nets.BatchedMLP(K, [5, 8, 1], _gens(K))
    view = nets.frozen_view(mlp)
    x = torch.randn(K, 3, 5, requires_grad=True)
    with torch.no_grad():
        for p in mlp.parameters():
            p.add_(0.1)  # an optimiser's in-place step
    torch.testing.assert_close(view(x), mlp(x))
    view(x).sum().backward()
    assert x.grad is not None and all(p.grad is None for p in mlp.parameters())
    assert not any(p.requires_grad for p in view.parameters())


def _agents_and_batches(method, n_batches, hp=None):
    """An eager and a compiled agent of `method` (the same seeds, so the same initial weights) and
    `n_batches` replay batches of random transitions of the default scenario."""
    over = {**SMALL, **(hp or {})}
    specs = {u: make_spec(method, 2, [0, 1], hp_overrides={**over, "update": u}) for u in ("eager", "compiled")}
    env = make_env(specs["eager"])
    S, A = env.single_observation_space.shape[0], env.single_action_space.shape[0]
    agents = {u: make_agent(sp, S, A) for u, sp in specs.items()}
    assert not agents["eager"].compiled and agents["compiled"].compiled
    buf = ReplayBuffer(2, S, A, ReplayConfig(capacity=256))
    rng = np.random.default_rng(0)
    for _ in range(200):
        r = rng.normal(size=2)
        buf.add(rng.normal(size=(2, S)), rng.uniform(-1, 1, (2, A)), r, rng.normal(size=(2, S)),
                (rng.uniform(size=2) < 0.05).astype(float), rew_beam=0.5 * r)
    gens = _gens(2, 100)
    return agents, [buf.sample(over["batch_size"], gens) for _ in range(n_batches)]


@pytest.mark.parametrize("method,hp,backend", [
    ("gdmddpg", None, "inductor"), ("ddpg", None, "aot_eager"), ("sac", None, "aot_eager"),
    ("ddpg", {"critic": "mlp", "critic_input": "raw", "twin_critic": True}, "aot_eager")])
def test_compiled_and_eager_updates_give_the_same_losses(method, hp, backend, monkeypatch):
    """Four gradient steps on the same batches: the same critic and actor losses, TD errors and
    weights, to float rounding (the compiled graphs reorder sums). GDMDDPG's graphs (the diffusion
    chain, the channel head) go through the product's backend, inductor; the others through
    "aot_eager" (the same captured forward and backward graphs, without inductor's C++ build of
    about 40 s per agent on CI's machine)."""
    monkeypatch.setattr(Compiled, "backend", backend)
    agents, batches = _agents_and_batches(method, 4, hp)
    res = {u: [ag.update(b) for b in batches] for u, ag in agents.items()}
    for r_e, r_c in zip(res["eager"], res["compiled"]):
        for k in ("critic_loss", "actor_loss", "td"):
            torch.testing.assert_close(r_c[k], r_e[k], rtol=2e-4, atol=1e-4)
    actor = "actor"
    for pe, pc in zip(getattr(agents["eager"], actor).parameters(), getattr(agents["compiled"], actor).parameters()):
        torch.testing.assert_close(pc, pe, rtol=1e-4, atol=1e-5)
    # acting: the same actions with exploration (the agents' streams are in step) and without
    obs = batches[0].obs[:, 0, :]
    for explore in (True, False):
        acts = [ag.act(obs, explore=explore, gens=_gens(2, 7)) for ag in agents.values()]
        torch.testing.assert_close(acts[1], acts[0], rtol=1e-4, atol=1e-4)
    # the frozen view read by the compiled actor's step is the critic as it is now
    ag = agents["compiled"]
    critic, view = (ag.q1, ag._q_pi[0]) if method == "sac" else (ag.critic, ag._critic_pi)
    b = batches[0]
    torch.testing.assert_close(view(b.obs, b.act), critic(b.obs, b.act).detach())


@pytest.mark.parametrize("method", ["ddpg", "sac", "gdmddpg"])
def test_joint_step_on_both_paths_gives_the_same_losses(method, monkeypatch):
    """hp.joint_step: eager and compiled agree over three gradient steps (as the separate steps do)."""
    monkeypatch.setattr(Compiled, "backend", "aot_eager")
    agents, batches = _agents_and_batches(method, 3, {"joint_step": True})
    res = {u: [ag.update(b) for b in batches] for u, ag in agents.items()}
    for r_e, r_c in zip(res["eager"], res["compiled"]):
        for k in ("critic_loss", "actor_loss", "td"):
            torch.testing.assert_close(r_c[k], r_e[k], rtol=2e-4, atol=1e-4)


@pytest.mark.parametrize("method", ["ddpg", "sac", "gdmddpg"])
def test_joint_step_is_the_separate_steps_from_one_set_of_parameters(method):
    """The joint step takes both losses before either network moves. With the critic's learning rate ~0
    the critic never moves, so reading it before or after its step is the same: the joint and the
    separate steps must then give the same actor, loss for loss and weight for weight (this checks
    that the shared state features reach the actor's loss with no gradient lost or leaked). With the
    critic learning, the critic's own step is the same either way, and the actor's differs."""
    def pair(hp):
        a, b = (_agents_and_batches(method, 2, {**hp, "joint_step": j}) for j in (False, True))
        return a[0]["eager"], b[0]["eager"], a[1]
    critic = (lambda ag: ag.q1) if method == "sac" else (lambda ag: ag.critic)
    sep, joint, batches = pair({"critic_lr": 1e-30})  # > 0 as validated; no float32 weight moves by it
    for b in batches:
        r_s, r_j = sep.update(b), joint.update(b)
        torch.testing.assert_close(r_j["actor_loss"], r_s["actor_loss"], rtol=1e-5, atol=1e-5)
    for ps, pj in zip(sep.actor.parameters(), joint.actor.parameters()):
        torch.testing.assert_close(pj, ps, rtol=1e-5, atol=1e-6)
    sep, joint, batches = pair({})
    r_s, r_j = sep.update(batches[0]), joint.update(batches[0])
    torch.testing.assert_close(r_j["critic_loss"], r_s["critic_loss"])
    for ps, pj in zip(critic(sep).parameters(), critic(joint).parameters()):
        torch.testing.assert_close(pj, ps, rtol=1e-5, atol=1e-6)
    assert not torch.allclose(r_j["actor_loss"], r_s["actor_loss"])  # the critic it reads has not stepped yet


def test_joint_step_costs_fewer_flops():
    """The joint step computes the channel head's state features at s once for both losses."""
    from torch.utils.flop_counter import FlopCounterMode

    flops = {}
    for joint in (False, True):
        agents, batches = _agents_and_batches("ddpg", 1, {"joint_step": joint})
        with FlopCounterMode(display=False) as fc:
            agents["eager"].update(batches[0])
        flops[joint] = fc.get_total_flops()
    assert flops[True] < 0.95 * flops[False]


def test_the_update_path_enters_no_key():
    from moisac.runner import expand

    assert expand.KEYLESS["hp"] == KEYLESS_HP
    keys = {make_spec("gdmddpg", 3, [0], hp_overrides={"update": u}).key() for u in ("auto", "eager", "compiled")}
    assert len(keys) == 1


def test_auto_compiles_long_jobs_only():
    T = 100
    short = make_spec("ddpg", 2, [0], hp_overrides={"learning_starts": 0})
    long = make_spec("ddpg", COMPILE_MIN_UPDATES // T + 1, [0], hp_overrides={"learning_starts": 0})
    assert not compiles(short) and compiles(long)
    assert compiles(make_spec("ddpg", 2, [0], hp_overrides={"update": "compiled"}))
    assert not compiles(make_spec("ddpg", 10 ** 4, [0], hp_overrides={"update": "eager"}))
    with pytest.raises(ValueError, match="hp.update"):
        make_spec("ddpg", 2, [0], hp_overrides={"update": "jit"})


def test_a_failed_compile_falls_back_to_the_eager_function(monkeypatch):
    def broken(fn, **kw):
        def run(*args):
            raise RuntimeError("no C++ compiler found\nmore detail")
        return run

    monkeypatch.setattr(torch, "compile", broken)
    f = Compiled(lambda x: 2 * x, True, "a test loss")
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        assert f(torch.tensor(3.0)).item() == 6.0
        assert f(torch.tensor(4.0)).item() == 8.0
    msgs = [str(x.message) for x in w if issubclass(x.category, RuntimeWarning)]
    assert len(msgs) == 1 and "a test loss" in msgs[0] and "no C++ compiler found" in msgs[0]
    assert f.compiled is None


@pytest.mark.parametrize("method", ["ddpg", "sac"])
def test_policy_delay_steps_the_actor_every_dth_update_and_resumes(method):
    """hp.policy_delay = 2: the critic steps every update, the actor (and DDPG's targets) every second;
    the count is part of the agent's state, so a reloaded agent continues the same cadence."""
    agents, batches = _agents_and_batches(method, 3, {"policy_delay": 2})
    ag = agents["eager"]
    crit = ag.q1 if method == "sac" else ag.critic
    snap = lambda m: [p.detach().clone() for p in m.parameters()]  # noqa: E731
    a0, c0 = snap(ag.actor), snap(crit)
    ag.update(batches[0])
    assert all(torch.equal(x, y) for x, y in zip(a0, snap(ag.actor)))  # 1st update: no actor step
    assert not all(torch.equal(x, y) for x, y in zip(c0, snap(crit)))
    ag.update(batches[1])
    a2 = snap(ag.actor)
    assert not all(torch.equal(x, y) for x, y in zip(a0, a2))  # 2nd: the actor's step
    twin = agents["compiled"]
    twin.load_state_dict(ag.state_dict())
    assert twin.n_updates == 2
    ag.update(batches[2])
    assert all(torch.equal(x, y) for x, y in zip(a2, snap(ag.actor)))  # 3rd: none again


def test_bench_train_prints_the_issue_line_per_method_and_K(monkeypatch, capsys):
    """`python -m moisac.bench train` times the real loop; here at tiny sizes (T = 10, 16 wide) and with
    torch.compile replaced by the identity (the compiled path is tested above), for the form of its lines:
    METHOD K=k slots_per_s=S baseline_slots_per_s=B gflops=G peak_gflops=P peak_frac=F, with positive
    numbers and F = G / P."""
    import re

    from solvers.drl import bench

    monkeypatch.setattr(bench, "T", 10)
    monkeypatch.setattr(bench, "CONVERGE_SIZES", {"hidden": 16, "batch_size": 8, "buffer_size": 256})
    monkeypatch.setattr(torch, "compile", lambda fn, **kw: fn)
    lines = bench.run(methods=("ddpg",), Ks=(2,), episodes=1, repeat=1)
    assert lines == [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("ddpg ")]
    num = r"([0-9.]+(?:e-?[0-9]+)?)"
    pat = re.compile(rf"^ddpg K=(\d+) slots_per_s=(\d+) baseline_slots_per_s=(\d+) gflops={num} "
                     rf"peak_gflops={num} peak_frac={num} ")
    assert len(lines) == 1
    m = pat.match(lines[0])
    assert m and int(m[1]) == 2 and int(m[2]) > 0 and int(m[3]) > 0, lines[0]
    g, p, f = float(m[4]), float(m[5]), float(m[6])
    assert g > 0 and p > 0 and abs(f - g / p) <= 1e-2 * f  # F printed to 3 digits
