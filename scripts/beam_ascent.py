"""Is a trained agent's beam a local optimum of the true expected beam reward? (a one-off diagnosis, README)

    .venv/bin/python scripts/beam_ascent.py RUN_DIR [EVERY]

On one held-out greedy episode per agent (`moisac diagnose`'s first held-out seeds), at slots t = EVERY/2,
3 EVERY/2, ... (default EVERY 50: t = 25, 75): Adam ascent (600 steps, lr 0.02, 256 fresh Rician draws every
50 steps) on the sample mean of r_beam = zeta1 eta1 R + zeta2 eta2 10 log10 G at the agent's position
(docs/model.md's channels, Eqs. 7, 11, 14, 17, written in torch below), started from the agent's own (W, theta),
from the beam of ao-hover's per-slot LoS solver (`solvers.convex.trajectories.solve_slot`) and from 4
random beams. Every beam is scored on 2,000 fresh draws. Prints one JSON line per slot ([r_beam, rate]
per start), then the means."""
import json, sys
import numpy as np, torch
from solvers import api
from solvers.drl.diagnose import _rollouts, _held_out_seeds
from moisac.mdp import decode_action
from solvers.convex.bounds import users_from_obs
from solvers.convex.slot import SlotWeights, slot_from_scenario
from solvers.convex.trajectories import EpisodeConfig, solve_slot

run = sys.argv[1]; every = int(sys.argv[2]) if len(sys.argv) > 2 else 20
spec, agent = api.load_run(run)
seeds = _held_out_seeds(spec, 1)
ro = _rollouts(spec, agent, seeds)
rng = np.random.default_rng(0)

def slots(sc, q, q_u, S):
    nl = (rng.standard_normal((S, sc.N, sc.M)) + 1j * rng.standard_normal((S, sc.N, sc.M))) / np.sqrt(2)
    s = slot_from_scenario(sc, np.broadcast_to(q, (S, 3)), nlos=nl, q_u=np.broadcast_to(q_u, (S,) + q_u.shape))
    return {k: torch.as_tensor(getattr(s, k)) for k in ("H_br", "h_ru", "h_bu", "b")}, s.noise, s.p_max

def obj(ch, noise, pmax, Wr, th, w):
    W = Wr * np.sqrt(pmax) / torch.linalg.norm(Wr)
    v = torch.exp(1j * th)
    H = ch["h_bu"].conj() + (ch["h_ru"].conj() * v) @ ch["H_br"]  # (S, N, M)
    P = (H @ W).abs() ** 2  # (S, N, N)
    sig = torch.diagonal(P, dim1=-2, dim2=-1)
    sinr = sig / (P.sum(-1) - sig + noise)
    R = torch.log2(1 + sinr).sum(-1)
    c = ((ch["b"].conj() * v)[..., None, :] @ ch["H_br"])[..., 0, :]
    G = ((c[..., None, :] @ W)[..., 0, :].abs() ** 2).sum(-1)
    return w.rate * R + w.gain_db * 10 * torch.log10(torch.clamp(G, min=w.gain_floor)), R, G

def ascend(sc, q, q_u, W0, th0, w, steps=600):
    ch, noise, pmax = slots(sc, q, q_u, 256)
    Wr = torch.tensor(W0 / np.linalg.norm(W0), requires_grad=True)
    th = torch.tensor(th0, requires_grad=True)
    opt = torch.optim.Adam([Wr, th], lr=0.02)
    for i in range(steps):
        if i % 50 == 0:
            ch, noise, pmax = slots(sc, q, q_u, 256)
        f, _, _ = obj(ch, noise, pmax, Wr, th, w)
        loss = -f.mean(); opt.zero_grad(); loss.backward(); opt.step()
    return Wr.detach().numpy(), th.detach().numpy()

def check(sc, q, q_u, W, th, w):
    """The torch objective against the numpy physics (`Slot.rate`, `Slot.gain`) on 8 draws."""
    nl = (rng.standard_normal((8, sc.N, sc.M)) + 1j * rng.standard_normal((8, sc.N, sc.M))) / np.sqrt(2)
    s = slot_from_scenario(sc, np.broadcast_to(q, (8, 3)), nlos=nl, q_u=np.broadcast_to(q_u, (8,) + q_u.shape))
    ch = {k: torch.as_tensor(getattr(s, k)) for k in ("H_br", "h_ru", "h_bu", "b")}
    _, R, G = obj(ch, s.noise, s.p_max, torch.as_tensor(W), torch.as_tensor(th), w)
    assert np.allclose(R.numpy(), s.rate(W, th), rtol=1e-9) and np.allclose(G.numpy(), s.gain(W, th), rtol=1e-9)


def score(sc, q, q_u, W, th, w):
    ch, noise, pmax = slots(sc, q, q_u, 2000)
    with torch.no_grad():
        f, R, G = obj(ch, noise, pmax, torch.as_tensor(W), torch.as_tensor(th), w)
    return float(f.mean()), float(R.mean())

cfg = EpisodeConfig(); rows = []
T = ro["act"].shape[1]
for k, sc in enumerate(spec.scenarios):
    w = SlotWeights.of(sc)
    for t in range(every // 2, T, every):
        q = ro["position"][0, t, k]; q_u = users_from_obs(sc, ro["obs"][0, t, k])
        W, th, _, _ = decode_action(ro["act"][0, t, k], sc.M, sc.N, sc.L, sc.bs.p_max, sc.uav.v_max)
        check(sc, q, q_u, W, th, w)
        sol = solve_slot(slot_from_scenario(sc, q, q_u=q_u), w, cfg).best
        r = {"k": k, "t": t, "agent": score(sc, q, q_u, W, th, w), "solver": score(sc, q, q_u, sol.W, sol.theta, w)}
        r["agent+ascent"] = score(sc, q, q_u, *ascend(sc, q, q_u, W, th, w), w)
        r["solver+ascent"] = score(sc, q, q_u, *ascend(sc, q, q_u, sol.W, sol.theta, w), w)
        rr = []
        for j in range(4):
            W0 = rng.standard_normal((sc.M, sc.N)) + 1j * rng.standard_normal((sc.M, sc.N))
            rr.append(score(sc, q, q_u, *ascend(sc, q, q_u, W0, rng.uniform(0, 2 * np.pi, sc.L), w), w))
        r["random+ascent"] = rr
        rows.append(r); print(json.dumps(r), flush=True)
for key in ("agent", "agent+ascent", "solver", "solver+ascent"):
    print(key, "r_beam %.3f rate %.3f" % tuple(np.mean([r[key] for r in rows], 0)))
print("random+ascent best-of-4 r_beam %.3f, mean %.3f" % (np.mean([max(x[0] for x in r["random+ascent"]) for r in rows]),
                                                     np.mean([np.mean([x[0] for x in r["random+ascent"]]) for r in rows])))
