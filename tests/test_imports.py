"""One-way imports: core <- solvers <- application, read from the source with `ast`.

* the core (`moisac.scenario`, `physics`, `kernels`, `mdp`, `env`, `vec`, `wrappers`, `atomic`) imports
  nothing of the solvers, directly or through anything it imports;
* the solvers import nothing of the application (the study runner, the CLI, the api facade, the
  method table, the benchmarks): they get their settings from the adapters, which read the contract
  (`solvers.registry`) only;
* the import graph of moisac and solvers has no cycle, imports inside functions included;
* adding a method to the table changes no other method's cache key (`moisac.runner.expand.code_version`).
"""

from __future__ import annotations

import ast
import dataclasses
import shutil
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("moisac", "solvers")
CORE = ("moisac.scenario", "moisac.physics", "moisac.kernels", "moisac.mdp", "moisac.env", "moisac.vec",
        "moisac.wrappers", "moisac.atomic")
# The application layer: what runs the solvers. The benchmarks sit beside the solver they time.
APPLICATION = ("moisac.cli", "moisac.__main__", "moisac.bench", "moisac.notebook", "moisac.runner", "solvers.api",
               "solvers.methods", "solvers.drl.bench", "solvers.drl.learn_bench", "solvers.drl.sanity",
               "solvers.drl.sb3_compare", "solvers.convex.bench")


def modules(root: Path = ROOT) -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for p in (root / pkg).rglob("*.py"):
            parts = list(p.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = p
    return out


def imports_of(name: str, path: Path, known: set[str] | dict) -> set[str]:
    """The repository modules that module `name` imports, at its top or inside functions: ``import a.b``
    -> a.b; ``from a import b`` -> a.b when that is a module, else a (the package's __init__). A package
    a module sits in is not counted (Python runs its __init__ first, but that is not this module's import)."""
    pkg = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name in known)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = pkg.split(".")
                base = ".".join(parts[:len(parts) - node.level + 1])
                mod = f"{base}.{node.module}" if node.module else base
            else:
                mod = node.module or ""
            subs = [f"{mod}.{a.name}" for a in node.names if f"{mod}.{a.name}" in known]
            found.update(subs)
            if len(subs) < len(node.names) and mod in known:
                found.add(mod)
    found.discard(name)
    return found


def graph(root: Path = ROOT) -> dict[str, set[str]]:
    mods = modules(root)
    return {n: imports_of(n, p, mods) for n, p in mods.items()}


def cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    for start in g:
        if start in index:
            continue
        work = [(start, iter(sorted(g[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on.add(start)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(g[w]))))
                elif w in on:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    x = stack.pop()
                    on.discard(x)
                    comp.append(x)
                    if x == v:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return out


def reach(g: dict[str, set[str]], start: str) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        m = todo.pop()
        if m not in seen:
            seen.add(m)
            todo += g.get(m, ())
    return seen


def _in(name: str, prefixes: tuple[str, ...]) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def test_the_graph_sees_every_form_of_import(tmp_path):
    for pkg in PACKAGES:
        (tmp_path / pkg).mkdir()
        (tmp_path / pkg / "__init__.py").write_text("")
    (tmp_path / "solvers" / "sub").mkdir()
    (tmp_path / "solvers" / "sub" / "__init__.py").write_text("from .b import f\n")
    (tmp_path / "solvers" / "sub" / "b.py").write_text("def f():\n    from .. import c\n")
    (tmp_path / "solvers" / "c.py").write_text("import moisac\nfrom solvers.sub import f\n")
    (tmp_path / "moisac" / "a.py").write_text(textwrap.dedent("""
        def g():
            import solvers.c
            from solvers import sub
    """))
    g = graph(tmp_path)
    assert g["moisac.a"] == {"solvers.c", "solvers.sub"}
    assert g["solvers.sub.b"] == {"solvers.c"} and g["solvers.c"] == {"moisac", "solvers.sub"}
    assert cycles(g) == [["solvers.c", "solvers.sub", "solvers.sub.b"]]
    assert reach(g, "moisac.a") >= {"solvers.sub.b", "moisac"}


def test_the_import_graph_has_no_cycle():
    g = graph()
    assert len(g) > 40
    assert cycles(g) == [], "import cycles (each a set of modules that import one another, directly or not)"


def test_the_core_imports_nothing_of_the_solvers():
    g = graph()
    for m in CORE:
        assert m in g, m
        bad = sorted(x for x in reach(g, m) if not x.startswith("moisac"))
        assert bad == [], f"{m} reaches {bad}"
        assert not any(_in(x, ("moisac.runner", "moisac.cli", "moisac.notebook")) for x in reach(g, m)), m
    # nor names a solver module in a string (importlib): the only strings naming modules are in the registry
    for m in CORE:
        src = modules()[m].read_text()
        assert "solvers." not in "".join(
            n.value for n in ast.walk(ast.parse(src)) if isinstance(n, ast.Constant) and isinstance(n.value, str)
            and n.value.startswith("solvers")), m


def test_the_solvers_import_nothing_of_the_application():
    g = graph()
    solvers = [m for m in g if m.startswith("solvers") and not _in(m, APPLICATION)]
    assert "solvers.registry" in solvers and "solvers.adapters.drl" in solvers
    bad = {m: sorted(x for x in g[m] if _in(x, APPLICATION)) for m in solvers}
    assert {m: b for m, b in bad.items() if b} == {}
    # the contract imports no solver: it is below them
    assert {x for x in reach(g, "solvers.registry") if x.startswith("solvers")} == {"solvers.registry",
                                                                                     "solvers.conventions"}


def test_only_the_contract_is_in_every_key():
    from solvers import api

    assert "solvers.registry" in api.CORE_CODE
    assert not {"solvers.api", "solvers.methods"} & set(api.CORE_CODE)
    from moisac.runner.expand import code_files

    for name, m in api.REGISTRY.items():
        files = set(code_files(m.code))
        assert not files & {"solvers/api.py", "solvers/methods.py", "moisac/runner/expand.py"}, name


@pytest.fixture
def copy_of_the_code(tmp_path, monkeypatch):
    """The repository's moisac/ and solvers/ copied to a folder the key hashes instead (`expand._ROOT`)."""
    from moisac.runner import expand

    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("__pycache__"))

    def use(root: Path) -> None:
        monkeypatch.setattr(expand, "_ROOT", root)
        expand.code_files.cache_clear()
        expand._version.cache_clear()

    yield tmp_path, use
    expand.code_files.cache_clear()
    expand._version.cache_clear()


def test_adding_a_method_to_the_table_changes_no_other_key(copy_of_the_code, monkeypatch):
    """A toy method appended to the method table (its file, `solvers/methods.py`) and registered: every
    other method's code version stays; changing a module a method's code imports changes its version."""
    from moisac.runner.expand import code_version
    from solvers import api

    root, use = copy_of_the_code
    use(root)
    before = {n: code_version(n) for n in api.REGISTRY}
    table = root / "solvers" / "methods.py"
    table.write_text(table.read_text() + textwrap.dedent("""
        register(Method("toy", "heuristic", "Toy", "#123456", _heuristic.solve, help="a toy",
                        policy=_heuristic.sensing_policy, code=_HEURISTIC_CODE))
    """))
    toy = api.Method("toy", "heuristic", "Toy", "#123456", api.method("sensing-optimal").solve, help="a toy",
                     policy=api.method("sensing-optimal").policy, code=api.method("sensing-optimal").code)
    monkeypatch.setitem(api.REGISTRY, "toy", toy)
    use(root)
    after = {n: code_version(n) for n in api.REGISTRY}
    assert {n: after[n] for n in before} == before
    # the key does follow code: a change in the NSGA search changes the reference methods' versions only
    ref = root / "solvers" / "pareto" / "reference.py"
    ref.write_text(ref.read_text() + "\n\ndef _extra():\n    return 1\n")
    use(root)
    assert {n for n in before if code_version(n) != before[n]} == {"nsga2", "nsga3"}
    # and the record: a method's own settings are in its version, its neighbours' are not
    monkeypatch.setitem(api.REGISTRY, "ao-greedy", dataclasses.replace(api.method("ao-greedy"),
                                                                       extra={"flight": "hover"}))
    use(root)
    assert {n for n in before if code_version(n) != before[n]} == {"nsga2", "nsga3", "ao-greedy"}
