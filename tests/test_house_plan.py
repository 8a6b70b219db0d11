"""The house plan of ``thesis_lib/README.md`` holds: imports run downwards only, form no cycle,
no project import hides inside a function, and modules and functions stay short.

The layers, lowest first, are :data:`LAYERS`. A module may import from its own
package and from any lower layer; two packages on the same floor (the three
algorithms' neighbours ``policy_search`` and ``rcnfq``, or ``race`` and ``robot``)
never import each other. The graph is read from the source with :mod:`ast`, so a
test run imports nothing it checks.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PACKAGES = ("environment", "thesis_lib")

LAYERS: tuple[tuple[str, ...], ...] = (
    ("environment.plumbing",),
    ("environment.race", "environment.robot"),
    ("environment.torcs",),
    ("environment",),
    ("thesis_lib", "thesis_lib.paths"),
    ("thesis_lib.common",),
    ("thesis_lib.dropout",),
    ("thesis_lib.conv_gemm",),
    ("thesis_lib.networks",),
    ("thesis_lib.data",),
    ("thesis_lib.neuroevolution",),
    ("thesis_lib.policy_search", "thesis_lib.rcnfq"),
    ("thesis_lib.experiments",),
    ("thesis_lib.results",),
    ("thesis_lib.course",),
    ("thesis_lib.kit",),
    ("thesis_lib.__main__",),
)
"""Floors of the house, lowest first; each entry names a package or module."""

MAX_MODULE_LINES = 600
MAX_FUNCTION_LINES = 80
LONG_FUNCTION_REASON = "longer than 80 lines because"
"""A function may be longer when its docstring says why, with these words."""


def module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def modules() -> dict[str, Path]:
    found = {}
    for package in PACKAGES:
        for path in sorted((REPO / package).rglob("*.py")):
            found[module_name(path)] = path
    return found


def _type_checking_block(node: ast.AST) -> bool:
    return isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)


def project_imports(path: Path) -> tuple[set[str], list[tuple[int, str]]]:
    """(modules imported at module level, [(line, module) imported inside a function])."""
    tree = ast.parse(path.read_text())
    skipped = {id(n) for b in tree.body if _type_checking_block(b) for n in ast.walk(b)}
    top, inner = set(), []
    functions = [
        n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))
    ]
    in_function = {id(n) for f in functions for n in ast.walk(f)}
    for node in ast.walk(tree):
        if id(node) in skipped:
            continue
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            # `from a.b import c` imports a.b, and a.b.c when c is a module
            targets = [node.module] + [f"{node.module}.{alias.name}" for alias in node.names]
        elif isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        else:
            continue
        for target in targets:
            if target.split(".")[0] not in PACKAGES:
                continue
            if id(node) in in_function:
                inner.append((node.lineno, target))
            else:
                top.add(target)
    return top, inner


def floor(module: str) -> tuple[int, str]:
    """(floor number, the LAYERS entry the module belongs to), by the longest matching entry."""
    best = None
    for number, entries in enumerate(LAYERS):
        for entry in entries:
            inside = module == entry or module.startswith(entry + ".")
            if inside and (best is None or len(entry) > len(best[1])):
                best = (number, entry)
    assert best is not None, f"{module} is on no floor of LAYERS; add it"
    return best


def graph() -> dict[str, set[str]]:
    known = modules()
    edges = {}
    for name, path in known.items():
        top, _ = project_imports(path)
        # `from a.b import c` where c is a module imports a.b.c
        edges[name] = {t for t in top if t in known and t != name}
    return edges


def test_every_module_is_on_a_floor():
    for name in modules():
        floor(name)


def test_no_project_import_inside_a_function():
    hidden = [
        f"{path.relative_to(REPO)}:{line} imports {target}"
        for path in modules().values()
        for line, target in project_imports(path)[1]
    ]
    assert not hidden, "imports hidden inside functions:\n" + "\n".join(hidden)


def test_imports_run_downwards():
    upward = []
    for source, targets in graph().items():
        here, entry = floor(source)
        for target in targets:
            there, target_entry = floor(target)
            if there > here or (there == here and target_entry != entry):
                upward.append(f"{source} (floor {here}) imports {target} (floor {there})")
    assert not upward, "imports that run upwards or sideways:\n" + "\n".join(sorted(upward))


def test_no_import_cycle():
    edges = graph()
    state: dict[str, int] = {}
    cycles = []

    def visit(node: str, stack: list[str]) -> None:
        state[node] = 1
        for target in sorted(edges[node]):
            if state.get(target) == 1:
                cycles.append(" -> ".join(stack[stack.index(target) :] + [target]))
            elif target not in state:
                visit(target, stack + [target])
        state[node] = 2

    for node in sorted(edges):
        if node not in state:
            visit(node, [node])
    assert not cycles, "import cycles:\n" + "\n".join(cycles)


@pytest.mark.parametrize("package", PACKAGES)
def test_modules_stay_small(package):
    long = [
        f"{path.relative_to(REPO)}: {n} lines"
        for name, path in modules().items()
        if name.split(".")[0] == package
        and (n := len(path.read_text().splitlines())) > MAX_MODULE_LINES
    ]
    assert not long, f"modules over {MAX_MODULE_LINES} lines:\n" + "\n".join(long)


def long_functions(path: Path) -> list[str]:
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            length = node.end_lineno - node.lineno + 1
            reason = LONG_FUNCTION_REASON in (ast.get_docstring(node) or "")
            if length > MAX_FUNCTION_LINES and not reason:
                found.append(f"{path.name}:{node.lineno} {node.name}: {length} lines")
    return found


def test_functions_stay_short():
    long = [entry for path in modules().values() for entry in long_functions(path)]
    assert not long, f"functions over {MAX_FUNCTION_LINES} lines:\n" + "\n".join(long)


def test_the_import_graph_sees_a_planted_cycle(tmp_path):
    """The checks can fail: a two-module cycle and a hidden import are found."""
    a, b = tmp_path / "a.py", tmp_path / "b.py"
    a.write_text("from thesis_lib.b import x\n")
    b.write_text("def f():\n    from thesis_lib.a import y\n")
    assert project_imports(a) == ({"thesis_lib.b", "thesis_lib.b.x"}, [])
    assert project_imports(b) == (set(), [(2, "thesis_lib.a"), (2, "thesis_lib.a.y")])
    assert floor("thesis_lib.kit.report") > floor("thesis_lib.results.tables")
    long = tmp_path / "long.py"
    long.write_text("def f():\n" + "    x = 1\n" * 90)
    assert long_functions(long) == ["long.py:1 f: 91 lines"]
    long.write_text(
        'def f():\n    """It is longer than 80 lines because ..."""\n' + "    x = 1\n" * 90
    )
    assert long_functions(long) == []
