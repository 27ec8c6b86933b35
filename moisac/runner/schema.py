"""Study files: the TOML schema, checked whole before anything runs.

A study file names a figure's experiment once; a *profile* (``quick``, ``paper``) resolves it into a
`Spec`, the validated, fully merged description that `expand` turns into runs. Layout (every table
optional except ``methods``):

    name = "fig6_power"                  # default: the file's stem
    title = "Fig. 6: objectives vs P_max"
    methods = ["gdmddpg", "ddpg", "sac", "ao-hover", "ao-greedy", "sensing-optimal"]
    seeds = [0, 1, 2]
    metrics = ["rate", "gain_db", "energy"]

    [scenario]                            # base overrides of moisac.Scenario, nested or dotted
    "horizon.slots" = 100
    [hp]                                  # DRL hyperparameters (solvers.drl.common.HParams)
    hidden = 256
    [run]                                 # budget and evaluation
    episodes = 4500                       # training episodes (DRL)
    eval_episodes = 10                    # fresh evaluation episodes per run (every method)
    eval_every = 0                        # DRL: evaluation every n episodes (0: at the end only)
    knowledge = "full"                    # convex baselines: "full" or "los" channel knowledge
    trajectory = false                    # record the UAV path of evaluation episode 0
    max_agents = 0                        # DRL: at most this many agents per batched job (0: no limit)

    [sweep.grid]                          # the Cartesian product of these lists ...
    "scenario.bs.power_dbm" = [20, 25, 30, 35, 40]
    [sweep.zip]                           # ... times these lists taken side by side (equal lengths)
    "lr" = [1e-3, 5e-4]                   # sweep keys: scenario.<field>, hp.<name>, lr, schedule, knowledge
    [sweep.simplex]                       # das-dennis weights with this many partitions, zipped in:
    "scenario.reward.zeta" = 4            # (p+1)(p+2)/2 weight vectors (15 for p = 4)

    [reference]                           # NSGA reference methods (nsga2, nsga3): search sizes
    pop_size = 24                         # pop_size, generations, train_episodes, beam_levels, loiter_sides

    [plot]
    kind = "lines"                        # bars | lines | curves | trajectory | pareto
    x = "scenario.bs.power_dbm"

    [profiles.quick]                      # merged over the above: scenario/hp/run/plot tables key
    run = { episodes = 60 }               # by key, methods/seeds/metrics replaced, sweep lists
    [profiles.quick.scenario]             # replaced (or added) key by key
    "horizon.slots" = 20

Every error is a `ConfigError` naming the file, the dotted key and what was expected.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from moisac.scenario import ConfigError, Scenario, coerce

__all__ = ["METRICS", "PLOT_KINDS", "Spec", "Study", "load_study", "find_study", "studies_dir"]

METRICS = ("return", "rate", "gain_db", "energy", "penalties", "rate_bound", "gain_bound_db")
PLOT_KINDS = ("bars", "lines", "curves", "trajectory", "pareto")
SPECIAL_SWEEP = ("lr", "schedule", "knowledge")

_TOP = {"name", "title", "description", "methods", "seeds", "metrics", "scenario", "hp", "run", "sweep",
        "plot", "reference", "profiles"}
_PROFILE = {"methods", "seeds", "metrics", "scenario", "hp", "run", "sweep", "plot", "reference"}
# [reference]: the NSGA reference front's search sizes (solvers.pareto.reference.ReferenceConfig)
_REFERENCE = {"pop_size": 4, "generations": 1, "train_episodes": 1, "beam_levels": 2, "loiter_sides": 3}
_RUN = {"episodes": (int, 1), "eval_episodes": (int, 1), "eval_every": (int, 0), "max_agents": (int, 0),
        "knowledge": (typing.Literal["full", "los"], None), "trajectory": (bool, None)}
_RUN_DEFAULTS = {"episodes": 200, "eval_episodes": 3, "eval_every": 0, "max_agents": 0, "knowledge": "full",
                 "trajectory": False}
_PLOT = {"kind": str, "x": str, "hue": str, "source": typing.Literal["train", "eval"], "smooth": int,
         "width": typing.Literal["single", "double"], "height": float, "xlabel": str, "title": str,
         "panels": tuple[str, ...], "xscale": typing.Literal["linear", "log"], "baselines": bool}


def studies_dir() -> Path:
    """The repository's studies/ folder (beside the moisac package)."""
    return Path(__file__).resolve().parents[2] / "studies"


