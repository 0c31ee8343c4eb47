"""The shape of the code (issues 17 and 22, docs/ARCHITECTURE.md): dependencies point inward,
the import graph has no circles, imports sit at the top of a module (but for the heavy
optional ones), and no function in control/, sim/ or tools/ grows past about 80 lines."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("planner", "drivers", "control", "sim", "tools")
#: what each package may import of ours (docs/ARCHITECTURE.md, "Layers")
ALLOWED = {
    "planner": {"planner"},
    "drivers": {"drivers"},
    "control": {"control", "drivers", "planner"},
    "sim": {"sim", "drivers", "planner"},
    "tools": set(PACKAGES),
}
MAX_FUNCTION_LINES = 80
MAX_MODULE_LINES = 600
#: modules that read best whole, each listed with its reason in docs/ARCHITECTURE.md
#: ("Modules that read best whole")
LONG_MODULES = frozenset({"tools/foxglove/schemas.py", "drivers/config/schema.py"})


def _modules(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


def _our_imports(tree: ast.AST) -> set[str]:
    found: set[str] = set()
    for node in ast.walk(tree):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        found |= {n.split(".")[0] for n in names if n.split(".")[0] in PACKAGES}
    return found


@pytest.mark.parametrize("package", PACKAGES)
def test_dependencies_point_inward(package: str) -> None:
    wrong = {
        str(p.relative_to(ROOT)): sorted(bad)
        for p in _modules(package)
        if (bad := _our_imports(ast.parse(p.read_text(encoding="utf-8"))) - ALLOWED[package])
    }
    assert not wrong, f"{package}/ imports what it must not: {wrong}"


def test_modules_stay_under_600_lines_unless_they_read_best_whole() -> None:
    long = {
        str(p.relative_to(ROOT)): n
        for pkg in PACKAGES
        for p in _modules(pkg)
        if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_MODULE_LINES
    }
    unlisted = {k: v for k, v in long.items() if k not in LONG_MODULES}
    assert not unlisted, f"split these by concept (or list them in ARCHITECTURE.md): {unlisted}"
    architecture = (ROOT / "docs" / "ARCHITECTURE.md").read_text(encoding="utf-8")
    assert all(f"`{m}`" in architecture for m in LONG_MODULES), "say why in ARCHITECTURE.md"


@pytest.mark.parametrize("package", ("control", "sim", "tools"))
def test_no_function_is_longer_than_about_80_lines(package: str) -> None:
    long = []
    for p in _modules(package):
        for node in ast.walk(ast.parse(p.read_text(encoding="utf-8"))):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                n = (node.end_lineno or node.lineno) - node.lineno + 1
                if n > MAX_FUNCTION_LINES:
                    long.append(f"{p.relative_to(ROOT)}:{node.lineno} {node.name} ({n} lines)")
    assert not long, "split these by concept:\n" + "\n".join(long)


# --- the import graph (issue 22): no circles, imports inside functions included ---------------


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _all_modules() -> dict[str, Path]:
    """module name -> its file, for every module of our packages."""
    return {_module_name(p): p for pkg in PACKAGES for p in _modules(pkg)}


def _sources() -> dict[str, tuple[str, bool]]:
    """module name -> (its source, whether it is a package's __init__)."""
    return {
        name: (p.read_text(encoding="utf-8"), p.name == "__init__.py")
        for name, p in _all_modules().items()
    }


def _imported(node: ast.Import | ast.ImportFrom, here: str, is_package: bool) -> list[str]:
    """Dotted names ``node`` imports (for ``from X import y``: ``X`` and ``X.y``)."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    base = node.module or ""
    if node.level:
        anchor = here.split(".") if is_package else here.split(".")[:-1]
        anchor = anchor[: len(anchor) - (node.level - 1)]
        base = ".".join([*anchor, *([base] if base else [])])
    return [base, *(f"{base}.{a.name}" for a in node.names)]


def import_graph(sources: dict[str, tuple[str, bool]]) -> dict[str, set[str]]:
    """module -> the modules of ``sources`` it imports, at the top or inside a function."""
    graph: dict[str, set[str]] = {}
    for name, (text, is_package) in sources.items():
        edges: set[str] = set()
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.Import | ast.ImportFrom):
                for target in _imported(node, name, is_package):
                    if target in sources and target != name:
                        edges.add(target)
        # `from pkg import mod` runs pkg's __init__ too: edges to both (`import pkg.mod as m`
        # names the module alone: a module of pkg reaches its sibling without the package)
        graph[name] = edges
    return graph


def strongly_connected(graph: dict[str, set[str]]) -> list[set[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[set[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                components.append(comp)

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return components


def find_circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One circle (a -> ... -> a) per strongly connected component of more than one module."""
    return [_circle_in(graph, comp) for comp in strongly_connected(graph)]


def _circle_in(graph: dict[str, set[str]], comp: set[str]) -> list[str]:
    """A shortest circle through the component's first module (breadth first)."""
    start = min(comp)
    previous: dict[str, str] = {}
    frontier = [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(graph[v] & comp):
                if w == start:
                    path = [v]
                    while path[-1] != start:
                        path.append(previous[path[-1]])
                    return [start, *reversed(path[:-1]), start]
                if w not in previous:
                    previous[w] = v
                    nxt.append(w)
        frontier = nxt
    raise AssertionError(f"no circle in the component {sorted(comp)}")


def test_the_circle_finder_finds_a_planted_circle() -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a", "d"}, "d": set(), "e": set()}
    assert find_circles(graph) == [["a", "b", "c", "a"]]
    assert find_circles({"a": {"b"}, "b": set()}) == []


def test_the_import_graph_holds_imports_inside_functions_and_relative_ones() -> None:
    sources = {
        "p": ("", True),
        "p.a": ("import math\n\ndef f():\n    from p import b\n    return b\n", False),
        "p.b": ("from .c import X\n", False),
        "p.c": ("X = 1\n\nclass K:\n    def m(self):\n        import p.a\n", False),
    }
    graph = import_graph(sources)
    assert graph == {"p": set(), "p.a": {"p", "p.b"}, "p.b": {"p.c"}, "p.c": {"p.a"}}
    assert find_circles(graph) == [["p.a", "p.b", "p.c", "p.a"]]


def test_from_a_package_import_a_module_runs_the_package_too() -> None:
    """`from q import b` executes q/__init__.py: when that imports the importer, it is a
    circle (the one tools.cli and its argument modules had); `import q.b as b` is none."""
    sources = {
        "q": ("from q.a import A\n", True),
        "q.a": ("from q import b\n\nA = 1\n", False),
        "q.b": ("B = 2\n", False),
    }
    assert find_circles(import_graph(sources)) == [["q", "q.a", "q"]]
    sources["q.a"] = ("import q.b as b\n\nA = 1\n", False)
    assert find_circles(import_graph(sources)) == []


def test_there_are_no_import_circles() -> None:
    circles = find_circles(import_graph(_sources()))
    assert not circles, "import circles:\n" + "\n".join(" -> ".join(c) for c in circles)


# --- imports at the top (issue 22) --------------------------------------------------------------

#: the heavy or optional modules a function may import when it needs them (top-level names)
LAZY_IMPORTS = frozenset(
    {"matplotlib", "distributed", "dask", "foxglove", "fsspec", "websockets", "zstandard"}
)


def function_imports(text: str) -> list[tuple[int, str]]:
    """(line, imported module) of every import inside a function body of ``text``."""
    found: list[tuple[int, str]] = []

    def visit(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if in_function and isinstance(child, ast.Import):
                found.extend((child.lineno, a.name) for a in child.names)
            elif in_function and isinstance(child, ast.ImportFrom):
                found.append((child.lineno, "." * child.level + (child.module or "")))
            visit(child, in_function or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef))

    visit(ast.parse(text), False)
    return found


def test_the_function_import_finder_sees_nested_and_method_imports() -> None:
    text = (
        "import os\n\n"
        "def f():\n    import json\n    def g():\n        from a.b import c\n\n"
        "class K:\n    import re\n    def m(self):\n        from . import x\n"
    )
    assert function_imports(text) == [(4, "json"), (6, "a.b"), (11, ".")]


def test_imports_inside_functions_are_only_the_heavy_optional_ones() -> None:
    wrong = [
        f"{path.relative_to(ROOT)}:{line} imports {module}"
        for path in sorted(_all_modules().values())
        for line, module in function_imports(path.read_text(encoding="utf-8"))
        if module.split(".")[0] not in LAZY_IMPORTS
    ]
    assert not wrong, "import these at the top of the module:\n" + "\n".join(wrong)


# --------------------------------------------------------------------------- sleeps (issue 23)

#: what a sleep outside a polling loop must say of itself, on its line or the line above
NOT_AN_ASSERTION = "not an assertion"


def _lone_sleeps(source: str) -> list[int]:
    """Lines of ``time.sleep(...)`` calls that are not inside a loop of their function: a
    wait whose length the next assertion may depend on, unless it says otherwise."""
    tree = ast.parse(source)
    parent: dict[ast.AST, ast.AST] = {}
    for node in ast.walk(tree):
        for child in ast.iter_child_nodes(node):
            parent[child] = node
    found = []
    for node in ast.walk(tree):
        func = node.func if isinstance(node, ast.Call) else None
        if not (
            isinstance(func, ast.Attribute)
            and func.attr == "sleep"
            and isinstance(func.value, ast.Name)
            and func.value.id == "time"
        ):
            continue
        up: ast.AST = node
        while up in parent and not isinstance(up, (ast.While, ast.For, ast.FunctionDef)):
            up = parent[up]
        if not isinstance(up, (ast.While, ast.For)):
            found.append(node.lineno)
    return found


def test_the_lone_sleep_finder_sees_a_wait_before_an_assert() -> None:
    src = (
        "import time\n"
        "def f():\n    time.sleep(1)\n    assert g()\n"
        "def h():\n    while not g():\n        time.sleep(0.1)\n"
    )
    assert _lone_sleeps(src) == [3]


def test_every_sleep_in_the_tests_polls_or_says_why_it_is_not_an_assertion() -> None:
    """No test waits a fixed time and then asserts what must have happened meanwhile (a
    loaded host misses that window): a sleep is the pause of a loop that polls for an event
    with a deadline, or it says on its line (or the one above) why it is not an assertion
    (a grace before a negative check, a pause before Ctrl-C...)."""
    unexplained = []
    for path in sorted((ROOT / "tests").glob("*.py")):
        lines = path.read_text(encoding="utf-8").splitlines()
        for n in _lone_sleeps("\n".join(lines)):
            near = lines[n - 1] + (lines[n - 2] if n >= 2 else "")
            if NOT_AN_ASSERTION not in near:
                unexplained.append(f"{path.relative_to(ROOT)}:{n}: {lines[n - 1].strip()}")
    assert not unexplained, "sleeps that may be timed assertions:\n" + "\n".join(unexplained)
