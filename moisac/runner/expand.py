"""From a `Spec` to runs (one method, one sweep point, one seed, fully resolved and hashed) and from
runs to batched jobs (runs of one shape that go as one `solvers.api.Job`).

Everything about a method comes from its record in `solvers.api.REGISTRY`. The key of a run is the
SHA-256 (first 16 hex digits) of the canonical JSON of its resolved config:

    {"format", "method", "family", "version", "scenario" (Scenario.to_dict() with the method's own
     scenario overrides applied), "seed", "eval_episodes", "trajectory",
     methods that train (`Method.trains`): "episodes", "eval_every",
     methods with an options type (`Method.options`): "<its name>" ("hp", "reference"): every field of
     it after the method's settings, the study's table and the sweep point,
     methods whose numbers depend on the channel knowledge (`Method.knowledge`): "knowledge"}

`version` is `code_version(method)`: a hash of the source of `solvers.api.CORE_CODE` (the core and the
registry's contract, `solvers.registry`) and of the method's `code` modules with every module of this
repository that they import (directly or not, at the top or inside functions), each parsed with `ast`
and with docstrings dropped, so that comments, docstrings and formatting do not invalidate the cache
but any change of code does; and of the method's own record (`record_text`: its family, solve
function, settings, scenario overrides, extra solver settings, options type). The method table
(`solvers.methods`) is not hashed as a file, so adding or changing one method changes no other
method's key. Fields that a method ignores (hyperparameters for a
convex baseline) are left out, so sweeping them does not duplicate its runs. Nothing of the study (its
name, title, profile name, plot) enters the key.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from moisac.scenario import Scenario
from solvers import api

from .schema import Spec

__all__ = ["Run", "JobPlan", "expand", "group", "code_version", "code_files", "record_text", "run_key", "base_key",
           "FORMAT"]

FORMAT = 1  # the layout of a run's result; bump when it changes
# Options fields that set how a run's numbers are computed, not which (as the device): left out of the
# key. `solvers.drl.common.KEYLESS_HP` for "hp" (a test checks they agree; read here without torch).
KEYLESS = {"hp": ("update",)}
# Options fields added after runs were committed, left out of the key at their default (which is what
# those runs used), so that the committed runs keep their keys.
LATE_DEFAULTS = {"hp": {"policy_delay": 1, "joint_step": False, "beam_weights": "learned", "zeta_relabel": 0.0}}

_ROOT = Path(__file__).resolve().parents[2]
_PACKAGES = ("moisac", "solvers")  # the repository's code; anything else imported is a dependency


def _normalised_source(path: Path) -> str:
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and body
                and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant)
                and isinstance(body[0].value.value, str)):
            node.body = body[1:] or [ast.Pass()]
    return ast.dump(tree, annotate_fields=False)


def _module_file(name: str) -> Path | None:
    if name.split(".")[0] not in _PACKAGES:
        return None
    base = _ROOT / Path(*name.split("."))
    for p in (base.with_suffix(".py"), base / "__init__.py"):
        if p.is_file():
            return p
    return None


def _imports(name: str, path: Path) -> set[str]:
    """The modules of this repository that module `name` imports (at its top or inside functions), with
    the packages they sit in (Python runs their __init__ first)."""
    pkg = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = pkg.split(".")
                base = ".".join(parts[:len(parts) - node.level + 1])
                mod = f"{base}.{node.module}" if node.module else base
            else:
                mod = node.module or ""
            found.add(mod)
            found.update(f"{mod}.{a.name}" for a in node.names)  # `from pkg import module`
    out = set()
    for m in found:
        parts = m.split(".")
        out.update(".".join(parts[:i]) for i in range(1, len(parts) + 1))
    return {m for m in out if _module_file(m) is not None}


@functools.lru_cache(maxsize=None)
def code_files(modules: tuple[str, ...]) -> tuple[str, ...]:
    """The repository files (relative paths) of `modules` and of every repository module they import."""
    seen: dict[str, Path] = {}
    todo = list(modules)
    while todo:
        m = todo.pop()
        if m in seen:
            continue
        p = _module_file(m)
        if p is None:
            raise KeyError(f"code module {m!r}: no such module in {_ROOT} (solvers.api.Method.code)")
        seen[m] = p
        todo += sorted(_imports(m, p) - set(seen))
    return tuple(sorted(str(p.relative_to(_ROOT)) for p in seen.values()))


def _ref(obj: Any) -> Any:
    """A stable name of a solve function: "module:qualname", a string ref as it is, or an object's
    class with the names of its fields (`solvers.adapters.episodic.episodic(episode)`)."""
    if obj is None or isinstance(obj, str):
        return obj
    fields = getattr(obj, "__dataclass_fields__", None)
    if fields is not None and not isinstance(obj, type):
        return {"class": _ref(type(obj)), **{k: _ref(getattr(obj, k)) for k in fields}}
    mod, name = getattr(obj, "__module__", None), getattr(obj, "__qualname__", None)
    return f"{mod}:{name}" if mod and name else type(obj).__qualname__


def record_text(method: str) -> str:
    """The fields of a method's registry record that decide its numbers, as canonical JSON (hashed into
    its code version): family, solve function, settings, scenario overrides, extra solver settings,
    channel knowledge, trains, batching, options type. Not its label, colour or help."""
    m = api.method(method)
    o = m.options
    rec = {"family": m.family, "solve": _ref(m.solve), "settings": dict(m.settings), "scenario": dict(m.scenario),
           "extra": dict(m.extra), "knowledge": m.knowledge, "trains": m.trains, "batching": m.batching,
           "answers_all_weights": m.answers_all_weights,
           "options": None if o is None else {"name": o.name, "type": _ref(o.type), "locked": list(o.locked),
                                              "from_run": list(o.from_run)}}
    return json.dumps(rec, sort_keys=True, separators=(",", ":"), default=str)


def code_version(method: str) -> str:
    """A hash of the code that determines a method's numbers (see the module docstring)."""
    return _version(tuple(api.method(method).code), record_text(method))


