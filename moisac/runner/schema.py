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
    [profiles.long]
    extends = "quick"                     # start from another profile, then merge this one over it

The options tables (``[hp]``, ``[reference]``) are those of the registered methods' options types
(`solvers.api.Options`): each type checks its own names and values, and ``hp.<name>`` sweep keys exist
because `HParams` allows sweeping; ``lr`` and ``schedule`` are its per-agent fields.

Shared profiles: a file ``profiles.toml`` beside the study files holds profile tables (``[quick]``,
``[paper]``, ...; the same keys as a ``[profiles.<name>]`` table, ``extends`` included). Every study in
that folder has them; its own ``[profiles.<name>]`` of the same name is merged over the shared one
(the same rules as a profile over the base), a new name is a profile of that study only.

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
from solvers import api

__all__ = ["METRICS", "PLOT_KINDS", "PROFILES_FILE", "Spec", "Study", "load_study", "find_study", "studies_dir",
           "study_files"]

METRICS = api.METRICS
PLOT_KINDS = ("bars", "lines", "curves", "trajectory", "pareto")
PROFILES_FILE = "profiles.toml"  # the shared profiles beside the study files

_BASE_TOP = {"name", "title", "description", "methods", "seeds", "metrics", "scenario", "run", "sweep", "plot",
             "profiles"}
_BASE_PROFILE = {"methods", "seeds", "metrics", "scenario", "run", "sweep", "plot", "extends"}
_MERGED = ("scenario", "run", "plot")  # profile tables merged key by key (and every options table)


def _options() -> dict[str, api.Options]:
    """The options types of the registered methods, by table name ([hp], [reference])."""
    return {m.options.name: m.options for m in api.REGISTRY.values() if m.options is not None}


def _top() -> set[str]:
    return _BASE_TOP | set(_options())


def _profile_keys() -> set[str]:
    return _BASE_PROFILE | set(_options())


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


def study_files(folder: str | Path) -> list[Path]:
    """The study files of a folder (every *.toml but the shared profiles), sorted."""
    return sorted(f for f in Path(folder).glob("*.toml") if f.name != PROFILES_FILE)


def find_study(name_or_path: str | Path) -> Path:
    """A path to a study file, or a study name looked up in ./studies and the repository's studies/."""
    p = Path(name_or_path)
    if p.name == PROFILES_FILE or p.name == Path(PROFILES_FILE).stem:
        raise ConfigError("FILE", str(name_or_path), f"a study file ({PROFILES_FILE} holds the shared profiles)")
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
    run: dict[str, Any]  # episodes, eval_episodes, eval_every, knowledge, trajectory, max_agents
    grid: dict[str, list]  # sweep key -> values (Cartesian product)
    zip: dict[str, list]  # sweep key -> values (side by side)
    plot: dict[str, Any]
    options: dict[str, dict[str, Any]] = field(default_factory=dict)  # options table -> overrides ([hp], [reference])

    @property
    def hp(self) -> dict[str, Any]:
        """The [hp] table: DRL hyperparameter overrides."""
        return self.options.get("hp", {})

    @property
    def reference(self) -> dict[str, Any]:
        """The [reference] table: the NSGA searches' ReferenceConfig overrides."""
        return self.options.get("reference", {})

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
    bodies: dict[str, dict[str, Any]] = field(default_factory=dict)  # each profile, shared and extends merged

    def spec(self, profile: str, max_runs: int | None = None) -> Spec:
        """The resolved profile; ConfigError when it has more runs than ``max_runs`` (default
        `moisac.budget.MAX_RUNS`), counted from its lists before any run is made."""
        if profile not in self.profiles:
            raise ConfigError("--profile", profile, f"one of the profiles of {self.path}: {list(self.profiles)}")
        return _resolve(self, profile, max_runs)


def _read_toml(path: Path) -> dict[str, Any]:
    """A TOML file's table; ConfigError naming the file when it is unreadable or not TOML."""
    try:
        data = path.read_bytes()
        if data.startswith(b"\xef\xbb\xbf"):  # tomllib would say only "Invalid statement (at line 1, column 1)"
            raise ConfigError("<toml>", "the file starts with a UTF-8 byte-order mark (BOM)",
                              "TOML without a byte-order mark (save the file as UTF-8 without BOM)", source=str(path))
        return tomllib.loads(data.decode("utf-8"))
    except tomllib.TOMLDecodeError as e:
        raise ConfigError("<toml>", str(e), "valid TOML", source=str(path)) from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError("FILE", str(path), f"a readable text file ({e})") from None


