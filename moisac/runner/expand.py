"""From a `Spec` to runs (one method, one sweep point, one seed, fully resolved and hashed) and from
runs to batched jobs (runs of one shape that go as one `solvers.api.Job`).

The key of a run is the SHA-256 (first 16 hex digits) of the canonical JSON of its resolved config:

    {"format", "method", "family", "version", "scenario" (Scenario.to_dict() with the preset's own
     scenario overrides applied), "seed", "eval_episodes", "trajectory",
     DRL only: "hp" (every HParams field after preset + study + sweep), "episodes", "eval_every",
     convex and reference: "knowledge", reference only: "reference" (every ReferenceConfig field)}

`version` is `code_version(family)`: a hash of the source of the method family's solver modules,
`solvers/api.py` and the physics/MDP core, each parsed with `ast` and with docstrings dropped, so that
comments, docstrings and formatting do not invalidate the cache but any change of code does. Fields
that a family ignores (hyperparameters for a convex baseline) are left out, so sweeping them does not
duplicate its runs. Nothing of the study (its name, title, profile name, plot) enters the key.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from moisac.scenario import Scenario

from .schema import Spec

__all__ = ["Run", "JobPlan", "expand", "group", "code_version", "run_key", "base_key", "FORMAT"]

FORMAT = 1  # the layout of a run's result; bump when it changes

_ROOT = Path(__file__).resolve().parents[2]
_CORE = ["moisac/scenario.py", "moisac/physics.py", "moisac/mdp.py", "moisac/env.py", "moisac/vec.py",
         "solvers/api.py"]
_FAMILY = {
    "drl": ["solvers/drl/common.py", "solvers/drl/diffusion.py", "solvers/drl/gdmddpg.py", "solvers/drl/nets.py",
            "solvers/drl/optim.py", "solvers/drl/presets.py", "solvers/drl/replay.py", "solvers/drl/sac.py",
            "solvers/drl/train.py",
            # the hybrid presets' per-slot solver (a change there must not reuse their cached results)
            "solvers/convex/hybrid.py", "solvers/convex/slot.py", "solvers/convex/closed_forms.py",
            "solvers/convex/irs_step.py"],
    "convex": "solvers/convex",  # every module but bench.py
    "heuristic": ["solvers/heuristic.py"],
    # the NSGA reference front: its search, the indicators that pick a point per weight, the per-slot solver
    "reference": ["solvers/pareto/reference.py", "solvers/pareto/indicators.py", "solvers/convex/hybrid.py",
                  "solvers/convex/slot.py", "solvers/convex/closed_forms.py", "solvers/convex/irs_step.py",
                  "solvers/convex/ao.py", "solvers/convex/bs_step.py", "solvers/heuristic.py"],
}


def _normalised_source(path: Path) -> str:
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and body
                and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant)
                and isinstance(body[0].value.value, str)):
            node.body = body[1:] or [ast.Pass()]
    return ast.dump(tree, annotate_fields=False)


@functools.lru_cache(maxsize=None)
def code_version(family: str) -> str:
    """A hash of the code that determines a family's numbers (see the module docstring)."""
    files = _FAMILY[family]
    if isinstance(files, str):
        files = sorted(str(p.relative_to(_ROOT)) for p in (_ROOT / files).glob("*.py") if p.name != "bench.py")
    h = hashlib.sha256()
    for rel in sorted(set(_CORE) | set(files)):
        p = _ROOT / rel
        h.update(rel.encode())
        h.update(_normalised_source(p).encode() if p.exists() else b"<missing>")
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
    hp: tuple[tuple[str, Any], ...] | None  # every HParams field (DRL), else None
    episodes: int
    eval_episodes: int
    eval_every: int
    knowledge: str
    trajectory: bool
    config: str  # canonical JSON of the hashed config
    key: str
    base_key: str = ""  # the key without the code version: finds results of older code (see results.load)

    @property
    def hp_dict(self) -> dict[str, Any]:
        return dict(self.hp or ())

    @property
    def point_dict(self) -> dict[str, Any]:
        return dict(self.point)


def _freeze(v: Any) -> Any:
    return tuple(_freeze(x) for x in v) if isinstance(v, (list, tuple)) else v


def _reference_config(method: str, overrides: dict[str, int], knowledge: str) -> dict[str, Any]:
    """Every field of the reference search's `ReferenceConfig` (defaults + the study's [reference])."""
    from solvers.pareto.reference import ReferenceConfig

    return dataclasses.asdict(ReferenceConfig(**{**overrides, "algorithm": method, "knowledge": knowledge}))


