"""The DRL update's fast paths compute what the plain formulas do, to floating-point rounding: the
bound denoiser's reverse chain (`nets.Denoiser.bind`, `diffusion.reverse_chain_raw`), the fused Adam
step (`optim.BatchedAdam`) and SAC's temperature gradient."""

import pytest
import torch

from solvers.drl.common import HParams, randn, td_target
from solvers.drl.gdmddpg import GDMDDPG
from solvers.drl.optim import BatchedAdam
from solvers.drl.sac import SAC


def _plain_chain(eps, schedule, noise, clip_denoised, squash, clip_last):
    """Eqs. 37-39 and 41 step by step, as written (the reference)."""
    G = schedule.G
    x = noise[0]
    for j, g in enumerate(range(G, 0, -1)):
        e = eps(x, g)
        if squash:
            e = torch.tanh(e)
        if clip_denoised:
            c_x0, c_xg, sqrt_abar, sqrt_1m_abar = schedule.posterior_coefficients(g)
            x0 = (x - sqrt_1m_abar * e) / sqrt_abar
            if g > 1 or clip_last:
                x0 = x0.clamp(-1.0, 1.0)
            x = c_x0 * x0 + c_xg * x
        else:
            inv_sqrt_alpha, c_eps, _ = schedule.step_coefficients(g)
            x = inv_sqrt_alpha * (x - c_eps * e)
        if g > 1:
            x = x + schedule.step_coefficients(g)[2] * noise[j + 1]
    return x


@pytest.mark.parametrize("hp, schedules, layout", [
    ({}, None, (2, 2, 4)),  # the defaults: clipped x^_0, no tanh, structured head (last x^_0 unclipped)
    ({"clip_denoised": False, "eps_squash": "tanh", "actor_out": "box"}, None, None),
    ({"eps_squash": "tanh", "actor_out": "box"}, None, None),  # Eq. 39's tanh, clipped x^_0
    ({"actor_out": "box"}, ["vp", "cosine", "linear"], None),  # one schedule per agent (StackedSchedule)
    ({"clip_denoised": False}, ["vp", "cosine", "linear"], (2, 2, 4)),
])
def test_bound_denoiser_chain_equals_the_plain_chain(hp, schedules, layout):
    act_dim = 14 if layout else 42
    agent = GDMDDPG(16, act_dim, HParams(hidden=32).with_overrides(hp), [0, 1, 2], dtype=torch.float64,
                    schedules=schedules, layout=layout)
    actor = agent.actor
    s = torch.rand(3, 7, 16, dtype=torch.float64)
    noise = randn(agent.gens, (5, 7, act_dim), torch.float64, "cpu")
    a, x0 = actor(s, noise, return_raw=True)
    ref_x0 = _plain_chain(lambda x, g: actor.denoiser(x, g, s), actor.schedule, noise.transpose(0, 1),
                          actor.clip_denoised, actor.squash, actor.head.kind == "box")
    ref_a = actor.head(ref_x0)
    scale = 1 + ref_x0.abs().max().item()
    assert torch.allclose(x0, ref_x0, rtol=0, atol=1e-12 * scale) and torch.allclose(a, ref_a, rtol=0, atol=1e-12)
    params = list(actor.parameters())
    g = torch.autograd.grad((a.sum() + x0.pow(2).sum()), params)
    ref_g = torch.autograd.grad((ref_a.sum() + ref_x0.pow(2).sum()), params)
    for p, q in zip(g, ref_g):
        assert torch.allclose(p, q, rtol=1e-10, atol=1e-12 * (1 + q.abs().max().item()))


@pytest.mark.parametrize("lrs", [[1e-3] * 3, [1e-3, 1e-2, 1e-3]])
def test_fused_adam_equals_the_foreach_step(lrs):
    gen = torch.Generator().manual_seed(0)
    shapes = [(3, 5, 4), (3, 1, 4), (3,)]
    init = [torch.randn(*sh, dtype=torch.float64, generator=gen) for sh in shapes]
    a = [torch.nn.Parameter(x.clone()) for x in init]
    b = [torch.nn.Parameter(x.clone()) for x in init]
    fused, foreach = BatchedAdam(a, lrs), BatchedAdam(b, lrs, fused=False)
    assert fused.fused and not foreach.fused
    for _ in range(25):
        grads = [torch.randn(*sh, dtype=torch.float64, generator=gen) for sh in shapes]
        for p, q, gr in zip(a, b, grads):
            p.grad, q.grad = gr.clone(), gr.clone()
        fused.step()
        foreach.step()
    for p, q in zip(a, b):
        assert torch.allclose(p, q, rtol=0, atol=1e-15)
    # The state is the same either way, and loads into either.
    sd = fused.state_dict()
    foreach.load_state_dict(sd)
    assert all(torch.equal(x, y) for x, y in zip(foreach.m, fused.m)) and foreach.t == fused.t


def test_td_target_equals_its_formula():
    gen = torch.Generator().manual_seed(1)
    r, q = torch.randn(2, 9, generator=gen, dtype=torch.float64), torch.randn(2, 9, generator=gen, dtype=torch.float64)
    d = (torch.rand(2, 9, generator=gen) < 0.3).double()
    assert torch.allclose(td_target(r, 0.99, d, q), r + 0.99 * (1.0 - d) * q, rtol=0, atol=1e-15)
    gm = torch.full((2, 9), 0.98, dtype=torch.float64)
    assert torch.equal(td_target(r, gm, d, q), r + gm * (1.0 - d) * q)


def test_sac_temperature_gradient_equals_autograd():
    agent = SAC(6, 3, HParams(hidden=8, algo="sac"), [0, 1], dtype=torch.float64)
    logp = torch.randn(2, 5, dtype=torch.float64)
    loss = -(agent.log_alpha[:, None] * (logp + agent.target_entropy)).mean(-1)
    (ref,) = torch.autograd.grad(loss.sum(), [agent.log_alpha])
    assert torch.allclose(-(logp + agent.target_entropy).mean(-1), ref, rtol=0, atol=1e-14)