def load_study(name_or_path: str | Path) -> Study:
    """Parse and check a study file, every profile of it; raises ConfigError naming file and key."""
    path = find_study(name_or_path)
    src = str(path)
    raw = _read_toml(path)
    shared = _shared_profiles(path.parent / PROFILES_FILE)
    try:
        _check_table(raw, "", _top())
        if "methods" not in raw:
            raise ConfigError("methods", None, "a list of methods (required)")
        name = raw.get("name", path.stem)
        coerce("name", name, str)
        profiles = raw.get("profiles", {})
        _table(profiles, "profiles")
        _check_profiles(profiles, "profiles.")
        _check_parts(raw, "")
        names = list(dict.fromkeys([*shared, *profiles]))
        bodies = {p: _body(p, profiles, shared, "profiles.") for p in names}
        study = Study(path, name, raw, tuple(names), bodies)
        for p in names:
            _resolve(study, p)
        if not names:
            raise ConfigError("profiles", None, "at least one [profiles.<name>] table (for example quick and paper)")
    except ConfigError as e:
        raise e.with_source(src) from None
    return study


def _check_profiles(profiles: Mapping, pfx: str) -> None:
    for p, body in profiles.items():
        _table(body, f"{pfx}{p}")
        _check_table(body, f"{pfx}{p}.", _profile_keys())
        if "extends" in body:
            coerce(f"{pfx}{p}.extends", body["extends"], str)
        _check_parts(body, f"{pfx}{p}.")


def _shared_profiles(path: Path) -> dict[str, dict[str, Any]]:
    """The shared profiles of a folder (``profiles.toml``), each with its ``extends`` merged; {} without one."""
    if not path.is_file():
        return {}
    src = str(path)
    raw = _read_toml(path)
    try:
        _check_profiles(raw, "")
        return {p: _body(p, raw, {}, "") for p in raw}
    except ConfigError as e:
        raise e.with_source(src) from None


def _body(name: str, own: Mapping, shared: Mapping, pfx: str, seen: tuple[str, ...] = ()) -> dict[str, Any]:
    """Profile `name` of a study: its own table merged over what it extends (``extends = "<profile>"``,
    else the shared profile of the same name, else nothing)."""
    if name in seen:
        raise ConfigError(f"{pfx}{seen[-1]}.extends", name, f"a profile that does not extend itself ({' -> '.join(seen + (name,))})")
    body = own.get(name)
    if body is None:
        return dict(shared[name])
    if "extends" in body:
        parent_name = body["extends"]
        if parent_name not in own and parent_name not in shared:
            raise ConfigError(f"{pfx}{name}.extends", parent_name,
                              f"the name of a profile: {sorted({*own, *shared})}")
        parent = _body(parent_name, own, shared, pfx, seen + (name,))
    else:
        parent = shared.get(name, {})
    return _merge(parent, {k: v for k, v in body.items() if k != "extends"})


def _merge(parent: Mapping, child: Mapping) -> dict[str, Any]:
    """A profile `child` over `parent`: tables key by key, sweep lists key by key per part, lists replaced."""
    out = dict(parent)
    for k, v in child.items():
        if k in _MERGED or k in _options():
            out[k] = {**_flat(parent.get(k, {}), ""), **_flat(v, "")}
        elif k == "sweep":
            p = parent.get("sweep", {})
            out[k] = {part: {**_flat(p.get(part, {}), ""), **_flat(v.get(part, {}), "")}
                      for part in dict.fromkeys([*p, *v])}
        else:
            out[k] = v
    return out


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
    if not isinstance(v, list) or not v:
        raise ConfigError(key, v, "a non-empty list of method names")
    for i, m in enumerate(v):
        if m not in api.REGISTRY:
            raise ConfigError(f"{key}[{i}]", m, f"one of the methods {list(api.REGISTRY)}")
    if len(set(v)) != len(v):
        raise ConfigError(key, v, "each method once")
    return tuple(v)


