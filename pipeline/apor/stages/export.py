"""Stage 6: export the dataset folder (DESIGN.md "6. Export").

`export_dataset` takes everything already built (catalog/profile/user/environment tables, the raw
arrangements, the generation failures, the config and what the LLM endpoint was), derives the
reduced variant and the scenarios of both variants, and writes the whole folder:

    Parquet files -> stats.json (recomputed from the Parquet files) -> README.md (dataset card,
    rendered from stats.json and the manifest's facts) -> manifest.json (config, versions, LLM,
    every file with rows and sha256)

into a temporary sibling folder, checks it with `validate_dataset`, and swaps it into place
(old folder renamed away, new folder renamed in, old folder deleted). A failed run leaves the
previous complete dataset untouched. Nothing written holds a timestamp or an absolute path:
the same inputs give byte-identical files.

The card, stats.json and the column documentation are computed from the files by
apor/card.py (the validator uses the same functions). A standalone stage on a dataset (`apor
reduce`, `apor scenarios` in runner.py) goes through `restage_dataset`: a staged copy, the stage's
files and the metadata written into it, validated and swapped in the same way, or nothing at all.

No stop, crash or recovery deletes what `preserve` names (reviews/ and logs/, human work):
`recover_interrupted_swap` gives such entries found in a stale sibling folder back to the dataset
before anything is deleted.
"""

from __future__ import annotations

import ctypes
import errno
import filecmp
import glob
import importlib.metadata
import logging
import os
import platform
import secrets
import shutil
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
from pydantic import BaseModel

from apor.checks.dataset import validate_dataset
from apor.dataset import CATALOG_NAMES, NON_DATA_DIRS, DatasetLayout, read_row_count
from apor.errors import DataInvalid, InputError, OutputError
from apor.croissant import croissant
from apor.croissant import description as croissant_description
from apor.fidelity import FidelityReport, chart_available, render_chart
from apor.io import (
    atomic_path,
    records_table,
    sha256_file,
    write_json,
    write_parquet,
    write_text,
)
from apor.models import (
    Arrangement,
    Environment,
    GenerationFailure,
    Profile,
    Scenario,
    User,
    cyclic_gc_paused,
)
from apor.schema import RAW
from apor.stages.abstention import reduce_all
from apor.card import (
    SCHEMA_VERSION,
    CardFacts,
    compute_stats,
    llm_record,
    parquet_rows,
    render_card,
)
from apor.stages.scenarios import build_scenarios, canonical_order

#: Top-level entries of an existing dataset folder that a re-export carries over (not data files).
DEFAULT_PRESERVE: tuple[str, ...] = NON_DATA_DIRS
VERSIONED_PACKAGES: tuple[str, ...] = ("apor", "pyarrow", "pandas", "pydantic", "numpy")

log = logging.getLogger("apor.export")


def package_versions() -> dict[str, str]:
    versions = {}
    for name in VERSIONED_PACKAGES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = "not installed"
    versions["python"] = platform.python_version()
    return versions


def _as_table(data: pa.Table | Sequence[BaseModel], model: type[BaseModel]) -> pa.Table:
    return data if isinstance(data, pa.Table) else records_table(data, model)


ROWS_PER_CHUNK = 2048


def chunked_table(records: Sequence[BaseModel], model: type[BaseModel]) -> pa.Table:
    """records_table a chunk at a time, so the rows never all exist as Python dicts at once (a
    scenario row holds its whole history); one contiguous table, so the bytes written do not
    depend on the chunking."""
    if len(records) <= ROWS_PER_CHUNK:
        return records_table(records, model)
    parts = [records_table(records[i : i + ROWS_PER_CHUNK], model) for i in range(0, len(records), ROWS_PER_CHUNK)]
    return pa.concat_tables(parts).combine_chunks()


# ------------------------------------------------------------------ manifest and metadata


