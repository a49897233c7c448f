"""The import layers of the package: the vocabulary is the ground floor, checks/ and stages/ never
import each other's way up, and a variant name is never spelled out as a literal."""

from __future__ import annotations

import ast
import re
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[2] / "pipeline" / "apor"


def imported_modules(path: Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
        elif isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
    return names


def test_checks_never_import_stages():
    offenders = {
        p.relative_to(PACKAGE).as_posix(): sorted(m for m in imported_modules(p) if m.startswith("apor.stages"))
        for p in (PACKAGE / "checks").glob("*.py")
    }
    assert {p: m for p, m in offenders.items() if m} == {}


def test_the_parsec_package_never_imports_eval():
    """apor.parsec (the importer and the PARSEC checkout resolver, parsec/source.py) serves both
    `apor import parsec` and `apor eval`, so it sits below eval/: eval imports it, never the reverse."""
    offenders = {
        p.relative_to(PACKAGE).as_posix(): sorted(m for m in imported_modules(p) if m.startswith("apor.eval"))
        for p in (PACKAGE / "parsec").glob("*.py")
    }
    assert {p: m for p, m in offenders.items() if m} == {}
    assert "apor.parsec.source" in imported_modules(PACKAGE / "eval" / "config.py")


def test_the_vocabulary_imports_nothing_of_apor():
    assert not any(m.startswith("apor") for m in imported_modules(PACKAGE / "schema.py"))


def test_the_engine_program_imports_only_the_standard_library_and_its_engine():
    """llm/engine.py runs as `python -I engine.py` (llm/embedded.py), where apor is not importable."""
    top_levels = {m.split(".")[0] for m in imported_modules(PACKAGE / "llm" / "engine.py")}
    assert top_levels - sys.stdlib_module_names - {"__future__", "xllamacpp"} == set()


def test_no_variant_name_is_a_literal_in_code():
    """`reduced40` comes from schema.reduced_variant_name; docstrings may show it, code may not."""
    found = []
    for path in PACKAGE.rglob("*.py"):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        docstrings = {
            id(node.body[0].value)
            for node in ast.walk(tree)
            if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
            and node.body and isinstance(node.body[0], ast.Expr) and isinstance(node.body[0].value, ast.Constant)
        }
        found += [
            f"{path.relative_to(PACKAGE)}:{node.lineno}"
            for node in ast.walk(tree)
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docstrings
            and "reduced40" in node.value
        ]
    assert found == []


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph() -> dict[str, set[str]]:
    """apor's modules and the apor modules each imports: every import statement, those under
    TYPE_CHECKING and inside functions included (a circle hidden there is still a circle);
    `from a import b` is an edge to `a` and, where b is a module, to `a.b`."""
    modules = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph = {}
    for name, path in modules.items():
        wanted: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                wanted |= {node.module, *(f"{node.module}.{a.name}" for a in node.names)}
            elif isinstance(node, ast.Import):
                wanted |= {a.name for a in node.names}
        graph[name] = {m for m in wanted if m in modules and m != name}
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_no_module_imports_another_in_a_circle():
    assert circles(import_graph()) == []


def test_the_circle_check_finds_a_circle():
    assert circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_parquet_is_read_only_through_the_dataset_readers():
    """dataset.py holds the readers (io.py writes, loader.py is the public loader): no other
    module opens a Parquet file its own way."""
    allowed = {"dataset.py", "io.py", "loader.py"}
    offenders = sorted(
        p.relative_to(PACKAGE).as_posix() for p in PACKAGE.rglob("*.py")
        if p.relative_to(PACKAGE).as_posix() not in allowed
        and ("pyarrow.parquet" in imported_modules(p) or re.search(r"\b(pd|pandas)\.read_parquet\(", p.read_text(encoding="utf-8")))
    )
    assert offenders == []


def test_unit_tests_mirror_the_package():
    """tests/unit/ has a folder for a subpackage of apor, and no other folder: a module's unit
    tests are found where the module is."""
    tests = Path(__file__).resolve().parent
    folders = {p.relative_to(tests).as_posix() for p in tests.rglob("*") if p.is_dir() and p.name != "__pycache__"}
    stray = sorted(f for f in folders if not (PACKAGE / f / "__init__.py").is_file())
    assert stray == []
