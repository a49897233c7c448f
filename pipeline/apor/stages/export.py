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
apor/card.py (the validator uses the same functions). After a standalone stage (`apor reduce`,
`apor scenarios` in runner.py) `refresh_metadata` rewrites stats.json, README.md and manifest.json.
"""

from __future__ import annotations

import glob
import importlib.metadata
import json
import os
import platform
import secrets
import shutil
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
from pydantic import BaseModel

from apor.checks.dataset import validate_dataset
from apor.dataset import CATALOG_NAMES, NON_DATA_DIRS, DatasetLayout, read_table
from apor.errors import DataInvalid, OutputError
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
            "rows": pq.read_metadata(path).num_rows,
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
            render_chart(FidelityReport.from_json(stats["fidelity"]), tmp)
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
    recover_interrupted_swap(dest)
    ensure_replaceable(DatasetLayout(dest, config.reduced_variant))
    tmp = _sibling(dest, "new")
    tmp.mkdir()
    try:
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
            splits = build_scenarios(by_variant[variant], env_records, variant, config.seed)
            write_parquet(chunked_table(splits.clean, Scenario), layout.scenarios(variant, "clean"))
            write_parquet(chunked_table(splits.errors, Scenario), layout.scenarios(variant, "errors"))
            del splits
        stats = write_metadata(layout, facts)
        if validate:
            violations = validate_dataset(tmp)
            if violations:
                shown = "\n".join(f"  {v}" for v in violations[:20])
                more = f"\n  ... and {len(violations) - 20} more" if len(violations) > 20 else ""
                raise DataInvalid(f"the new dataset has {len(violations)} violation(s); {dest} left unchanged:\n{shown}{more}")
        rows = parquet_rows(layout)
        for name in preserve:
            if (dest / name).exists() and not (tmp / name).exists():
                os.rename(dest / name, tmp / name)
        _swap_into_place(tmp, dest)
    except BaseException:
        for name in preserve:  # give carried-over entries back to the old folder
            if (tmp / name).exists() and dest.exists() and not (dest / name).exists():
                os.rename(tmp / name, dest / name)
        shutil.rmtree(tmp, ignore_errors=True)
        raise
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


def recover_interrupted_swap(dest: Path) -> None:
    """Clean up after a run killed during an export: a half-built `.<name>.new-*` folder is
    deleted; if the kill fell between the two renames of the swap (the dataset folder is gone,
    its previous version is in `.<name>.old-*`), the previous version is put back first.
    Only safe under the dataset's lock (locking.py): another live run's folder looks the same."""
    olds = _siblings(dest, "old")
    if olds and not dest.exists():
        os.rename(olds.pop(), dest)
    for stale in [*olds, *_siblings(dest, "new")]:
        shutil.rmtree(stale, ignore_errors=True)


def _swap_into_place(new: Path, dest: Path) -> None:
    """Rename the old folder away, the new one in, then delete the old one."""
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
        shutil.rmtree(old, ignore_errors=True)


# ------------------------------------------------------------------ after a standalone stage


def refresh_metadata(layout: DatasetLayout, config) -> bool:
    """Rewrite stats.json, README.md and manifest.json after a standalone stage, when every data
    file of the layout exists. The LLM record and complexity formula are kept from the existing
    manifest (or, without one, taken from the arrangements' provenance and stage 2); the license
    and card metadata come from the config."""
    if not all(p.exists() for p in layout.data_files()):
        return False
    try:
        for path in layout.data_files():
            pq.read_metadata(path)
    except (OSError, pa.ArrowException):
        return False  # a file of a later stage is unreadable: that stage must run again first
    previous: dict = {}
    try:
        previous = json.loads(layout.manifest.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        pass
    llm = previous.get("llm")
    if not isinstance(llm, dict):
        prov = read_table(layout.arrangements(RAW), ["provenance"]).column("provenance").to_pylist()
        pairs = Counter((p["model"], p["dialect"]) for p in prov)
        model, dialect = pairs.most_common(1)[0][0] if pairs else ("unknown", "unknown")
        llm = {"model": model, "dialect": dialect}
    complexity_doc = previous.get("complexity_formula")
    if not isinstance(complexity_doc, str):
        from apor.stages.environments import COMPLEXITY_DOC

        complexity_doc = COMPLEXITY_DOC
    write_metadata(layout, CardFacts.from_config(config, llm_record(llm), complexity_doc))
    return True