def build_manifest(layout: DatasetLayout, facts: CardFacts, versions: Mapping[str, str] | None = None) -> dict:
    """Written last: lists the data files (Parquet, stats.json, croissant.json, the fidelity
    chart) with rows and sha256; not README.md, which may be edited after export (the validator
    checks its facts)."""
    files: dict[str, dict] = {}
    for path in layout.data_files():
        files[layout.relative(path)] = {
            "rows": read_row_count(path),
            "bytes": path.stat().st_size,
            "sha256": sha256_file(path),
        }
    chart = [layout.fidelity_chart] if layout.fidelity_chart.exists() else []
    for path in (layout.stats, layout.croissant, *chart):
        files[layout.relative(path)] = {"rows": None, "bytes": path.stat().st_size, "sha256": sha256_file(path)}
    return {
        "schema_version": SCHEMA_VERSION,
        "name": facts.config.get("name", layout.root.name),
        "variants": list(layout.variants),
        "evaluation_variant": layout.reduced_variant,
        "config": dict(facts.config),
        "config_hash": facts.config_hash,
        "llm": dict(facts.llm),
        "license": facts.license,
        **({"license_name": facts.license_name} if facts.license_name else {}),
        **({"license_link": facts.license_link} if facts.license_link else {}),
        "complexity_formula": facts.complexity_doc,
        "versions": dict(versions) if versions is not None else package_versions(),
        "files": files,
    }


def write_metadata(layout: DatasetLayout, facts: CardFacts) -> dict:
    """stats.json, the fidelity chart (with matplotlib; without it, no chart, and neither the card
    nor the manifest names one), README.md, croissant.json and manifest.json of the Parquet files
    already in `layout`."""
    stats = compute_stats(layout)
    write_json(stats, layout.stats)
    if chart_available():
        with atomic_path(layout.fidelity_chart) as tmp:
            render_chart(FidelityReport.from_stats(stats), tmp)
    else:  # a chart left by an earlier export draws other stats
        layout.fidelity_chart.unlink(missing_ok=True)
    write_text(render_card(layout, stats=stats, facts=facts), layout.readme)
    write_json(croissant(layout, facts, croissant_description(facts, stats)), layout.croissant)
    write_json(build_manifest(layout, facts), layout.manifest)
    return stats


# ------------------------------------------------------------------ export


@dataclass(frozen=True)
class ExportResult:
    path: Path
    rows: dict[str, int]  # relpath -> rows, every Parquet file
    stats: dict


@cyclic_gc_paused()
def export_dataset(
    dest: Path,
    *,
    config,  # apor.config.RunConfig
    catalog: Mapping[str, pa.Table],
    profiles: pa.Table | Sequence[Profile],
    users: pa.Table | Sequence[User],
    environments: pa.Table | Sequence[Environment],
    arrangements: Sequence[Arrangement],
    failures: pa.Table | Sequence[GenerationFailure],
    llm: Mapping[str, object],
    complexity_doc: str,
    preserve: Sequence[str] = DEFAULT_PRESERVE,
    validate: bool = True,
) -> ExportResult:
    """Write the whole dataset folder `dest` (normally config.dataset_dir) atomically.

    `arrangements` are the raw arrangements; the reduced variant (config.abstention_ratio) and the
    scenarios of both variants are derived here. With `validate`, the new folder is checked with
    `validate_dataset` before it replaces the old one; a violation raises DataInvalid and leaves the
    previous dataset in place. `preserve` names top-level entries of the old folder (logs) that
    are moved into the new one."""
    dest = Path(dest)
    facts = CardFacts.from_config(config, llm_record(llm), complexity_doc)
    env_table = _as_table(environments, Environment)
    env_records = [Environment.model_validate(r) for r in env_table.to_pylist()]
    raw = canonical_order(arrangements)
    reduced = reduce_all(raw, config.abstention_ratio, config.seed)
    by_variant = {RAW: raw, config.reduced_variant: reduced}

    dest.parent.mkdir(parents=True, exist_ok=True)
    with staging_folder(dest, preserve) as tmp:
        ensure_replaceable(DatasetLayout(dest, config.reduced_variant))
        layout = DatasetLayout(tmp, config.reduced_variant)
        if sorted(catalog) != sorted(CATALOG_NAMES):
            raise ValueError(f"catalog tables {sorted(catalog)} are not the layout's {list(CATALOG_NAMES)}")
        for name in CATALOG_NAMES:
            write_parquet(catalog[name], layout.catalog(name))
        write_parquet(_as_table(profiles, Profile), layout.profiles)
        write_parquet(_as_table(users, User), layout.users)
        write_parquet(env_table, layout.environments)
        write_parquet(_as_table(failures, GenerationFailure), layout.failures)
        for variant in (RAW, config.reduced_variant):
            write_parquet(records_table(by_variant[variant], Arrangement), layout.arrangements(variant))
        for variant in layout.variants:
            write_scenarios(layout, variant, by_variant[variant], env_records, config.seed)
        stats = write_metadata(layout, facts)
        if validate:
            refuse_violations(tmp, dest)
        rows = parquet_rows(layout)
        publish(tmp, dest, preserve)
    return ExportResult(path=dest, rows=rows, stats=stats)


