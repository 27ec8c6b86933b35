"""The method registry (solvers.api.REGISTRY) and the one door between moisac and the solvers.

* moisac imports nothing of solvers but `solvers.api` (read from the source with `ast`);
* the CLI help, the plot styles and the schema read the registry, so a method registered once is known
  everywhere; the DRL presets and the convex flight rules are the solvers' data, which the records carry;
* a toy method added in one place (one registry entry, its solver function and its options type, all
  in this file) runs a tiny study end to end: table, figure and the `moisac train` verb.
"""

from __future__ import annotations

import ast
import json
import re
import textwrap
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from moisac.cli import main
from moisac.env import IRSISACEnv
from solvers import api

ROOT = Path(__file__).resolve().parents[1]


# ----------------------------------------------------------------------------------------------
# The import contract
# ----------------------------------------------------------------------------------------------


def _docstrings(tree: ast.AST) -> set[int]:
    out = set()
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and body
                and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant)):
            out.add(id(body[0].value))
    return out


def solver_imports(path: Path) -> list[str]:
    """Every reference of a module to a solvers module other than solvers.api: import statements (at the
    top or inside functions) and module names in strings (importlib), docstrings aside."""
    tree = ast.parse(path.read_text())
    docs = _docstrings(tree)
    bad = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            bad += [a.name for a in node.names if a.name.startswith("solvers.") and a.name != "solvers.api"]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if node.module == "solvers":
                bad += [f"solvers.{a.name}" for a in node.names if a.name != "api"]
            elif node.module.startswith("solvers.") and node.module != "solvers.api":
                bad.append(node.module)
        elif (isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docs
              and re.fullmatch(r"solvers(\.\w+)+(:\w+)?", node.value)
              and not re.fullmatch(r"solvers\.api(\.\w+)*", node.value)):
            bad.append(f"{node.value!r} (a module named in a string)")
    return bad


def test_moisac_imports_only_solvers_api():
    files = sorted((ROOT / "moisac").rglob("*.py"))
    assert len(files) > 10
    found = {str(f.relative_to(ROOT)): b for f in files if (b := solver_imports(f))}
    assert found == {}, f"moisac reaches past solvers.api: {found}"


def test_the_contract_test_sees_every_form_of_import(tmp_path):
    f = tmp_path / "m.py"
    f.write_text(textwrap.dedent('''
        """Docstrings may name solvers.drl.train."""
        import solvers.api
        from solvers import api
        from solvers.api import Job
        import solvers.heuristic
        from solvers import drl
        from solvers.drl.train import train

        def f():
            from solvers.convex import run_episode
            return importlib.import_module("solvers.drl.bench")
    '''))
    assert solver_imports(f) == ["solvers.heuristic", "solvers.drl", "solvers.drl.train", "solvers.convex",
                                 "'solvers.drl.bench' (a module named in a string)"]


# ----------------------------------------------------------------------------------------------
# Everything reads the registry
# ----------------------------------------------------------------------------------------------


def test_every_method_is_complete_and_drawable():
    import matplotlib.colors
    import matplotlib.lines
    import matplotlib.markers

    from moisac.runner import plots

    assert len(api.REGISTRY) >= 16
    for name, m in api.REGISTRY.items():
        assert m.name == name and m.label and m.help and callable(m.solve)
        assert matplotlib.colors.is_color_like(m.color), name
        assert m.marker in matplotlib.markers.MarkerStyle.markers, name
        assert m.linestyle in matplotlib.lines.lineStyles, name
        assert plots.LABELS[name] == m.label and plots._color(name, 0) == m.color
        assert not (m.answers_all_weights and m.trajectory)
        if m.learns:
            assert m.trains
        assert m.batching in api.BATCHING
    colours = [m.color for m in api.REGISTRY.values() if not m.answers_all_weights]
    assert len(set(colours)) == len(colours), "two methods drawn in one colour"


