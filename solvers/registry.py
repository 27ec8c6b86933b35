"""The contract between the study runner (or the CLI) and every solver family: its types, the result
check and the registry they fill. No method is defined here (the table is `solvers.methods`) and no
solver is imported, so this module, which enters every method's cache key (`CORE_CODE`), changes only
when the contract does, not when a method is added.

``REGISTRY`` holds one `Method` record per method: its name and family, how figures draw it (label,
colour, marker, line style), what it is (does it learn, does it run the training loop, does one run
answer every weight), its options type (`HParams` for DRL, `ReferenceConfig` for NSGA, none otherwise)
with the fields that may differ between the agents of one batched job, the code modules whose source
enters its cache key, and the function that runs it. The study schema, the expansion into runs and
their cache keys, the executors, the results tables, the figures and the CLI help read this table and
nothing else about methods, so a method known to one of them is known to all of them.

A `Job` names a method, K scenario/seed pairs and a budget; ``run(job, out)`` trains (DRL) or simply
evaluates (per-slot convex baselines, closed-form heuristics, the NSGA reference) and returns a
`Result`, validated here:

* ``eval``: one row per run k (agent k, seed k) with `EVAL_FIELDS`: "episode", "agent", "seed" and the
  metrics ``return, rate, gain_db, energy, penalties, rate_bound, gain_bound_db`` (means over the
  evaluation episodes; penalties per episode). rate_bound and gain_bound_db are the per-slot upper
  bounds at the positions the method flew (`solvers.convex.bounds`), so a table can say "method X
  reaches Y% of the per-slot bound". rate, gain_db and energy are finite; a metric a method cannot
  measure is NaN (an NSGA pick has no return), never infinite.
* ``episodes``: the training rows (`EPISODE_FIELDS`), empty for methods that do not train.
* ``eval_curve``: the evaluations during training (`EVAL_FIELDS` rows), empty for methods that do
  not train.
* ``fronts``: the reference family's front per run (a list of (rate, gain_db, energy)), else None.
* ``trajectories``: when the job asks for them (``Job.trajectory``), per run the UAV positions
  (T + 1, 3) of evaluation episode 0 (start, then after each slot), or None for a method that flies no
  single path per run (a weight-conditioned agent, a front); None when not asked.
* ``elapsed_s``: the wall-clock seconds the job has cost, counted by a solver that resumes across
  processes (DRL: this call's time, training and the evaluation after it, plus the training time of the
  earlier attempts, which its checkpoint carries), so a resumed job reports its whole cost; None for a
  solver that does not resume (its caller's clock is then the whole cost). Bookkeeping only: it enters
  no key and no number of the job.

Two kinds of method answer for a whole set of weights at once (`Method.answers_all_weights`, `units`):
the weight-conditioned DRL preset and the NSGA reference family (`solvers.adapters`).

Every method is evaluated on the same fresh episodes: agent k with seed s sees the environment seeds
``eval_seed(s, e) = 1_000_003 + 1000 s + e``, e = 0..eval_episodes-1 (`solvers.conventions`). A figure
never needs to know the family of a method.
"""

from __future__ import annotations

import dataclasses
import importlib
import math
import re
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from moisac.scenario import ConfigError, Scenario, coerce

from .conventions import EPISODE_FIELDS, EVAL_FIELDS, EVAL_SEED_BASE, METRICS, eval_seed

__all__ = ["REGISTRY", "Method", "Options", "PerAgent", "HP", "REFERENCE_OPTIONS", "BATCHING", "register", "method",
           "methods", "family", "conditioned", "channel_knowledge", "policy", "units", "Job", "Result",
           "InvalidResult", "run", "validate", "eval_seed", "EVAL_SEED_BASE", "METRICS", "EVAL_FIELDS",
           "EPISODE_FIELDS", "OBJECTIVES", "CORE_CODE", "load_ref"]


