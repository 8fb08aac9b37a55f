"""Dependencies inside mhad_ext point one way, no import cycle exists, and no module reaches
into another's private names.

Every ``import`` / ``from … import`` of every module is read from its AST, at the top level and
inside functions alike (a lazy import is still a dependency), and so is every string constant
naming a function as ``"mhad_ext.module:attribute"`` (the registry's way of importing a method
when it runs: a dependency too). A module may import its own layer or a lower one; a cycle is
refused even within a layer. The layers, lowest first, are described in docs/architecture.md.
"""
from __future__ import annotations

import ast
import functools
import re
from pathlib import Path

import pytest
from helpers import REPO

PACKAGE = REPO / "mhad_ext"

#: lowest first; a module belongs to the first layer that lists it or one of its parent packages
LAYERS: list[tuple[str, tuple[str, ...]]] = [
    ("core", ("_version", "core")),
    ("io", ("io",)),
    ("shards", ("shards",)),
    ("pipeline", ("pipeline",)),
    ("algorithms", ("algorithms",)),
    ("methods", ("methods",)),
    ("evaluation", ("evaluation",)),
    ("outputs", ("outputs", "torch")),          # mhad_ext.torch stays at the root
    ("synth", ("synth",)),                      # the synthetic stand-in for the raw MHAD tree
    ("stages", ("stages",)),
    ("interface", ("cli", "commands", "__main__", "")),   # "" is the package root (__init__.py)
]


FUNCTION_REF = re.compile(r"^mhad_ext(\.\w+)+:[A-Za-z_][\w.]*$")
"""A function named by a string, ``"mhad_ext.methods.adapters:kf"``, imported when it runs."""


def _module_strings(tree: ast.Module) -> dict[str, str]:
    """The module's top-level ``NAME = "text"`` constants (e.g. ``_M = "mhad_ext.methods.x"``)."""
    return {t.id: n.value.value for n in tree.body if isinstance(n, ast.Assign)
            and isinstance(n.value, ast.Constant) and isinstance(n.value.value, str)
            for t in n.targets if isinstance(t, ast.Name)}


def _string_value(node, names: dict[str, str]) -> str | None:
    """The text of a string constant, or of an f-string made of constants and the module's
    string constants (``f"{_M}:kf"``); None for anything else."""
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return node.value
    if isinstance(node, ast.JoinedStr):
        parts = []
        for v in node.values:
            if isinstance(v, ast.Constant):
                parts.append(str(v.value))
            elif (isinstance(v, ast.FormattedValue) and isinstance(v.value, ast.Name)
                  and v.value.id in names and v.format_spec is None):
                parts.append(names[v.value.id])
            else:
                return None
        return "".join(parts)
    return None


def _module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE).with_suffix("")
    parts = [p for p in rel.parts if p != "__init__"]
    return ".".join(parts)


def _layer(module: str) -> int:
    for i, (_, prefixes) in enumerate(LAYERS):
        for p in prefixes:
            if module == p or (p and module.startswith(p + ".")):
                return i
    raise AssertionError(f"mhad_ext.{module} is in no layer: add it to LAYERS "
                         "(and to docs/architecture.md)")


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _imports(module: str, path: Path, known: set[str]) -> set[str]:
    """The mhad_ext modules that ``module`` imports (names relative to the package)."""
    is_pkg = path.name == "__init__.py"
    here = module.split(".") if module else []
    package = here if is_pkg else here[:-1]
    out = set()
    tree = ast.parse(path.read_text(), str(path))
    for node in ast.walk(tree):
        text = _string_value(node, _module_strings(tree))
        if text is not None and FUNCTION_REF.match(text):
            targets = [text.partition(":")[0]]
        elif isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - node.level + 1] if node.level > 1 else package
                prefix = ".".join(base + ([node.module] if node.module else []))
                absolute = "mhad_ext" + ("." + prefix if prefix else "")
            else:
                absolute = node.module or ""
            targets = [f"{absolute}.{a.name}" for a in node.names] + [absolute]
        else:
            continue
        for t in targets:
            if t != "mhad_ext" and not t.startswith("mhad_ext."):
                continue
            name = t[len("mhad_ext."):] if t != "mhad_ext" else ""
            # "from .x import y": y may be a module or a name inside x; keep what exists
            while name not in known and "." in name:
                name = name.rsplit(".", 1)[0]
            ancestor = name == "" or module == name or module.startswith(name + ".")
            if name in known and not ancestor:     # a parent package is imported anyway
                out.add(name)
    return out