def find_study(name_or_path: str | Path) -> Path:
    """A path to a study file, or a study name looked up in ./studies and the repository's studies/."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        if p.is_file():
            return p
        raise ConfigError("FILE", str(name_or_path), "an existing study file (.toml)")
    for d in (Path("studies"), studies_dir()):
        if (d / f"{p.name}.toml").is_file():
            return d / f"{p.name}.toml"
    raise ConfigError("FILE", str(name_or_path), f"a study file or a study name in {studies_dir()}")


# ----------------------------------------------------------------------------------------------
# The resolved spec of one profile
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Spec:
    """One study under one profile: everything `expand` needs, validated."""

    name: str
    path: str
    profile: str
    title: str
    methods: tuple[str, ...]
    seeds: tuple[int, ...]
    metrics: tuple[str, ...]
    scenario: dict[str, Any]  # dotted scenario overrides
    hp: dict[str, Any]  # hyperparameter overrides
    run: dict[str, Any]  # episodes, eval_episodes, eval_every, knowledge, trajectory, max_agents
    grid: dict[str, list]  # sweep key -> values (Cartesian product)
    zip: dict[str, list]  # sweep key -> values (side by side)
    plot: dict[str, Any]
    reference: dict[str, int] = field(default_factory=dict)  # ReferenceConfig overrides (nsga2, nsga3)

    @property
    def sweep_keys(self) -> list[str]:
        return list(self.grid) + [k for k in self.zip if k not in self.grid]

    def points(self) -> list[dict[str, Any]]:
        """Every sweep point, in file order: the grid's product (last key fastest) times the zip."""
        import itertools

        gk = list(self.grid)
        grid = [dict(zip(gk, vals)) for vals in itertools.product(*(self.grid[k] for k in gk))] or [{}]
        n = len(next(iter(self.zip.values()))) if self.zip else 0
        zipped = [{k: v[i] for k, v in self.zip.items()} for i in range(n)] or [{}]
        return [{**g, **z} for g in grid for z in zipped]


@dataclass
class Study:
    """A parsed and validated study file; `spec(profile)` resolves one profile."""

    path: Path
    name: str
    raw: dict[str, Any]
    profiles: tuple[str, ...] = field(default_factory=tuple)

    def spec(self, profile: str) -> Spec:
        if profile not in self.profiles:
            raise ConfigError("--profile", profile, f"one of the profiles of {self.path}: {list(self.profiles)}")
        return _resolve(self, profile)


def load_study(name_or_path: str | Path) -> Study:
    """Parse and check a study file, every profile of it; raises ConfigError naming file and key."""
    path = find_study(name_or_path)
    src = str(path)
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ConfigError("<toml>", str(e), "valid TOML", source=src) from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError("FILE", src, f"a readable text file ({e})") from None
    try:
        _check_table(raw, "", _TOP)
        if "methods" not in raw:
            raise ConfigError("methods", None, "a list of methods (required)")
        name = raw.get("name", path.stem)
        coerce("name", name, str)
        profiles = raw.get("profiles", {})
        _table(profiles, "profiles")
        for p, body in profiles.items():
            _table(body, f"profiles.{p}")
            _check_table(body, f"profiles.{p}.", _PROFILE)
        study = Study(path, name, raw, tuple(profiles))
        _check_parts(raw, "")
        for p, body in profiles.items():
            _check_parts(body, f"profiles.{p}.")
        for p in profiles:
            _resolve(study, p)
        if not profiles:
            raise ConfigError("profiles", None, "at least one [profiles.<name>] table (for example quick and paper)")
    except ConfigError as e:
        raise e.with_source(src) from None
    return study


# ----------------------------------------------------------------------------------------------
# Checks of single parts (types and names), with the dotted key of where they stand in the file
# ----------------------------------------------------------------------------------------------


def _table(v: Any, key: str) -> None:
    if not isinstance(v, Mapping):
        raise ConfigError(key, v, "a table")


def _check_table(d: Mapping, prefix: str, allowed) -> None:
    _table(d, prefix.rstrip(".") or "<study>")
    for k in d:
        if k not in allowed:
            raise ConfigError(f"{prefix}{k}", d[k], f"one of the keys {sorted(allowed)}")