def load_ref(ref: str | Callable) -> Any:
    """An object named "package.module:attribute" (imported on first use), or the object itself."""
    if not isinstance(ref, str):
        return ref
    mod, _, attr = ref.partition(":")
    return getattr(importlib.import_module(mod), attr)


# ----------------------------------------------------------------------------------------------
# Options types: what a study's [hp] or [reference] table sets, validated by the type itself
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PerAgent:
    """Option fields that may differ between the agents of one batched job.

    ``sweep`` is the study's sweep key (``lr = [1e-3, [1e-4, 2e-4]]``: one value or one per field),
    ``job`` the `Job` field that carries one value per agent, ``fields`` the option fields it sets."""

    sweep: str
    job: str
    fields: tuple[str, ...]


@dataclass(frozen=True)
class Options:
    """A method's options type, as the study file, the cache key and the `Job` see it.

    ``name`` is the study table (``[hp]``), the prefix of its sweep keys (``hp.hidden``, when
    ``sweep``), the field of the cache key that holds every resolved field, and what `Job.hp` carries.
    ``type`` is the dataclass ("module:Class", imported on first use); it validates itself: through
    ``with_overrides(values, prefix)`` if it has one (`HParams`), else its constructor (a ValueError
    naming the field becomes a `ConfigError`). ``locked`` fields are set by the runner, not the study
    (the NSGA algorithm is the method; its channel knowledge is ``run.knowledge``); ``from_run`` are
    those taken from the run's settings."""

    name: str
    type: str
    sweep: bool = False
    per_agent: tuple[PerAgent, ...] = ()
    locked: tuple[str, ...] = ()
    from_run: tuple[str, ...] = ()

    def cls(self) -> type:
        return load_ref(self.type)

    def hints(self) -> dict[str, Any]:
        """Type of every field a study may set."""
        return {k: v for k, v in typing.get_type_hints(self.cls()).items() if k not in self.locked}

    def build(self, values: Mapping[str, Any], prefix: str | None = None) -> Any:
        """An instance with `values` over the defaults; a bad name or value is a ConfigError naming
        ``<prefix>.<field>``."""
        prefix = prefix or self.name
        cls = self.cls()
        if hasattr(cls, "with_overrides"):
            return cls().with_overrides(dict(values), prefix=prefix)
        hints = typing.get_type_hints(cls)
        vals = {}
        for k, v in values.items():
            if k not in hints:
                raise ConfigError(f"{prefix}.{k}", v, f"one of the fields {sorted(self.hints())}")
            vals[k] = coerce(f"{prefix}.{k}", v, hints[k])
        try:
            return cls(**vals)
        except (TypeError, ValueError) as e:
            raise _config_error(e, vals, prefix) from None

    def resolve(self, values: Mapping[str, Any], prefix: str | None = None) -> dict[str, Any]:
        """Every field, after `values` (validated): what the cache key hashes and `Job.hp` carries."""
        return dataclasses.asdict(self.build(values, prefix))

    def check(self, table: Mapping[str, Any], prefix: str | None = None) -> dict[str, Any]:
        """A study's table of this type: each name known and not `locked`, each value of its type and
        valid on its own (the type's own checks); returns the values, coerced."""
        prefix = prefix or self.name
        for k, v in table.items():
            if k in self.locked:
                raise ConfigError(f"{prefix}.{k}", v, f"one of the fields a study sets, {sorted(self.hints())} "
                                                      f"({k} is set by the method or the run)")
        inst = self.build(table, prefix)
        return {k: getattr(inst, k) for k in table}

    def for_run(self, settings: Mapping[str, Any], study: Mapping[str, Any], point: Mapping[str, Any],
                run: Mapping[str, Any]) -> dict[str, Any]:
        """Every field of one run: the method's own settings, then the study's table, then the sweep
        point (``<name>.<field>`` keys and the per-agent sweep keys), then the run's settings."""
        vals = {**settings, **study}
        if self.sweep:
            pfx = self.name + "."
            vals.update({k[len(pfx):]: v for k, v in point.items() if k.startswith(pfx)})
        for pa in self.per_agent:
            if pa.sweep in point:
                v = point[pa.sweep]
                vals.update(zip(pa.fields, v) if len(pa.fields) > 1 else [(pa.fields[0], v)])
        vals.update({k: run[k] for k in self.from_run})
        return self.resolve(vals)

    def sweep_value(self, pa: PerAgent, v: Any, key: str) -> Any:
        """A per-agent sweep value, checked: one value per field (a list), or one value for all of them;
        returned as the list of the field values (one field: the value itself)."""
        hints = typing.get_type_hints(self.cls())
        n = len(pa.fields)
        if n > 1:
            vals = (coerce(key, v, tuple[(hints[pa.fields[0]],) * n]) if isinstance(v, list)
                    else (coerce(key, v, hints[pa.fields[0]]),) * n)
        else:
            vals = (coerce(key, v, hints[pa.fields[0]]),)
        try:
            self.build(dict(zip(pa.fields, vals)))
        except ConfigError as e:
            alt = f" (or a list of {n}: {', '.join(pa.fields)})" if n > 1 else ""
            raise ConfigError(key, v, f"{e.expected}{alt}") from None
        return list(vals) if n > 1 else vals[0]


