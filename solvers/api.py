"""The one door between the application (the study runner, the CLI, the benchmarks) and the solvers.

``from solvers import api`` gives every public name of the method interface in one place:

* the contract (`solvers.registry`): `Method`, `Options`, `PerAgent`, `HP`, `REFERENCE_OPTIONS`, `Job`,
  `Result`, `InvalidResult`, `validate`, `run`, `REGISTRY` and its look-ups (`method`, `methods`,
  `family`, `conditioned`, `channel_knowledge`, `policy`, `units`), `CORE_CODE` and the conventions
  (`eval_seed`, `METRICS`, `EVAL_FIELDS`, `EPISODE_FIELDS`, `OBJECTIVES`);
* the method table (`solvers.methods`, imported here, so `REGISTRY` is full): `describe_methods`;
* the family adapters (`solvers.adapters`): `episodic`, `policy_episode`;
* what the CLI needs beyond `run` (below): `hp_docs`, `hp_help`, `load_run`, `export_policy`,
  `load_policy`, `evaluate_policy`, `diagnose`,
  `format_diagnosis`, `benchmark`, `check_device`, and names forwarded to the solvers on first use
  (`weights`, `hypervolume`, `expected_utility`, `non_dominated`, `best_for_weight`, `CheckpointError`,
  `TrainingDiverged`).

Nothing under solvers/ imports this module: the solvers get their settings from the adapters, which
read the contract (`solvers.registry`) only. Adding a method is one solver function and one
`register(Method(...))` (`solvers.methods`, docs/methods.md).
"""

from __future__ import annotations

import dataclasses
import importlib
import typing
from pathlib import Path
from typing import Any, Callable

from . import methods as _methods
from .adapters.episodic import Episode, episodic
from .adapters.heuristic import policy_episode
from .registry import (BATCHING, CORE_CODE, EPISODE_FIELDS, EVAL_FIELDS, EVAL_SEED_BASE, HP, METRICS, OBJECTIVES,
                       REFERENCE_OPTIONS, REGISTRY, InvalidResult, Job, Method, Options, PerAgent, Policy, Result,
                       Solve, channel_knowledge, conditioned, eval_seed, family, load_ref, method, methods, policy,
                       register, run, units, validate)

FAMILY_HELP = _methods.FAMILY_HELP
describe_methods = _methods.describe_methods

__all__ = ["REGISTRY", "Method", "Options", "PerAgent", "HP", "REFERENCE_OPTIONS", "BATCHING", "register", "method",
           "methods", "family", "conditioned", "channel_knowledge", "units", "Job", "Result", "InvalidResult", "run",
           "validate", "episodic", "Episode", "policy", "policy_episode", "Solve", "Policy",
           "describe_methods", "FAMILY_HELP", "hp_docs", "hp_help", "load_run", "export_policy", "load_policy",
           "evaluate_policy", "diagnose", "format_diagnosis",
           "benchmark", "check_device",
           "eval_seed", "EVAL_SEED_BASE", "METRICS", "EVAL_FIELDS", "EPISODE_FIELDS", "OBJECTIVES", "CORE_CODE",
           "METHODS", "REFERENCE", "weights", "hypervolume", "expected_utility", "non_dominated", "best_for_weight",
           "CheckpointError", "TrainingDiverged", "load_ref", "memory_estimate"]


def check_device(device: Any, name: str = "device") -> str:
    """`device` if torch can use it on this machine (cpu, cuda, cuda:N, mps); else ConfigError naming
    `name` (the CLI passes "--device"). See `solvers.drl.spec.check_device`."""
    from .drl.spec import check_device as check

    return check(device, name)


# ----------------------------------------------------------------------------------------------
# What the CLI and the runner need beyond `run`, through this module only
# ----------------------------------------------------------------------------------------------


def hp_docs() -> dict[str, str]:
    """{hyperparameter: its one-line doc} for every `HParams` field."""
    from .drl import common

    if hasattr(common, "hp_docs"):
        return common.hp_docs()
    return {f.name: "" for f in dataclasses.fields(common.HParams)}


def hp_help(width: int = 100) -> str:
    """A table of the DRL hyperparameters: name, type, default and meaning (``moisac train --list-hp``)."""
    from .drl import common

    if hasattr(common, "format_hp_help"):
        return common.format_hp_help(width)
    hints = typing.get_type_hints(common.HParams)
    return "\n".join(f"{f.name:<20} {getattr(hints[f.name], '__name__', str(hints[f.name])):<10} {f.default!r}"
                     for f in dataclasses.fields(common.HParams))


def load_run(run_dir: str | Path, device: str | None = None):
    """(spec, agent) of a run directory written by the DRL training loop (``moisac train``)."""
    from .drl.train import load_agent

    return load_agent(run_dir, device=device)


def export_policy(run_dir: str | Path, out: str | Path) -> dict[str, Any]:
    """Write a trained run's policy (its actors and spec, no critics, optimisers or replay) to `out`
    (`solvers.drl.export`); returns its header (format, method, K, seeds, episodes, bytes)."""
    from .drl.export import export_policy as _export

    return _export(run_dir, out)


