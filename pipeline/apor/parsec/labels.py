"""PARSEC's label files (its `labels/` folder), read and checked: every problem is an InputError
naming the file and the field. Read within files.py's bounds; every name, id and text is at most
MAX_TEXT_CHARS long.

- `surface_labels_2024_02_29.json`: bin name -> {environment, surface_type, position, text}.
  `position` is [row from the bottom, column], or null / the string "None" (PARSEC's own file has
  the string on its `unplaced_surface` entry, which has environment `not_placed`).
- `object_labels_2024_06_26.csv`: one row per object, keyed by `fullId`; `text` is the label
  PARSEC uses everywhere ("lemonade"), `relevant_receptacle` a `; `-separated list of receptacle
  kinds. Other columns (`source (if applicable)`, `thumbnail_number`) are not needed.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from apor.errors import InputError
from apor.io import json_type
from apor.parsec.files import bounded_text, read_csv, read_json

SURFACE_LABELS = "surface_labels_2024_02_29.json"
OBJECT_LABELS = "object_labels_2024_06_26.csv"
#: `environment` of PARSEC's bin for objects left out of every real bin
NOT_PLACED = "not_placed"
SURFACE_TYPES = ("closed_shelf", "open_shelf", "drawer", "door_shelf", "table_surface")
OBJECT_COLUMNS = ("fullId", "dataset", "name", "text", "relevant_receptacle")


@dataclass(frozen=True)
class SurfaceLabel:
    bin_name: str
    environment: str
    surface_type: str  # one of SURFACE_TYPES, or not_placed
    position: tuple[int, int] | None  # (row from the bottom, column)
    text: str

    @property
    def unplaced(self) -> bool:
        return self.environment == NOT_PLACED


@dataclass(frozen=True)
class ObjectLabel:
    full_id: str
    dataset: str
    name: str
    text: str
    receptacles: tuple[str, ...]


@dataclass(frozen=True)
class Labels:
    surfaces: dict[str, SurfaceLabel]
    objects: dict[str, ObjectLabel]  # by fullId
    surfaces_path: Path
    objects_path: Path


def read_labels(folder: Path) -> Labels:
    """Both label files of `folder` (PARSEC's `labels/`)."""
    folder = Path(folder)
    surfaces_path, objects_path = folder / SURFACE_LABELS, folder / OBJECT_LABELS
    return Labels(read_surface_labels(surfaces_path), read_object_labels(objects_path), surfaces_path, objects_path)


def read_surface_labels(path: Path) -> dict[str, SurfaceLabel]:
    data = read_json(path)
    if not isinstance(data, dict):
        raise InputError(path, None, "is not a JSON object (bin name -> label)")
    labels = {}
    for bin_name, entry in data.items():
        bounded_text(path, "(a bin name)", bin_name)
        if not isinstance(entry, dict):
            raise InputError(path, bin_name, "is not an object with environment, surface_type, position and text")
        for key in ("environment", "surface_type", "text"):
            if not isinstance(entry.get(key), str) or not entry[key].strip():
                raise InputError(path, f"{bin_name}.{key}", "missing or not a non-empty string")
            bounded_text(path, f"{bin_name}.{key}", entry[key])
        if "position" not in entry:
            raise InputError(path, f"{bin_name}.position", "missing")
        label = SurfaceLabel(bin_name, entry["environment"], entry["surface_type"],
                             _position(path, bin_name, entry["position"]), entry["text"].strip())
        if not label.unplaced and label.surface_type not in SURFACE_TYPES:
            raise InputError(path, f"{bin_name}.surface_type",
                             f"{label.surface_type!r} is not one of {', '.join(SURFACE_TYPES)}")
        labels[bin_name] = label
    return labels


def _position(path: Path, bin_name: str, value: object) -> tuple[int, int] | None:
    if value is None or value == "None":
        return None
    if (isinstance(value, list) and len(value) == 2
            and all(isinstance(v, int) and not isinstance(v, bool) for v in value)):
        return value[0], value[1]
    raise InputError(path, f"{bin_name}.position", f"is a JSON {json_type(value)}, not [row, column] (two integers), "
                     "null or \"None\"")


def read_object_labels(path: Path) -> dict[str, ObjectLabel]:
    table = read_csv(path)
    missing = [c for c in OBJECT_COLUMNS if c not in table.columns]
    if missing:
        raise InputError(path, missing[0], f"column missing (the header needs {', '.join(OBJECT_COLUMNS)})")
    labels: dict[str, ObjectLabel] = {}
    for line, row in table.rows:
        for column in OBJECT_COLUMNS:
            bounded_text(path, column, row[column], line)
        full_id, text = row["fullId"], row["text"]
        if not full_id:
            raise InputError(path, "fullId", f"line {line}: empty")
        if not text:
            raise InputError(path, "text", f"line {line} ({full_id}): empty")
        if full_id in labels:
            raise InputError(path, "fullId", f"line {line}: {full_id} is listed twice")
        receptacles = tuple(r.strip() for r in row["relevant_receptacle"].split(";") if r.strip())
        labels[full_id] = ObjectLabel(full_id, row["dataset"], row["name"], text, receptacles)
    return labels