def _config_error(e: Exception, values: Mapping[str, Any], prefix: str) -> ConfigError:
    """A constructor's ValueError ("X.field must be <expected>, got v") as a ConfigError on that field."""
    msg = str(e)
    name = next((k for k in values if re.search(rf"\b{re.escape(k)}\b", msg)), None)
    m = re.search(r"must be (.+?), got", msg)
    return ConfigError(f"{prefix}.{name}" if name else prefix, values.get(name) if name else dict(values),
                       m.group(1) if m else msg)


HP = Options("hp", "solvers.drl.common:HParams", sweep=True,
             per_agent=(PerAgent("lr", "lrs", ("actor_lr", "critic_lr")), PerAgent("schedule", "schedules", ("schedule",))))
REFERENCE_OPTIONS = Options("reference", "solvers.pareto.reference:ReferenceConfig", locked=("algorithm", "knowledge"),
                            from_run=("knowledge",))


# ----------------------------------------------------------------------------------------------
# Jobs and results
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Job:
    """K runs of one method that can go as one batch (same scenario shape)."""

    method: str
    scenarios: tuple[Scenario, ...]
    seeds: tuple[int, ...]
    episodes: int = 0  # training episodes; ignored by methods that do not train
    hp: dict[str, Any] = field(default_factory=dict)  # the method's options (HParams or ReferenceConfig fields)
    eval_episodes: int = 3
    eval_every: int = 0
    lrs: tuple[tuple[float, float], ...] | None = None  # per-agent fields (`Options.per_agent`)
    schedules: tuple[str, ...] | None = None
    knowledge: str = "full"  # convex baselines, NSGA: "full" slot channels or "los" (what a position-only agent knows)
    device: str = "cpu"
    trajectory: bool = False  # also return the UAV path of evaluation episode 0 of every run
    checkpoint_every: int = 10  # DRL: episodes between checkpoints
    dtype: str = "float32"  # DRL: torch dtype
    resume: bool = True  # DRL: resume from a checkpoint in `out` (False: start afresh)

    def __post_init__(self) -> None:
        """Counts and seeds checked at the boundary (ConfigError naming the field), before a solver
        writes anything: seeds >= 0, eval_episodes >= 1, episodes >= 1 for a method that trains (0, the
        default, for one that does not), eval_every >= 0, checkpoint_every >= 1."""
        def count(name: str, v: Any, low: int) -> None:
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
                raise ConfigError(name, v, f"an integer >= {low}")

        for k, s in enumerate(self.seeds):
            count(f"seeds[{k}]" if len(self.seeds) > 1 else "seeds", s, 0)
        count("eval_episodes", self.eval_episodes, 1)
        count("eval_every", self.eval_every, 0)
        count("checkpoint_every", self.checkpoint_every, 1)
        trains = self.method in REGISTRY and REGISTRY[self.method].trains
        count("episodes", self.episodes, 1 if trains else 0)

    @property
    def K(self) -> int:
        return len(self.seeds)


