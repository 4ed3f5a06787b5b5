"""No import cycle among the modules of python/modemap (issue 21).

The rule: module A depends on module B when A's source imports B anywhere, at module level or
inside a function (a function-level import only hides a cycle, it does not end it). ``import
a.b.c`` and ``from a.b import c`` (c a submodule) depend on that module and, from outside package
a.b, on ``a.b`` too (its ``__init__`` runs first); a module never depends on the packages that
contain it implicitly, so a package's ``__init__`` re-exporting its own submodules is not a
cycle, while a submodule importing a name from its package's ``__init__`` depends on it.
Names built at run time (``importlib.import_module(f"...")``) and modules without a .py file (the
compiled ``modemap.core``) are not followed. Parsed with ``ast``; nothing is imported.
"""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "python"
PACKAGE = ROOT / "modemap"


def _module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules(package: Path) -> dict:
    """Dotted name -> (path, is_package) of every .py file of the package."""
    return {_module_name(p, package.parent): (p, p.name == "__init__.py")
            for p in sorted(package.rglob("*.py"))}


def _resolve(importer: str, is_package: bool, level: int, module) -> str:
    """The absolute name of ``from <level dots><module> import ...`` in ``importer``."""
    if level == 0:
        return module or ""
    base = importer.split(".")
    if not is_package:
        base = base[:-1]                  # a module's package
    base = base[:len(base) - (level - 1)]
    return ".".join(base + ([module] if module else []))


def import_graph(package: Path = PACKAGE) -> dict:
    """Module -> the set of modules of the package that it imports."""
    mods = _modules(package)
    graph = {name: set() for name in mods}
    for name, (path, is_package) in mods.items():
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = _resolve(name, is_package, node.level, node.module)
                for a in node.names:
                    sub = f"{base}.{a.name}"
                    # "from pkg import submodule" depends on the submodule, else on pkg itself
                    targets.append(sub if sub in mods else base)
            for t in targets:
                parts = t.split(".")
                for k in range(2, len(parts) + 1):     # the target and its packages below the root
                    dep = ".".join(parts[:k])
                    inside = name == dep or name.startswith(dep + ".")
                    if dep in mods and dep != name and (dep == t or not inside):
                        graph[name].add(dep)
                if t in mods and t != name:
                    graph[name].add(t)
    return graph


def cycles(graph: dict) -> list:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_checker_finds_a_cycle_and_accepts_a_chain():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": {"c"}, "c": set()}) == []


def test_the_graph_sees_function_level_and_relative_imports():
    g = import_graph()
    assert len(g) >= 30
    # module level: coverage -> oracles; package-relative from a subpackage: lcm_loop.logs -> simulation
    assert "modemap.oracles" in g["modemap.coverage"]
    assert "modemap.simulation" in g["modemap.lcm_loop.logs"]
    # function level: oracles imports hybrid_mpc inside MiqpOracle's methods
    assert "modemap.hybrid_mpc" in g["modemap.oracles"]
    # "from . import __version__" depends on the package's __init__
    assert "modemap" in g["modemap.coverage"]
    assert "modemap.lcm_loop" in g["modemap.demo"]


def test_a_subpackage_init_counts_from_outside_only(tmp_path):
    """The cycle of 08d89e7: plotting imported lcm_loop.logs, lcm_loop's __init__ imported
    plotting (both inside functions)."""
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "plot.py").write_text("def f():\n    from .sub.logs import g\n")
    (pkg / "sub" / "__init__.py").write_text("from .logs import g\ndef p():\n    from ..plot import f\n")
    (pkg / "sub" / "logs.py").write_text("import numpy\ng = 1\n")
    g = import_graph(pkg)
    assert g == {"pkg": set(), "pkg.plot": {"pkg.sub", "pkg.sub.logs"},
                 "pkg.sub": {"pkg.sub.logs", "pkg.plot"}, "pkg.sub.logs": set()}
    assert cycles(g) == [["pkg.plot", "pkg.sub"]]


def test_no_import_cycle_in_modemap():
    found = cycles(import_graph())
    assert found == [], "import cycles (module groups that import each other): " + "; ".join(
        " <-> ".join(c) for c in found)
