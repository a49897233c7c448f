"""I/O at the edges: Arrow schemas derived from the records, atomic Parquet/JSON/text writes,
bounded reads of regular files, the canonical JSON of a value and its hash.

Every file is written under a temporary name in the same folder and renamed into place, so a
reader never sees half a file and a failed run leaves the previous file intact.
"""

from __future__ import annotations

import hashlib
import json
import os
import stat
import tempfile
import types
import typing
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from datetime import datetime
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
from pydantic import BaseModel

from apor.errors import InputError, OutputError

_SCALARS: dict[type, pa.DataType] = {
    str: pa.string(), int: pa.int64(), float: pa.float64(), bool: pa.bool_(), datetime: pa.timestamp("us", tz="UTC"),
}


def arrow_type(annotation: object) -> tuple[pa.DataType, bool]:
    """The Arrow type of a field annotation, and whether it is nullable."""
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        inner, _ = arrow_type(args[0])
        return inner, True
    if origin is typing.Literal:
        return pa.string(), False
    if origin is list:
        inner, _ = arrow_type(typing.get_args(annotation)[0])
        return pa.list_(inner), False
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return pa.struct(arrow_fields(annotation)), False
    if annotation in _SCALARS:
        return _SCALARS[annotation], False
    if isinstance(annotation, type) and issubclass(annotation, os.PathLike):
        return pa.string(), False
    raise TypeError(f"no Arrow type for {annotation!r}")


def arrow_fields(model: type[BaseModel]) -> list[pa.Field]:
    hints = typing.get_type_hints(model)
    fields = []
    for name in model.model_fields:
        dtype, nullable = arrow_type(hints[name])
        fields.append(pa.field(name, dtype, nullable=nullable))
    for name, info in model.model_computed_fields.items():
        dtype, nullable = arrow_type(info.return_type)
        fields.append(pa.field(name, dtype, nullable=nullable))
    return fields


def arrow_schema(model: type[BaseModel]) -> pa.Schema:
    """One Arrow schema per record type, so the Parquet layout follows models.py."""
    return pa.schema(arrow_fields(model))


def records_table(records: Iterable[BaseModel], model: type[BaseModel]) -> pa.Table:
    rows = [r.model_dump(mode="python") for r in records]
    return pa.Table.from_pylist(rows, schema=arrow_schema(model))


def _process_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _process_umask()


def usual_permissions(path: Path) -> None:
    """What open()/mkdir() would have given (0644/0755 under the usual umask): mkstemp and
    mkdtemp create owner-only files, and a rename keeps that, hiding a dataset from other users."""
    os.chmod(path, (0o777 if Path(path).is_dir() else 0o666) & ~_UMASK)


@contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """Yield a temporary path beside `path`; rename it into place only if the block succeeds.
    A disk that refuses the write (full, read-only) raises OutputError naming `path`."""
    path = Path(path)
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        os.close(fd)
        yield Path(tmp)
        usual_permissions(Path(tmp))
        os.replace(tmp, path)
    except OSError as exc:
        raise OutputError(f"cannot write {path}: {exc.strerror or ' '.join(str(exc).split())}") from None
    finally:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)


#: What `check_writable` writes: a disk that cannot take this much is refused before a run starts.
WRITE_PROBE_BYTES = 1 << 20


def check_writable(folder: Path) -> None:
    """Raise OutputError unless `folder` exists or can be made and takes a WRITE_PROBE_BYTES file,
    so a read-only or full disk is found before hours of generation, not at the export."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".apor-write-check-", suffix=".tmp") as probe:
            probe.write(bytes(WRITE_PROBE_BYTES))
            probe.flush()
            os.fsync(probe.fileno())
    except OSError as exc:
        raise OutputError(f"cannot write to {folder}: {exc.strerror or exc}") from None


#: Rows per Parquet row group. A reader decodes a row group at a time at least, so this bounds
#: it: a 10x scenario file (37k rows) was one ~0.3 GB piece. A file of at most this many rows is
#: one row group, byte for byte what it was before row groups were bounded (issue 21).
ROW_GROUP_ROWS = 8_192


#: A row group that `write_parquet_parts` gathers ends at ROW_GROUP_ROWS rows or at this many
#: bytes of Arrow data, whichever comes first (a PARSEC scenario row may hold megabytes).
ROW_GROUP_BYTES = 16 * 2**20
_PARQUET_OPTIONS: dict[str, object] = {"compression": "zstd", "write_statistics": True, "store_schema": True}


def write_parquet(table: pa.Table, path: Path) -> None:
    """Deterministic Parquet: same table => same bytes (no timestamps, fixed compression), in row
    groups of ROW_GROUP_ROWS rows (the last one shorter), whatever the table's chunks."""
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, row_group_size=ROW_GROUP_ROWS, **_PARQUET_OPTIONS)