def _seeds(v: Any, key: str) -> tuple[int, ...]:
    if not isinstance(v, list) or not v:
        raise ConfigError(key, v, "a non-empty list of integer seeds")
    # plain non-negative ints (the usual list) as they are; anything else through the checked coercion
    out = tuple(v) if all(type(x) is int and x >= 0 for x in v) else coerce(key, v, tuple[int, ...])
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
    names = Scenario.field_names()
    for k, v in flat.items():
        if k not in names:  # the key is what is wrong, not its value: name it as unknown
            from moisac.names import UnknownName

            raise UnknownName(f"{key}.{k}", k, names, "scenario field")
        try:
            Scenario().with_overrides({k: v})
        except ConfigError as e:
            raise ConfigError(f"{key}.{e.field}", e.value, e.expected) from None
    return flat


def _options_table(name: str):
    def check(d: Any, key: str) -> dict[str, Any]:
        _table(d, key)
        return _options()[name].check(d, key)

    return check


def _run(d: Any, key: str) -> dict[str, Any]:
    _check_table(d, key + ".", _RUN)
    out = {}
    for k, v in d.items():
        tp, lo = _RUN[k]
        out[k] = coerce(f"{key}.{k}", v, tp)
        if lo is not None and out[k] < lo:
            raise ConfigError(f"{key}.{k}", v, f"an integer >= {lo}")
    return out


def _per_agent() -> dict[str, tuple[api.Options, api.PerAgent]]:
    """Per-agent sweep keys (lr, schedule) -> (their options type, the per-agent fields)."""
    return {pa.sweep: (o, pa) for o in _options().values() for pa in o.per_agent}


def _sweep_names() -> str:
    opts = [f"{o.name}.<name>" for o in _options().values() if o.sweep]
    return ", ".join(["scenario.<field>", *opts, *_per_agent(), "knowledge"])


def _sweep_value(k: str, v: Any, key: str) -> Any:
    per_agent = _per_agent()
    if k in per_agent:
        o, pa = per_agent[k]
        return o.sweep_value(pa, v, key)
    if k == "knowledge":
        return coerce(key, v, _RUN["knowledge"][0])
    raise ConfigError(key, v, f"a sweep key {_sweep_names()}")


_SIMPLEX_KEYS = ("scenario.reward.zeta",)


def _simplex(t: Any, key: str) -> dict[str, list]:
    """[sweep.simplex]: key = n_partitions -> the das-dennis weights (pymoo), as a zipped list."""
    _table(t, key)
    out = {}
    for k, p in _flat(t, key + ".").items():
        if k not in _SIMPLEX_KEYS:
            raise ConfigError(f"{key}.{k}", p, f"one of {list(_SIMPLEX_KEYS)}")
        if isinstance(p, bool) or not isinstance(p, int) or not 1 <= p <= 50:
            raise ConfigError(f"{key}.{k}", p, "an integer number of partitions in [1, 50]")
        out[k] = [[round(float(x), 12) for x in w] for w in api.weights(p, 3)]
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
            elif (o := _sweep_options(k)) is not None:
                hints, name = o.hints(), k[len(o.name) + 1:]
                if name not in hints:
                    raise ConfigError(kk, vals, f"{o.name}.<name> with <name> one of {sorted(hints)}")
                vals = [coerce(f"{kk}[{i}]", v, hints[name]) for i, v in enumerate(vals)]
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


def _sweep_options(k: str) -> api.Options | None:
    """The options type whose ``<name>.<field>`` sweep key `k` is (hp.hidden), or None."""
    return next((o for o in _options().values() if o.sweep and k.startswith(o.name + ".")), None)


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
    checks = {"methods": _methods, "seeds": _seeds, "metrics": _metrics, "scenario": _scenario,
              "run": _run, "sweep": _sweep, "plot": _plot, "title": lambda v, k: coerce(k, v, str),
              "description": lambda v, k: coerce(k, v, str), **{o: _options_table(o) for o in _options()}}
    for k, fn in checks.items():
        if k in d:
            fn(d[k], prefix + k)