def ensure_replaceable(layout: DatasetLayout) -> None:
    """Raise OutputError unless `layout.root` is absent, an APOR dataset (a real folder holding a
    manifest) or a real folder holding only paths of the layout (what the stage commands leave
    before any export): the export replaces the whole folder and must never take anything else
    with it."""
    dest = layout.root
    if not dest.exists() and not dest.is_symlink():
        return
    if dest.is_symlink() or not dest.is_dir():
        raise OutputError(f"{dest} is not a folder but a symlink or a file; the export replaces the whole folder, "
                          "so move it away or choose another dataset name")
    foreign = [] if layout.holds_manifest() else layout.foreign_entries()
    if foreign:
        shown = ", ".join(foreign[:3]) + (f" and {len(foreign) - 3} more" if len(foreign) > 3 else "")
        raise OutputError(
            f"{dest} exists and is not an APOR dataset folder (no manifest.json, and {shown} is no file of the "
            "dataset layout); the export replaces the whole folder, so move it away or choose another dataset name"
        )


_SUFFIX_CHARS = 8  # hex digits after `.<name>.new-`: a fixed length, so no other dataset's folder matches


def _sibling(dest: Path, kind: str) -> Path:
    """`.<name>.<kind>-1a2b3c4d` beside `dest`."""
    return dest.parent / f".{dest.name}.{kind}-{secrets.token_hex(_SUFFIX_CHARS // 2)}"


def _siblings(dest: Path, kind: str) -> list[Path]:
    # `.a.new-*` would also match dataset `a.new-b`'s `.a.new-b.new-1a2b3c4d`.
    return sorted(dest.parent.glob(f".{glob.escape(dest.name)}.{kind}-" + "[0-9a-f]" * _SUFFIX_CHARS))


def recover_interrupted_swap(dest: Path, preserve: Sequence[str] = DEFAULT_PRESERVE) -> None:
    """Clean up after an export (or a standalone stage) stopped at any point, a SIGKILL included.

    First, if the dataset folder is gone and its previous version is in `.<name>.old-*` (the stop
    fell between the two renames of the swap), that version is put back. Then each stale
    `.<name>.new-*` / `.<name>.old-*` folder gives back the `preserve` entries it holds (reviews/
    and logs/, moved into the new folder just before the swap) to the dataset, and only then,
    holding nothing but regenerable files, is deleted. Nothing preserved is ever deleted: when the
    dataset already has an entry of that name, the stale one is kept beside the dataset as
    `<name>.kept-<entry>-<hex>` with a warning on the log; a rename that fails raises OSError
    before its folder is deleted.
    Only safe under the dataset's lock (locking.py): another live run's folder looks the same."""
    olds = _siblings(dest, "old")
    if olds and not dest.exists():
        os.rename(olds.pop(), dest)
    for stale in [*olds, *_siblings(dest, "new")]:
        _discard(stale, dest, preserve)


