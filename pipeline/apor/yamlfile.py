"""Reading one YAML input file (a config, a catalog, a profile): the one place that turns every
way of being unreadable into an InputError naming the file.

Stricter than `yaml.safe_load`: a key given twice in one mapping is an error (plain YAML keeps
the last one silently, so an edit lower in a file would quietly undo one above it).
"""

from __future__ import annotations

from pathlib import Path

import yaml

from apor.errors import InputError


class _UniqueKeyLoader(getattr(yaml, "CSafeLoader", yaml.SafeLoader)):  # libyaml: 4x faster
    """The safe loader (libyaml's where available), refusing a mapping that holds a key twice."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        seen: set[object] = set()
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                continue  # `<<: *anchor` merges are resolved by the base loader
            key = self.construct_object(key_node, deep=True)
            try:
                duplicate = key in seen
            except TypeError:  # an unhashable key: the base loader reports it
                continue
            if duplicate:
                raise _DuplicateKey(key, key_node.start_mark.line + 1)
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


class _DuplicateKey(Exception):
    def __init__(self, key: object, line: int):
        self.key, self.line = key, line


def read_yaml(path: Path) -> object:
    """The parsed content of `path`; InputError (file named, the key where there is one) when it
    is missing, a folder, unreadable, not UTF-8, not YAML, or holds a key twice."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise InputError(path, None, "file not found") from None
    except IsADirectoryError:
        raise InputError(path, None, "is a folder, not a YAML file") from None
    except OSError as exc:
        raise InputError(path, None, f"cannot be read ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise InputError.not_utf8(path, exc) from None
    try:
        return yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 - a SafeLoader subclass
    except _DuplicateKey as dup:
        raise InputError(path, str(dup.key), f"key given twice (again on line {dup.line}); keep one") from None
    except yaml.YAMLError as exc:
        raise InputError(path, None, f"malformed YAML: {_one_line(exc)}") from None


def _one_line(exc: yaml.YAMLError) -> str:
    mark = getattr(exc, "problem_mark", None)
    problem = getattr(exc, "problem", None)
    if mark is not None and problem:
        return f"{problem} (line {mark.line + 1}, column {mark.column + 1})"
    return " ".join(str(exc).split())