Rows = list[dict[str, Any]]
Path3 = list[list[float]]


@dataclass(frozen=True)
class Result:
    """What `run` returns (module docstring); `validate` checks it against its job."""

    eval: Rows
    episodes: Rows = field(default_factory=list)
    eval_curve: Rows = field(default_factory=list)
    fronts: list[Path3] | None = None
    trajectories: list[Path3 | None] | None = None
    elapsed_s: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """Plain data (what the study runner stores in a job's job.json, with elapsed_s as its wall_s)."""
        return {"episodes": self.episodes, "eval": self.eval, "eval_curve": self.eval_curve,
                "trajectories": self.trajectories, "fronts": self.fronts, "elapsed_s": self.elapsed_s}


class InvalidResult(RuntimeError):
    """A solver returned a result that breaks the `Result` contract (a bug in the solver)."""


OBJECTIVES = ("rate", "gain_db", "energy")  # finite in every evaluation row (as solvers.pareto.OBJECTIVES)


def _finite_or_nan(v: Any) -> bool:
    return isinstance(v, (int, float, np.floating, np.integer)) and not isinstance(v, bool) and not math.isinf(v)


def validate(res: Result, job: Job) -> Result:
    """`res` if it keeps the contract of the module docstring for `job`; InvalidResult otherwise."""
    who = f"{job.method} (job of {job.K} run(s))"

    def bad(what: str) -> InvalidResult:
        return InvalidResult(f"{who}: {what}")

    if not isinstance(res, Result):
        raise bad(f"returned {type(res).__name__}, not a solvers.registry.Result")

    def rows(name: str, rs: Rows, cols: Sequence[str], finite: Sequence[str]) -> None:
        for i, r in enumerate(rs):
            missing = [c for c in cols if c not in r]
            if missing:
                raise bad(f"{name}[{i}] lacks {missing}")
            if not (isinstance(r["agent"], (int, np.integer)) and 0 <= r["agent"] < job.K):
                raise bad(f"{name}[{i}]: agent {r['agent']!r} is not one of 0..{job.K - 1}")
            for c in cols[3:]:
                if not _finite_or_nan(r[c]) or (c in finite and math.isnan(r[c])):
                    raise bad(f"{name}[{i}].{c} = {r[c]!r}: expected a finite number"
                              + ("" if c in finite else " or NaN"))

    if len(res.eval) != job.K:
        raise bad(f"{len(res.eval)} evaluation rows, expected one per run ({job.K})")
    rows("eval", res.eval, EVAL_FIELDS, OBJECTIVES)
    for k, r in enumerate(res.eval):
        if r["agent"] != k or int(r["seed"]) != int(job.seeds[k]):
            raise bad(f"eval[{k}] is agent {r['agent']} seed {r['seed']}, expected agent {k} seed {job.seeds[k]}")
    rows("episodes", res.episodes, EPISODE_FIELDS, ("return", "rate", "gain_db", "energy"))
    rows("eval_curve", res.eval_curve, EVAL_FIELDS, OBJECTIVES)
    if res.fronts is not None:
        if len(res.fronts) != job.K:
            raise bad(f"{len(res.fronts)} fronts, expected one per run ({job.K})")
        for k, F in enumerate(res.fronts):
            A = np.asarray(F, float)
            if A.ndim != 2 or A.shape[0] < 1 or A.shape[1] != 3 or not np.isfinite(A).all():
                raise bad(f"fronts[{k}]: expected a non-empty list of finite (rate, gain_db, energy)")
    if res.elapsed_s is not None and not (_finite_or_nan(res.elapsed_s) and res.elapsed_s >= 0):
        raise bad(f"elapsed_s = {res.elapsed_s!r}: expected None or a finite number of seconds >= 0")
    if not job.trajectory:
        if res.trajectories is not None:
            raise bad("trajectories returned though the job did not ask for them")
    else:
        if res.trajectories is None or len(res.trajectories) != job.K:
            raise bad("the job asked for trajectories: expected one entry (a path or None) per run")
        T = job.scenarios[0].horizon.slots if job.scenarios else 0
        for k, p in enumerate(res.trajectories):
            if p is not None:
                A = np.asarray(p, float)
                if A.shape != (T + 1, 3) or not np.isfinite(A).all():
                    raise bad(f"trajectories[{k}]: expected finite positions of shape {(T + 1, 3)}, got {A.shape}")
    return res