@functools.lru_cache(maxsize=None)
def _version(code: tuple[str, ...], record: str) -> str:
    core = {str(p.relative_to(_ROOT)) for m in api.CORE_CODE if (p := _module_file(m)) is not None}
    files = sorted(core | set(code_files(code)))
    h = hashlib.sha256()
    for rel in files:
        p = _ROOT / rel
        h.update(rel.encode())
        h.update(_normalised_source(p).encode() if p.exists() else b"<missing>")
    h.update(record.encode())
    return h.hexdigest()[:12]


def _canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


def run_key(config: dict[str, Any]) -> str:
    return hashlib.sha256(_canonical(config).encode()).hexdigest()[:16]


def base_key(config: dict[str, Any]) -> str:
    """The key of the config with its code version left out."""
    return run_key({k: v for k, v in config.items() if k != "version"})


def _plain(v: Any) -> Any:
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v


@dataclass(frozen=True)
class Run:
    """One method at one sweep point with one seed, resolved."""

    method: str
    family: str
    point: tuple[tuple[str, Any], ...]  # (sweep key, value) pairs, values as in the file (lists as tuples)
    seed: int
    scenario: Scenario
    options: tuple[tuple[str, Any], ...] | None  # every field of the method's options type (HParams, ReferenceConfig)
    episodes: int
    eval_episodes: int
    eval_every: int
    knowledge: str
    trajectory: bool
    config: str  # canonical JSON of the hashed config
    key: str
    base_key: str = ""  # the key without the code version: finds results of older code (see results.load)

    @property
    def options_dict(self) -> dict[str, Any]:
        return dict(self.options or ())

    @property
    def hp(self) -> tuple[tuple[str, Any], ...] | None:  # the DRL name of `options`
        return self.options

    @property
    def hp_dict(self) -> dict[str, Any]:
        return self.options_dict

    @property
    def point_dict(self) -> dict[str, Any]:
        return dict(self.point)


def _freeze(v: Any) -> Any:
    return tuple(_freeze(x) for x in v) if isinstance(v, (list, tuple)) else v


def resolve_run(spec: Spec, method: str, point: dict[str, Any], seed: int) -> Run:
    m = api.method(method)
    sc_over = {**spec.scenario, **{k[9:]: v for k, v in point.items() if k.startswith("scenario.")}, **m.scenario}
    scenario = Scenario().with_overrides(sc_over)
    knowledge = api.channel_knowledge(method, point.get("knowledge", spec.run["knowledge"]))
    opts = None
    if m.options is not None:
        opts = m.options.for_run(m.settings, spec.options.get(m.options.name, {}), point, {"knowledge": knowledge})
    cfg: dict[str, Any] = {"format": FORMAT, "method": method, "family": m.family, "version": code_version(method),
                           "scenario": scenario.to_dict(), "seed": int(seed),
                           "eval_episodes": spec.run["eval_episodes"], "trajectory": spec.run["trajectory"]}
    if m.trains:
        cfg.update(episodes=spec.run["episodes"], eval_every=spec.run["eval_every"])
    if opts is not None:  # less the fields that set how a run's numbers are computed, not which (HParams.update)
        late = LATE_DEFAULTS.get(m.options.name, {})
        cfg[m.options.name] = {k: v for k, v in opts.items()
                               if k not in KEYLESS.get(m.options.name, ()) and not (k in late and v == late[k])}
    if m.knowledge:
        cfg["knowledge"] = knowledge
    text = _canonical(cfg)
    return Run(method, m.family, tuple((k, _freeze(v)) for k, v in point.items()), int(seed), scenario,
               tuple(sorted(opts.items())) if opts else None,
               spec.run["episodes"] if m.trains else 0, spec.run["eval_episodes"],
               spec.run["eval_every"] if m.trains else 0, knowledge if m.knowledge else "full",
               spec.run["trajectory"], text, run_key(json.loads(text)), base_key(cfg))


