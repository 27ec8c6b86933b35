"""The one interface between the study runner (or the CLI) and every solver family.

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

Two kinds of method answer for a whole set of weights at once (`Method.answers_all_weights`, issue 6):

* the weight-conditioned DRL preset ``gdmddpg-cond``: one agent per distinct (scenario without
  zeta, seed) of the job is trained with a weight drawn per episode, then evaluated at every run's zeta
  (`solvers.drl.train.evaluate_weights`); run k's row is its agent at its weight.
* the reference family (``nsga2``, ``nsga3``): one search per distinct (scenario without zeta, seed)
  (`solvers.pareto.reference.reference_front`); its front, re-evaluated on the shared evaluation
  episodes, is returned in ``fronts``, and run k's row is the front point a decision maker with
  weights zeta picks (`pareto.best_for_weight`). The bounds of these rows are NaN.

Every method is evaluated on the same fresh episodes: agent k with seed s sees the environment seeds
``eval_seed(s, e) = 1_000_003 + 1000 s + e``, e = 0..eval_episodes-1 (`solvers.conventions`). A figure
never needs to know the family of a method.

Adding a method is one solver function and one `register(Method(...))` (README, "Adding a method").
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

__all__ = ["REGISTRY", "Method", "Options", "PerAgent", "HP", "REFERENCE_OPTIONS", "register", "method", "methods",
           "family", "conditioned", "units", "Job", "Result", "InvalidResult", "run", "validate", "episodic",
           "policy", "policy_episode",
           "describe_methods", "hp_docs", "hp_help", "load_run", "diagnose", "format_diagnosis", "benchmark",
           "eval_seed", "EVAL_SEED_BASE", "METRICS", "EVAL_FIELDS", "EPISODE_FIELDS", "OBJECTIVES", "CORE_CODE",
           "METHODS", "REFERENCE", "weights", "hypervolume", "expected_utility", "non_dominated", "best_for_weight",
           "CheckpointError", "TrainingDiverged", "check_device"]


def _load(ref: str | Callable) -> Any:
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
        return _load(self.type)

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


def check_device(device: Any, name: str = "device") -> str:
    """`device` if torch can use it on this machine (cpu, cuda, cuda:N, mps); else ConfigError naming
    `name` (the CLI passes "--device"). See `solvers.drl.spec.check_device`."""
    from .drl.spec import check_device as check

    return check(device, name)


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

    def to_dict(self) -> dict[str, Any]:
        """Plain data (what the study runner stores in a job's job.json)."""
        return {"episodes": self.episodes, "eval": self.eval, "eval_curve": self.eval_curve,
                "trajectories": self.trajectories, "fronts": self.fronts}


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
        raise bad(f"returned {type(res).__name__}, not a solvers.api.Result")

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
    solve           (job, out, progress) -> Result: runs a batched job (`episodic` makes one from a
                    function that plays one evaluation episode); or its "module:function" name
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
    return _load(m.policy)(list(scenarios), seed)


CORE_CODE = ("moisac.scenario", "moisac.physics", "moisac.mdp", "moisac.env", "moisac.vec", "solvers.api",
             "solvers.conventions")  # in every method's cache key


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
    return validate(_load(m.solve)(job, Path(out), progress), job)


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


def _paths(r: dict[str, np.ndarray], K: int) -> list[Path3]:
    """(T + 1, 3) paths (start, then after each slot) of a batched rollout's K agents."""
    return [np.vstack([r["start"][k][None], r["position"][:, k]]).tolist() for k in range(K)]


def _solve_drl(job: Job, out: Path, progress: bool) -> Result:
    """The DRL family: K agents trained as one batched job (`solvers.drl.train`)."""
    if method(job.method).answers_all_weights:
        return _solve_conditioned(job, out, progress)
    from .drl.train import load_agent, make_spec, rollout, train

    spec = make_spec(job.method, job.episodes, list(job.seeds), scenarios=list(job.scenarios),
                     hp_overrides=job.hp, eval_every=job.eval_every, eval_episodes=job.eval_episodes,
                     lrs=job.lrs, schedules=job.schedules, device=job.device, checkpoint_every=job.checkpoint_every,
                     dtype=job.dtype)
    res = train(spec, out, progress=progress, resume=job.resume)
    paths = None
    if job.trajectory:  # the trained agents from their checkpoint, on evaluation episode 0
        spec2, agent = load_agent(out, device=job.device)
        paths = _paths(rollout(agent, spec2, seeds=[eval_seed(s, 0) for s in job.seeds]), job.K)
    return Result(eval=[r for r in res["eval"] if r["episode"] == spec.episodes], episodes=res["episodes"],
                  eval_curve=res["eval"], trajectories=paths)


def _solve_conditioned(job: Job, out: Path, progress: bool) -> Result:
    from .drl.train import evaluate_weights, load_agent, make_spec, train

    us, of = units(job)
    spec = make_spec(job.method, job.episodes, [s for _, s in us], scenarios=[u for u, _ in us],
                     hp_overrides=job.hp, eval_every=job.eval_every, eval_episodes=job.eval_episodes,
                     lrs=None, schedules=None, device=job.device, checkpoint_every=job.checkpoint_every,
                     dtype=job.dtype)
    res = train(spec, out, progress=progress, resume=job.resume)
    _, agent = load_agent(out, device=job.device)  # the trained agents, from the run's checkpoint
    zetas = sorted({tuple(float(z) for z in sc.reward.zeta) for sc in job.scenarios})
    rows = evaluate_weights(agent, spec, zetas, job.eval_episodes)
    by = {(r["agent"], tuple(float(z) for z in r["zeta"])): r for r in rows}
    eval_rows, ep_rows, curve = [], [], []
    for k, (sc, s) in enumerate(zip(job.scenarios, job.seeds)):
        r = by[(of[k], tuple(float(z) for z in sc.reward.zeta))]
        eval_rows.append({**{m: r[m] for m in METRICS}, "episode": spec.episodes, "agent": k, "seed": int(s)})
        ep_rows += [{**e, "agent": k} for e in res["episodes"] if e["agent"] == of[k]]
        curve += [{**e, "agent": k} for e in res["eval"] if e["agent"] == of[k]]
    # eval_curve: the periodic evaluations during training, at the neutral weight of the training scenario
    return Result(eval=eval_rows, episodes=ep_rows, eval_curve=curve,
                  trajectories=[None] * job.K if job.trajectory else None)


def _solve_reference(job: Job, out: Path, progress: bool) -> Result:
    """The reference family: one NSGA search per training unit, its front, the pick per weight."""
    from .pareto.indicators import best_for_weight
    from .pareto.reference import ReferenceConfig, reference_front

    us, of = units(job)
    cfg = ReferenceConfig(**{**job.hp, "algorithm": job.method, "knowledge": job.knowledge})
    fronts = []
    for sc, s in us:
        res = reference_front(sc, s, [eval_seed(s, e) for e in range(job.eval_episodes)], cfg, progress=progress)
        fronts.append(np.asarray(res["F"], float))
    eval_rows, out_fronts = [], []
    nan = float("nan")
    for k, (sc, s) in enumerate(zip(job.scenarios, job.seeds)):
        F = fronts[of[k]]
        i = best_for_weight(F, sc.reward.zeta)
        rate, gain_db, energy = (float(v) for v in F[i])
        eval_rows.append({"episode": 0, "agent": k, "seed": int(s), "return": nan, "rate": rate, "gain_db": gain_db,
                          "energy": energy, "penalties": nan, "rate_bound": nan, "gain_bound_db": nan})
        out_fronts.append(F.tolist())
    return Result(eval=eval_rows, fronts=out_fronts, trajectories=[None] * job.K if job.trajectory else None)


Episode = Callable[[Job, Scenario, int], Mapping[str, np.ndarray]]


@dataclass(frozen=True)
class episodic:
    """A `Method.solve` for methods that do not learn, from a function ``episode(job, scenario,
    env_seed)`` that plays one episode and returns per-slot arrays: reward, rate, gain_db, energy,
    violation (T,), position (T, 3) (after each slot) and start (3,).

    Run k's row is the mean over its evaluation episodes (`eval_seed`), with the per-slot bounds at
    the positions it flew (`solvers.convex.bounds.episode_bounds`, the same function for every
    method); its trajectory is the path of evaluation episode 0."""

    episode: Episode | str

    def __call__(self, job: Job, out: Path, progress: bool) -> Result:
        play = _load(self.episode)
        rows, paths = [], []
        for k, (sc, s) in enumerate(zip(job.scenarios, job.seeds)):
            per = []
            for e in range(job.eval_episodes):
                ep = play(job, sc, eval_seed(s, e))
                per.append(_episode_row(sc, eval_seed(s, e), ep))
                if e == 0:
                    paths.append(np.vstack([np.asarray(ep["start"], float)[None],
                                            np.asarray(ep["position"], float)]).tolist())
            rows.append({"episode": 0, "agent": k, "seed": int(s),
                         **{m: float(np.mean([r[m] for r in per])) for m in METRICS}})
        return Result(eval=rows, trajectories=paths if job.trajectory else None)


def _episode_row(sc: Scenario, env_seed: int, ep: Mapping[str, np.ndarray]) -> dict[str, float]:
    from .convex.bounds import episode_bounds

    b = episode_bounds(sc, env_seed, np.asarray(ep["position"]))
    return {"return": float(np.sum(ep["reward"])), "rate": float(np.mean(ep["rate"])),
            "gain_db": float(np.mean(ep["gain_db"])), "energy": float(np.mean(ep["energy"])),
            "penalties": float(np.sum(ep["violation"])), "rate_bound": float(np.mean(b["rate_bound"])),
            "gain_bound_db": float(np.mean(b["gain_bound_db"]))}


def _convex_episode(job: Job, sc: Scenario, env_seed: int) -> dict[str, np.ndarray]:
    from .convex import run_episode

    return run_episode(job.method, sc, env_seed, channel_knowledge=channel_knowledge(job.method, job.knowledge))


def policy_episode(job: Job, sc: Scenario, env_seed: int) -> dict[str, np.ndarray]:
    """One episode of a method's closed-form policy (`Method.policy`) on ``IRSISACEnv(sc)``."""
    from moisac.env import IRSISACEnv

    env, pol = IRSISACEnv(sc), policy(job.method, [sc])
    obs, info = env.reset(seed=env_seed)
    start = np.asarray(info["position"], float)
    acc: dict[str, list] = {k: [] for k in ("rate", "gain_db", "energy", "violation", "reward", "position")}
    for _ in range(sc.horizon.slots):
        obs, r, _, _, info = env.step(pol(obs)[0].astype(np.float32))
        for k in ("rate", "gain_db", "energy", "violation", "position"):
            acc[k].append(info[k])
        acc["reward"].append(r)
    return {**{k: np.array(v) for k, v in acc.items()}, "start": start}


def _sensing_policy(scenarios: Sequence[Scenario], seed: int | None = None):
    from .heuristic import SensingOptimalPolicy

    return SensingOptimalPolicy(list(scenarios))


def _random_policy(scenarios: Sequence[Scenario], seed: int | None = None):
    from .heuristic import RandomPolicy

    return RandomPolicy(scenarios[0], seed=seed)


# ----------------------------------------------------------------------------------------------
# The methods
# ----------------------------------------------------------------------------------------------

_DRL_CODE = ("solvers.drl.train",)  # the training loop and everything it imports (agents, replay, hybrids)


def _drl(name: str, label: str, color: str, help: str, hp: Mapping[str, Any], scenario: Mapping | None = None,
         spec: Mapping | None = None, learns: bool = True, marker: str = "o", policy=None) -> Method:
    cond = dict(spec or {}).get("conditioning", "none") != "none"
    return Method(name, "drl", label, color, _solve_drl, marker=marker, linestyle="-", help=help, learns=learns,
                  trains=True, answers_all_weights=cond, options=HP, settings=dict(hp), scenario=dict(scenario or {}),
                  extra=dict(spec or {}), batching="agents", code=_DRL_CODE, policy=policy,
                  trajectory=not cond)


_GDMDDPG = {"algo": "gdmddpg", "actor": "diffusion", "exploration_noise": True, "replay": "rper"}
# (choice, issue 10) Every preset on an action with a beam (DDPG, SAC and every GDMDDPG variant) sets the
# split critic's beam head to the reward's own form on learned channels (HParams.beam_head,
# nets.ChannelBeamHead): measured to learn faster than the MLP head at the converge budget (README). The
# flight-only hybrids have no beam for it to score and keep HParams' MLP head.
_CHANNEL = {"beam_head": "channel"}

# The paper's Fig. 3/5 methods and the ones beyond it (issues 4, 6). As a table of presets:
#
# | method         | agent    | actor     | noise perturbation | replay  | reward weights zeta | beam head |
# | -------------- | -------- | --------- | ------------------ | ------- | ------------------- | --------- |
# | ddpg           | GDMDDPG  | mlp       | on (as the paper)  | uniform | scenario's          | channel   |
# | sac            | SAC      | gaussian  | (entropy)          | uniform | scenario's          | channel   |
# | gdm-ddpg       | GDMDDPG  | diffusion | off                | uniform | scenario's          | channel   |
# | gdm-ddpg+np    | GDMDDPG  | diffusion | on                 | uniform | scenario's          | channel   |
# | gdmddpg        | GDMDDPG  | diffusion | on                 | rper    | scenario's          | channel   |
# | comm-only      | GDMDDPG  | diffusion | on                 | rper    | (1, 0, 0)           | channel   |
# | sens-only      | GDMDDPG  | diffusion | on                 | rper    | (0, 1, 0)           | channel   |
# | random         | none: uniform random actions (through the training loop)                               |
# | hybrid-sac     | SAC flies (speed, yaw) only; the per-slot solver sets W, theta (LoS knowledge)             |
# | hybrid-gdmddpg | GDMDDPG likewise (beyond the paper, issue 4)                                                |
# | gdmddpg-cond   | GDMDDPG  | diffusion | on                 | rper    | drawn, an input (*) | channel   |
#
# (*) beyond the paper (issue 6): weight-conditioned, one training for every zeta; each episode draws
# zeta ~ Dirichlet(hp.zeta_alpha) and the networks see it (`solvers.drl.conditioned`).
for _m in [
    _drl("ddpg", "DDPG", "#1f77b4", "DDPG: MLP actor, noise perturbation, uniform replay",
         {"algo": "gdmddpg", "actor": "mlp", "exploration_noise": True, "replay": "uniform", **_CHANNEL}),
    _drl("sac", "SAC", "#2ca02c", "SAC: Gaussian actor, entropy bonus, uniform replay",
         {"algo": "sac", "replay": "uniform", **_CHANNEL}),
    _drl("gdm-ddpg", "GDM-DDPG", "#9467bd", "diffusion actor, no noise perturbation, uniform replay",
         {"algo": "gdmddpg", "actor": "diffusion", "exploration_noise": False, "replay": "uniform", **_CHANNEL}),
    _drl("gdm-ddpg+np", "GDM-DDPG+NP", "#ff7f0e", "diffusion actor with noise perturbation, uniform replay",
         {"algo": "gdmddpg", "actor": "diffusion", "exploration_noise": True, "replay": "uniform", **_CHANNEL}),
    _drl("gdmddpg", "GDMDDPG", "#d62728", "the paper's GDMDDPG: diffusion actor, noise perturbation, RPER",
         {**_GDMDDPG, **_CHANNEL}),
    _drl("comm-only", "Comm.-only", "#8c564b", "GDMDDPG with zeta = (1, 0, 0): communication only",
         {**_GDMDDPG, **_CHANNEL}, scenario={"reward.zeta": [1.0, 0.0, 0.0]}),
    _drl("sens-only", "Sens.-only", "#e377c2", "GDMDDPG with zeta = (0, 1, 0): sensing only", {**_GDMDDPG, **_CHANNEL},
         scenario={"reward.zeta": [0.0, 1.0, 0.0]}),
    _drl("random", "Random", "#7f7f7f", "uniform random actions (no networks; run through the training loop)", {},
         learns=False, policy=_random_policy),
    _drl("hybrid-sac", "Hybrid-SAC", "#6b8e23", "SAC flies (speed, yaw); the per-slot solver sets W, theta "
         "with LoS knowledge", {"algo": "sac", "replay": "uniform"}, spec={"action_mode": "flight", "knowledge": "los"}),
    _drl("hybrid-gdmddpg", "Hybrid-GDMDDPG", "#b8860b", "GDMDDPG flies (speed, yaw); the per-slot solver sets "
         "W, theta with LoS knowledge", _GDMDDPG, spec={"action_mode": "flight", "knowledge": "los"}),
    _drl("gdmddpg-cond", "GDMDDPG-cond.", "#ff1493", "weight-conditioned GDMDDPG: one agent per seed answers "
         "every zeta", {**_GDMDDPG, **_CHANNEL}, spec={"conditioning": "zeta"}),
    Method("ao-hover", "convex", "AO-hover", "#17becf", episodic(_convex_episode), marker="^", linestyle="--",
           help="per-slot AO beamforming, flying to the best hover point", knowledge=True, extra={"flight": "hover"},
           code=("solvers.convex.trajectories", "solvers.convex.bounds")),
    Method("ao-hover-los", "convex", "AO-hover (LoS)", "#0e6f7a", episodic(_convex_episode), marker="v",
           linestyle="--", help="ao-hover that knows only the LoS part of the channels, what the DRL state implies "
           "(the like-for-like reference for DRL)", knowledge=True, extra={"flight": "hover", "knowledge": "los"},
           code=("solvers.convex.trajectories", "solvers.convex.bounds")),
    Method("ao-greedy", "convex", "AO-greedy", "#bcbd22", episodic(_convex_episode), marker="^", linestyle="--",
           help="per-slot AO beamforming, greedy (speed, yaw) each slot", knowledge=True, extra={"flight": "greedy"},
           code=("solvers.convex.trajectories", "solvers.convex.bounds")),
    Method("sensing-optimal", "heuristic", "Sensing-opt.", "#000000", episodic(policy_episode), marker="o",
           linestyle=":", help="closed-form sensing optimum, hovering above the BS", policy=_sensing_policy,
           code=("solvers.heuristic", "solvers.convex.bounds")),
    Method("nsga2", "reference", "NSGA-II ref.", "#4d4d4d", _solve_reference, marker="s", linestyle="-.",
           help="NSGA-II reference front over a parametrised episode (one search per seed)",
           answers_all_weights=True, options=REFERENCE_OPTIONS, settings={"algorithm": "nsga2"}, knowledge=True,
           batching="seed", code=("solvers.pareto.reference", "solvers.pareto.indicators"), trajectory=False),
    Method("nsga3", "reference", "NSGA-III ref.", "#4d4d4d", _solve_reference, marker="s", linestyle="-.",
           help="NSGA-III reference front (das-dennis directions; one search per seed)",
           answers_all_weights=True, options=REFERENCE_OPTIONS, settings={"algorithm": "nsga3"}, knowledge=True,
           batching="seed", code=("solvers.pareto.reference", "solvers.pareto.indicators"), trajectory=False),
]:
    register(_m)
del _m

FAMILY_HELP = {"drl": "DRL, trained for --episodes", "convex": "per-slot convex baselines (no training: evaluation "
               "episodes only)", "heuristic": "closed form (no training)", "reference": "NSGA reference fronts "
               "(no training: one search per seed)"}


def describe_methods(width: int = 100) -> str:
    """Every registered method, grouped by family, one line each (the CLI help)."""
    import textwrap

    lines = []
    fams = list(dict.fromkeys(m.family for m in REGISTRY.values()))
    w = max(len(n) for n in REGISTRY) + 2
    for f in fams:
        lines.append(f"{FAMILY_HELP.get(f, f)}:")
        for n, m in REGISTRY.items():
            if m.family == f:
                doc = textwrap.wrap(m.help or m.label, max(width - w - 2, 30)) or [""]
                lines.append(f"  {n:<{w}}{doc[0]}")
                lines += [" " * (w + 2) + d for d in doc[1:]]
    return "\n".join(lines)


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


def diagnose(spec, agent, episodes: int = 3, beam_gap_every: int = 0) -> dict[str, Any]:
    """A trained run's critic, action gradients and saturation, measured (`solvers.drl.diagnose`);
    ``beam_gap_every`` > 0 adds the beam gap against the per-slot LoS solver at every n-th slot."""
    from .drl.diagnose import diagnose as _diagnose

    return _diagnose(spec, agent, episodes=episodes, beam_gap_every=beam_gap_every)


def format_diagnosis(d: dict[str, Any]) -> str:
    from .drl.diagnose import format_report

    return format_report(d)


BENCHMARKS = {"train": "solvers.drl.bench:run", "paper-cost": "solvers.drl.bench:paper_cost",
              "convex": "solvers.convex.bench:run", "pendulum": "solvers.drl.sanity:run",
              "sac-vs-sb3": "solvers.drl.sb3_compare:run", "learn": "solvers.drl.learn_bench:run"}


def benchmark(name: str) -> Callable:
    """The function behind ``python -m moisac.bench <name>`` for the solver benchmarks."""
    return _load(BENCHMARKS[name])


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