# ----------------------------------------------------------------------------------------------
# The registry
# ----------------------------------------------------------------------------------------------

Solve = Callable[[Job, Path, bool], Result]
Policy = Callable[[Sequence[Scenario], "int | None"], Callable]

BATCHING = ("agents", "seed", "spread")


@dataclass(frozen=True)
class Method:
    """One method, everything the rest of the project knows about it.

    family          "drl", "convex", "heuristic", "reference" (or a new one): a column of the results
                    tables and the "family" field of the cache key; nothing branches on it
    label, color, marker, linestyle   how figures draw it
    solve           (job, out, progress) -> Result: runs a batched job (`solvers.adapters.episodic.episodic`
                    makes one from a function that plays one evaluation episode); or its "module:function" name
    help            one line for ``moisac train --help``
    learns          has networks that learn from the task
    trains          runs the training loop for Job.episodes (the random preset too): the training
                    budget (episodes, eval_every) enters its cache key and it has training curves
    answers_all_weights   one run per (scenario without zeta, seed) answers every weight zeta (a
                    weight-conditioned agent, a reference front): figures and costs count it once
    options         its options type (`HP`, `REFERENCE_OPTIONS`) or None; every field enters the key
    settings        the option values the method fixes (a DRL preset's switches), under the study's
    scenario        scenario overrides the method implies (comm-only: zeta = (1, 0, 0)), over the study's
    extra           solver settings the method fixes (DRL: TrainSpec fields such as action_mode)
    knowledge       Job.knowledge (full or LoS channel knowledge) changes its numbers (enters the key);
                    ``extra["knowledge"]`` fixes it (ao-hover-los), else the study's run / sweep sets it
    batching        "agents": a job of K agents, cut at run.max_agents (DRL); "seed": one job per seed
                    (one search serves every weight); "spread": runs evaluated one after another, cut
                    into one job per worker
    code            modules ("solvers.convex.trajectories") whose source, with everything they import
                    from this repository, enters the cache key (beside `CORE_CODE`)
    policy          (scenarios, seed) -> a batched policy obs (K, obs_dim) -> actions in [-1, 1], for
                    methods that have a closed-form one (`policy_episode` plays it; the demo), or its
                    "module:function" name; None otherwise
    trajectory      flies one path per run (trajectory figures); False when one run answers every weight
    """

    name: str
    family: str
    label: str
    color: str
    solve: Solve | str
    marker: str = "o"
    linestyle: str = "-"
    help: str = ""
    learns: bool = False
    trains: bool = False
    answers_all_weights: bool = False
    options: Options | None = None
    settings: Mapping[str, Any] = field(default_factory=dict)
    scenario: Mapping[str, Any] = field(default_factory=dict)
    extra: Mapping[str, Any] = field(default_factory=dict)
    knowledge: bool = False
    batching: str = "spread"
    code: tuple[str, ...] = ()
    policy: Policy | str | None = None
    trajectory: bool = True

    def __post_init__(self):
        if self.batching not in BATCHING:
            raise ValueError(f"Method {self.name}: batching must be one of {BATCHING}, got {self.batching!r}")
        if self.answers_all_weights and self.trajectory:
            raise ValueError(f"Method {self.name}: a method answering every weight flies no single path per run")

    @property
    def per_agent(self) -> tuple[PerAgent, ...]:
        return self.options.per_agent if self.options else ()

    def preset(self) -> dict[str, dict[str, Any]]:
        """{"hp", "scenario", "spec"}: a DRL method as overrides of HParams, Scenario and TrainSpec."""
        return {"hp": dict(self.settings), "scenario": dict(self.scenario), "spec": dict(self.extra)}


