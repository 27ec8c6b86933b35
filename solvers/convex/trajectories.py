"""Trajectories for the per-slot convex baselines, run on the real environment.

A per-slot method does not plan, so the UAV is flown by a simple rule and every slot's (W, theta)
comes from the trade-off sweep `ao.tradeoff` for the zeta-weighted slot objective:

The flight rules (`FLIGHTS`; a convex method's registry record names its rule, ``extra["flight"]``,
and the adapter `solvers.adapters.convex` passes it to `run_episode`):

* ``ao-hover`` (rule "hover"): the best point of a coarse grid for the steady-state slot objective (mean / LoS
  channels; hovering costs the same energy everywhere, so only f matters), reached in a straight line
  at the least-power speed (`solvers.heuristic.min_power_speed`), then held.
* ``ao-greedy`` (rule "greedy"): each slot, the (speed, yaw) of a small grid that maximises the next slot's objective
  ``f + zeta3 eta3 E'(v) - PV [the move leaves the area]``.

Grid candidates are scored by a cheap proxy (`proxy_values`: the better of the closed-form sensing
optimum and WMMSE followed by element-wise phases for f, batched over candidates); the chosen point
gets the full sweep. Each episode steps ``moisac.env.IRSISACEnv(scenario)`` reset with ``seed``: the
chosen (W, theta, v, yaw) is encoded with `moisac.mdp.encode_action`, so the environment scores
it exactly as it scores a DRL action. Under ``mdp.evaluate_at="after_move"`` W and theta are solved for
the position after the move.

What the solver knows: ``channel_knowledge="full"``: the slot's actual channel, NLoS part included
(read ahead from a copy of the environment's generator, `bounds.future_draws`); ``"los"``: the mean
(LoS) channel at the observed positions only, like the paper's position-only DRL state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from moisac import physics
from moisac.env import IRSISACEnv
from moisac.mdp import decode_action, encode_action, energy_bounds, move_uav
from moisac.scenario import Scenario
from solvers.heuristic import min_power_speed

from .ao import TradeOff, tradeoff
from .bounds import future_draws, sensing_bound, sum_rate_bound, users_from_obs
from .closed_forms import sensing_closed_form, wmmse
from .irs_step import irs_elementwise_weighted
from .slot import Slot, SlotWeights, power, slot_from_scenario

__all__ = ["EpisodeConfig", "run_episode", "proxy_values", "hover_point", "solve_slot", "FLIGHTS"]

FLIGHTS = ("hover", "greedy")  # the flight rules implemented here; a convex method names its rule


def _flight(rule: str) -> str:
    """`rule` if it is one of `FLIGHTS`, else ValueError."""
    if rule not in FLIGHTS:
        raise ValueError(f"flight rule must be one of {list(FLIGHTS)}, got {rule!r}")
    return rule


@dataclass(frozen=True)
class EpisodeConfig:
    """Sizes of the per-slot solve and of the trajectory grids (defaults keep T = 100 episodes modest)."""

    taus: tuple[float, ...] = (0.5,)  # eps-constraint sweep, Gamma = tau SINR^rate (see ao.tradeoff)
    irs: str = "fast"  # IRS step inside the AO: "fast" (element-wise) or "sdr"
    max_iter: int = 2  # AO iterations per eps point
    polish: bool = True
    hover_grid: int = 7  # ao-hover: hover_grid x hover_grid candidate points over the area
    hover_top: int = 3  # ... of which the best `hover_top` by the proxy get the full sweep
    greedy_speeds: tuple[float, ...] | None = None  # ao-greedy speeds; default (v*, min(2 v*, V_max)), plus 0
    greedy_yaws: int = 8  # headings, evenly spaced


def proxy_values(slot: Slot, weights: SlotWeights) -> np.ndarray:
    """A cheap lower estimate of a slot's best f, batched over the leading dims of ``slot``: the better
    of the sensing closed form and (WMMSE, element-wise phases for f, WMMSE warm)."""
    Ws, ths = sensing_closed_form(slot)
    best = weights.value(slot.rate(Ws, ths), slot.gain(Ws, ths))
    if weights.rate > 0:
        W = wmmse(slot.H(ths), slot.p_max, slot.noise, max_iter=50, tol=1e-4).W
        th, _ = irs_elementwise_weighted(slot, W, ths, weights.rate, weights.gain_db, max_sweeps=2,
                                         gain_floor=weights.gain_floor)
        W2 = wmmse(slot.H(th), slot.p_max, slot.noise, W, max_iter=50, tol=1e-4).W
        for Wc in (W, W2):
            best = np.maximum(best, weights.value(slot.rate(Wc, th), slot.gain(Wc, th)))
    return best


def solve_slot(slot: Slot, weights: SlotWeights, cfg: EpisodeConfig, warm: TradeOff | None = None) -> TradeOff:
    """The per-slot solve of ao-hover and ao-greedy: `ao.tradeoff` with the sizes of ``cfg``, warm-started
    from ``warm`` (a previous slot's TradeOff) if given."""
    return tradeoff(slot, weights, taus=cfg.taus, irs=cfg.irs, max_iter=cfg.max_iter, warm=warm, polish=cfg.polish)


def hover_point(scenario: Scenario, q_u: np.ndarray, cfg: EpisodeConfig | None = None) -> np.ndarray:
    """ao-hover's point (x, y): the best of a coarse grid for the steady-state f on mean (LoS) channels."""
    cfg = cfg or EpisodeConfig()
    weights = SlotWeights.of(scenario)
    g = scenario.geometry
    xs, ys = np.linspace(0, g.x_max, cfg.hover_grid), np.linspace(0, g.y_max, cfg.hover_grid)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    q = np.stack([X.ravel(), Y.ravel(), np.full(X.size, scenario.uav.altitude)], -1)
    slots = slot_from_scenario(scenario, q, q_u=q_u)
    score = proxy_values(slots, weights)
    top = np.argsort(-score)[: max(cfg.hover_top, 1)]
    vals = [solve_slot(slots[int(k)], weights, cfg, None).best.value for k in top]
    return q[top[int(np.argmax(vals))], :2]


def run_episode(flight: str, scenario: Scenario, seed: int, channel_knowledge: str = "full",
                config: EpisodeConfig | None = None) -> dict[str, np.ndarray]:
    """One episode of flight rule `flight` ("hover": ``ao-hover``, "greedy": ``ao-greedy``; module
    docstring) on ``IRSISACEnv(scenario)`` reset with ``seed``. Returns per-slot arrays: position (T, 3), rate, gain, gain_db, energy, violation,
    reward (T,) and start (3,) as the DRL rollout, plus W (T, M, N), theta (T, L), speed, yaw, the
    solver's own prediction pred_rate / pred_gain / value (equal to the environment's numbers for "full"
    knowledge), and the per-slot bounds gain_bound (linear) and rate_bound (realised channel)."""
    flight = _flight(flight)
    if channel_knowledge not in ("full", "los"):
        raise ValueError(f"channel_knowledge must be 'full' or 'los', got {channel_knowledge!r}")
    cfg = config or EpisodeConfig()
    sc = scenario
    weights = SlotWeights.of(sc)
    w_energy = sc.reward.zeta[2] * sc.reward.eta[2]
    e_min, e_max = energy_bounds(sc.uav, sc.horizon.slot_duration)
    t_d, v_max = sc.horizon.slot_duration, sc.uav.v_max
    after = sc.mdp.evaluate_at == "after_move"
    v_star = min_power_speed(sc)

    env = IRSISACEnv(sc)
    obs, info0 = env.reset(seed=seed)
    q = np.asarray(info0["position"], float)
    draws = future_draws(env, users_from_obs(sc, obs))  # read ahead on a copy; used only for "full"
    T = sc.horizon.slots

    if flight == "hover":
        hover = hover_point(sc, users_from_obs(sc, obs), cfg)
    else:
        speeds = cfg.greedy_speeds if cfg.greedy_speeds is not None else (v_star, min(2 * v_star, v_max))
        yaws = np.arange(cfg.greedy_yaws) * (2 * np.pi / cfg.greedy_yaws) - np.pi
        cand_v = np.array([0.0] + [s for s in speeds for _ in yaws])
        cand_yaw = np.array([0.0] + [y for _ in speeds for y in yaws])
        cand_E = physics.propulsion_power(cand_v, sc.uav) * t_d
        cand_En = (e_max - cand_E) / (e_max - e_min)

    keys = ("position", "rate", "gain", "gain_db", "energy", "violation", "reward", "speed", "yaw",
            "pred_rate", "pred_gain", "value")
    out: dict[str, list] = {k: [] for k in keys}
    out["W"], out["theta"] = [], []
    warm: TradeOff | None = None
    cache: dict[tuple, TradeOff] = {}
    for t in range(T):
        q_u = draws["q_u"][t] if channel_knowledge == "full" else users_from_obs(sc, obs)
        nlos = draws["nlos"][t] if channel_knowledge == "full" else None
        if flight == "hover":
            delta = hover - q[:2]
            dist = float(np.hypot(*delta))
            v = min(v_star, dist / t_d)
            yaw = float(np.arctan2(delta[1], delta[0])) if dist > 0 else 0.0
        else:
            q_c, viol_c = move_uav(q, cand_v, cand_yaw, sc)
            q_e = q_c if after else np.broadcast_to(q, q_c.shape)
            score = proxy_values(slot_from_scenario(sc, q_e, nlos=nlos, q_u=q_u), weights)
            score = score + w_energy * cand_En - sc.reward.penalty * viol_c
            k = int(np.argmax(score))
            v, yaw = float(cand_v[k]), float(cand_yaw[k])
        # The environment decodes the encoded action: use its own (v, yaw) to place the scored slot.
        a_move = encode_action(np.ones((sc.M, sc.N)), np.zeros(sc.L), np.asarray(v), np.asarray(yaw), v_max)
        _, _, v_dec, yaw_dec = decode_action(a_move, sc.M, sc.N, sc.L, sc.bs.p_max, v_max)
        q_next, _ = move_uav(q, v_dec, yaw_dec, sc)
        q_eval = q_next if after else q
        key = (channel_knowledge, tuple(np.round(q_eval, 9)), tuple(np.round(q_u, 9).ravel()))
        if channel_knowledge == "los" and key in cache:
            sol = cache[key]
        else:
            sol = solve_slot(slot_from_scenario(sc, q_eval, nlos=nlos, q_u=q_u), weights, cfg, warm)
            if channel_knowledge == "los":
                cache[key] = sol
        warm = sol
        best = sol.best
        a = encode_action(best.W, best.theta, np.asarray(v), np.asarray(yaw), v_max)
        obs, r, _, _, info = env.step(a)
        q = np.asarray(info["position"], float)
        for k in ("position", "rate", "gain", "gain_db", "energy", "violation", "speed", "yaw"):
            out[k].append(info[k])
        out["reward"].append(r)
        out["pred_rate"].append(best.rate)
        out["pred_gain"].append(best.gain)
        out["value"].append(best.value)
        out["W"].append(best.W)
        out["theta"].append(best.theta)
    res = {k: np.array(v) for k, v in out.items()}
    res["violation"] = res["violation"].astype(bool)
    res["start"] = np.asarray(info0["position"], float)
    scored = res["position"] if after else np.vstack([res["start"][None], res["position"][:-1]])
    res["gain_bound"] = sensing_bound(sc, scored)
    res["rate_bound"] = sum_rate_bound(sc, scored, nlos=draws["nlos"], q_u=draws["q_u"])
    res["power"] = power(res["W"])
    return res