def _flat(d: Mapping, prefix: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, Mapping):
            out.update({f"{k}.{kk}": vv for kk, vv in _flat(v, f"{prefix}{k}.").items()})
        else:
            out[k] = v
    return out


def _methods(v: Any, key: str) -> tuple[str, ...]:
    from solvers import api

    if not isinstance(v, list) or not v:
        raise ConfigError(key, v, "a non-empty list of method names")
    for i, m in enumerate(v):
        if m not in api.METHODS:
            raise ConfigError(f"{key}[{i}]", m, f"one of the methods {list(api.METHODS)}")
    if len(set(v)) != len(v):
        raise ConfigError(key, v, "each method once")
    return tuple(v)


def _seeds(v: Any, key: str) -> tuple[int, ...]:
    if not isinstance(v, list) or not v:
        raise ConfigError(key, v, "a non-empty list of integer seeds")
    out = coerce(key, v, tuple[int, ...])
    if len(set(out)) != len(out) or min(out) < 0:
        raise ConfigError(key, v, "distinct integer seeds >= 0")
    return out


def _metrics(v: Any, key: str) -> tuple[str, ...]:
    if not isinstance(v, list) or not v:
        raise ConfigError(key, v, f"a non-empty list of metrics from {list(METRICS)}")
    for i, m in enumerate(v):
        if m not in METRICS:
            raise ConfigError(f"{key}[{i}]", m, f"one of the metrics {list(METRICS)}")
    return tuple(v)


def _scenario(d: Any, key: str) -> dict[str, Any]:
    _table(d, key)
    flat = _flat(d, key + ".")
    names = set(Scenario.field_names())
    for k, v in flat.items():
        if k not in names:
            raise ConfigError(f"{key}.{k}", v, f"a scenario field, one of {sorted(names)}")
        try:
            Scenario().with_overrides({k: v})
        except ConfigError as e:
            raise ConfigError(f"{key}.{e.field}", e.value, e.expected) from None
    return flat


def _hp_hints() -> dict[str, Any]:
    from solvers.drl.common import HParams

    return {k: v for k, v in typing.get_type_hints(HParams).items()}


def _hp(d: Any, key: str) -> dict[str, Any]:
    _table(d, key)
    hints = _hp_hints()
    out = {}
    for k, v in d.items():
        if k not in hints:
            raise ConfigError(f"{key}.{k}", v, f"a hyperparameter, one of {sorted(hints)}")
        out[k] = coerce(f"{key}.{k}", v, hints[k])
    return out


def _run(d: Any, key: str) -> dict[str, Any]:
    _check_table(d, key + ".", _RUN)
    out = {}
    for k, v in d.items():
        tp, lo = _RUN[k]
        out[k] = coerce(f"{key}.{k}", v, tp)
        if lo is not None and out[k] < lo:
            raise ConfigError(f"{key}.{k}", v, f"an integer >= {lo}")
    return out


def _lr(v: Any, key: str) -> tuple[float, float]:
    if isinstance(v, list):
        a, c = coerce(key, v, tuple[float, float])
    else:
        a = c = coerce(key, v, float)
    if not (a > 0 and c > 0 and math.isfinite(a) and math.isfinite(c)):
        raise ConfigError(key, v, "a learning rate > 0, or [actor, critic] learning rates > 0")
    return (a, c)


def _sweep_value(k: str, v: Any, key: str) -> Any:
    if k == "lr":
        return list(_lr(v, key))
    if k == "schedule":
        return coerce(key, v, _hp_hints()["schedule"])
    if k == "knowledge":
        return coerce(key, v, _RUN["knowledge"][0])
    raise ConfigError(key, v, "a sweep key scenario.<field>, hp.<name>, lr, schedule or knowledge")


_SIMPLEX_KEYS = ("scenario.reward.zeta",)


def _simplex(t: Any, key: str) -> dict[str, list]:
    """[sweep.simplex]: key = n_partitions -> the das-dennis weights (pymoo), as a zipped list."""
    from solvers.pareto import weights

    _table(t, key)
    out = {}
    for k, p in _flat(t, key + ".").items():
        if k not in _SIMPLEX_KEYS:
            raise ConfigError(f"{key}.{k}", p, f"one of {list(_SIMPLEX_KEYS)}")
        if isinstance(p, bool) or not isinstance(p, int) or not 1 <= p <= 50:
            raise ConfigError(f"{key}.{k}", p, "an integer number of partitions in [1, 50]")
        out[k] = [[round(float(x), 12) for x in w] for w in weights(p, 3)]
    return out


