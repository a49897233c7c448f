"""The import layers of the package: the vocabulary is the ground floor, checks/ and stages/ never
import each other's way up, and a variant name is never spelled out as a literal."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "pipeline" / "apor"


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


def test_the_vocabulary_imports_nothing_of_apor():
    assert not any(m.startswith("apor") for m in imported_modules(PACKAGE / "schema.py"))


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