# ----------------------------------------------------------------------------------------------
# Merging a profile over the base, and the checks of the merged whole
# ----------------------------------------------------------------------------------------------


def _count_runs(spec: Spec, pfx: str, own: set[str], max_runs: int | None) -> None:
    """The pre-flight count of a study's runs: methods x sweep points x seeds, from the lists' lengths
    (nothing expanded), against ``max_runs`` (`moisac.budget.check_runs`); the error names the key of
    the largest factor (under ``profiles.<name>.`` where the profile sets it: ``own``)."""
    import math

    from moisac.budget import check_runs

    points = math.prod(len(v) for v in spec.grid.values()) * (len(next(iter(spec.zip.values()))) if spec.zip else 1)
    factors = {"methods": len(spec.methods), "sweep": points, "seeds": len(spec.seeds)}
    try:
        check_runs(math.prod(factors.values()), factors, max_runs)
    except ConfigError as e:
        raise ConfigError((pfx if e.field in own else "") + e.field, e.value, e.expected) from None


def _resolve(study: Study, profile: str, max_runs: int | None = None) -> Spec:
    base, prof = study.raw, study.bodies[profile]
    pfx = f"profiles.{profile}."

    def pick(k, default):
        return prof[k] if k in prof else base.get(k, default)

    methods = _methods(pick("methods", None), (pfx if "methods" in prof else "") + "methods")
    seeds = _seeds(pick("seeds", [0]), (pfx if "seeds" in prof else "") + "seeds")
    metrics = _metrics(pick("metrics", ["return", "rate", "gain_db", "energy"]),
                       (pfx if "metrics" in prof else "") + "metrics")
    scenario = {**_scenario(base.get("scenario", {}), "scenario"), **_scenario(prof.get("scenario", {}), pfx + "scenario")}
    options = {o: {**_options_table(o)(base.get(o, {}), o), **_options_table(o)(prof.get(o, {}), pfx + o)}
               for o in _options()}
    run = {**_RUN_DEFAULTS, **_run(base.get("run", {}), "run"), **_run(prof.get("run", {}), pfx + "run")}
    g0, z0 = _sweep(base.get("sweep", {}), "sweep")
    g1, z1 = _sweep(prof.get("sweep", {}), pfx + "sweep")
    grid, zipped = {**g0, **g1}, {**z0, **z1}
    if zipped and len({len(v) for v in zipped.values()}) != 1:
        raise ConfigError(pfx + "sweep.zip", {k: len(v) for k, v in zipped.items()}, "lists of one length after merging")
    plot = {**_plot(base.get("plot", {}), "plot"), **_plot(prof.get("plot", {}), pfx + "plot")}
    spec = Spec(study.name, str(study.path), profile, coerce("title", base.get("title", study.name), str),
                methods, seeds, metrics, scenario, run, grid, zipped, plot, options)
    _count_runs(spec, pfx, set(prof), max_runs)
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
    """Every sweep point resolves to a valid scenario and valid options of its methods (cross-field checks)."""
    used = {api.method(m).options.name: api.method(m).options for m in spec.methods if api.method(m).options}
    for p in spec.points():
        sc = {**spec.scenario, **{k[9:]: v for k, v in p.items() if k.startswith("scenario.")}}
        where = ", ".join(f"{k}={v!r}" for k, v in p.items()) or "the base point"
        try:
            Scenario().with_overrides(sc)
        except ConfigError as e:
            raise ConfigError(f"scenario.{e.field}", e.value, f"{e.expected} (at sweep point {where}, profile "
                                                                 f"{spec.profile})") from None
        for o in used.values():
            if not o.sweep:
                continue  # nothing of it varies over the points: its table was checked whole
            vals = {**spec.options.get(o.name, {}), **{k[len(o.name) + 1:]: v for k, v in p.items()
                                                      if k.startswith(o.name + ".")}}
            try:
                o.build(vals)
            except ConfigError as e:
                raise ConfigError(e.field, e.value, f"{e.expected} (at sweep point {where}, profile "
                                                    f"{spec.profile})") from None


def spec_to_dict(spec: Spec) -> dict[str, Any]:
    return copy.deepcopy(dataclasses.asdict(spec))
