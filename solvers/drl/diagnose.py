"""A measured diagnosis of a trained DRL run: does the critic know the returns, does its action gradient
carry signal, is the actor stuck at its bounds? (`moisac diagnose RUN_DIR`.)

Every number comes from N held-out greedy episodes per agent (default 3): environment seeds
2_000_003 + 1000 seed_k + e (e = 0..N-1), which neither training (seed_k, then autoreset) nor
evaluation (`solvers.conventions.eval_seed(seed_k, e)`) uses. The policy acts without exploration noise
(``agent.act(obs, explore=False)``); the diffusion actor stays stochastic through its chain noise, which
is drawn from streams of its own (seed_k + 2_000_029), so the diagnosis does not move training streams.
Each slot t = 0..T-1 records s_t, a_t, r_t and the beam part of the reward r_beam_t = zeta1 eta1 R^U +
zeta2 eta2 G' (``info["reward_terms"][:, 0] + [:, 1]``). Per agent k, and as a mean over the agents:

1. Q against Monte-Carlo returns. G_t = sum_{j=t}^{T-1} gamma^(j-t) r_j (gamma = hp.gamma). Stopping the
   sum at T is exact, not a truncation error: the state holds t/T and the episode terminates at T, so the
   critic's target is Q(s_{T-1}, a) = r_{T-1}. Q(s_t, a_t) is the critic (GDMDDPG: ``agent.critic``; SAC:
   min(q1, q2), which is the *soft* value and includes the discounted entropy bonus that G does not).
       q, mc       mean Q(s_t, a_t) and mean G_t
       bias        mean (Q - G): > 0 the critic is optimistic
       rmse        sqrt(mean (Q - G)^2)
       corr        Pearson correlation of Q with G (None when either is constant: at t = 0 every
                   episode starts from the same state, so Q(s_0, a_0) is one number unless the actor is
                   stochastic)
   over all slots ("all") and over the episode starts t = 0 only ("t0", N points per agent).
   With a split critic (nets.SplitCritic, Q = r^(s, a) + C(s, speed, yaw)) also "split":
       beam_rmse, beam_r2     the beam head r^ against the observed r_beam (R^2 = 1 - SS_res / SS_tot)
       flight_bias, flight_rmse, flight_corr   the flight head C against its own Monte-Carlo target
                              G_t - r_beam_t (= r_flight_t + gamma G_{t+1})
   (SAC: the heads of q1.)
2. The action gradient. g = dQ/da at the visited (s_t, a_t), a_t the greedy action, split into the
   groups of the action layout (docs/model.md): "W" = Re W and Im W (entries 0 .. 2MN-1), "theta" = the L
   phases, "speed" (entry A-2) and "yaw" (entry A-1); the flight-only hybrid's action is (speed, yaw)
   and has no W or theta (None). Per group:
       rms         sqrt(mean g^2) over the visited slots and the group's entries: the size of the signal
                   the actor is pushed by, per entry
       mean, std   per entry, the mean and the standard deviation of g over the visited states, each then
                   root-mean-squared over the group's entries
       snr         |mean| / std per entry, averaged over the group's entries: ~0 means the direction of
                   the push changes from state to state (noise, or a genuinely state-dependent optimum)
3. Saturation. The fraction of action entries with |a| >= 0.999 over every visited slot, overall and per
   group ("saturation"); an entry at a tanh or clip bound gets (almost) no gradient through the actor.
   The pre-squash values ("pre_squash": kind, threshold, mean_abs per group, frac_over per group):
       "u"   the MLP actor's output before its head (tanh for "box"), threshold 3 (tanh(3) = 0.995)
       "x0"  the diffusion chain's x_0 before the final head (clip for "box"), threshold 1
       "mu"  SAC's pre-tanh mean, threshold 3
   For "x0" also "frac_at_clip", the fraction with |x0| >= 0.999: with hp.clip_denoised the chain's last
   step returns the clipped estimate x^_0, so x0 itself sits at +-1 where the clip passes no gradient
   (the structured head then hides it: W / ||W|| is not at a bound, a wrapped phase at +1 reads -1).
   With hp.actor_out = "structured" the W entries are a unit direction and the phases and yaw wrap,
   so only the speed has a bound to saturate against. None when the actor does not return them.
4. Behaviour: what the held-out greedy episodes did, per episode: "return" (undiscounted), the slot
   means "rate" (bit/s/Hz), "gain_db" (dB) and "energy" (J/slot), and "penalties" (the number of slots
   that hit the area boundary, sum of info["violation"]).

5. The beam gap (only when asked: ``beam_gap_every`` > 0, `moisac diagnose --beam-gap N`; about a second
   of convex solve per sampled slot): at every N-th slot of the same episodes, the agent's beam reward
   against the beam of ao-hover's per-slot solver with LoS knowledge, the solver that sees what the
   DRL state implies, once at the agent's own position and once at ao-hover's point. It splits what the
   agent's beam reward misses into what its beam loses where it flies and what its positions lose
   (`beam_gap`). It also asks the critic: Q(s, a) at the agent's action and at the solver's beam with the
   agent's own flight entries. A critic that prefers the agent's worse beam has not learned the beam
   reward near the optimum; one that prefers the solver's has, and the actor is not following it.

`diagnose(spec, agent, episodes)` returns all of it as a JSON-ready dict; `action_stats` only the
saturation (for benchmarks); `format_report` renders the dict as a text table.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Sequence

import numpy as np
import torch

from .agent import RandomAgent
from .common import make_generators, resolve_dtype
from .sac import SAC

__all__ = ["diagnose", "beam_gap", "action_stats", "format_report", "action_groups", "saturation", "mc_returns",
           "SATURATED", "GROUPS"]

SATURATED = 0.999  # |a| at or above this counts as at the bound
GROUPS = ("W", "theta", "speed", "yaw")
HELD_OUT = 2_000_003  # environment seeds HELD_OUT + 1000 seed_k + e
ACTOR_NOISE = 2_000_029  # the diffusion chain's noise streams: seed_k + ACTOR_NOISE


# -- the action layout and the closed forms --------------------------------------------------------
def action_groups(spec) -> dict[str, slice]:
    """The groups of spec's action layout as slices of the A entries (an empty slice: no such group)."""
    if spec.action_mode == "flight":
        return {"W": slice(0, 0), "theta": slice(0, 0), "speed": slice(0, 1), "yaw": slice(1, 2)}
    s0 = spec.scenarios[0]
    mn2, L = 2 * s0.M * s0.N, s0.L
    return {"W": slice(0, mn2), "theta": slice(mn2, mn2 + L), "speed": slice(mn2 + L, mn2 + L + 1),
            "yaw": slice(mn2 + L + 1, mn2 + L + 2)}