def test_the_method_lists_elsewhere_are_views_of_the_registry():
    from moisac.runner import schema
    from solvers import conventions, pareto
    from solvers.convex import trajectories
    from solvers.drl.presets import PRESETS, preset

    drl = [n for n, m in api.REGISTRY.items() if m.options is api.HP]
    assert list(PRESETS) == drl and preset("comm-only")["scenario"] == {"reward.zeta": [1.0, 0.0, 0.0]}
    assert all(api.method(n).preset() == preset(n) for n in drl)  # the records carry the DRL package's presets
    assert api.methods(family="convex") == ("ao-hover", "ao-hover-los", "ao-greedy")
    assert {api.method(m).extra["flight"] for m in api.methods(family="convex")} <= set(trajectories.FLIGHTS)
    assert api.METHODS == tuple(api.REGISTRY) and api.REFERENCE == ("nsga2", "nsga3")
    assert schema.METRICS is api.METRICS is conventions.METRICS
    assert api.OBJECTIVES == pareto.OBJECTIVES
    assert api.eval_seed is conventions.eval_seed


def _cli_out(capsys, argv: list[str]) -> str:
    """What `moisac <argv>` prints, whether it returns 0 or exits with 0."""
    capsys.readouterr()
    try:
        assert main(argv) == 0
    except SystemExit as e:
        assert e.code in (0, None)
    return capsys.readouterr().out


def _method_listing(capsys) -> str:
    """``moisac train --help``, with ``--list-methods`` when the help points there for one line each."""
    out = _cli_out(capsys, ["train", "--help"])
    return out + _cli_out(capsys, ["train", "--list-methods"]) if "--list-methods" in out else out


def test_train_help_lists_every_method_and_the_hyperparameters(capsys):
    out = _method_listing(capsys)
    for name, m in api.REGISTRY.items():
        assert re.search(rf"^\s+{re.escape(name)}\s+{re.escape(m.help[:30])}", out, re.M), name
    hp = out + _cli_out(capsys, ["train", "--list-hp"])
    assert "actor_lr" in hp and "zeta_alpha" in hp and "critic_lr" in hp  # the hyperparameter table (api.hp_help)


def test_every_method_validates_expands_and_hashes_its_own_code(tmp_path):
    from moisac.runner.expand import code_files, code_version, expand, group
    from moisac.runner.schema import load_study

    f = tmp_path / "all.toml"
    f.write_text(textwrap.dedent(f"""
        methods = {list(api.REGISTRY)!r}
        [scenario]
        "horizon.slots" = 3
        [sweep.simplex]
        "scenario.reward.zeta" = 1
        [plot]
        kind = "pareto"
        [profiles.quick]
    """))
    runs = expand(load_study(f).spec("quick"))
    assert {r.method for r in runs} == set(api.REGISTRY)
    for name, m in api.REGISTRY.items():
        files = code_files(m.code)
        for mod in m.code:
            assert mod.replace(".", "/") + ".py" in files
        for r in (r for r in runs if r.method == name):
            cfg = json.loads(r.config)
            assert cfg["family"] == m.family and cfg["version"] == code_version(name)
            assert ("episodes" in cfg) == m.trains and ("knowledge" in cfg) == m.knowledge
            assert (m.options.name in cfg) if m.options else not {"hp", "reference"} & set(cfg)
    # what a method's key hashes is what its code imports: the DRL loop's conditioned env and the hybrids'
    # per-slot solver, not the NSGA search; the per-slot baselines hash no DRL code; no key hashes the method
    # table or the api facade (tests/test_imports.py)
    drl_files = code_files(api.method("gdmddpg-cond").code)
    assert "moisac/wrappers.py" in drl_files and "solvers/convex/hybrid.py" in drl_files
    assert "solvers/pareto/reference.py" not in drl_files
    assert not any(p.startswith("solvers/drl/") for p in code_files(api.method("ao-greedy").code))
    per_seed = [p for p in group(runs) if api.method(p.method).batching == "seed"]
    assert per_seed and all(len({r.seed for r in p.runs}) == 1 for p in per_seed)