@functools.lru_cache(maxsize=1)
def _graph() -> dict[str, set[str]]:
    """Module → the modules it imports (read once per run; callers do not change it)."""
    mods = _modules()
    return {m: _imports(m, p, set(mods)) for m, p in mods.items()}


def _upward(graph: dict[str, set[str]]) -> list[str]:
    return sorted(f"mhad_ext.{m or '__init__'} ({LAYERS[_layer(m)][0]}) imports mhad_ext.{d} "
                  f"({LAYERS[_layer(d)][0]})"
                  for m, deps in graph.items() for d in deps if _layer(d) > _layer(m))


@pytest.mark.slow
def test_every_import_points_down_the_layers():
    assert _upward(_graph()) == [], "\n".join(_upward(_graph()))


@pytest.mark.parametrize("layer", [name for name, _ in LAYERS[:-1]])
def test_a_planted_upward_import_fails_in_each_layer(layer, tmp_path):
    """In every layer but the top one, a module that imported the layer above (inside a
    function, or by a "module:function" string) would be reported, and only that import."""
    graph = _graph()
    i = [name for name, _ in LAYERS].index(layer)
    module = next(m for m in sorted(graph) if _layer(m) == i)
    above = next(m for m in sorted(graph) if _layer(m) == i + 1)
    target = f"mhad_ext.{above or '__main__'}"
    for how, text in (("import", f"def f():\n    import {target}\n"),
                      ("string", f"RUN = '{target}:main'\n"),
                      ("f-string", f"_M = '{target}'\nRUN = f'{{_M}}:main'\n")):
        src = tmp_path / f"{how}.py"
        src.write_text(text)
        planted = {**graph, module: graph[module] | _imports(module, src, set(graph))}
        assert len(_upward(planted)) == 1, (how, module, above)
        assert f"mhad_ext.{module or '__init__'} ({layer}) imports" in _upward(planted)[0]


def _private_reach_ins(path: Path) -> list[str]:
    """Where the module at ``path`` uses a private name (one leading underscore) of another
    module: ``from x import _name``, or ``obj._name`` for a name the module itself never
    defines (so not its own class's attribute)."""
    tree = ast.parse(path.read_text(), str(path))
    own = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            own.add(node.name)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            own.add(node.id)
        elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
            own.add(node.attr)
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            own.add(node.target.id)
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.level or (node.module or "").startswith(
                "mhad_ext")):
            found += [f"{path.name}:{node.lineno} imports {a.name}" for a in node.names
                      if a.name.startswith("_") and not a.name.startswith("__")]
        elif isinstance(node, ast.Attribute) and node.attr.startswith("_") \
                and not node.attr.startswith("__") and node.attr not in own \
                and not (isinstance(node.value, ast.Name) and node.value.id in ("self", "cls")):
            found.append(f"{path.name}:{node.lineno} uses {ast.unparse(node)}")
    return found


def test_no_module_uses_a_private_name_of_another():
    found = [f for p in sorted(PACKAGE.rglob("*.py")) for f in _private_reach_ins(p)]
    assert found == [], "\n".join(found)


def test_the_private_check_sees_a_reach_in(tmp_path):
    src = tmp_path / "m.py"
    src.write_text("from mhad_ext.shards.store import _attr\n"
                   "def f(ds):\n    return ds._entries\n"
                   "class A:\n    def __init__(self):\n        self._own = 1\n"
                   "def g(a):\n    return a._own\n")
    assert _private_reach_ins(src) == ["m.py:1 imports _attr", "m.py:3 uses ds._entries"]


def test_no_import_cycle():
    graph = _graph()
    state: dict[str, int] = {}
    cycles = []

    def visit(m, stack):
        state[m] = 1
        for d in sorted(graph[m]):
            if state.get(d) == 1:
                cycles.append(" -> ".join(stack[stack.index(d):] + [d]))
            elif d not in state:
                visit(d, stack + [d])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert cycles == [], "\n".join(cycles)


def test_the_check_sees_imports_inside_functions(tmp_path):
    """The checker is not blind: a function-level upward import is reported."""
    src = tmp_path / "m.py"
    src.write_text("def f():\n    from mhad_ext.cli import main\n    return main\n")
    assert _imports("geometry", src, {"geometry", "cli"}) == {"cli"}
