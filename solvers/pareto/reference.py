"""An independent reference front: NSGA-II/III over a 5-parameter episode policy (beyond the paper).

The problem
-----------
A decision vector ``x = (h_x, h_y, v_a, v_l, w)`` in

    [0, x_max] x [0, y_max] x [0, V_max] x [0, V_max] x [0, 1]

fixes a whole episode (`flight_actions`, `EpisodeProblem`):

* flight: straight from the start towards the loiter orbit around the hover point ``h = (h_x, h_y)`` at
  the approach speed ``v_a`` (the last step shortened so that it lands on the orbit), then round a
  regular polygon of ``n = loiter_sides`` vertices centred on ``h`` at the loiter speed ``v_l``
  (heading +2 pi / n per slot, circumradius ``R = v_l t_d / (2 sin(pi / n))``; ``v_l = 0`` is hovering
  on ``h``). Rotary-wing propulsion power P(v) is lowest at a nonzero speed (10.21 m/s for Table I:
  126.0 W against 168.5 W in hover), so hovering is not the energy optimum: circling a point is.
* beams: every slot, W and theta maximise the per-slot scalarisation
  ``f_w = w eta1 R^U + (1 - w) eta2 10 log10 G`` at the slot's position (`FlightOnlyVecEnv`'s fast
  solver with the scenario's zeta replaced by ``(w, 1 - w, 0)``; the energy weight does not enter W or
  theta). ``w`` is rounded to ``beam_levels`` evenly spaced levels, so the batched solver sees few
  distinct weights. This is a *weighted-sum* sweep of the slot trade-off parametrised by ``w`` (it finds
  the supported points of each slot's rate-gain front), not the SDR epsilon-constraint of
  `solvers.convex.ao`.

The three objectives of x are the episode means over the slots t and the env seeds e in S:

    F(x) = ( mean_{e,t} R^U_t,  mean_{e,t} 10 log10 G_t,  mean_{e,t} P(v_t) t_d )

(rate and gain maximised, energy minimised: `solvers.pareto.indicators`'s natural orientation), and
NSGA-II (or NSGA-III, das-dennis reference directions) from pymoo searches

    min_x  ( -F_rate(x), -F_gain(x), F_energy(x) ).

Every candidate is scored on the *search* episodes ``search_seed(seed, e) = 2_000_003 + 1000 seed + e``;
the final non-dominated set is re-evaluated on the evaluation episodes every method is measured on
(`solvers.api.eval_seed`), and filtered for dominance again, so the front is not reported on the
episodes it was optimised on. A population is evaluated as copies of ONE `FlightOnlyVecEnv`
(individuals x episodes), T batched steps.

Orbit inside the area (choice): the orbit's centre is ``h`` clipped to ``[R', x_max - R'] x [R', y_max - R']``,
``R' = R + 1 um`` (so the UAV never leaves the area and never pays the boundary penalty); it is ``h`` itself
unless ``h`` lies within R' (at most 39 m for V_max = 30, n = 8) of the boundary.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from pymoo.core.problem import Problem

from moisac.scenario import Scenario

from .indicators import non_dominated, to_minimisation

__all__ = ["ReferenceConfig", "EpisodeProblem", "reference_front", "flight_actions", "orbit", "rollout",
           "beam_level", "search_seed", "ALGORITHMS"]

ALGORITHMS = ("nsga2", "nsga3")
_KNOWLEDGE = ("full", "los")
_TOL = 1e-6  # m: a UAV this close to its orbit (radius) is on it
_MARGIN = 1e-6  # m: the orbit keeps this far from the boundary (a vertex on it would round outside)


def search_seed(seed: int, e: int) -> int:
    """Environment seed of search episode e for the run with seed `seed` (disjoint from `api.eval_seed`'s
    1_000_003 + 1000 seed + e for seed, e in [0, 1000))."""
    return 2_000_003 + 1000 * int(seed) + int(e)


@dataclass(frozen=True)
class ReferenceConfig:
    """Sizes of the search (defaults: the study's quick profile, ~60 s per seed for T = 20 on 2 cores)."""

    algorithm: str = "nsga2"  # "nsga2" | "nsga3" (das-dennis reference directions, <= pop_size of them)
    pop_size: int = 24
    generations: int = 20  # pymoo's n_gen: the initial population counts as generation 1
    train_episodes: int = 1  # search episodes each candidate is scored on
    beam_levels: int = 11  # w is rounded to this many evenly spaced levels in [0, 1]
    loiter_sides: int = 8  # vertices of the loiter polygon
    knowledge: str = "full"  # FlightOnlyVecEnv's channel knowledge: "full" or "los"

    def __post_init__(self):
        def integer(name, lo):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < lo:
                raise ValueError(f"ReferenceConfig.{name} must be an integer >= {lo}, got {v!r}")
        if self.algorithm not in ALGORITHMS:
            raise ValueError(f"ReferenceConfig.algorithm must be one of {ALGORITHMS}, got {self.algorithm!r}")
        if self.knowledge not in _KNOWLEDGE:
            raise ValueError(f"ReferenceConfig.knowledge must be one of {_KNOWLEDGE}, got {self.knowledge!r}")
        integer("pop_size", 4)
        integer("generations", 1)
        integer("train_episodes", 1)
        integer("beam_levels", 2)
        integer("loiter_sides", 3)


# -- the episode policy -----------------------------------------------------------------------------

def _bounds(scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    v = scenario.uav.v_max
    return np.zeros(5), np.array([scenario.geometry.x_max, scenario.geometry.y_max, v, v, 1.0])


def beam_level(w, levels: int) -> np.ndarray:
    """w in [0, 1] rounded to the nearest of ``levels`` evenly spaced levels 0, 1/(levels-1), ..., 1."""
    n = levels - 1
    return np.round(np.clip(np.asarray(w, float), 0.0, 1.0) * n) / n


def orbit(params, scenario: Scenario, sides: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """(centre (K, 2), circumradius R (K,)) of the loiter polygon of each decision vector (K, 5):
    ``R = v_l t_d / (2 sin(pi / sides))`` (a side is one slot at v_l) and the centre is the hover point
    clipped to ``[R', x_max - R'] x [R', y_max - R']``, ``R' = R + 1e-6 m`` (so that rounding never puts
    a vertex outside the area; the area's middle if the orbit does not fit)."""
    p = np.atleast_2d(np.asarray(params, float))
    R = p[:, 3] * scenario.horizon.slot_duration / (2.0 * np.sin(np.pi / sides))
    area = np.array([scenario.geometry.x_max, scenario.geometry.y_max])
    lo = np.minimum(R[:, None] + _MARGIN, area / 2)
    return np.clip(p[:, :2], lo, area - lo), R


def flight_actions(params, position, scenario: Scenario, sides: int = 8) -> np.ndarray:
    """Flight actions (K, 2) in [-1, 1] (FlightOnlyVecEnv's (speed, yaw) encoding) of the episode policy
    (module docstring) for decision vectors params (K, 5) at UAV positions (K, 2 or 3).

    A pure function of the position (no memory): a UAV within 1e-6 m of its orbit (distance R from the
    centre) flies to the next vertex counter-clockwise at v_l; otherwise it flies radially to the orbit's
    entry point ``centre + R u`` (u: the unit vector from the centre to the UAV; +x at the centre) at
    ``min(v_a, distance / t_d)``. With v_l = 0 the orbit is the centre, so the UAV stays put there."""
    p = np.atleast_2d(np.asarray(params, float))
    q = np.atleast_2d(np.asarray(position, float))[:, :2]
    if p.shape[1] != 5 or len(q) != len(p):
        raise ValueError(f"params must be (K, 5) and position (K, 2|3); got {p.shape} and {q.shape}")
    t_d, v_max = scenario.horizon.slot_duration, scenario.uav.v_max
    centre, R = orbit(p, scenario, sides)
    d = q - centre
    r = np.hypot(d[:, 0], d[:, 1])
    phi = np.where(r > 0, np.arctan2(d[:, 1], d[:, 0]), 0.0)
    on = np.abs(r - R) <= _TOL
    entry = centre + R[:, None] * np.stack([np.cos(phi), np.sin(phi)], axis=-1)
    gap = entry - q
    dist = np.hypot(gap[:, 0], gap[:, 1])
    v = np.where(on, p[:, 3], np.minimum(p[:, 2], dist / t_d))
    yaw = np.where(on, phi + np.pi / 2 + np.pi / sides,  # the chord to the vertex at phi + 2 pi / sides
                   np.arctan2(gap[:, 1], gap[:, 0]))
    yaw = np.mod(yaw + np.pi, 2 * np.pi) - np.pi
    v = np.clip(v, 0.0, v_max)
    return np.clip(np.stack([2.0 * v / v_max - 1.0, yaw / np.pi], axis=-1), -1.0, 1.0)


# -- evaluation -------------------------------------------------------------------------------------

def rollout(scenario: Scenario, params, seeds: Sequence[int], config: ReferenceConfig = ReferenceConfig()
            ) -> dict[str, np.ndarray]:
    """Run every decision vector (n, 5) on every env seed as copies of one FlightOnlyVecEnv (copy
    i * len(seeds) + e is vector i on seed e). Returns per-episode slot means (n, E) of "rate",
    "gain_db", "energy", the boundary "violations" count (n, E), and "positions" (n, E, T, 2)."""
    from solvers.convex.hybrid import FlightOnlyVecEnv  # heavy (cvxpy): import on use

    p = np.atleast_2d(np.asarray(params, float))
    seeds = [int(s) for s in seeds]
    n, E, T = len(p), len(seeds), scenario.horizon.slots
    if n == 0 or E == 0:
        raise ValueError("rollout needs at least one decision vector and one seed")
    p = p.copy()
    p[:, 4] = beam_level(p[:, 4], config.beam_levels)
    variants: dict[float, Scenario] = {}
    for w in np.unique(p[:, 4]):
        variants[float(w)] = scenario.with_overrides({"reward.zeta": [float(w), 1.0 - float(w), 0.0]})
    P = np.repeat(p, E, axis=0)  # (n E, 5)
    env = FlightOnlyVecEnv([variants[float(w)] for w in P[:, 4]], knowledge=config.knowledge)
    env.reset(seed=seeds * n)
    keys = ("rate", "gain_db", "energy", "violation")
    acc = {k: np.empty((T, n * E)) for k in keys}
    pos = np.empty((T, n * E, 2))
    for t in range(T):
        a = flight_actions(P, env.mdp.q_r, scenario, config.loiter_sides)
        _, _, _, _, info = env.step(a)
        for k in keys:
            acc[k][t] = info[k]
        pos[t] = info["position"][:, :2]
    env.close()
    out = {k: acc[k].mean(axis=0).reshape(n, E) for k in ("rate", "gain_db", "energy")}
    out["violations"] = acc["violation"].sum(axis=0).reshape(n, E)
    out["positions"] = pos.transpose(1, 0, 2).reshape(n, E, T, 2)
    return out


class EpisodeProblem(Problem):
    """pymoo Problem over x = (h_x, h_y, v_a, v_l, w) (module docstring); F in minimisation form
    (-rate, -gain_db, energy), each the mean over the slots and ``seeds``. A population is one rollout."""

    def __init__(self, scenario: Scenario, seeds: Sequence[int], config: ReferenceConfig = ReferenceConfig()):
        self.scenario, self.seeds, self.config = scenario, [int(s) for s in seeds], config
        if not self.seeds:
            raise ValueError("EpisodeProblem needs at least one env seed")
        self.n_candidates = 0  # decision vectors evaluated so far
        xl, xu = _bounds(scenario)
        super().__init__(n_var=5, n_obj=3, xl=xl, xu=xu)

    def objectives(self, X, seeds: Sequence[int] | None = None) -> np.ndarray:
        """Natural-orientation F (n, 3) = (rate, gain_db, energy) of X (n, 5), means over slots and seeds
        (default: the problem's)."""
        r = rollout(self.scenario, X, self.seeds if seeds is None else seeds, self.config)
        self.n_candidates += len(r["rate"])
        return np.stack([r["rate"].mean(1), r["gain_db"].mean(1), r["energy"].mean(1)], axis=-1)

    def _evaluate(self, x, out, *args, **kwargs):
        out["F"] = to_minimisation(self.objectives(x))


def _algorithm(config: ReferenceConfig):
    if config.algorithm == "nsga2":
        from pymoo.algorithms.moo.nsga2 import NSGA2

        return NSGA2(pop_size=config.pop_size)
    from pymoo.algorithms.moo.nsga3 import NSGA3
    from pymoo.util.ref_dirs import get_reference_directions

    p = 1  # the most das-dennis partitions with (p + 1)(p + 2)/2 <= pop_size directions
    while (p + 2) * (p + 3) // 2 <= config.pop_size:
        p += 1
    return NSGA3(ref_dirs=get_reference_directions("das-dennis", 3, n_partitions=p), pop_size=config.pop_size)


def reference_front(scenario: Scenario, seed: int, eval_seeds: Sequence[int],
                    config: ReferenceConfig = ReferenceConfig(), progress: bool = False) -> dict:
    """NSGA-II/III reference front of the episode policy (module docstring) on `scenario`.

    Searches on ``search_seed(seed, e)``, e < train_episodes (pymoo seeded with `seed`: deterministic),
    then re-evaluates the search's non-dominated set on `eval_seeds` and keeps its non-dominated rows.
    Returns {"F": (n, 3) natural (rate, gain_db, energy) on eval_seeds, "X": (n, 5) decision vectors (w
    at its rounded level), "F_search": (n, 3) their search objectives, "n_evals": candidate evaluations
    of the search, "search_seeds", "eval_seeds"}."""
    from pymoo.optimize import minimize

    eval_seeds = [int(s) for s in eval_seeds]
    if not eval_seeds:
        raise ValueError("reference_front needs at least one eval seed")
    search = [search_seed(seed, e) for e in range(config.train_episodes)]
    if set(search) & set(eval_seeds):
        raise ValueError(f"search seeds {search} overlap the eval seeds {eval_seeds}")
    from pymoo.core.callback import Callback
    from tqdm.auto import tqdm

    bar = tqdm(total=config.generations, desc=f"{config.algorithm} seed {seed}", unit="gen", disable=not progress,
               leave=False)

    class _Tick(Callback):  # one tick of the progress bar per generation
        def notify(self, algorithm):
            bar.update(1)

    problem = EpisodeProblem(scenario, search, config)
    try:
        res = minimize(problem, _algorithm(config), ("n_gen", config.generations), seed=int(seed),
                       callback=_Tick(), verbose=False)
    finally:
        bar.close()
    n_evals = int(res.algorithm.evaluator.n_eval)
    X = np.atleast_2d(np.asarray(res.X, float)).copy()
    X[:, 4] = beam_level(X[:, 4], config.beam_levels)
    F_search = np.atleast_2d(res.F) * np.array([-1.0, -1.0, 1.0])  # back to the natural orientation
    F = EpisodeProblem(scenario, eval_seeds, config).objectives(X)
    keep = non_dominated(F)
    return {"F": F[keep], "X": X[keep], "F_search": F_search[keep], "n_evals": n_evals,
            "search_seeds": search, "eval_seeds": eval_seeds}
