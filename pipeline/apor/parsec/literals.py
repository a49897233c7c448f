"""String literals of a Python source file, read with `ast` (the file is parsed, never imported
or run), and the word runs that tell whether a text was copied from them.

A text is addressed in one of two ways:

    Constant(file, name)             a module-level `name = "..."`
    Constant(file, name, index)      item `index` of a module-level `name = ["...", ...]`
    Literal(file, function, n)       the n-th string literal (from 0) of the named function, in
                                     source order: every string constant in its body, nested
                                     code included, but not its docstring and not the pieces of
                                     an f-string (what an f-string builds is assembly, not a text)

`read(source, ref)` returns the literal's value as Python would (escapes resolved, implicit
concatenation joined); a missing name, a position past the last literal or a value that is not
a string is a LiteralMissing naming the address.

`run_digests(text)`: the sha256 of every run of RUN_WORDS consecutive words of `text`, after
normalising it (`words`: white space collapsed, case folded, the escapes `\\n`, `\\t`, `\\"` and
`\\'` read as what they stand for), so a copy is found in a Python string, a JSON file or prose
alike without the digests holding any of the text.
"""

from __future__ import annotations

import ast
import hashlib
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

RUN_WORDS = 8
_ESCAPES = re.compile(r"\\[nt]")
_QUOTE_ESCAPES = re.compile(r"\\([\"'])")


class LiteralMissing(ValueError):
    """The addressed literal is not in the source (or is not a string)."""


@dataclass(frozen=True)
class Constant:
    file: str
    name: str
    index: int | None = None

    def __str__(self) -> str:
        return self.name + ("" if self.index is None else f"[{self.index}]")


@dataclass(frozen=True)
class Literal:
    file: str
    function: str
    position: int

    def __str__(self) -> str:
        return f"string literal #{self.position} of {self.function}()"


TextRef = Constant | Literal


def parse(source: bytes | str, where: str) -> ast.Module:
    """The module's syntax tree; LiteralMissing naming `where` when it is not Python."""
    try:
        return ast.parse(source, filename=where)
    except (SyntaxError, ValueError) as exc:
        raise LiteralMissing(f"not Python source ({exc})") from None


def read(tree: ast.Module, ref: TextRef) -> str:
    """The text `ref` addresses in `tree` (see the module docstring)."""
    node = _constant_value(tree, ref) if isinstance(ref, Constant) else _function_literal(tree, ref)
    if not isinstance(node, ast.Constant) or not isinstance(node.value, str):
        raise LiteralMissing(f"{ref} is not a string literal")
    return node.value


def _constant_value(tree: ast.Module, ref: Constant) -> ast.expr:
    assigned = [s.value for s in tree.body
                if isinstance(s, ast.Assign) and any(isinstance(t, ast.Name) and t.id == ref.name for t in s.targets)]
    if not assigned:
        raise LiteralMissing(f"no module-level constant {ref.name}")
    value = assigned[-1]  # the value the module ends with
    if ref.index is None:
        return value
    if isinstance(value, (ast.List, ast.Tuple)) and 0 <= ref.index < len(value.elts):
        return value.elts[ref.index]
    raise LiteralMissing(f"{ref.name} has no item {ref.index}")


def _function_literal(tree: ast.Module, ref: Literal) -> ast.Constant:
    function = next((n for n in tree.body if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)) and n.name == ref.function), None)
    if function is None:
        raise LiteralMissing(f"no module-level function {ref.function}()")
    literals = function_literals(function)
    if not 0 <= ref.position < len(literals):
        raise LiteralMissing(f"{ref.function}() has {len(literals)} string literals, not #{ref.position}")
    return literals[ref.position]


def function_literals(function: ast.FunctionDef | ast.AsyncFunctionDef) -> list[ast.Constant]:
    """The string literals of `function` in source order, without its docstring and f-string pieces."""
    skipped = {id(part) for node in ast.walk(function) if isinstance(node, ast.JoinedStr) for part in ast.walk(node)}
    body = function.body
    if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant) and isinstance(body[0].value.value, str):
        skipped.add(id(body[0].value))
    found = [n for n in ast.walk(function) if isinstance(n, ast.Constant) and isinstance(n.value, str) and id(n) not in skipped]
    return sorted(found, key=lambda n: (n.lineno, n.col_offset))


def every_literal(tree: ast.Module) -> Iterator[str]:
    """Every string literal of the module, docstrings and f-string pieces included."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            yield node.value


def words(text: str) -> list[str]:
    """`text` as RUN_WORDS-comparable words (see the module docstring)."""
    plain = _QUOTE_ESCAPES.sub(r"\1", _ESCAPES.sub(" ", text))
    return plain.casefold().split()


def run_digests(text: str) -> Iterator[str]:
    """The sha256 (hex) of every run of RUN_WORDS consecutive words of `text`."""
    tokens = words(text)
    for start in range(len(tokens) - RUN_WORDS + 1):
        yield hashlib.sha256(" ".join(tokens[start : start + RUN_WORDS]).encode()).hexdigest()


def digests_of(texts: Iterable[str]) -> set[str]:
    return {d for text in texts for d in run_digests(text)}


__all__ = [
    "RUN_WORDS",
    "Constant",
    "Literal",
    "LiteralMissing",
    "TextRef",
    "digests_of",
    "every_literal",
    "function_literals",
    "parse",
    "read",
    "run_digests",
    "words",
]