def load_policy(path: str | Path, device: str | None = None):
    """(spec, agent) of a run directory or of an exported policy file (`solvers.drl.export.load_any`)."""
    from .drl.export import load_any

    return load_any(path, device=device)


def evaluate_policy(spec, agent, episodes: int | None = None, zeta=None) -> list[dict[str, Any]]:
    """One row per agent (seed): the mean over `episodes` greedy evaluation episodes (default: the
    run's own ``eval_episodes``; the runner's evaluation episodes and the final evaluation's noise
    streams, so a finished run's last eval.csv rows come back exactly) of return, rate, gain_db,
    energy, penalties and the per-slot bounds. ``zeta`` (three weights): every agent evaluated with
    reward.zeta = zeta (a weight-conditioned agent is shown it; the others' actions do not change, only
    the return's weights)."""
    from .drl import evaluation as ev

    n = int(episodes if episodes is not None else spec.eval_episodes)
    if zeta is not None:
        return ev.evaluate_weights(agent, spec, [tuple(zeta)], n)
    rows = ev.evaluate(agent, spec, n, ev.eval_gens(spec, spec.episodes))
    return [{k: v for k, v in r.items() if k != "episode"} for r in ev.mean_rows(rows, spec.episodes, spec.K, spec.seeds)]


def diagnose(spec, agent, episodes: int = 3, beam_gap_every: int = 0) -> dict[str, Any]:
    """A trained run's critic, action gradients and saturation, measured (`solvers.drl.diagnose`);
    ``beam_gap_every`` > 0 adds the beam gap against the per-slot LoS solver at every n-th slot."""
    from .drl.diagnose import diagnose as _diagnose

    return _diagnose(spec, agent, episodes=episodes, beam_gap_every=beam_gap_every)


def format_diagnosis(d: dict[str, Any]) -> str:
    from .drl.diagnose import format_report

    return format_report(d)


def memory_estimate(name: str, scenario, K: int, episodes: int, hp: dict[str, Any] | None = None, *,
                    names: dict[str, str], set_hp: typing.Iterable[str] = (), set_scenario: dict[str, Any] | None = None,
                    eval_episodes: int = 3, dtype: str = "float32", what: str = "the run"):
    """A `moisac.budget.Estimate` of a job of K runs of method `name`, before anything is built: for a
    DRL method its networks, optimiser state, replay buffers and batches (`solvers.drl.budget`), for
    the others the environment and the rows. ``hp``: the option values over the method's settings;
    ``names``: the user's names of "K" and "episodes"; ``set_hp``: the hyperparameters the user set
    ("hidden"), ``set_scenario``: {the scenario fields the user set, by the name they typed ("bs.antennas",
    "scenario.irs.lx"): value}; these are the candidates for the input that drives the estimate."""
    from moisac.budget import Estimate, environment_bytes

    m = method(name)
    hp = dict(hp or {})
    if m.family == "drl":
        from .drl.budget import estimate
        from .drl.common import HParams

        h = HParams().with_overrides({**m.settings, **hp})
        return estimate(name, h, scenario, int(K), int(episodes), names=names,
                        hp_set={k: hp[k] for k in set_hp if k in hp}, scenario_set=set_scenario,
                        eval_episodes=eval_episodes, dtype=dtype, action_mode=m.extra.get("action_mode", "full"),
                        what=what)

    def parts(v):
        k = int(v[names["K"]])
        return {"environment": environment_bytes(scenario, k), "episode rows": 1200.0 * k * eval_episodes}

    return Estimate({names["K"]: int(K)}, {names["K"]: 1}, parts, what)


BENCHMARKS = {"train": "solvers.drl.bench:run", "paper-cost": "solvers.drl.bench:paper_cost",
              "convex": "solvers.convex.bench:run", "pendulum": "solvers.drl.sanity:run",
              "sac-vs-sb3": "solvers.drl.sb3_compare:run", "learn": "solvers.drl.learn_bench:run"}


def benchmark(name: str) -> Callable:
    """The function behind ``python -m moisac.bench <name>`` for the solver benchmarks."""
    return load_ref(BENCHMARKS[name])


# Names forwarded to the solvers on first use (they import heavy packages: pymoo, torch).
_FORWARD = {"weights": "solvers.pareto.indicators", "hypervolume": "solvers.pareto.indicators",
            "expected_utility": "solvers.pareto.indicators", "non_dominated": "solvers.pareto.indicators",
            "best_for_weight": "solvers.pareto.indicators", "CheckpointError": "solvers.drl.train",
            "TrainingDiverged": "solvers.drl.train"}


def __getattr__(name: str) -> Any:
    if name == "METHODS":  # the registered names, now (a test may register one more)
        return tuple(REGISTRY)
    if name == "REFERENCE":
        return methods(family="reference")
    if name in _FORWARD:
        return getattr(importlib.import_module(_FORWARD[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | {"METHODS", "REFERENCE"} | set(_FORWARD))