def _discard(stale: Path, dest: Path, preserve: Sequence[str]) -> None:
    """Give the preserved entries of the folder `stale` back to `dest`, then delete `stale`."""
    for name in preserve:
        entry = stale / name
        if not os.path.lexists(entry):
            continue
        target = dest / name
        if os.path.lexists(target):
            target = dest.parent / f"{dest.name}.kept-{name}-{secrets.token_hex(_SUFFIX_CHARS // 2)}"
            log.warning(
                "%s/ left in %s by an interrupted export is kept as %s, because %s has its own %s/ now: "
                "nothing was deleted; look through it and merge or remove it yourself",
                name, stale, target, dest, name,
            )
        dest.mkdir(exist_ok=True)  # the dataset itself may be gone: its reviews are still theirs
        os.rename(entry, target)
    shutil.rmtree(stale, ignore_errors=True)


@contextmanager
def staging_folder(dest: Path, preserve: Sequence[str] = DEFAULT_PRESERVE) -> Iterator[Path]:
    """A new empty `.<name>.new-*` folder beside `dest` to build a dataset in, after any interrupted
    swap is recovered. Whether the block swaps it in (`publish`), leaves it, or raises (a signal
    included), the stale folders are recovered at the end: the previous dataset stays in place with
    everything preserved, and nothing half-built is left."""
    recover_interrupted_swap(dest, preserve)
    tmp = _sibling(dest, "new")
    tmp.mkdir()
    try:
        yield tmp
    finally:
        recover_interrupted_swap(dest, preserve)


def publish(tmp: Path, dest: Path, preserve: Sequence[str] = DEFAULT_PRESERVE) -> None:
    """Move the `preserve` entries of `dest` into the finished folder `tmp`, then swap `tmp` into
    place. A stop anywhere in between is undone by recover_interrupted_swap."""
    for name in preserve:
        if os.path.lexists(dest / name) and not os.path.lexists(tmp / name):
            os.rename(dest / name, tmp / name)
    _swap_into_place(tmp, dest, preserve)


def _swap_into_place(new: Path, dest: Path, preserve: Sequence[str]) -> None:
    """Put the folder `new` at `dest`, then discard the folder that was there. Where the kernel can,
    the two trade places in one step (`exchange_paths`), so `dest` is never missing; elsewhere the
    old folder is renamed away first, and a stop before the second rename leaves no `dest` until
    recover_interrupted_swap puts the old one back."""
    if dest.exists() and exchange_paths(new, dest):
        _discard(new, dest, preserve)  # `new` names the old folder now
        return
    old = None
    if dest.exists():
        old = _sibling(dest, "old")
        os.rename(dest, old)
    try:
        os.rename(new, dest)
    except BaseException:
        if old is not None:
            os.rename(old, dest)
        raise
    if old is not None:
        _discard(old, dest, preserve)


_AT_FDCWD, _RENAME_EXCHANGE = -100, 2  # <fcntl.h>, <linux/fs.h>
#: renameat2's answers meaning "not here" (old kernel, a file system without the flag), not a failure
_EXCHANGE_UNSUPPORTED = {errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP}


def exchange_paths(a: Path, b: Path) -> bool:
    """Atomically trade the names of two existing paths (Linux renameat2 RENAME_EXCHANGE); False,
    with nothing changed, where the system cannot. Any other failure raises OSError."""
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):  # not Linux, or a C library older than glibc 2.28
        return False
    renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    if renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    code = ctypes.get_errno()
    if code in _EXCHANGE_UNSUPPORTED:
        return False
    raise OSError(code, os.strerror(code), str(b))


def refuse_violations(folder: Path, dest: Path) -> None:
    """Raise DataInvalid, listing the first violations, unless the built `folder` validates."""
    violations = validate_dataset(folder)
    if violations:
        shown = "\n".join(f"  {v}" for v in violations[:20])
        more = f"\n  ... and {len(violations) - 20} more" if len(violations) > 20 else ""
        raise DataInvalid(f"the new dataset has {len(violations)} violation(s); {dest} left unchanged:\n{shown}{more}")


def write_scenarios(
    layout: DatasetLayout, variant: str, arrangements: Sequence[Arrangement], environments: Sequence[Environment], seed: int
) -> tuple[int, int]:
    """Stage 5 for one variant into `layout`: (clean, errors) rows written."""
    splits = build_scenarios(arrangements, environments, variant, seed)
    write_parquet(chunked_table(splits.clean, Scenario), layout.scenarios(variant, "clean"))
    write_parquet(chunked_table(splits.errors, Scenario), layout.scenarios(variant, "errors"))
    return len(splits.clean), len(splits.errors)


