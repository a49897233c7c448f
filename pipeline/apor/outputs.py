"""Where a command may write: the one check every option naming an output file or folder goes
through (`refuse_unsafe_output`), before the command reads or writes anything.

An output never lands
  - in a dataset folder, nor on one: its files are its manifest's and its reviews/ are human work;
  - on the response cache the command's run preset names, nor on its `-wal` or `-shm` file, whether
    they exist yet or not: the next run would stop on a damaged cache;
  - on any other SQLite database or its `-wal` / `-shm` file (a review store or a response cache
    copied, linked or named by another preset): what apor writes is never one;
  - on an input the same command reads.

Paths are compared resolved (a symbolic link, or a path through a linked folder, is where it
leads) and, where both exist, as files (a hard link is the file it links).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

from apor.config import load_run_config
from apor.dataset import enclosing_dataset
from apor.errors import AporError, OutputError

#: What SQLite keeps beside a database in WAL mode, as suffixes of its name ("" is the database).
SQLITE_SUFFIXES: tuple[str, ...] = ("", "-wal", "-shm")
#: The first 16 bytes of every SQLite database file.
SQLITE_HEADER = b"SQLite format 3\x00"


def refuse_unsafe_output(
    path: Path | str,
    option: str,
    *,
    cache: Path | None = None,
    reads: Mapping[str, Path | str | None] | None = None,
    replaces_folder: bool = False,
) -> None:
    """Raise OutputError, one line naming `option` (the flag, e.g. `--json`) and why, when `path`
    may not be written (see the module docstring).

    `cache`: the response cache of the command's run preset; None for a command that names no
    preset: the default one's (`load_run_config(None)`, the preset of `apor run` without --config).
    `reads`: the inputs of the command, by the flag or argument that names them (None: not given).
    `replaces_folder`: `path` is a dataset folder the command replaces whole (`apor import
    parsec`): it may be a dataset, nothing above it may, and no input or cache file may lie inside."""
    path = Path(path)
    try:
        resolved = path.resolve()
    except RuntimeError:  # Python before 3.13 on a symbolic link loop
        raise OutputError(f"{option} {path} is a symbolic link that leads back to itself; choose another path") from None
    dataset = enclosing_dataset(resolved.parent if replaces_folder else resolved)
    if dataset is not None:
        raise OutputError(
            f"{option} {path} is inside the dataset {dataset}; a command never writes into a dataset folder "
            "(its files are checksummed and its reviews are human work), so choose a path outside it"
        )
    cache = default_cache(option) if cache is None else Path(cache)
    for suffix in SQLITE_SUFFIXES:
        guarded = cache.with_name(cache.name + suffix)
        if _covers(path, guarded, replaces_folder):
            what = f"the {suffix} file of the run preset's response cache" if suffix else "the run preset's response cache"
            raise OutputError(f"{option} {path} would replace {what} ({cache}); "
                              "the next run would find the cache damaged, so choose another path")
    database = sqlite_database_at(path)
    if database is not None:
        what = "an SQLite database" if database == path else f"the {path.name[len(database.name):]} file of the SQLite database {database}"
        raise OutputError(f"{option} {path} is {what} (a review store or a response cache, never an output of apor); "
                          "writing it would damage the database, so choose another path")
    for flag, read in (reads or {}).items():
        if read is not None and _covers(path, Path(read), replaces_folder):
            what = "is" if _same(path, Path(read)) else "holds"
            raise OutputError(f"{option} {path} {what} {flag} {read}, which this command reads; "
                              "writing there would destroy its own input, so choose another path")


def default_cache(option: str) -> Path:
    """The response cache the default run preset names. A preset that cannot be read leaves the
    cache unknown, so nothing is written then either: OutputError naming `option` and the problem."""
    try:
        return load_run_config(None).path("cache")
    except AporError as exc:
        raise OutputError(f"{option}: the run preset naming the response cache to keep clear of cannot be read ({exc})") from None


def sqlite_database_at(path: Path) -> Path | None:
    """The SQLite database that `path` is, or is the `-wal` / `-shm` file of (it exists and starts
    with SQLITE_HEADER), else None."""
    companions = [path.with_name(path.name.removesuffix(s)) for s in SQLITE_SUFFIXES if s and path.name.endswith(s)]
    return next((database for database in (path, *companions) if _is_sqlite(database)), None)


def _is_sqlite(path: Path) -> bool:
    if not path.is_file():  # a FIFO or a device is never opened
        return False
    try:
        with path.open("rb") as f:
            return f.read(len(SQLITE_HEADER)) == SQLITE_HEADER
    except OSError:
        return False


def _same(a: Path, b: Path) -> bool:
    """One file or folder: the same resolved path, or the same inode (a hard link)."""
    try:
        return a.resolve() == b.resolve() or os.path.samefile(a, b)
    except (OSError, RuntimeError):  # one of them does not exist (yet), or is a symbolic link loop
        return False


def _covers(out: Path, protected: Path, replaces_folder: bool) -> bool:
    """Whether writing `out` replaces `protected`: it is `protected`, or (a folder replaced whole)
    holds it."""
    if _same(out, protected):
        return True
    try:
        return replaces_folder and out.resolve() in protected.resolve().parents
    except RuntimeError:  # `protected` is a symbolic link loop: nothing lies behind it
        return False
