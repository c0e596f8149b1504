"""The package layout and its import rules (docs/extending.md, "Layout and import rules").

Every import counts: module level, inside functions, under ``TYPE_CHECKING``, and the lazy ``_Lazy("...")`` /
``importlib.import_module("...")`` ones. The rules:

* ``core`` imports nothing else of the package;
* ``model`` imports ``core`` only;
* ``tabular`` and ``continuous`` import ``core`` and ``model``, never each other;
* ``app``, the public entry points (the package root, ``cirl_rl.envs``, ``cirl_rl.export``) and the old-path
  shims may import anything;
* the robot layer (``robot/cirl_rl_robot``) imports ``model``, ``continuous`` and the public entry points only;
* no circle, over every import.
"""

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PKG = REPO / "cirl_rl"
ROBOT = REPO / "robot" / "cirl_rl_robot"

LAYERS = ("core", "model", "tabular", "continuous", "app")
ALLOWED = {"core": {"core"}, "model": {"core", "model"}, "tabular": {"core", "model", "tabular"},
           "continuous": {"core", "model", "continuous"}, "app": set(LAYERS) | {"public"}}
PUBLIC = ("cirl_rl", "cirl_rl.envs", "cirl_rl.export")
ROBOT_ALLOWED = {"model", "continuous", "public"}


def _lazy_target(node: ast.Call) -> str | None:
    """The module a ``_Lazy("..x")`` / ``import_module("x")`` call names, or None."""
    f = node.func
    name = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""
    if name in ("_Lazy", "import_module") and node.args and isinstance(node.args[0], ast.Constant) \
            and isinstance(node.args[0].value, str):
        return node.args[0].value
    return None


def _imports(mod: str, path: Path) -> set[str]:
    """Every module ``mod`` imports (absolute names), wherever the import statement is."""
    pkg = mod if path.name == "__init__.py" else mod.rsplit(".", 1)[0]

    def absolute(level: int, name: str | None) -> str:
        if not level:
            return name or ""
        base = pkg.split(".")[: len(pkg.split(".")) - (level - 1)]
        return ".".join(base + ([name] if name else []))

    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            target = absolute(node.level, node.module)
            out.add(target)
            out.update(f"{target}.{a.name}" for a in node.names)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.Call) and (t := _lazy_target(node)):
            level = len(t) - len(t.lstrip("."))
            out.add(absolute(level, t.lstrip(".") or None))
    return out


def module_graph(pkg_root: Path = PKG) -> dict[str, set[str]]:
    """``{module: {package modules it imports}}`` over the package at ``pkg_root``."""
    mods = {}
    for p in pkg_root.rglob("*.py"):
        parts = p.with_suffix("").relative_to(pkg_root.parent).parts
        mods[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = p
    graph = {}
    for m, p in mods.items():
        graph[m] = {t for t in _imports(m, p) if t in mods and t != m}
        # ``from . import x`` names the module's own layer package too: not an edge (its __init__ is a docstring);
        # the root package ``cirl_rl`` is the public entry point, and an edge to it counts
        graph[m] = {t for t in graph[m] if not (t != "cirl_rl" and m.startswith(t + ".") and mods[t].name == "__init__.py")}
    return graph


def is_shim(path: Path) -> bool:
    """An old import path kept for one release (its docstring says so)."""
    return path.read_text().startswith('"""Old import path of')


SHIMS = {".".join(p.with_suffix("").relative_to(REPO).parts).removesuffix(".__init__")
         for p in PKG.rglob("*.py") if is_shim(p)}


def layer_of(mod: str) -> str:
    """``core`` ... ``app`` for the layers' modules, ``public`` for the entry points, ``shim`` for an old path."""
    if mod in PUBLIC:
        return "public"
    if mod in SHIMS:
        return "shim"
    parts = mod.split(".")
    if len(parts) >= 2 and parts[1] in LAYERS:
        return parts[1]
    raise AssertionError(f"{mod}: in no layer; move it into one of {LAYERS} or list it in PUBLIC")


def violations(graph: dict[str, set[str]]) -> list[str]:
    out = []
    for m, deps in sorted(graph.items()):
        src = layer_of(m)
        if src in ("public", "shim"):
            continue
        for d in sorted(deps):
            dst = layer_of(d)
            if dst not in ALLOWED[src]:
                out.append(f"{m} ({src}) imports {d} ({dst})")
    return out


def robot_violations() -> list[str]:
    mods = set(module_graph())
    out = []
    for p in sorted(ROBOT.rglob("*.py")):
        for t in sorted(_imports(f"cirl_rl_robot.{p.stem}", p)):
            if t not in mods:          # a name imported from a module, or not of the package
                continue
            if t not in PUBLIC and layer_of(t) not in ROBOT_ALLOWED:
                out.append(f"robot/{p.relative_to(ROBOT.parent)} imports {t} ({layer_of(t)})")
    return out


def cycles(graph):
    state, found = {}, []

    def visit(u, stack):
        state[u] = 1
        stack.append(u)
        for v in sorted(graph.get(u, ())):
            if state.get(v) == 1:
                found.append(stack[stack.index(v):] + [v])
            elif v not in state:
                visit(v, stack)
        stack.pop()
        state[u] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [])
    return found