def resolve_run(spec: Spec, method: str, point: dict[str, Any], seed: int) -> Run:
    from solvers import api

    fam = api.family(method)
    sc_over = {**spec.scenario, **{k[9:]: v for k, v in point.items() if k.startswith("scenario.")}}
    hp_full = None
    if fam == "drl":
        from solvers.drl.common import HParams
        from solvers.drl.presets import preset

        pre = preset(method)
        sc_over = {**sc_over, **pre["scenario"]}
        hp = {**pre["hp"], **spec.hp, **{k[3:]: v for k, v in point.items() if k.startswith("hp.")}}
        if "lr" in point:
            hp["actor_lr"], hp["critic_lr"] = point["lr"]
        if "schedule" in point:
            hp["schedule"] = point["schedule"]
        hp_full = dataclasses.asdict(HParams().with_overrides(hp))
    scenario = Scenario().with_overrides(sc_over)
    knowledge = point.get("knowledge", spec.run["knowledge"])
    cfg: dict[str, Any] = {"format": FORMAT, "method": method, "family": fam, "version": code_version(fam),
                           "scenario": scenario.to_dict(), "seed": int(seed),
                           "eval_episodes": spec.run["eval_episodes"], "trajectory": spec.run["trajectory"]}
    if fam == "drl":
        cfg.update(hp=hp_full, episodes=spec.run["episodes"], eval_every=spec.run["eval_every"])
    if fam in ("convex", "reference"):
        cfg["knowledge"] = knowledge
    if fam == "reference":
        cfg["reference"] = _reference_config(method, spec.reference, knowledge)
    text = _canonical(cfg)
    return Run(method, fam, tuple((k, _freeze(v)) for k, v in point.items()), int(seed), scenario,
               tuple(sorted(hp_full.items())) if hp_full else None,
               spec.run["episodes"] if fam == "drl" else 0, spec.run["eval_episodes"],
               spec.run["eval_every"] if fam == "drl" else 0, knowledge if fam in ("convex", "reference") else "full",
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

_PER_AGENT = ("actor_lr", "critic_lr", "schedule")


@dataclass(frozen=True)
class JobPlan:
    """Runs that go as one `solvers.api.Job`; agent k of the job is runs[k]."""

    method: str
    family: str
    runs: tuple[Run, ...]
    key: str  # hash of the member run keys: the job's directory name

    def job(self, device: str = "cpu"):
        from solvers import api

        r0 = self.runs[0]
        kw: dict[str, Any] = {}
        if self.family == "drl":
            hp = r0.hp_dict
            lrs = [(r.hp_dict["actor_lr"], r.hp_dict["critic_lr"]) for r in self.runs]
            schedules = [r.hp_dict["schedule"] for r in self.runs]
            if len(set(lrs)) > 1:
                kw["lrs"] = tuple(lrs)
            if len(set(schedules)) > 1:
                kw["schedules"] = tuple(schedules)
            kw.update(hp=hp, episodes=r0.episodes, eval_every=r0.eval_every)
        if self.family == "reference":
            kw["hp"] = json.loads(r0.config)["reference"]  # the ReferenceConfig of the search
        return api.Job(self.method, tuple(r.scenario for r in self.runs), tuple(r.seed for r in self.runs),
                       eval_episodes=r0.eval_episodes, knowledge=r0.knowledge, device=device, **kw)


def shape_key(r: Run) -> tuple:
    """Runs with the same shape key can share one batched job."""
    hp = tuple((k, v) for k, v in (r.hp or ()) if k not in _PER_AGENT)
    if r.family == "reference":
        hp = (("reference", _canonical(json.loads(r.config)["reference"])),)
    return (r.method, r.scenario.shape_key(), r.scenario.horizon.slots, r.episodes, r.eval_episodes, r.eval_every,
            r.knowledge, r.trajectory, hp)


def group(runs: list[Run], max_agents: int = 0, workers: int = 1) -> list[JobPlan]:
    """Batched jobs of the given runs, in order of first appearance.

    DRL runs of one shape key form one job (K agents), cut into jobs of at most `max_agents` agents
    when it is set. Methods that do not learn gain nothing from a batch (the api evaluates their runs
    one after another), so their groups are cut into `workers` balanced jobs to keep every worker busy;
    their numbers do not depend on the cut. A reference search (NSGA) serves every weight of one seed, so
    its runs are grouped per seed: one search per job."""
    groups: dict[tuple, list[Run]] = {}
    for r in unique(runs):
        groups.setdefault(shape_key(r) + ((r.seed,) if r.family == "reference" else ()), []).append(r)
    plans = []
    for members in groups.values():
        fam = members[0].family
        if fam == "drl":
            size = max_agents or len(members)
        elif fam == "reference":
            size = len(members)
        else:
            size = -(-len(members) // max(1, workers))
        for i in range(0, len(members), size):
            chunk = tuple(members[i:i + size])
            key = hashlib.sha256(",".join(r.key for r in chunk).encode()).hexdigest()[:16]
            plans.append(JobPlan(chunk[0].method, fam, chunk, key))
    return plans