REGISTRY: dict[str, Method] = {}


def register(m: Method) -> Method:
    """Add (or replace) a method; returns it."""
    REGISTRY[m.name] = m
    return m


def method(name: str) -> Method:
    """The record of a method; KeyError naming the known ones."""
    try:
        return REGISTRY[name]
    except KeyError:
        raise KeyError(f"unknown method {name!r}: expected one of {list(REGISTRY)}") from None


def channel_knowledge(name: str, requested: str) -> str:
    """The channel knowledge a run of method ``name`` uses: the one the method fixes
    (``Method.extra["knowledge"]``, ao-hover-los), else ``requested`` (the study's or the command line's)."""
    m = method(name)
    return m.extra["knowledge"] if m.knowledge and "knowledge" in m.extra else requested


def methods(**where: Any) -> tuple[str, ...]:
    """Names of the registered methods whose attributes equal `where` (``methods(family="convex")``)."""
    return tuple(n for n, m in REGISTRY.items() if all(getattr(m, k) == v for k, v in where.items()))


def family(name: str) -> str:
    """"drl", "convex", "heuristic" or "reference"; KeyError for an unknown method."""
    return method(name).family


def conditioned(name: str) -> bool:
    """True for a weight-conditioned DRL preset (one training answers for every zeta)."""
    m = method(name)
    return m.trains and m.answers_all_weights


def policy(name: str, scenarios: Sequence[Scenario], seed: int | None = None) -> Callable:
    """The closed-form policy of a method (`Method.policy`) for a batch of scenarios."""
    m = method(name)
    if m.policy is None:
        raise KeyError(f"method {name!r} has no closed-form policy: {[n for n, x in REGISTRY.items() if x.policy]}")
    return load_ref(m.policy)(list(scenarios), seed)


# In every method's cache key: the core and this contract. Not the method table (`solvers.methods`): a
# method's own record enters its key (`moisac.runner.expand.code_version`), not its neighbours'.
CORE_CODE = ("moisac.scenario", "moisac.physics", "moisac.mdp", "moisac.env", "moisac.vec", "solvers.registry",
             "solvers.conventions")


# ----------------------------------------------------------------------------------------------
# Running a job
# ----------------------------------------------------------------------------------------------


def run(job: Job, out: str | Path, progress: bool = True) -> Result:
    """Train or evaluate the K runs of `job`, writing the solver's own files (DRL: spec.json,
    episodes.csv, eval.csv, checkpoint.pt) under `out`; the `Result` is validated (module docstring).

    Shapes: K = len(job.seeds) = len(job.scenarios); every row list holds dicts of plain numbers;
    ``fronts[k]`` is (P_k, 3), ``trajectories[k]`` is (T + 1, 3) with T = scenario.horizon.slots."""
    m = method(job.method)
    if len(job.scenarios) != len(job.seeds):
        raise ValueError(f"{job.method}: {len(job.scenarios)} scenarios for {len(job.seeds)} seeds")
    return validate(load_ref(m.solve)(job, Path(out), progress), job)


_NEUTRAL_ZETA = (1 / 3, 1 / 3, 1 / 3)  # the zeta of a training unit's scenario (its eval_every curve)


def units(job: Job) -> tuple[list[tuple[Scenario, int]], list[int]]:
    """The training units of a job whose method answers for every weight (`conditioned`, the reference
    family): its distinct (scenario with zeta neutralised, seed), and the unit of each run."""
    found: list[tuple[Scenario, int]] = []
    of: list[int] = []
    for sc, s in zip(job.scenarios, job.seeds):
        u = (sc.with_overrides({"reward.zeta": list(_NEUTRAL_ZETA)}), int(s))
        if u not in found:
            found.append(u)
        of.append(found.index(u))
    return found, of