def test_the_graph_sees_every_kind_of_import():
    g = module_graph()
    assert "cirl_rl.core.hooks" in g["cirl_rl.core.trainer"]                 # module level
    assert "cirl_rl.model.demos" in g["cirl_rl.app.entry"]                   # inside a function
    assert "cirl_rl.model.constrained" in g["cirl_rl.app.lazy"]              # _Lazy("..model.constrained")


def test_layers_follow_the_import_rules():
    assert violations(module_graph()) == []


def test_robot_imports_model_continuous_and_entry_points_only():
    assert robot_violations() == []


def test_no_circular_imports():
    assert cycles(module_graph()) == []


def test_the_cycle_finder_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == [["a", "b", "c", "a"]]


@pytest.mark.parametrize("where,code,rule", [
    ("core/planted.py", "def f():\n    from ..model import world\n", "cirl_rl.core.planted (core) imports cirl_rl.model.world"),
    ("model/planted.py", "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from ..tabular.policy import TabularPolicy\n",
     "cirl_rl.model.planted (model) imports cirl_rl.tabular.policy"),
    ("tabular/planted.py", "from ..continuous import networks\n", "cirl_rl.tabular.planted (tabular) imports cirl_rl.continuous"),
    ("continuous/planted.py", "from ..tabular.critics import TDCritic\n", "cirl_rl.continuous.planted (continuous) imports"),
])
def test_a_planted_violation_fails(tmp_path, where, code, rule):
    """A copy of the package with one bad import added: the rule test names it."""
    import shutil

    copy = tmp_path / "cirl_rl"
    shutil.copytree(PKG, copy, ignore=shutil.ignore_patterns("__pycache__"))
    (copy / where).write_text(code)
    found = violations(module_graph(copy))
    assert any(v.startswith(rule) for v in found), found
    assert violations(module_graph(PKG)) == []


def test_a_planted_circle_fails(tmp_path):
    import shutil

    copy = tmp_path / "cirl_rl"
    shutil.copytree(PKG, copy, ignore=shutil.ignore_patterns("__pycache__"))
    (copy / "core" / "io.py").write_text((copy / "core" / "io.py").read_text()
                                         + "\n\ndef _planted():\n    from . import cache\n")
    assert any("cirl_rl.core.io" in c and "cirl_rl.core.cache" in c for c in cycles(module_graph(copy)))


#: functions allowed past 80 lines, with the reason (measured hot paths only); none today
LONG_FUNCTIONS_EXCEPTED: dict[str, str] = {}


def test_no_module_over_500_lines_and_no_function_over_80():
    long_files = [f"{p.relative_to(REPO)}: {n}" for p in sorted(PKG.rglob("*.py"))
                  if (n := len(p.read_text().splitlines())) > 500]
    long_fns = []
    for p in sorted(PKG.rglob("*.py")):
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - (node.decorator_list[0].lineno if node.decorator_list else node.lineno) + 1
                where = f"{p.relative_to(REPO)}:{node.name}"
                if n > 80 and where not in LONG_FUNCTIONS_EXCEPTED:
                    long_fns.append(f"{where}: {n}")
    assert long_files == [] and long_fns == [], (long_files, long_fns)


def test_every_old_import_path_is_the_new_module():
    """The shims of the flat layout (kept for one release) hand out the layered modules themselves, so that
    monkeypatching or pickling by the old name reaches the same objects."""
    import importlib
    import re

    assert len(SHIMS) >= 40
    for old in sorted(SHIMS):
        path = REPO / Path(*old.split("."))
        path = path / "__init__.py" if path.is_dir() else path.with_suffix(".py")
        mod = importlib.import_module(old)
        m = re.search(r"^from (\S+) import (\w+) as _module$", path.read_text(), flags=re.M)
        if m is None:                      # a package shim re-exports its names
            assert mod.__all__, old
            continue
        assert mod is importlib.import_module(f"{m.group(1)}.{m.group(2)}"), old
        assert layer_of(mod.__name__) in LAYERS, (old, mod.__name__)