def saturation(a: np.ndarray, groups: dict[str, slice]) -> dict[str, float | None]:
    """Fractions of the entries of actions a (..., A) with |a| >= SATURATED: {"overall", group: ...}
    (None for an empty group)."""
    sat = np.abs(np.asarray(a)) >= SATURATED
    out: dict[str, float | None] = {"overall": float(sat.mean())}
    for g, sl in groups.items():
        part = sat[..., sl]
        out[g] = float(part.mean()) if part.size else None
    return out


def mc_returns(r: np.ndarray, gamma: float) -> np.ndarray:
    """Discounted returns G_t = sum_{j>=t} gamma^(j-t) r_j along the first axis of r (T, ...)."""
    G = np.zeros_like(np.asarray(r, dtype=float))
    acc = np.zeros(G.shape[1:])
    for t in range(len(G) - 1, -1, -1):
        acc = r[t] + gamma * acc
        G[t] = acc
    return G


def _held_out_seeds(spec, episodes: int) -> list[list[int]]:
    return [[HELD_OUT + 1000 * s + e for s in spec.seeds] for e in range(episodes)]


# -- the held-out greedy rollouts --------------------------------------------------------------------
def _pre_squash_fn(agent) -> tuple[str, float, Callable] | None:
    """(kind, threshold, f(s (K, B, S), gens) -> (K, B, A)) of the actor's pre-squash output, or None."""
    if agent is None or not agent.learns:
        return None
    hp = agent.hp
    if hp.algo == "sac":
        return "mu", 3.0, lambda s, gens: agent.actor.net(s)[..., : agent.act_dim]
    if hp.actor == "mlp":
        return "u", 3.0, lambda s, gens: agent.actor(s, return_raw=True)[1]
    if hp.actor == "diffusion":
        return "x0", 1.0, lambda s, gens: agent._policy(agent.actor, s, gens, return_raw=True)[1]
    return None