# ------------------------------------------------------------------ after a standalone stage


@dataclass(frozen=True)
class Restaged:
    """What `restage_dataset` did: the dataset's files whose content it changed, added or removed
    (none: the dataset was left as it was)."""

    path: Path
    changed: tuple[str, ...]

    @property
    def summary(self) -> str:
        if not self.changed:
            return "unchanged"
        shown = ", ".join(self.changed[:6]) + (f" and {len(self.changed) - 6} more" if len(self.changed) > 6 else "")
        return f"rewrote {shown}"


def restage_dataset(
    current: DatasetLayout,
    reduced_variant: str,
    facts: CardFacts,
    rebuilt: Sequence[str],
    build: Callable[[DatasetLayout], None],
    preserve: Sequence[str] = DEFAULT_PRESERVE,
) -> Restaged:
    """Apply a standalone stage to the dataset folder `current.root` all at once, or not at all.

    A staged copy of the folder is made beside it (hard links where the file system has them:
    files are only ever replaced by rename, never written in place) without the preserved entries
    and without `rebuilt` (relative paths of files or folders the stage writes again); `build`
    writes the stage's files into the staged layout (reduced variant `reduced_variant`); then the
    metadata from `facts`, the validator, and the swap of `export_dataset` with the preserved
    entries carried over. A violation raises DataInvalid and a stop at any point (SIGKILL
    included) leaves the dataset as it was (recover_interrupted_swap). When the staged folder holds
    exactly the files the dataset holds, nothing is swapped and `changed` is empty."""
    dest = current.root
    skip = {dest / name for name in (*preserve, *rebuilt)}
    with staging_folder(dest, preserve) as tmp:
        shutil.copytree(dest, tmp, symlinks=True, dirs_exist_ok=True, copy_function=_link_or_copy,
                        ignore=lambda folder, names: [n for n in names if Path(folder, n) in skip])
        staged = DatasetLayout(tmp, reduced_variant)
        build(staged)
        _refuse_unreadable(staged, dest)
        write_metadata(staged, facts)
        refuse_violations(tmp, dest)
        changed = _changed_files(dest, tmp, preserve)
        if changed:
            publish(tmp, dest, preserve)
    return Restaged(path=dest, changed=changed)


def _refuse_unreadable(layout: DatasetLayout, dest: Path) -> None:
    """Raise DataInvalid naming the data files of `layout` that are missing or not Parquet: the
    metadata is computed from them, and a later stage's command cannot make them again."""
    bad = []
    for path in layout.data_files():
        try:
            read_row_count(path)
        except InputError as exc:
            bad.append(f"  {layout.relative(path)}: {'missing' if not path.exists() else exc.message}")
    if bad:
        raise DataInvalid(f"{dest} lacks {len(bad)} readable data file(s), left unchanged; rebuild it with `apor run`:\n"
                          + "\n".join(bad))


def _link_or_copy(src: str, dst: str) -> None:
    try:
        os.link(src, dst)
    except OSError:  # a file system without hard links
        shutil.copy2(src, dst)


def _changed_files(old: Path, new: Path, preserve: Sequence[str]) -> tuple[str, ...]:
    """Relative paths of the files (the preserved entries aside) that only one of the two folders
    holds or that differ in content: what swapping `new` in for `old` would change."""
    def files(root: Path) -> dict[str, Path]:
        found = {}
        for here, dirnames, filenames in os.walk(root):
            if Path(here) == root:
                dirnames[:] = [d for d in dirnames if d not in preserve]
            found.update({(Path(here) / f).relative_to(root).as_posix(): Path(here) / f for f in filenames})
        return found

    def same(a: Path, b: Path) -> bool:
        return os.path.samefile(a, b) or filecmp.cmp(a, b, shallow=False)  # a hard link is the same file

    before, after = files(old), files(new)
    return tuple(rel for rel in sorted(before.keys() | after.keys())
                 if rel not in before or rel not in after or not same(before[rel], after[rel]))
