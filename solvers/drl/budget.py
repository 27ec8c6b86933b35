"""What a DRL training job of K agents holds in memory, before any of it is allocated
(`moisac.budget`: the check and its message).

    networks    every weight of the agents' networks and their targets, plus a gradient and Adam's
                two moments for each trained one. Counted on the real classes: the agent is built once
                with K = 1 at widths 1, 2 and 3 (the count is a quadratic in the width), so a new layer
                is counted without a change here
    replay      K x buffer_size transitions: s, a, r, s', done, the beam reward, two priorities
    batches     one gradient step: K x batch_size samples through G + 1 actor passes (G diffusion
                steps; 1 for an MLP actor) and the critics, with the channel head's channels, forward
                and backward
    rows        the episodes.csv and eval.csv rows a run keeps (K x episodes Python dicts)
    environment `moisac.budget.environment_bytes`
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Mapping

import torch

from moisac.budget import Estimate, environment_bytes
from moisac.scenario import Scenario

from .common import HParams

__all__ = ["parameters", "memory_parts", "estimate"]

_BASE = object()  # a scenario field reset to the default scenario's size
ROW_BYTES = 1200  # one episodes.csv row as a Python dict of ~12 floats (CPython, measured order)


@functools.lru_cache(maxsize=256)
def _count(method: str, hp: HParams, shape: tuple[int, int, int], action_mode: str) -> tuple[int, int]:
    """(all weights, trained weights) of one agent of `method` with `hp`, on a scenario of `shape`."""
    from .agent import make_agent
    from .spec import make_spec

    sc = _shaped(*shape)
    # beam_weights = "zeta" and zeta_relabel add no weight and need a conditioned spec, which this one is not
    hp = dataclasses.replace(hp, beam_weights="learned", zeta_relabel=0.0)
    spec = dataclasses.replace(make_spec(method, 1, [0], scenario=sc, preset={}), hp=hp, action_mode=action_mode)
    act_dim = sc.action_dim if action_mode == "full" else 2
    with torch.random.fork_rng(devices=[]):
        agent = make_agent(spec, sc.obs_dim, act_dim, compiled=False)
    seen: dict[int, tuple[int, bool]] = {}  # storage -> (weights, trained): targets and frozen views once
    for v in vars(agent).values():
        tensors = (list(v.parameters()) if isinstance(v, torch.nn.Module)
                   else [v] if isinstance(v, torch.nn.Parameter) else [])
        for p in tensors:
            n, g = seen.get(p.untyped_storage().data_ptr(), (p.numel(), False))
            seen[p.untyped_storage().data_ptr()] = (n, g or p.requires_grad)
    total = sum(n for n, _ in seen.values())
    trained = sum(n for n, g in seen.values() if g)
    return total, trained


def parameters(method: str, hp: HParams, scenario: Scenario, action_mode: str = "full") -> tuple[float, float]:
    """(all weights, trained weights) of one agent at ``hp.hidden``: the quadratic through the counts
    at widths 1, 2 and 3 (exact for layers whose sizes are affine in the width), built with at most 3
    diffusion steps (the weights do not depend on G: the step enters through its sinusoidal embedding)."""
    shape = (scenario.M, scenario.N, scenario.L)
    out = []
    for i in range(2):
        y = [_count(method, dataclasses.replace(hp, hidden=h, update="eager", diffusion_steps=min(hp.diffusion_steps, 3)),
                    shape, action_mode)[i] for h in (1, 2, 3)]
        a = (y[2] - 2 * y[1] + y[0]) / 2
        b = y[1] - y[0] - 3 * a
        c = y[0] - a - b
        h = float(hp.hidden)
        out.append(a * h * h + b * h + c)
    return out[0], out[1]


def memory_parts(method: str, hp: HParams, scenario: Scenario, K: int, episodes: int, eval_episodes: int = 3,
                 dtype: str = "float32", action_mode: str = "full") -> dict[str, float]:
    """{part: bytes} of a job of K agents (module docstring)."""
    item = 8 if dtype == "float64" else 4
    act = scenario.action_dim if action_mode == "full" else 2
    obs = scenario.obs_dim + 3  # + zeta, for a weight-conditioned agent
    out: dict[str, float] = {}
    if method != "random":  # the random method has no networks, buffer or gradient steps
        allw, trained = parameters(method, hp, scenario, action_mode)
        out["networks and optimiser state"] = K * item * (allw + 3 * trained)
        basis = 4 if hp.zeta_relabel > 0 else 0  # the reward's terms kept for solvers.drl.relabel
        out["replay buffers"] = K * float(hp.buffer_size) * (item * (2 * obs + act + 4 + basis) + 8)
        G = hp.diffusion_steps if hp.actor == "diffusion" else 1
        M, N, L = scenario.M, scenario.N, scenario.L
        chan = 2 * (N * M + N * L + L * M) if hp.beam_head == "channel" else 0
        per_sample = (G + 1) * (4 * hp.hidden + 3 * act) + 12 * hp.hidden + 8 * chan + 4 * (obs + act)
        out["gradient-step batches"] = 3.0 * K * hp.batch_size * per_sample * item * max(1, hp.n_step)
    out["episode rows"] = 2.0 * K * episodes * ROW_BYTES  # episodes.csv and at most as many eval.csv rows
    out["environment"] = environment_bytes(scenario, K)
    return out


def estimate(method: str, hp: HParams, scenario: Scenario, K: int, episodes: int, *, names: Mapping[str, str],
             hp_set: Mapping[str, Any] | None = None, scenario_set: Mapping[str, Any] | None = None,
             eval_episodes: int = 3, dtype: str = "float32", action_mode: str = "full",
             what: str = "the run") -> Estimate:
    """An `Estimate` of a job, with the inputs the user set as its inputs: ``names`` maps "K" and
    "episodes" to the user's names for them ("--seeds", "--episodes"); ``hp_set`` and ``scenario_set``
    are the hyperparameters and scenario fields the user set (their names prefixed "hp." / as given)."""
    hp_set, scenario_set = dict(hp_set or {}), dict(scenario_set or {})
    base_hp, base_sc = HParams(), Scenario()
    inputs: dict[str, Any] = {names["K"]: K, names["episodes"]: episodes}
    defaults: dict[str, Any] = {names["K"]: 1, names["episodes"]: 1}
    for k in hp_set:
        inputs[f"hp.{k}"] = getattr(hp, k)
        defaults[f"hp.{k}"] = getattr(base_hp, k)
    for k, v in scenario_set.items():  # a scenario field at its default size: the base scenario's
        inputs[k], defaults[k] = v, _BASE

    def parts(vals: Mapping[str, Any]) -> dict[str, float]:
        h = dataclasses.replace(hp, **{k[3:]: v for k, v in vals.items() if k.startswith("hp.")})
        reset = [k for k in scenario_set if vals[k] is _BASE]
        sc = _reset(scenario, reset, base_sc) if reset else scenario
        return memory_parts(method, h, sc, int(vals[names["K"]]), int(vals[names["episodes"]]), eval_episodes,
                            dtype, action_mode)

    return Estimate(inputs, defaults, parts, what)


def _shaped(M: int, N: int, L: int) -> Scenario:
    """A valid scenario with M antennas, N users (distinct positions inside the default area) and an
    L x 1 IRS: only its sizes matter here."""
    return Scenario().with_overrides({"bs.antennas": M, "irs.lx": L, "irs.ly": 1,
                                      "users.positions": [[float(i % 200), float(i // 200), 0.0] for i in range(N)]})


def _reset(scenario: Scenario, fields: list[str], base: Scenario) -> Scenario:
    """`scenario` with the size of the named fields back at `base`'s (only the sizes matter here)."""
    M, N, L = scenario.M, scenario.N, scenario.L
    for f in fields:
        if f.endswith("bs.antennas"):
            M = base.M
        elif f.endswith(("irs.lx", "irs.ly")):
            L = base.L
        elif "users." in f:
            N = base.N
    return scenario if (M, N, L) == (scenario.M, scenario.N, scenario.L) else _shaped(M, N, L)
