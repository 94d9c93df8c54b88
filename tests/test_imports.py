"""No import cycles inside mislab: the module-level imports form an acyclic graph, and no import inside a
function hides a cycle (a module importing, at call time, a module that imports it back at load time).
Imports under ``if TYPE_CHECKING:`` are for annotations only and do not count."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "mislab"


def module_names() -> dict[str, Path]:
    names = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        names[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return names


MODULES = module_names()


def imported_modules(module: str, node: ast.Import | ast.ImportFrom) -> set[str]:
    """The mislab modules an import statement loads (``from pkg import sub`` loads ``pkg.sub``)."""
    if isinstance(node, ast.Import):
        return {alias.name for alias in node.names if alias.name in MODULES}
    base = node.module or ""
    if node.level:
        package = module.split(".") if MODULES[module].name == "__init__.py" else module.split(".")[:-1]
        package = package[: len(package) - node.level + 1]
        base = ".".join(package + ([base] if base else []))
    found = {f"{base}.{alias.name}" for alias in node.names if f"{base}.{alias.name}" in MODULES}
    if base in MODULES and len(found) < len(node.names):   # a name defined in the package's __init__
        found.add(base)
    return found


def is_type_checking_block(node: ast.AST) -> bool:
    return isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)


def import_graph() -> tuple[dict[str, set[str]], dict[str, set[str]]]:
    """(load-time imports, call-time imports) of every mislab module."""
    load_time, call_time = {}, {}
    for module, path in MODULES.items():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        load, call = set(), set()

        def visit(node: ast.AST, in_function: bool) -> None:
            for child in ast.iter_child_nodes(node):
                if is_type_checking_block(child):
                    continue
                if isinstance(child, (ast.Import, ast.ImportFrom)):
                    (call if in_function else load).update(imported_modules(module, child))
                visit(child, in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)))

        visit(tree, False)
        # a submodule's own packages are initialised before it runs: importing them is no cycle
        ancestors = {".".join(module.split(".")[:k]) for k in range(1, module.count(".") + 1)}
        load_time[module], call_time[module] = load - {module} - ancestors, call - {module} - ancestors
    return load_time, call_time


def reachable(graph: dict[str, set[str]], start: str) -> set[str]:
    seen, stack = set(), [start]
    while stack:
        for target in graph.get(stack.pop(), ()):
            if target not in seen:
                seen.add(target)
                stack.append(target)
    return seen


def test_the_import_graph_is_found():
    load_time, _ = import_graph()
    assert "mislab.estimators.api" in load_time and "mislab.registry" in reachable(load_time, "mislab.theory")


def test_no_load_time_import_cycle():
    load_time, _ = import_graph()
    cycles = sorted(module for module in load_time if module in reachable(load_time, module))
    assert not cycles, f"modules on a load-time import cycle: {cycles}"


def test_no_call_time_import_hides_a_cycle():
    load_time, call_time = import_graph()
    hidden = sorted(f"{module} -> {target}" for module, targets in call_time.items() for target in targets
                    if module in reachable(load_time, target) or module == target)
    assert not hidden, f"function-level imports that hide an import cycle: {hidden}"