def test_options_types_validate_themselves():
    ref = api.REFERENCE_OPTIONS
    assert ref.check({"pop_size": 6}, "reference") == {"pop_size": 6}
    from moisac.scenario import ConfigError

    with pytest.raises(ConfigError, match=r"reference\.generations: expected an integer >= 1"):
        ref.check({"pop_size": 6, "generations": 0}, "reference")
    with pytest.raises(ConfigError, match=r"reference\.algorithm"):  # set by the method, not the study
        ref.check({"algorithm": "nsga3"}, "reference")
    with pytest.raises(ConfigError, match=r"hp\.gamma"):
        api.HP.check({"gamma": 2.0}, "hp")
    lr = api.HP.per_agent[0]
    assert api.HP.sweep_value(lr, 1e-3, "lr") == [1e-3, 1e-3] and api.HP.sweep_value(lr, [1e-3, 2e-3], "lr") == [1e-3, 2e-3]
    with pytest.raises(ConfigError, match=r"^lr: .*list of 2"):
        api.HP.sweep_value(lr, -1.0, "lr")


# ----------------------------------------------------------------------------------------------
# A toy method, added in one place
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ToyOptions:
    """The toy's options: its speed as a fraction of V_max."""

    speed: float = 0.5

    def __post_init__(self):
        if not 0.0 <= self.speed <= 1.0:
            raise ValueError(f"ToyOptions.speed must be a number in [0, 1], got {self.speed!r}")


def toy_episode(job: api.Job, sc, env_seed: int) -> dict[str, np.ndarray]:
    """Fly east at `speed` V_max with a fixed beam: one episode's per-slot arrays."""
    env = IRSISACEnv(sc)
    _, info = env.reset(seed=env_seed)
    a = np.full(sc.action_dim, 0.5, np.float32)
    a[-2], a[-1] = 2 * job.hp["speed"] - 1, 0.0  # speed, yaw 0 (east)
    start, acc = np.asarray(info["position"], float), {k: [] for k in ("reward", "rate", "gain_db", "energy",
                                                                       "violation", "position")}
    for _ in range(sc.horizon.slots):
        _, r, _, _, info = env.step(a)
        acc["reward"].append(r)
        for k in ("rate", "gain_db", "energy", "violation", "position"):
            acc[k].append(info[k])
    return {**{k: np.array(v) for k, v in acc.items()}, "start": start}


TOY = api.Method("toy", "toy", "Toy flyer", "#00aa55", api.episodic(toy_episode), marker="D", linestyle=":",
                 help="flies east at a fixed speed (a test's toy)",
                 options=api.Options("toy", ToyOptions, sweep=True))


@pytest.fixture
def toy(monkeypatch):
    monkeypatch.setitem(api.REGISTRY, "toy", TOY)
    return TOY


TOY_STUDY = """
title = "toy"
methods = ["toy", "sensing-optimal"]
seeds = [0, 1]
metrics = ["rate", "gain_db", "energy"]
[scenario]
"horizon.slots" = 3
[toy]
speed = 0.25
[run]
eval_episodes = 1
trajectory = true
[sweep.grid]
"toy.speed" = [0.0, 1.0]
[plot]
kind = "lines"
x = "toy.speed"
[profiles.quick]
"""