def _rollouts(spec, agent, env_seeds: Sequence[Sequence[int]], pre_squash: bool = False) -> dict[str, Any]:
    """Greedy episodes, one per entry of env_seeds (K seeds each). Arrays (E, T, K, ...): obs, act,
    reward, r_beam, rate, gain_db, energy, violation, position (the UAV after slot t's move); "raw"
    (E, T, K, A) the pre-squash values behind act (None if not asked or not available), with "raw_kind"
    and "raw_threshold"."""
    from .train import make_env

    dt = resolve_dtype(spec.dtype)
    env = make_env(spec, mode="fixed")
    A = env.single_action_space.shape[0]
    T = spec.scenarios[0].horizon.slots
    gens = make_generators([s + ACTOR_NOISE for s in spec.seeds], spec.device)
    pre = _pre_squash_fn(agent) if pre_squash else None
    if agent is None:  # uniform random actions, as the random method's evaluation
        agent = RandomAgent(spec.seeds, A, spec.device, dt)
    agent.begin_evaluation()
    keys = ("obs", "act", "reward", "r_beam", "rate", "gain_db", "energy", "violation", "position", "raw")
    out: dict[str, list] = {k: [] for k in keys}
    for seeds in env_seeds:
        obs, _ = env.reset(seed=[int(s) for s in seeds])
        ep: dict[str, list] = {k: [] for k in keys}
        for _ in range(T):
            s = torch.as_tensor(obs, dtype=dt, device=spec.device)
            before = [g.get_state() for g in gens]
            a = agent.act(s, explore=False, gens=gens).cpu().numpy()
            after = [g.get_state() for g in gens]
            if pre is not None:  # the same chain noise again: the raw values behind this very action
                for g, st in zip(gens, before):
                    g.set_state(st)
                try:
                    with torch.no_grad():
                        ep["raw"].append(pre[2](s[:, None, :], gens)[:, 0, :].cpu().numpy())
                except TypeError:  # an actor without return_raw: skip the pre-squash part
                    pre, ep["raw"], out["raw"] = None, [], []
                for g, st in zip(gens, after):
                    g.set_state(st)
            obs2, r, _, _, info = env.step(a)
            ep["obs"].append(obs)
            ep["act"].append(a)
            ep["reward"].append(r)
            ep["r_beam"].append(info["reward_terms"][:, 0] + info["reward_terms"][:, 1])
            for k in ("rate", "gain_db", "energy", "violation", "position"):
                ep[k].append(info[k])
            obs = obs2
        for k in keys:
            if ep[k]:
                out[k].append(np.array(ep[k], dtype=float))
    res: dict[str, Any] = {k: np.array(out[k]) for k in keys if k != "raw"}
    res["raw"] = np.array(out["raw"]) if pre is not None else None
    res["raw_kind"], res["raw_threshold"] = (pre[0], pre[1]) if pre is not None else (None, None)
    return res


def _flat(x: np.ndarray) -> np.ndarray:
    """(E, T, K, ...) -> (K, E T, ...)."""
    x = np.moveaxis(x, 2, 0)
    return x.reshape(x.shape[0], -1, *x.shape[3:])