def expand(spec: Spec) -> list[Run]:
    """Every (method, sweep point, seed) of the spec, in file order (method, then point, then seed).

    Runs that resolve to one config (a convex baseline under a hyperparameter sweep) appear once per
    point here; `unique` keeps the first of each key."""
    return [resolve_run(spec, m, p, s) for m in spec.methods for p in spec.points() for s in spec.seeds]


def unique(runs: list[Run]) -> list[Run]:
    seen: dict[str, Run] = {}
    for r in runs:
        seen.setdefault(r.key, r)
    return list(seen.values())


# ----------------------------------------------------------------------------------------------
# Grouping into batched jobs
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class JobPlan:
    """Runs that go as one `solvers.api.Job`; agent k of the job is runs[k]."""

    method: str
    family: str
    runs: tuple[Run, ...]
    key: str  # hash of the member run keys: the job's directory name

    def job(self, device: str = "cpu") -> api.Job:
        m, r0 = api.method(self.method), self.runs[0]
        kw: dict[str, Any] = {}
        if m.options is not None:
            kw["hp"] = r0.options_dict  # every field; the per-agent ones are run 0's unless given per agent
            for pa in m.per_agent:
                vals = [tuple(r.options_dict[f] for f in pa.fields) if len(pa.fields) > 1 else r.options_dict[pa.fields[0]]
                        for r in self.runs]
                if len(set(vals)) > 1:
                    kw[pa.job] = tuple(vals)
        if m.trains:
            kw.update(episodes=r0.episodes, eval_every=r0.eval_every)
        return api.Job(self.method, tuple(r.scenario for r in self.runs), tuple(r.seed for r in self.runs),
                       eval_episodes=r0.eval_episodes, knowledge=r0.knowledge, device=device,
                       trajectory=r0.trajectory, **kw)


def shape_key(r: Run) -> tuple:
    """Runs with the same shape key can share one batched job."""
    per_agent = {f for pa in api.method(r.method).per_agent for f in pa.fields}
    opts = tuple((k, v) for k, v in (r.options or ()) if k not in per_agent)
    return (r.method, r.scenario.shape_key(), r.scenario.horizon.slots, r.episodes, r.eval_episodes, r.eval_every,
            r.knowledge, r.trajectory, opts)


def _unit_chunks(members: list[Run], max_agents: int) -> list[list[Run]]:
    """Jobs of a weight-conditioned method (`Method.answers_all_weights`): one agent, trained once,
    answers every run of its training unit (`api.units`: scenario with zeta neutralised, seed), so
    `max_agents` counts trained agents and a unit is never split across jobs (a split would train its
    agent twice)."""
    found, of = api.units(JobPlan(members[0].method, members[0].family, tuple(members), "").job())
    runs_of: list[list[Run]] = [[] for _ in found]
    for r, u in zip(members, of):
        runs_of[u].append(r)
    size = max_agents or len(found)
    return [sum(runs_of[j:j + size], []) for j in range(0, len(found), size)]


def group(runs: list[Run], max_agents: int = 0, workers: int = 1) -> list[JobPlan]:
    """Batched jobs of the given runs, in order of first appearance (`Method.batching`).

    Runs of a method batched as "agents" (DRL) with one shape key form one job (K agents), cut into
    jobs of at most `max_agents` agents when it is set (for a weight-conditioned method, at most
    `max_agents` trained agents, each with all of its runs). Methods batched as "spread" (those that do not
    learn) gain nothing from a batch (the api evaluates their runs one after another), so their groups
    are cut into `workers` balanced jobs to keep every worker busy; their numbers do not depend on the
    cut. A method batched as "seed" (an NSGA search serves every weight of one seed) is grouped per
    seed: one search per job."""
    groups: dict[tuple, list[Run]] = {}
    for r in unique(runs):
        per_seed = api.method(r.method).batching == "seed"
        groups.setdefault(shape_key(r) + ((r.seed,) if per_seed else ()), []).append(r)
    plans = []
    for members in groups.values():
        m = api.method(members[0].method)
        if m.batching == "agents" and m.answers_all_weights:
            chunks = _unit_chunks(members, max_agents)
        else:
            if m.batching == "agents":
                size = max_agents or len(members)
            elif m.batching == "seed":
                size = len(members)
            else:
                size = -(-len(members) // max(1, workers))
            chunks = [members[i:i + size] for i in range(0, len(members), size)]
        for chunk in map(tuple, chunks):
            key = hashlib.sha256(",".join(r.key for r in chunk).encode()).hexdigest()[:16]
            plans.append(JobPlan(chunk[0].method, chunk[0].family, chunk, key))
    return plans
