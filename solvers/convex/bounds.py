"""Per-slot bounds to report beside any method's results, and the environment's channel draws.

* Sensing optimum (docs/model.md): ``G <= beta_br L^2 M P_max`` for every (W, theta)
  (`physics.sensing_gain_bound`), reached by `closed_forms.sensing_closed_form`.
* Sum-rate upper bound, interference-free with the best phases per user:
  ``SINR_n <= ||w_n||^2 g_n / sigma^2`` with ``g_n = max_theta ||h~_n(theta)||^2``, so
  ``R^U <= max_{sum q_n <= P} sum_n log2(1 + q_n g_n / sigma^2)`` (water-filling over users). H_br is rank
  one, so ``h~_n = h_bu_n^H + s_n sqrt(beta_br) alpha_b^H`` with ``s_n = sum_l conj(h_ru_nl) alpha_br_l e^{j theta_l}``,
  whose modulus reaches ``S_n = sum_l |h_ru_nl| |alpha_br_l|`` at any phase; hence exactly
  ``g_n = ||h_bu_n||^2 + beta_br M S_n^2 + 2 sqrt(beta_br) S_n |alpha_b^H h_bu_n|``. Each user may have its own
  phases in the bound, and nobody interferes: it is an upper bound, not an achievable point.

`episode_draws` reproduces what `moisac.env.IRSISACEnv(scenario).reset(seed=seed)` will draw in each
slot (the users' random-walk steps and the NLoS parts g_N), which do not depend on the actions; so
the full-channel bound of any method's episode (DRL included) follows from its positions alone.
"""

from __future__ import annotations

import numpy as np

from moisac import physics
from moisac.env import IRSISACEnv
from moisac.mdp import decode_observation
from moisac.scenario import Scenario

from .closed_forms import water_filling
from .slot import Slot, slot_from_scenario

__all__ = ["sensing_bound", "sum_rate_bound_slot", "sum_rate_bound", "episode_draws", "episode_bounds",
           "future_draws"]


def sensing_bound(scenario: Scenario, positions: np.ndarray) -> np.ndarray:
    """``beta_br L^2 M P_max`` (linear W) at UAV positions (T, 3) -> (T,)."""
    ch = physics.channels(scenario, np.asarray(positions, float), None)
    return physics.sensing_gain_bound(ch.beta_br, scenario.L, scenario.M, scenario.bs.p_max)


def best_channel_gain(slot: Slot) -> np.ndarray:
    """``g_n = max_theta ||h~_n(theta)||^2`` (..., N), closed form (module docstring)."""
    S = (np.abs(slot.h_ru) * np.abs(slot.alpha_br)[..., None, :]).sum(-1)  # (..., N)
    beta = np.asarray(slot.beta_br)[..., None]
    proj = np.abs((slot.h_bu @ slot.alpha_b.conj()[..., :, None])[..., 0])  # |alpha_b^H h_bu_n|
    hb = (np.abs(slot.h_bu) ** 2).sum(-1)
    return hb + beta * slot.M * S ** 2 + 2 * np.sqrt(beta) * S * proj


def sum_rate_bound_slot(slot: Slot) -> np.ndarray:
    """The interference-free, best-phase, water-filled sum-rate bound (module docstring) -> (...)."""
    g = best_channel_gain(slot) / slot.noise
    q = water_filling(g, slot.p_max)
    return np.log2(1 + q * g).sum(-1)


def sum_rate_bound(scenario: Scenario, positions: np.ndarray, nlos: np.ndarray | None = None,
                   q_u: np.ndarray | None = None) -> np.ndarray:
    """The sum-rate bound at UAV positions (T, 3); with ``nlos`` (T, N, M) for the realised channel,
    without it for the mean (LoS) channel. ``q_u`` (T, N, 3): the users (default: the scenario's)."""
    return sum_rate_bound_slot(slot_from_scenario(scenario, positions, nlos=nlos, q_u=q_u))


def future_draws(env: IRSISACEnv, q_u0: np.ndarray, slots: int | None = None) -> dict[str, np.ndarray]:
    """The users' positions (T, N, 3) and NLoS parts (T, N, M) the environment will draw in its next slots
    (from users at ``q_u0 (N, 3)``), read ahead without drawing: `moisac.mdp.BatchMDP.peek_draws`."""
    T = env.scenario.horizon.slots if slots is None else slots
    return env.mdp.peek_draws(0, T, q_u=q_u0)


def users_from_obs(scenario: Scenario, obs: np.ndarray) -> np.ndarray:
    """q_u (N, 3) from an observation [t/T, q_r, q_u.., q_g] (`moisac.mdp.decode_observation`)."""
    return decode_observation(obs, scenario)["q_u"]


def episode_draws(scenario: Scenario, seed: int) -> dict[str, np.ndarray]:
    """What ``IRSISACEnv(scenario).reset(seed=seed)`` followed by T steps draws: q_u (T, N, 3), nlos (T, N, M)."""
    env = IRSISACEnv(scenario)
    obs, _ = env.reset(seed=seed)
    return future_draws(env, users_from_obs(scenario, obs))


def episode_bounds(scenario: Scenario, seed: int, positions: np.ndarray,
                   channel_knowledge: str = "full") -> dict[str, np.ndarray]:
    """Per-slot bounds for an episode of seed ``seed`` that visited ``positions`` (T, 3) (the scored
    positions, i.e. the environment's info["position"] under evaluate_at="after_move"):
    ``gain_bound`` (linear), ``gain_bound_db`` and ``rate_bound`` (bit/s/Hz; on the realised channel for
    "full", on the mean channel for "los")."""
    positions = np.asarray(positions, float)
    gb = sensing_bound(scenario, positions)
    if channel_knowledge not in ("full", "los"):
        raise ValueError(f"channel_knowledge must be 'full' or 'los', got {channel_knowledge!r}")
    d = episode_draws(scenario, seed)
    T = len(positions)
    nlos = d["nlos"][:T] if channel_knowledge == "full" else None
    rb = sum_rate_bound(scenario, positions, nlos=nlos, q_u=d["q_u"][:T])
    return {"gain_bound": gb, "gain_bound_db": 10 * np.log10(gb), "rate_bound": rb}