def _sweep(d: Any, key: str) -> tuple[dict[str, list], dict[str, list]]:
    _check_table(d, key + ".", {"grid", "zip", "simplex"})
    out: list[dict[str, list]] = []
    for part in ("grid", "zip"):
        t = d.get(part, {})
        _table(t, f"{key}.{part}")
        flat = _flat(t, f"{key}.{part}.")
        res = {}
        for k, vals in flat.items():
            kk = f"{key}.{part}.{k}"
            if not isinstance(vals, list) or not vals:
                raise ConfigError(kk, vals, "a non-empty list of values")
            if k.startswith("scenario."):
                names = set(Scenario.field_names())
                if k[9:] not in names:
                    raise ConfigError(kk, vals, f"scenario.<field> with <field> one of {sorted(names)}")
                for i, v in enumerate(vals):
                    try:
                        Scenario().with_overrides({k[9:]: v})
                    except ConfigError as e:
                        if e.field == k[9:] or e.field.startswith(k[9:] + "["):
                            raise ConfigError(f"{kk}[{i}]", v, e.expected) from None
                        # a cross-field check (e.g. altitude vs BS height) is judged on the merged point
            elif k.startswith("hp."):
                hints = _hp_hints()
                if k[3:] not in hints:
                    raise ConfigError(kk, vals, f"hp.<name> with <name> one of {sorted(hints)}")
                vals = [coerce(f"{kk}[{i}]", v, hints[k[3:]]) for i, v in enumerate(vals)]
            else:
                vals = [_sweep_value(k, v, f"{kk}[{i}]") for i, v in enumerate(vals)]
            res[k] = vals
        out.append(res)
    grid, zipped = out
    for k, v in _simplex(d.get("simplex", {}), key + ".simplex").items():
        if k in zipped or k in grid:
            raise ConfigError(f"{key}.simplex.{k}", None, "a key that is not also in sweep.grid or sweep.zip")
        zipped[k] = v
    if zipped and len({len(v) for v in zipped.values()}) != 1:
        raise ConfigError(f"{key}.zip", {k: len(v) for k, v in zipped.items()}, "lists of one length")
    both = set(grid) & set(zipped)
    if both:
        raise ConfigError(f"{key}.zip.{sorted(both)[0]}", None, "a key that is not also in sweep.grid")
    return grid, zipped


def _reference(d: Any, key: str) -> dict[str, int]:
    _table(d, key)
    _check_table(d, key + ".", set(_REFERENCE))
    out = {}
    for k, v in d.items():
        out[k] = coerce(f"{key}.{k}", v, int)
        if out[k] < _REFERENCE[k]:
            raise ConfigError(f"{key}.{k}", v, f"an integer >= {_REFERENCE[k]}")
    return out


def _plot(d: Any, key: str) -> dict[str, Any]:
    _check_table(d, key + ".", _PLOT)
    out = {}
    for k, v in d.items():
        out[k] = coerce(f"{key}.{k}", v, _PLOT[k])
    if "kind" in out and out["kind"] not in PLOT_KINDS:
        raise ConfigError(f"{key}.kind", out["kind"], f"one of {list(PLOT_KINDS)}")
    if "smooth" in out and out["smooth"] < 1:
        raise ConfigError(f"{key}.smooth", out["smooth"], "an integer >= 1")
    if "panels" in out:
        _metrics(list(out["panels"]), f"{key}.panels")
    return out


def _check_parts(d: Mapping, prefix: str) -> None:
    checks = {"methods": _methods, "seeds": _seeds, "metrics": _metrics, "scenario": _scenario, "hp": _hp,
              "run": _run, "sweep": _sweep, "plot": _plot, "reference": _reference, "title": lambda v, k: coerce(k, v, str),
              "description": lambda v, k: coerce(k, v, str)}
    for k, fn in checks.items():
        if k in d:
            fn(d[k], prefix + k)


# ----------------------------------------------------------------------------------------------
# Merging a profile over the base, and the checks of the merged whole
# ----------------------------------------------------------------------------------------------