# -- the numbers ---------------------------------------------------------------------------------------
def _num(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _corr(x: np.ndarray, y: np.ndarray) -> float | None:
    if len(x) < 2 or np.std(x) == 0 or np.std(y) == 0:
        return None
    return _num(np.corrcoef(x, y)[0, 1])


def _fit(q: np.ndarray, g: np.ndarray) -> dict[str, Any]:
    d = q - g
    return {"q": _num(q.mean()), "mc": _num(g.mean()), "bias": _num(d.mean()), "rmse": _num(np.sqrt((d ** 2).mean())),
            "corr": _corr(q, g), "n": int(len(q))}


def _critic(agent):
    """(Q(s, a), the network whose `parts` are reported): SAC's min(q1, q2) and q1; else agent.critic."""
    if isinstance(agent, SAC):
        return (lambda s, a: torch.minimum(agent.q1(s, a), agent.q2(s, a))), agent.q1
    return agent.critic, agent.critic


def _grad_stats(g: np.ndarray, groups: dict[str, slice]) -> dict[str, dict | None]:
    """g (B, A) of one agent -> per group {rms, mean, std, snr}."""
    out: dict[str, dict | None] = {}
    for name, sl in groups.items():
        x = g[:, sl]
        if x.size == 0:
            out[name] = None
            continue
        m, sd = x.mean(0), x.std(0)
        snr = np.where(sd > 0, np.abs(m) / np.where(sd > 0, sd, 1.0), np.nan)
        out[name] = {"rms": _num(np.sqrt((x ** 2).mean())), "mean": _num(np.sqrt((m ** 2).mean())),
                     "std": _num(np.sqrt((sd ** 2).mean())),
                     "snr": _num(np.nanmean(snr)) if np.isfinite(snr).any() else None}
    return out


def _pre_squash_stats(u: np.ndarray, kind: str, thr: float, groups: dict[str, slice]) -> dict[str, Any]:
    """u (B, A) of one agent -> {kind, threshold, mean_abs: {group}, frac_over: {group}}."""
    au = np.abs(u)
    mean_abs = {g: (_num(au[:, sl].mean()) if au[:, sl].size else None) for g, sl in groups.items()}
    over = {g: (_num((au[:, sl] > thr).mean()) if au[:, sl].size else None) for g, sl in groups.items()}
    out = {"kind": kind, "threshold": thr, "mean_abs": {"overall": _num(au.mean()), **mean_abs},
           "frac_over": {"overall": _num((au > thr).mean()), **over}, "frac_at_clip": None}
    if kind == "x0":  # the chain's last step returns the clipped x^_0 when hp.clip_denoised: at +-1, no gradient
        at = au >= SATURATED
        out["frac_at_clip"] = {"overall": _num(at.mean()),
                               **{g: (_num(at[:, sl].mean()) if at[:, sl].size else None) for g, sl in groups.items()}}
    return out


def _mean_tree(items: list):
    """The mean over agents of dicts of the same shape (None entries left out; None if all are)."""
    first = next((x for x in items if x is not None), None)
    if isinstance(first, dict):
        return {k: _mean_tree([x.get(k) if x is not None else None for x in items]) for k in first}
    if isinstance(first, str):
        return first
    if isinstance(first, list):  # per-agent lists (beam_gap's hover points) have no mean
        return None
    vals = [float(x) for x in items if x is not None]
    return _num(np.mean(vals)) if vals else None


def action_stats(spec, agent, episodes: int = 3, seeds: Sequence | None = None) -> dict[str, Any]:
    """Saturation of the greedy actions over held-out episodes, all agents and slots together:
    {"saturated": fraction of entries with |a| >= 0.999, "saturated_by_group": {"W", "theta", "speed",
    "yaw"} (None for a group the action does not have)}.

    ``seeds``: the environment seeds, one entry per episode, each an int (every agent) or K ints; it
    sets the number of episodes (``episodes`` is then ignored). Default: 2_000_003 + 1000 seed_k + e.
    ``agent`` None (or the random method's `RandomAgent`) rolls uniform random actions."""
    if seeds is None:
        env_seeds = _held_out_seeds(spec, episodes)
    else:
        env_seeds = [[int(s)] * spec.K if np.ndim(s) == 0 else [int(x) for x in s] for s in seeds]
    ro = _rollouts(spec, agent, env_seeds)
    sat = saturation(ro["act"], action_groups(spec))
    return {"saturated": sat.pop("overall"), "saturated_by_group": sat}


def beam_gap(spec, ro: dict[str, Any], env_seeds: Sequence[Sequence[int]],
             every: int) -> tuple[list[dict | None], dict[str, np.ndarray] | None]:
    """Section 5 of the module docstring, per agent: the greedy episodes' beam reward against ao-hover's
    per-slot solver with LoS knowledge (`solvers.convex.trajectories.solve_slot`), at every ``every``-th
    slot (t = 0, every, 2 every, ...). Each sampled slot is rebuilt from the episode's own draws
    (`solvers.convex.bounds.episode_draws`) at the position where the environment scored it; three
    beams are scored on that very slot:
        agent       the agent's own (W, theta) (its rate and G equal the environment's: "check_err")
        at_agent    the LoS solver's beam for the agent's position and the observed users
        at_hover    the LoS solver's beam at ao-hover's point (`hover_point`), scored on the slot's draw
                    rebuilt there: what the beam earns where ao-hover (LoS) parks
    Each {rate, gain_db, r_beam} is a mean over the sampled slots; r_beam = zeta1 eta1 R + zeta2 eta2 G'.
    at_agent - agent is what the agent's beam loses where it flies; at_hover - at_agent what its
    positions lose. Returns (rows, arrays): one row per agent (None for an action without a beam, the
    flight-only hybrid, and then arrays None) and arrays {"obs" (K, n, S), "agent" (K, n, A), "solver"
    (K, n, A)}: the sampled states, the agent's actions and the solver's beam with the agent's own
    flight entries, for the critic's view of both (`diagnose`)."""
    from moisac.mdp import decode_action, encode_action
    from solvers.convex.bounds import episode_draws, users_from_obs
    from solvers.convex.slot import SlotWeights, slot_from_scenario
    from solvers.convex.trajectories import EpisodeConfig, hover_point, solve_slot

    if spec.action_mode != "full":
        return [None] * spec.K, None
    cfg, out = EpisodeConfig(), []
    s_at, a_agent, a_sol = [], [], []  # (K, n, ...): the sampled states, the agent's and the solver's actions
    E, T = ro["act"].shape[:2]
    ts = list(range(0, T, every))
    for k, sc in enumerate(spec.scenarios):
        w = SlotWeights.of(sc)
        score = lambda slot, W, th: (slot.rate(W, th), slot.gain(W, th))  # noqa: E731
        acc: dict[str, list] = {"agent": [], "at_agent": [], "at_hover": []}
        err, hovers = 0.0, []
        s_k, aa_k, as_k = [], [], []
        for e in range(E):
            draws = episode_draws(sc, int(env_seeds[e][k]))
            q_u0 = users_from_obs(sc, ro["obs"][e, 0, k])
            hp_xy = hover_point(sc, q_u0, cfg)
            q_h = np.array([hp_xy[0], hp_xy[1], sc.uav.altitude])
            hovers.append([float(hp_xy[0]), float(hp_xy[1])])
            sol_h = solve_slot(slot_from_scenario(sc, q_h, q_u=q_u0), w, cfg)
            warm = None
            for t in ts:
                q = ro["position"][e, t, k]
                full = slot_from_scenario(sc, q, nlos=draws["nlos"][t], q_u=draws["q_u"][t])
                W, th, _, _ = decode_action(ro["act"][e, t, k], sc.M, sc.N, sc.L, sc.bs.p_max, sc.uav.v_max)
                ra, ga = score(full, W, th)
                err = max(err, abs(float(ra) - ro["rate"][e, t, k]),
                          abs(10 * np.log10(max(float(ga), w.gain_floor)) - ro["gain_db"][e, t, k]))
                acc["agent"].append((ra, ga))
                warm = solve_slot(slot_from_scenario(sc, q, q_u=users_from_obs(sc, ro["obs"][e, t, k])), w, cfg, warm)
                acc["at_agent"].append(score(full, warm.best.W, warm.best.theta))
                a_s = encode_action(warm.best.W, warm.best.theta, np.zeros(()), np.zeros(()), sc.uav.v_max)
                a_s[-2:] = ro["act"][e, t, k][-2:]  # the agent's own flight entries: only the beam differs
                s_k.append(ro["obs"][e, t, k]), aa_k.append(ro["act"][e, t, k]), as_k.append(a_s)
                full_h = slot_from_scenario(sc, q_h, nlos=draws["nlos"][t], q_u=draws["q_u"][t])
                acc["at_hover"].append(score(full_h, sol_h.best.W, sol_h.best.theta))
        row: dict[str, Any] = {"slots": len(ts) * E, "every": int(every), "check_err": _num(err), "hover_point": hovers}
        for name, v in acc.items():
            r, g = np.array([x[0] for x in v], float), np.array([x[1] for x in v], float)
            row[name] = {"rate": _num(r.mean()), "gain_db": _num((10 * np.log10(np.maximum(g, w.gain_floor))).mean()),
                         "r_beam": _num(w.value(r, g).mean())}
        row["beam_loss"] = _num(row["at_agent"]["r_beam"] - row["agent"]["r_beam"])
        row["position_loss"] = _num(row["at_hover"]["r_beam"] - row["at_agent"]["r_beam"])
        out.append(row)
        s_at.append(s_k), a_agent.append(aa_k), a_sol.append(as_k)
    return out, {"obs": np.array(s_at), "agent": np.array(a_agent), "solver": np.array(a_sol)}


def diagnose(spec, agent, episodes: int = 3, beam_gap_every: int = 0) -> dict[str, Any]:
    """All the numbers of the module docstring for a trained (spec, agent), as plain JSON-ready values.

    Keys: "method", "algo", "actor" ("diffusion" | "mlp" | "gaussian"), "critic" ("mlp" | "split"),
    "actor_out", "action_mode", "K", "seeds", "episodes", "slots" (T), "gamma", "env_seeds" (per episode,
    K seeds), "groups" ({group: [start, stop)} of the action entries), "agents" (one dict per agent) and
    "mean" (their mean), "notes" (strings). Each agent's dict: "seed"; "q": {"all", "t0"}, each {q, mc,
    bias, rmse, corr, n}; "split": {beam_rmse, beam_r2, flight_bias, flight_rmse, flight_corr} or None;
    "grad": {group: {rms, mean, std, snr} or None}; "saturation": {overall, group...}; "pre_squash":
    {kind, threshold, mean_abs: {overall, group...}, frac_over: {...}, frac_at_clip: {...} (x0 only, else
    None)} or None; "behaviour": {return,
    rate, gain_db, energy, penalties}; "alpha" (SAC's temperature, else None). Undefined numbers are None.
    """
    if agent is None or not agent.learns:
        raise ValueError(f"method {spec.method!r} has no networks: nothing to diagnose")
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if beam_gap_every < 0:
        raise ValueError(f"beam_gap_every must be >= 0, got {beam_gap_every}")
    hp, K, T, gamma = spec.hp, spec.K, spec.scenarios[0].horizon.slots, spec.hp.gamma
    groups = action_groups(spec)
    env_seeds = _held_out_seeds(spec, episodes)
    ro = _rollouts(spec, agent, env_seeds, pre_squash=True)
    A = ro["act"].shape[-1]
    if groups["yaw"].stop != A:
        raise ValueError(f"the action has {A} entries, the layout of spec {groups['yaw'].stop}")
    G = np.stack([mc_returns(r, gamma) for r in ro["reward"]])  # (E, T, K)

    dt = resolve_dtype(spec.dtype)
    s = torch.as_tensor(_flat(ro["obs"]), dtype=dt, device=spec.device)  # (K, E T, S)
    a = torch.as_tensor(_flat(ro["act"]), dtype=dt, device=spec.device).requires_grad_(True)
    Q, parts_net = _critic(agent)
    with torch.enable_grad():
        q = Q(s, a)
        (dq_da,) = torch.autograd.grad(q.sum(), a)  # per state: the states are independent rows
    q = q.detach().cpu().double().numpy()  # statistics in float64
    dq_da = dq_da.cpu().double().numpy()
    parts = None
    if hasattr(parts_net, "parts"):
        with torch.no_grad():
            rb, c = parts_net.parts(s, a.detach())
        parts = rb.cpu().double().numpy(), c.cpu().double().numpy()

    Gf, rbeam = _flat(G), _flat(ro["r_beam"])
    t0 = np.arange(Gf.shape[1]) % T == 0  # the flattened order is (episode, slot)
    alpha = agent.log_alpha.detach().exp().cpu().numpy() if isinstance(agent, SAC) else None
    agents = []
    for k in range(K):
        row: dict[str, Any] = {"seed": int(spec.seeds[k]),
                               "q": {"all": _fit(q[k], Gf[k]), "t0": _fit(q[k][t0], Gf[k][t0])}}
        if parts is not None:
            rb_k, c_k = parts[0][k], parts[1][k]
            res, tot = ((rb_k - rbeam[k]) ** 2).sum(), ((rbeam[k] - rbeam[k].mean()) ** 2).sum()
            fl = _fit(c_k, Gf[k] - rbeam[k])
            row["split"] = {"beam_rmse": _num(np.sqrt(res / len(rb_k))),
                            "beam_r2": _num(1 - res / tot) if tot > 0 else None,
                            "flight_bias": fl["bias"], "flight_rmse": fl["rmse"], "flight_corr": fl["corr"]}
        else:
            row["split"] = None
        row["grad"] = _grad_stats(dq_da[k], groups)
        row["saturation"] = saturation(ro["act"][:, :, k], groups)
        row["pre_squash"] = (None if ro["raw"] is None else
                             _pre_squash_stats(_flat(ro["raw"])[k], ro["raw_kind"], ro["raw_threshold"], groups))
        per_episode = lambda x: _num(x[:, :, k].sum(1).mean())  # noqa: E731
        per_slot = lambda x: _num(x[:, :, k].mean())  # noqa: E731
        row["behaviour"] = {"return": per_episode(ro["reward"]), "rate": per_slot(ro["rate"]),
                            "gain_db": per_slot(ro["gain_db"]), "energy": per_slot(ro["energy"]),
                            "penalties": per_episode(ro["violation"])}
        row["alpha"] = _num(alpha[k]) if alpha is not None else None
        row["beam_gap"] = None
        agents.append(row)
    if beam_gap_every > 0:
        rows, arr = beam_gap(spec, ro, env_seeds, beam_gap_every)
        if arr is not None:  # the critic's view: Q at the agent's action and at the solver's beam, same flight
            with torch.no_grad():
                q_a, q_s = (Q(torch.as_tensor(arr["obs"], dtype=dt, device=spec.device),
                              torch.as_tensor(arr[x], dtype=dt, device=spec.device)).cpu().double().numpy()
                            for x in ("agent", "solver"))
            for k, gap in enumerate(rows):
                gap["critic"] = {"agent": _num(q_a[k].mean()), "solver": _num(q_s[k].mean()),
                                 "solver_minus_agent": _num((q_s[k] - q_a[k]).mean()),
                                 "prefers_solver": _num((q_s[k] > q_a[k]).mean())}
        for row, gap in zip(agents, rows):
            row["beam_gap"] = gap

    notes = []
    if isinstance(agent, SAC):
        notes.append("SAC: Q is the soft value min(q1, q2), which includes the discounted entropy bonus "
                     "-alpha log pi; the Monte-Carlo returns do not, so a positive bias is expected")
    if hp.algo != "sac" and hp.actor == "diffusion":
        notes.append(f"the diffusion actor is stochastic without exploration noise: its chain noise comes from "
                     f"streams seed + {ACTOR_NOISE}")
    if hp.algo != "sac" and hp.actor_out == "structured" and spec.action_mode == "full":
        notes.append("actor_out = structured: W is a unit direction and the phases and yaw wrap, so only the "
                     "speed has a bound to saturate against")
    if ro["raw"] is None:
        notes.append("the actor does not return its pre-squash values: that part is skipped")
    actor = "gaussian" if hp.algo == "sac" else hp.actor
    return {
        "method": spec.method, "algo": hp.algo, "actor": actor, "critic": hp.critic, "actor_out": hp.actor_out,
        "action_mode": spec.action_mode, "K": K, "seeds": [int(x) for x in spec.seeds], "episodes": int(episodes),
        "slots": int(T), "gamma": float(gamma), "env_seeds": env_seeds,
        "groups": {g: [sl.start, sl.stop] for g, sl in groups.items()},
        "agents": agents, "mean": {**_mean_tree(agents), "seed": None}, "notes": notes,
    }


# -- the text report -----------------------------------------------------------------------------------
def _get(d, path: Sequence[str]):
    for p in path:
        if d is None:
            return None
        d = d.get(p)
    return d


def _cell(x, width: int) -> str:
    if x is None:
        return f"{'-':>{width}}"
    return f"{x:>{width}.4g}"


def format_report(d: dict[str, Any]) -> str:
    """The dict of `diagnose` as a text table: one column per agent (by seed) and their mean."""
    cols = d["agents"] + [d["mean"]]
    w, lw = 11, 34
    head = f"{'':<{lw}}" + "".join(f"{'seed ' + str(a['seed']):>{w}}" for a in d["agents"]) + f"{'mean':>{w}}"
    lines = [f"moisac diagnose: {d['method']} ({d['algo']}, {d['actor']} actor, {d['critic']} critic, "
             f"action_mode {d['action_mode']}), K={d['K']} agent(s), {d['episodes']} held-out greedy episode(s) "
             f"of T={d['slots']} slots, gamma={d['gamma']:g}", head, "-" * len(head)]

    def section(title: str, rows: list[tuple[str, Sequence[str]]]) -> None:
        rows = [(lab, p) for lab, p in rows if any(_get(c, p) is not None for c in cols)]
        if not rows:
            return
        lines.append(title)
        for lab, p in rows:
            lines.append(f"  {lab:<{lw - 2}}" + "".join(_cell(_get(c, p), w) for c in cols))

    for where, what in (("all", "all slots"), ("t0", "t = 0")):
        section(f"Q(s, a) vs Monte-Carlo return G ({what})",
                [("mean Q", ("q", where, "q")), ("mean G", ("q", where, "mc")), ("bias Q - G", ("q", where, "bias")),
                 ("RMSE", ("q", where, "rmse")), ("corr(Q, G)", ("q", where, "corr"))])
    section("split critic: beam head r^ vs r_beam, flight head C vs G - r_beam",
            [("beam RMSE", ("split", "beam_rmse")), ("beam R^2", ("split", "beam_r2")),
             ("flight bias", ("split", "flight_bias")), ("flight RMSE", ("split", "flight_rmse")),
             ("flight corr", ("split", "flight_corr"))])
    section("dQ/da per entry: RMS", [(g, ("grad", g, "rms")) for g in GROUPS])
    section("dQ/da per entry: signal-to-noise |mean| / std over states", [(g, ("grad", g, "snr")) for g in GROUPS])
    section("saturation: fraction of entries |a| >= 0.999", [(g, ("saturation", g)) for g in ("overall", *GROUPS)])
    ps = next((a["pre_squash"] for a in d["agents"] if a["pre_squash"]), None)
    if ps:
        kind, thr = ps["kind"], ps["threshold"]
        by_group = lambda key: [(g, ("pre_squash", key, g)) for g in ("overall", *GROUPS)]  # noqa: E731
        section(f"pre-squash {kind}: mean |{kind}|", by_group("mean_abs"))
        section(f"pre-squash {kind}: fraction |{kind}| > {thr:g}", by_group("frac_over"))
        section(f"pre-squash {kind}: fraction |{kind}| >= 0.999 (at the chain's clip)", by_group("frac_at_clip"))
    section("SAC temperature", [("alpha", ("alpha",))])
    gap = [("agent", "agent"), ("at_agent", "LoS solver @ agent"), ("at_hover", "LoS solver @ hover")]
    bg = next((a["beam_gap"] for a in d["agents"] if a.get("beam_gap")), None)
    if bg:
        section(f"beam gap (every {bg['every']}th slot, {bg['slots']} slots): r_beam = zeta1 eta1 R + zeta2 eta2 G'",
                [(f"r_beam, {lab}", ("beam_gap", key, "r_beam")) for key, lab in gap]
                + [(f"rate, {lab}", ("beam_gap", key, "rate")) for key, lab in gap]
                + [(f"G dB, {lab}", ("beam_gap", key, "gain_db")) for key, lab in gap]
                + [("critic Q, agent", ("beam_gap", "critic", "agent")),
                   ("critic Q, LoS solver's beam", ("beam_gap", "critic", "solver")),
                   ("fraction Q prefers the solver's", ("beam_gap", "critic", "prefers_solver")),
                   ("beam loss (@ agent - agent)", ("beam_gap", "beam_loss")),
                   ("position loss (@ hover - @ agent)", ("beam_gap", "position_loss")),
                   ("check |rebuilt - environment|", ("beam_gap", "check_err"))])
    section("behaviour of the held-out greedy episodes (per episode / slot mean)",
            [("return", ("behaviour", "return")), ("rate bit/s/Hz", ("behaviour", "rate")),
             ("G dB", ("behaviour", "gain_db")), ("energy J/slot", ("behaviour", "energy")),
             ("penalties (boundary slots)", ("behaviour", "penalties"))])
    for n in d["notes"]:
        lines.append(f"note: {n}")
    return "\n".join(lines)