def write_parquet_parts(parts: Iterable[pa.Table], schema: pa.Schema, path: Path) -> int:
    """`write_parquet` of a table that arrives in parts (tables of `schema`) and is never held
    whole: memory holds one row group. The parts are gathered into row groups of ROW_GROUP_ROWS
    rows, or fewer where they reach ROW_GROUP_BYTES first, so below that the bytes are those
    `write_parquet` writes for the same rows; the same parts always give the same bytes.
    Returns the number of rows written."""
    written = 0
    with atomic_path(path) as tmp, pq.ParquetWriter(tmp, schema, **_PARQUET_OPTIONS) as writer:
        pending: list[pa.Table] = []
        rows = nbytes = 0
        for part in parts:
            pending.append(part)
            rows, nbytes = rows + part.num_rows, nbytes + part.nbytes
            while rows >= ROW_GROUP_ROWS or (rows and nbytes >= ROW_GROUP_BYTES):
                gathered = pa.concat_tables(pending)
                group, rest = gathered.slice(0, ROW_GROUP_ROWS), gathered.slice(ROW_GROUP_ROWS)
                writer.write_table(group.combine_chunks(), row_group_size=ROW_GROUP_ROWS)
                written += group.num_rows
                pending, rows, nbytes = [rest], rest.num_rows, rest.nbytes
        if rows or not written:
            last = pa.concat_tables([schema.empty_table(), *pending])
            writer.write_table(last.combine_chunks(), row_group_size=ROW_GROUP_ROWS)
            written += last.num_rows
    return written


def write_text(text: str, path: Path) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_json(data: object, path: Path) -> None:
    write_text(json.dumps(data, indent=2, sort_keys=True, ensure_ascii=False) + "\n", path)


#: What a file that is not a regular one is, by its st_mode (a symlink is followed first).
_NOT_REGULAR = ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a named pipe (FIFO)"), (stat.S_ISCHR, "a device"),
                (stat.S_ISBLK, "a device"), (stat.S_ISSOCK, "a socket"))


def read_regular_file(path: Path, max_bytes: int, bound: str) -> bytes:
    """The bytes of `path`, a regular file of at most `max_bytes` bytes (`bound` says why, for the
    message); InputError naming it when it is missing, unreadable, larger, or not a regular file.
    Opened without blocking and checked before a byte is read, so a named pipe never blocks and a
    symlink to /dev/zero never fills memory; at most max_bytes + 1 bytes are read."""
    path = Path(path)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except FileNotFoundError:
        raise InputError(path, None, "file not found") from None
    except OSError as exc:
        raise InputError(path, None, f"cannot be read ({exc.strerror})") from None
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            kind = next((name for test, name in _NOT_REGULAR if test(mode)), "a special file")
            raise InputError(path, None, f"is {kind}, not a regular file")
        with open(fd, "rb", closefd=False) as file:
            data = file.read(max_bytes + 1)
    except OSError as exc:
        raise InputError(path, None, f"cannot be read ({exc.strerror})") from None
    finally:
        os.close(fd)
    if len(data) > max_bytes:
        raise InputError(path, None, f"is larger than {max_bytes:,} bytes ({bound})")
    return data


def read_text_file(path: Path, max_bytes: int, bound: str) -> str:
    """`read_regular_file` decoded as UTF-8 (InputError naming the file and the offset otherwise)."""
    data = read_regular_file(path, max_bytes, bound)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError.not_utf8(path, exc) from None


def canonical_json(value: object) -> str:
    """The one text of a JSON value that is hashed: sorted keys, no spaces, ASCII escapes.
    (llm/messages.py keeps its own variant, which keeps UTF-8 as is: other bytes, other hashes.)"""
    return json.dumps(value, sort_keys=True, separators=(",", ":"))


def canonical_hash(value: object) -> str:
    """sha256 hex digest of `canonical_json(value)`: a run config's hash (manifest `config_hash`)."""
    return hashlib.sha256(canonical_json(value).encode()).hexdigest()


def json_type(value: object) -> str:
    """What a JSON value is, in JSON's words: object, array, string, number, boolean, null."""
    kinds = ((dict, "object"), (list, "array"), (str, "string"), (bool, "boolean"), ((int, float), "number"))
    return next((name for kind, name in kinds if isinstance(value, kind)), "null")


def json_differences(have: object, want: object, key: str = "") -> list[tuple[str, object, object]]:
    """(dotted key, have, want) for every leaf where two JSON values differ."""
    if isinstance(have, dict) and isinstance(want, dict):
        out = []
        for k in sorted(set(have) | set(want), key=str):
            out += json_differences(have.get(k), want.get(k), f"{key}.{k}" if key else str(k))
        return out
    return [] if have == want else [(key or "(root)", have, want)]


def sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()
