"""What imports what: the project's modules import one another without a circle, and the read path (the store,
`show`, `list runs`, `export`, `import`, every report module) loads no solver and no torch (the commands no
scipy.stats)."""

from __future__ import annotations

import ast
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("benchmark", "baselines", "agents", "reports")
SOLVERS = ("casadi", "pyomo", "torch")


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _is_type_checking(node: ast.If) -> bool:
    return isinstance(node.test, ast.Name | ast.Attribute) and ast.unparse(node.test).endswith("TYPE_CHECKING")


def _top_level_imports(tree: ast.Module, module: str, is_package: bool, modules: set[str]) -> set[str]:
    """The project's modules imported when ``module`` is imported: statements at module level, outside ``if
    TYPE_CHECKING`` (an import inside a function runs only when it is called). ``from package import submodule``
    imports the submodule, not the package's other names."""
    found: set[str] = set()
    statements = list(tree.body)
    while statements:
        node = statements.pop()
        if isinstance(node, ast.If) and not _is_type_checking(node):
            statements.extend(node.body + node.orelse)
        elif isinstance(node, ast.Try):
            statements.extend(node.body + node.orelse + node.finalbody)
        elif isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = module.split(".")
                anchor = parts[: len(parts) - node.level + (1 if is_package else 0)]
                base = ".".join([*anchor, base] if base else anchor)
            submodules = {f"{base}.{alias.name}" for alias in node.names} & modules
            found |= submodules
            if len(submodules) < len(node.names):
                found.add(base)
    return (found & modules) - {module}


def import_graph() -> dict[str, set[str]]:
    files = {_module_name(p): p for package in PACKAGES for p in (ROOT / package).rglob("*.py")}
    return {name: _top_level_imports(ast.parse(path.read_text()), name, path.name == "__init__.py", set(files))
            for name, path in files.items()}


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every strongly connected group of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    groups: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for succ in graph[node]:
            if succ not in index:
                visit(succ)
                low[node] = min(low[node], low[succ])
            elif succ in on_stack:
                low[node] = min(low[node], index[succ])
        if low[node] == index[node]:
            group = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                group.append(member)
                if member == node:
                    break
            if len(group) > 1:
                groups.append(sorted(group))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return groups


def test_the_modules_import_one_another_without_a_circle():
    graph = import_graph()
    assert graph["benchmark.store"] >= {"benchmark.records"}  # the graph sees real imports
    assert circles(graph) == []


def test_the_graph_finds_a_circle_when_there_is_one():
    assert circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_the_read_path_loads_no_solver_and_no_torch(tmp_path):
    # In a fresh interpreter: this test session has long imported all of them. The commands run first, to see that
    # they need no scipy.stats either (a second of `show`'s start-up); the report modules may.
    script = textwrap.dedent(f"""
        import importlib, pkgutil, sys
        import pandas as pd
        import benchmark.store, reports
        from benchmark.cli import main
        from benchmark.identity import identity_hash
        from benchmark.records import TRAJECTORY_COLUMNS, CellRecord, TrainingRecord
        from benchmark.store import Store

        path = {str(tmp_path / "store.db")!r}
        store = Store(path)
        store.ensure_run("r", {{}})
        row = {{c: 0.0 for c in TRAJECTORY_COLUMNS}}
        store.write_cell(CellRecord("c", "steady_state", "epex_da/2024-03-10", "s", 0, {{"options": {{}}}}, "ok",
                                    None, 1.0, {{"adjusted_cost": 1.0}}, pd.DataFrame([row])), "r")
        identity = {{"agent": "direct_rl", "seed": 0, "code": "0"}}
        store.write_training(TrainingRecord(identity_hash(identity), "direct_rl", 0, "ok", None, "TD3", b"policy", {{}},
                                            pd.DataFrame(), 1.0, identity), "r")
        policies = {str(tmp_path / "policies")!r}
        for command in (["show", "r"], ["list", "runs"], ["export", "r", "--csv", {str(tmp_path / "out")!r}],
                        ["export", "r", "--policies", policies]):
            assert main([*command, "--store", path]) == 0
        assert main(["import", policies, "--store", {str(tmp_path / "other.db")!r}]) == 0
        print("commands loaded scipy.stats:", "scipy.stats" in sys.modules)
        for info in pkgutil.iter_modules(reports.__path__):
            importlib.import_module(f"reports.{{info.name}}")
        print("loaded:", sorted(m for m in {SOLVERS!r} if m in sys.modules))
    """)
    done = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines()[-2:] == ["commands loaded scipy.stats: False", "loaded: []"]