def test_a_toy_method_registered_once_runs_a_study_end_to_end(toy, tmp_path, capsys):
    import pandas as pd

    from moisac import Scenario
    from moisac.runner.expand import expand
    from moisac.runner.results import load, trajectories
    from moisac.runner.schema import load_study

    f = tmp_path / "toy.toml"
    f.write_text(textwrap.dedent(TOY_STUDY))
    cache, figs = tmp_path / "cache", tmp_path / "figs"
    assert main(["study", "run", str(f), "--dry-run", "--cache", str(cache)]) == 0
    out = capsys.readouterr().out
    assert "toy" in out and "6 distinct" in out  # the sweep is the toy's: sensing-optimal runs once per seed
    assert main(["study", "run", str(f), "--cache", str(cache), "--quiet"]) == 0
    df = load(f, cache=cache)
    assert set(df["method"]) == {"toy", "sensing-optimal"} and set(df[df["method"] == "toy"]["family"]) == {"toy"}
    assert np.isfinite(df[["rate", "gain_db", "energy", "return"]].to_numpy()).all()
    spec = load_study(f).spec("quick")
    toy_run = next(r for r in expand(spec) if r.method == "toy")
    assert json.loads(toy_run.config)["toy"] == {"speed": 0.0}  # its options in its key, the sweep over the table
    # its trajectory: at full speed, 3 slots x V_max t_d east of its start; at speed 0, in place
    tr = trajectories(f, cache=cache)
    sc = Scenario().with_overrides(spec.scenario)
    fast = tr[(tr["method"] == "toy") & (tr["toy.speed"] == 1.0) & (tr["seed"] == 0)].sort_values("t")
    assert fast["x"].iloc[-1] - fast["x"].iloc[0] == pytest.approx(3 * sc.uav.v_max * sc.horizon.slot_duration)
    still = tr[(tr["method"] == "toy") & (tr["toy.speed"] == 0.0)]
    assert np.allclose(still.groupby("key")["x"].agg(np.ptp), 0.0)
    assert main(["study", "table", str(f), "--cache", str(cache), "--csv", str(tmp_path / "t.csv")]) == 0
    t = pd.read_csv(tmp_path / "t.csv")
    assert set(t["method"]) == {"toy", "sensing-optimal"}
    assert main(["study", "plot", str(f), "--cache", str(cache), "--out", str(figs)]) == 0
    assert (figs / "toy.png").stat().st_size > 1000 and (figs / "toy.pdf").is_file()
    # the schema asks the toy's options type: a bad value names the table and field
    f.write_text(textwrap.dedent(TOY_STUDY).replace("speed = 0.25", "speed = 2.0"))
    capsys.readouterr()
    assert main(["study", "run", str(f), "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert "toy.speed" in err and "a number in [0, 1]" in err


def test_the_toy_in_the_train_verb_and_its_help(toy, tmp_path, capsys):
    assert re.search(r"^\s+toy\s+flies east", _method_listing(capsys), re.M)
    out = tmp_path / "run"
    assert main(["train", "--algo", "toy", "--out", str(out), "--eval-episodes", "1", "--set", "horizon.slots=2",
                 "--quiet"]) == 0
    assert (out / "eval.csv").read_text().count("\n") == 2 and "toy" in capsys.readouterr().out


def test_a_drl_method_registered_only_in_the_registry_trains(monkeypatch, tmp_path):
    """The DRL adapter passes the record's preset to the training loop: the solvers read no registry, so
    a preset known only to the registry (a test's) trains, and `make_spec` by its name alone does not
    know it."""
    import dataclasses

    from moisac import Scenario
    from solvers.drl.train import make_spec

    base = api.method("sac")
    toy = dataclasses.replace(base, name="toy-sac", color="#010203", settings={**base.settings, "beam_head": "mlp"},
                              scenario={"reward.zeta": [0.5, 0.5, 0.0]})
    monkeypatch.setitem(api.REGISTRY, "toy-sac", toy)
    sc = Scenario().with_overrides({"horizon.slots": 3, "reward.zeta": [0.5, 0.5, 0.0]})
    res = api.run(api.Job("toy-sac", (sc,), (0,), episodes=1, eval_episodes=1,
                          hp={"learning_starts": 2, "batch_size": 2, "hidden": 8}), tmp_path, progress=False)
    spec = json.loads((tmp_path / "spec.json").read_text())
    assert spec["method"] == "toy-sac" and spec["hp"]["algo"] == "sac" and spec["hp"]["beam_head"] == "mlp"
    assert len(res.eval) == 1 and len(res.episodes) == 1
    with pytest.raises(KeyError, match="unknown method 'toy-sac'"):
        make_spec("toy-sac", 1, [0])
