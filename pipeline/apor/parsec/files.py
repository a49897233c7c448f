"""PARSEC's files: one reader per kind (JSON, CSV, a list of lines), and how large they may be.

Every file is read with io.read_text_file: a regular file of at most MAX_FILE_BYTES, in UTF-8; a
folder, a named pipe, a device (a symlink to /dev/zero) is refused before a byte is read. What
Python's parsers raise on a hostile file is one InputError naming it too: JSON nested deeper than
the parser recurses, JSON holding a lone surrogate escape (`"\\ud800"`, which no UTF-8 text
holds and no Parquet file can store), a CSV field past the csv module's limit (128 KiB).

The bounds are PARSEC's study with headroom (docs/dataset.md "PARSEC" gives the figures). They
keep an import's memory linear in its input: one goal of n objects makes n scenarios, each
holding the goal and the user's other arrangements, so n and the arrangements per user multiply.
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import dataclass
from pathlib import Path

from apor.errors import InputError
from apor.io import read_text_file

#: Every file PARSEC ships is at most 18 KB (the surface labels), and a user file holds 6
#: arrangements of 20 object ids: 4 MiB is hundreds of times either.
MAX_FILE_BYTES = 4 * 2**20
#: An id or a label text (a fullId, an object or bin label, a bin name, a turkId): PARSEC's
#: longest is a 59-character fullId, its longest label text has 33 characters.
MAX_TEXT_CHARS = 120
#: PARSEC's scenes hold 20 objects each (10 of the container's kinds, 10 others, some twice).
MAX_OBJECTS_PER_ARRANGEMENT = 50
#: PARSEC's users arranged 6 scenes each (one problem set).
MAX_ARRANGEMENTS_PER_USER = 12
#: PARSEC's problem sets are numbered with at most 2 digits.
MAX_PROBLEM_SET_DIGITS = 4

_BOUND = f"PARSEC's files are far smaller; the import reads at most {MAX_FILE_BYTES // 2**20} MiB of each"


def read_json(path: Path) -> object:
    """The JSON value of `path` (see the module docstring)."""
    text = read_text_file(path, MAX_FILE_BYTES, _BOUND)
    try:
        value = json.loads(text)
        json.dumps(value, ensure_ascii=False).encode("utf-8")  # a lone surrogate cannot be encoded
    except RecursionError:
        raise InputError(path, None, "not valid JSON (nested deeper than the parser recurses)") from None
    except UnicodeEncodeError:
        raise InputError(path, None, "holds a \\ud800-\\udfff escape without its pair (a lone surrogate), "
                                     "which is not text") from None
    except ValueError as exc:
        raise InputError(path, None, f"not valid JSON ({exc})") from None
    return value


@dataclass(frozen=True)
class CsvFile:
    columns: tuple[str, ...]  # the header, each name stripped
    rows: tuple[tuple[int, dict[str, str]], ...]  # (line number, value by column: stripped, "" when absent)


def read_csv(path: Path) -> CsvFile:
    """The header and rows of the CSV file `path` (spaces after a comma skipped, values stripped)."""
    reader = csv.reader(io.StringIO(read_text_file(path, MAX_FILE_BYTES, _BOUND), newline=""), skipinitialspace=True)
    rows = []
    try:
        columns = tuple(name.strip() for name in next(reader, []))
        for values in reader:
            values = [v.strip() for v in values] + [""] * (len(columns) - len(values))
            rows.append((reader.line_num, dict(zip(columns, values))))
    except csv.Error as exc:
        raise InputError(path, None, f"not a well-formed CSV file (line {reader.line_num}: {exc})") from None
    return CsvFile(columns, tuple(rows))


def read_lines(path: Path) -> list[str]:
    """The lines of the text file `path`, each stripped."""
    return [line.strip() for line in read_text_file(path, MAX_FILE_BYTES, _BOUND).splitlines()]


def bounded_text(path: Path, field: str, value: str, line: int | None = None) -> str:
    """`value`, or InputError naming the field (and the line) when it is longer than MAX_TEXT_CHARS."""
    if len(value) > MAX_TEXT_CHARS:
        where = f"line {line}: " if line is not None else ""
        raise InputError(path, field, f"{where}{len(value):,} characters long, more than the {MAX_TEXT_CHARS} the "
                                      "import takes (PARSEC's longest id has 59)")
    return value