def _resolve(study: Study, profile: str) -> Spec:
    base, prof = study.raw, study.raw["profiles"][profile]
    pfx = f"profiles.{profile}."

    def pick(k, default):
        return prof[k] if k in prof else base.get(k, default)

    methods = _methods(pick("methods", None), (pfx if "methods" in prof else "") + "methods")
    seeds = _seeds(pick("seeds", [0]), (pfx if "seeds" in prof else "") + "seeds")
    metrics = _metrics(pick("metrics", ["return", "rate", "gain_db", "energy"]),
                       (pfx if "metrics" in prof else "") + "metrics")
    scenario = {**_scenario(base.get("scenario", {}), "scenario"), **_scenario(prof.get("scenario", {}), pfx + "scenario")}
    hp = {**_hp(base.get("hp", {}), "hp"), **_hp(prof.get("hp", {}), pfx + "hp")}
    run = {**_RUN_DEFAULTS, **_run(base.get("run", {}), "run"), **_run(prof.get("run", {}), pfx + "run")}
    g0, z0 = _sweep(base.get("sweep", {}), "sweep")
    g1, z1 = _sweep(prof.get("sweep", {}), pfx + "sweep")
    grid, zipped = {**g0, **g1}, {**z0, **z1}
    if zipped and len({len(v) for v in zipped.values()}) != 1:
        raise ConfigError(pfx + "sweep.zip", {k: len(v) for k, v in zipped.items()}, "lists of one length after merging")
    plot = {**_plot(base.get("plot", {}), "plot"), **_plot(prof.get("plot", {}), pfx + "plot")}
    reference = {**_reference(base.get("reference", {}), "reference"),
                 **_reference(prof.get("reference", {}), pfx + "reference")}
    spec = Spec(study.name, str(study.path), profile, coerce("title", base.get("title", study.name), str),
                methods, seeds, metrics, scenario, hp, run, grid, zipped, plot, reference)
    _check_plot(spec, pfx)
    _check_points(spec, pfx)
    return spec


def _check_plot(spec: Spec, pfx: str) -> None:
    plot = spec.plot
    kind = plot.get("kind")
    if kind is None:
        raise ConfigError("plot.kind", None, f"one of {list(PLOT_KINDS)} (required)")
    keys = spec.sweep_keys
    for k in ("x", "hue"):
        if k in plot and plot[k] != "method" and plot[k] not in keys:
            raise ConfigError(f"plot.{k}", plot[k], f"'method' or a sweep key of this study: {keys}")
    if kind == "lines" and "x" not in plot:
        raise ConfigError("plot.x", None, f"a sweep key for the x axis of a lines plot: {keys}")
    if kind == "curves" and plot.get("source") == "eval" and not spec.run["eval_every"]:
        raise ConfigError(pfx + "run.eval_every", 0, "evaluations during training (> 0) for eval curves")
    if kind == "trajectory" and not spec.run["trajectory"]:
        raise ConfigError("run.trajectory", False, "true for a trajectory plot")
    for i, m in enumerate(plot.get("panels", ())):
        if m not in spec.metrics:
            raise ConfigError(f"plot.panels[{i}]", m, f"one of the study's metrics {list(spec.metrics)}")


def _check_points(spec: Spec, pfx: str) -> None:
    """Every sweep point resolves to a valid scenario and hyperparameter set (cross-field checks)."""
    from solvers import api
    from solvers.drl.common import HParams

    drl = any(api.family(m) == "drl" for m in spec.methods)
    for p in spec.points():
        sc = {**spec.scenario, **{k[9:]: v for k, v in p.items() if k.startswith("scenario.")}}
        where = ", ".join(f"{k}={v!r}" for k, v in p.items()) or "the base point"
        try:
            Scenario().with_overrides(sc)
        except ConfigError as e:
            raise ConfigError(f"scenario.{e.field}", e.value, f"{e.expected} (at sweep point {where}, profile "
                                                                 f"{spec.profile})") from None
        if drl:
            hp = {**spec.hp, **{k[3:]: v for k, v in p.items() if k.startswith("hp.")}}
            try:
                HParams().with_overrides(hp)
            except ConfigError as e:
                raise ConfigError(e.field, e.value, f"{e.expected} (at sweep point {where}, profile "
                                                    f"{spec.profile})") from None


def spec_to_dict(spec: Spec) -> dict[str, Any]:
    return copy.deepcopy(dataclasses.asdict(spec))
