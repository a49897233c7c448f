"""The dataset card, stats.json and the column documentation, derived from a dataset folder's
files alone: the exporter writes them with these functions, and the validator recomputes them
with the same functions to check that what is on disk agrees (no import cycle between the two).
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import pyarrow as pa
import yaml
from jinja2 import Environment as JinjaEnvironment
from jinja2 import PackageLoader, StrictUndefined

from apor.dataset import DatasetLayout, read_row_count, read_schema
from apor.fidelity import FidelityReport, fidelity_of, render_markdown
from apor.figures import DatasetFigures, fmt, read_figures
from apor.models import display_model
from apor.paper import PAPER_BIBTEX, PAPER_GLOBAL, PAPER_PROFILES
from apor.schema import MODES, RAW, SPLITS

#: Version of the file contract (column names and meanings). Bump it with any schema change.
SCHEMA_VERSION = "1.0"
#: Version of stats.json's layout. 2: each figure is kept once (by_variant lost unplaced_ratio and
#: the profiles' unp_ratio, which the fidelity report holds; fidelity.overall lost
#: gt_unplaced_ratio_actionable, which by_variant holds as gt_unplaced_ratio). 3: the raw
#: arrangement count is by_variant.raw.arrangements only (global.arrangements,
#: fidelity.overall.arrangements and fidelity.separability.arrangements are gone), and a signature
#: keeps no `value` (its profile's raw figure of that name); the reduced variant keeps no
#: arrangement count, by_variant or per profile in `fidelity` (it holds the raw arrangements, which
#: the validator checks), and fidelity.overall no `profiles` (global.profiles; the report's own
#: count is len(fidelity.profiles)). FidelityReport.from_stats joins them.
STATS_VERSION = 3

# ------------------------------------------------------------------ column documentation

COLUMN_DOCS: dict[str, dict[str, str]] = {
    "catalog/objects": {
        "object_id": "Snake_case slug of the object's unique name (coffee_mug); the canonical object id.",
        "name": "Unique human-readable name.",
        "category": "Taxonomic category (kitchenware, produce, stationery, ...).",
        "color": "Main color.",
        "rooms": "Room hints: room types where the object is commonly found.",
        "profiles": "Profiles the object was added to serve (curated objects).",
        "source": "ithor (an AI2-THOR pickupable type), curated, or llm (added by `apor catalog expand`).",
        "ithor_type": "AI2-THOR object type for source ithor, else null.",
        "provenance": "How an llm-sourced object was obtained (model, prompt hash), else null.",
    },
    "catalog/furniture": {
        "furniture_id": "`<type>_<variant>` (bookshelf_b).",
        "type": "Furniture type (bookshelf).",
        "variant": "Variant letter of the type (a, b or c).",
        "description": "Neutral description, without functional bias.",
        "surface_ids": "The piece's surfaces, `<furniture_id>.<surface>`.",
        "rooms": "Room types whose rules allow this furniture type.",
    },
    "catalog/surfaces": {
        "surface_id": "`<furniture_id>.<surface>` (bookshelf_b.shelf_3).",
        "furniture_id": "The piece the surface belongs to.",
        "name": "Neutral surface name, unique within the piece.",
        "kind": "top, open_shelf, closed_shelf, drawer, door_shelf, rack, inside, hook, ledge, seat or floor.",
        "level": "Height band: low (below knee), mid (waist to shoulder), high (above shoulder).",
        "enclosed": "True when the surface is behind a door or inside a drawer.",
    },
    "profiles": {
        "id": "Profile id, used in user ids (lowreach).",
        "name": "Display name (LowReach).",
        "summary": "One-line summary of the organisational strategy.",
        "description": "Full description given to the LLM.",
        "traits": "Behavioural traits.",
        "principles": "Organising principles.",
        "abstention": "When this user leaves an object unplaced.",
        "abstention_share": "Share of a mixed object list the user leaves UNPLACED before the controlled-abstention "
        "reduction, stated in the prompt (calibrated on Table I); null when the profile states none.",
        "signatures": "Measurable traces of the profile (bounds on fidelity figures such as high_share, "
        "unplaced_ratio, category_purity), judged in the Profile fidelity section; null when not declared.",
        "users": "Optional personas (name, description), one per synthetic user.",
    },
    "users": {
        "user_id": "`<profile_id>-<n>` (lowreach-2).",
        "profile_id": "The profile the user embodies.",
        "index": "n in the user id (1-based).",
        "persona_name": "Name of the user's persona, null when the profile defines none.",
        "persona_description": "Description of the user's persona, null when the profile defines none.",
    },
    "environments": {
        "env_id": "`<user_id>-<room>` (lowreach-2-kitchen): one environment per (user, room type).",
        "user_id": "Owner of the environment.",
        "profile_id": "Profile of the user.",
        "room": "kitchen, bathroom, living_room, bedroom or office.",
        "furniture_ids": "The 3-6 furniture pieces of the room.",
        "surface_ids": "Real surfaces of the environment, without UNPLACED.",
        "complexity": "Structural complexity score in [0, 1] (formula below).",
        "complexity_tercile": "low / mid / high tercile of the complexity score.",
    },
    "arrangements": {
        "arrangement_id": "`<env_id>-a<index>`.",
        "env_id": "The environment arranged.",
        "user_id": "The user whose preferences the arrangement simulates.",
        "profile_id": "Profile of the user.",
        "room": "Room type of the environment.",
        "index": "Order of generation within the environment (0-based).",
        "placements": "Every object instance of the arrangement and its surface "
        "(a surface id of the environment, or UNPLACED).",
        "provenance": "The model and server dialect that produced the answer, the sha256 of the kept request, the "
        "number of attempts, the soft-constraint misses kept after retries (flags) and token usage.",
        "n_objects": "Number of object instances.",
        "n_unplaced": "Number of instances on UNPLACED.",
    },
    "failures": {
        "arrangement_id": "The arrangement that could not be generated.",
        "env_id": "Its environment.",
        "user_id": "Its user.",
        "profile_id": "Its profile.",
        "room": "Its room type.",
        "index": "Its index within the environment.",
        "attempts": "Number of attempts made.",
        "reasons": "One reason per failed attempt, in order.",
    },
    "scenarios": {
        "scenario_id": "`<target_arrangement_id>-<mode>`, unique within a variant.",
        "variant": "raw or the reduced variant (abstention kept at the configured ratio).",
        "mode": "empty, missing1, placed{5,10,15}_correct (clean) or placed5_err1, placed10_err2, "
        "placed15_err3 (errors).",
        "k": "Number of objects in the partial scene for placed{k}_* modes; null for empty and missing1.",
        "n_errors": "Number of in-scene objects shown on a wrong surface (0 in clean scenarios).",
        "user_id": "The user.",
        "profile_id": "The user's profile.",
        "env_id": "The environment.",
        "room": "Its room type.",
        "complexity": "The environment's complexity score.",
        "complexity_tercile": "Its tercile (low / mid / high).",
        "target_arrangement_id": "The target arrangement A*_G.",
        "surfaces": "S+: the environment's surfaces followed by UNPLACED, the action space.",
        "history_ids": "The other arrangements of the environment in this variant, by index (H).",
        "history": "Their placements, in the order of history_ids.",
        "partial": "What lies on real surfaces in the partial scene, injected errors included (at their "
        "shown surface).",
        "actionable": "The objects to place or leave unplaced; the scorer scores these only.",
        "goal": "The whole target arrangement (ground truth).",
        "injected_errors": "In-scene objects shown on a wrong real surface (context only, not actionable).",
    },
}


def file_kind(relpath: str) -> str:
    """`scenarios/raw/clean.parquet` -> `scenarios`; `catalog/objects.parquet` -> `catalog/objects`."""
    parts = relpath.removesuffix(".parquet").split("/")
    if parts[0] in ("arrangements", "scenarios"):
        return parts[0]
    return "/".join(parts)


def type_name(dtype: pa.DataType) -> str:
    """Compact Arrow type: list<struct<instance_id, object_id, surface_id>>."""
    if pa.types.is_list(dtype) or pa.types.is_large_list(dtype):
        return f"list<{type_name(dtype.value_type)}>"
    if pa.types.is_struct(dtype):
        fields = [dtype.field(i) for i in range(dtype.num_fields)]
        nested = lambda t: pa.types.is_struct(t) or pa.types.is_list(t) or pa.types.is_large_list(t)  # noqa: E731
        return "struct<" + ", ".join(f"{f.name}: {type_name(f.type)}" if nested(f.type) else f.name for f in fields) + ">"
    return str(dtype)


def undocumented_columns(columns: Mapping[str, Sequence[Mapping[str, str]]]) -> list[tuple[str, str]]:
    return [(f, c["name"]) for f, cols in columns.items() for c in cols if c["description"] is None]


# ------------------------------------------------------------------ small helpers


def llm_record(llm: Mapping[str, object] | None) -> dict[str, str]:
    """Only the generating model and the endpoint's dialect (and `served_model`, what the server
    said answered, when that was another model), never a URL or a key. A model given as a file
    path (llama-cpp-python names models by their path) keeps its file name only."""
    llm = llm or {}
    record = {"model": display_model(str(llm.get("model") or "unknown")), "dialect": str(llm.get("dialect") or "unknown")}
    if any("://" in value for value in record.values()):
        raise ValueError("the LLM record must not hold a URL")
    if llm.get("served_model"):  # the server's own words (not our endpoint's URL, whatever they say)
        record["served_model"] = str(llm["served_model"])
    return record


def _span(values: Sequence[int | float]) -> dict[str, int | float | None]:
    return {"min": min(values) if values else None, "max": max(values) if values else None}


# ------------------------------------------------------------------ stats (from the files alone)


def _variant_stats(figures: DatasetFigures, variant: str) -> dict:
    """Table I's figures of one variant. Its UNPLACED shares are the fidelity report's (stats.json
    keeps each figure once): unplaced_ratio is `fidelity.overall` gt_unplaced_ratio_all_objects
    (reduced) or raw_unplaced_ratio, a profile's unp_ratio its unp_ratio_actionable. Only the raw
    variant has `arrangements`, the dataset's arrangement count (Table I's total): the reduced
    variant holds the same arrangements."""
    total = figures.arrangements[variant].total
    counts = figures.scenarios[variant]
    # by file, not by APOR's mode names: a PARSEC dataset's modes are not APOR's
    clean, errors = (sum(c[split] for c in counts.per_profile.values()) for split in ("clean", "errors"))
    return {
        **({"arrangements": total.arrangements} if variant == RAW else {}),
        "objects": total.objects,
        "unplaced": total.unplaced,
        "scenarios": {"clean": clean, "errors": errors, "total": clean + errors},
        "modes": {m: counts.modes[m] for m in MODES},
        "other_modes": {m: n for m, n in sorted(counts.modes.items()) if m not in MODES},
        "gt_unplaced_ratio": counts.gt_unplaced_ratio,
        "profiles": {p: dict(c) for p, c in counts.per_profile.items()},
    }


def compute_stats(layout: DatasetLayout) -> dict:
    """Every figure of stats.json and the card, from the Parquet files of `layout` read once
    (figures.read_figures); the profile-fidelity report is computed from the same reading."""
    figures = read_figures(layout)
    envs, raw = figures.environments, figures.arrangements[RAW]
    profiles = [p.id for p in figures.profiles]
    users_per_profile = Counter(u["profile_id"] for u in figures.users)
    arrangement_counts = [raw.per_env.get(e["env_id"], 0) for e in envs]
    furniture_used = {f for e in envs for f in e["furniture_ids"]}
    complexity = [e["complexity"] for e in envs]
    failures = figures.failed_envs
    return {
        "schema_version": SCHEMA_VERSION,
        "stats_version": STATS_VERSION,
        "variants": list(layout.variants),
        "evaluation_variant": layout.reduced_variant,
        "global": {
            "profiles": len(profiles),
            "room_types": len({e["room"] for e in envs}),
            "users": len(figures.users),
            "users_per_profile": _span([users_per_profile.get(p, 0) for p in profiles]),
            "furniture_catalog": figures.catalog_rows.get("furniture"),
            "furniture_in_environments": len(furniture_used),
            "furniture_per_env": _span([len(e["furniture_ids"]) for e in envs]),
            "surfaces_per_env": _span([e["surface_count"] for e in envs]),
            "environments": len(envs),
            "complexity": _span(complexity),
            "complexity_terciles": dict(sorted(Counter(e["complexity_tercile"] for e in envs).items())),
            "arrangements_per_env": _span(arrangement_counts),
            "object_vocabulary": figures.catalog_rows.get("objects"),
            "objects_in_arrangements": len(raw.object_ids),
            "objects_per_arrangement": _span(sorted(raw.sizes)),
        },
        "generation": {
            "failed_arrangements": len(failures),
            "environments_with_failures": len(set(failures)),
            "environments_with_scenarios": sum(n >= 2 for n in arrangement_counts),
            "environments_with_one_arrangement": sum(n == 1 for n in arrangement_counts),
            "environments_without_arrangements": sum(n == 0 for n in arrangement_counts),
        },
        "by_variant": {v: _variant_stats(figures, v) for v in layout.variants},
        "fidelity": fidelity_of(figures).stored_json(),
    }


# ------------------------------------------------------------------ the dataset card

# The two GT-unplaced figures, named for what each divides (the card, `apor run`'s summary).
UNPLACED_SHARE_OF_ALL_OBJECTS = "GT-unplaced ratio (share of all objects)"  # stats: unplaced_ratio
UNPLACED_SHARE_OF_ACTIONABLE = "GT-unplaced ratio (pooled actionable objects, clean)"  # stats: gt_unplaced_ratio


def _fmt_span(span: Mapping[str, object], digits: int = 2) -> str:
    lo, hi = span.get("min"), span.get("max")
    if lo is None:
        return "–"
    return fmt(lo, digits) if lo == hi else f"{fmt(lo, digits)}–{fmt(hi, digits)}"


def _size_category(n: int) -> str:
    for limit, name in ((1_000, "n<1K"), (10_000, "1K<n<10K"), (100_000, "10K<n<100K"), (1_000_000, "100K<n<1M")):
        if n < limit:
            return name
    return "1M<n<10M"


def empty_files(layout: DatasetLayout) -> list[str]:
    """Scenario and arrangement files with no row (left out of the card's configs)."""
    files = [layout.scenarios(v, s) for v in layout.variants for s in SPLITS]
    files += [layout.arrangements(v) for v in (RAW, layout.reduced_variant)]
    return [layout.relative(p) for p in files if read_row_count(p) == 0]


def owned_front_matter(layout: DatasetLayout, stats: Mapping, facts: CardFacts) -> dict:
    """The card metadata the pipeline owns (config.OWNED_CARD_KEYS): the license as configured,
    the size category and the configs, computed from the files. The configs: one per variant
    with splits clean/errors, plus the arrangements of both variants; the evaluation variant is
    the default config. A file without rows is left out (Hugging Face `datasets` cannot load an
    empty split: "Instruction ... corresponds to no data"), and so is a config left without any
    split."""
    candidates = [
        (v, [(s, layout.scenarios(v, s)) for s in SPLITS]) for v in layout.variants
    ] + [("arrangements", [(v, layout.arrangements(v)) for v in (RAW, layout.reduced_variant)])]
    empty = set(empty_files(layout))
    configs = []
    for name, splits in candidates:
        files = [{"split": s, "path": layout.relative(p)} for s, p in splits if layout.relative(p) not in empty]
        if files:
            configs.append({"config_name": name, "data_files": files})
    if configs and configs[0]["config_name"] == layout.reduced_variant:
        configs[0]["default"] = True
    licensing = {"license": facts.license, "license_name": facts.license_name, "license_link": facts.license_link}
    return {
        **{k: v for k, v in licensing.items() if v is not None},
        "size_categories": [_size_category(stats["by_variant"][layout.reduced_variant]["scenarios"]["total"])],
        "configs": configs,
    }


def front_matter(layout: DatasetLayout, stats: Mapping, facts: CardFacts) -> dict:
    """The whole card metadata, Hub style: the owned license and size keys, the defaults below
    with the config's `card_metadata` overlay over them (it cannot hold an owned key), and
    `configs` last."""
    owned = owned_front_matter(layout, stats, facts)
    configs = owned.pop("configs")
    defaults = {
        "pretty_name": f"APOR ({facts.config.get('name', layout.root.name)})",
        "language": ["en"],
        "multilinguality": ["monolingual"],
        "task_categories": ["robotics"],
        "annotations_creators": ["machine-generated"],
        "language_creators": ["machine-generated"],
        "source_datasets": ["original"],
        "tags": ["robotics", "object-rearrangement", "personalization", "abstention", "synthetic"],
    }
    return {**owned, **defaults, **facts.card_metadata, "configs": configs}


def split_card(card: str) -> tuple[str, str]:
    """(front matter YAML, Markdown body); ValueError when the card has no front matter."""
    if not card.startswith("---\n") or "\n---\n" not in card[3:]:
        raise ValueError("no YAML front matter")
    end = card.index("\n---\n", 3)
    return card[4 : end + 1], card[end + 5 :]


TableKey = tuple[str, tuple[str, ...]]


def card_tables(body: str) -> dict[TableKey, list[tuple[str, ...]]]:
    """Every Markdown table of a card body, keyed by (the heading above it, its header cells), as
    rows of cells with whitespace normalised; tables inside code fences are not tables. This is
    how the validator compares the facts of two cards whatever prose surrounds them."""
    tables: dict[TableKey, list[tuple[str, ...]]] = {}
    heading, fenced, current = "", False, None
    for line in body.splitlines():
        stripped = line.strip()
        if stripped.startswith("```"):
            fenced = not fenced
        if fenced or not stripped.startswith("|"):
            current = None
            if not fenced and stripped.startswith("#"):
                heading = " ".join(stripped.lstrip("#").split())
            continue
        cells = tuple(" ".join(c.split()) for c in stripped.strip("|").split("|"))
        if current is None:
            current = tables.setdefault((heading, cells), [])
        elif not all(set(c) <= set("-: ") for c in cells):  # the |---|---| line
            current.append(cells)
    return tables


def front_matter_problems(layout: DatasetLayout, meta: Mapping) -> list[tuple[str | None, str]]:
    """(where, what) for a card front matter (`meta`) that lacks the config of a variant with
    scenario rows, or names a data file that does not exist."""
    configs = meta.get("configs") or []
    names = {c.get("config_name") for c in configs}
    out: list[tuple[str | None, str]] = []
    for variant in layout.variants:
        if variant not in names and any(p.exists() and read_row_count(p) for p in (layout.scenarios(variant, s) for s in SPLITS)):
            out.append(("configs", f"no config for variant {variant}"))
    for c in configs:
        for f in c.get("data_files") or []:
            if not (layout.root / str(f.get("path"))).is_file():
                out.append((c.get("config_name"), f"data file {f.get('path')} does not exist"))
    return out


def card_table_differences(
    have: Mapping[TableKey, list[tuple[str, ...]]], want: Mapping[TableKey, list[tuple[str, ...]]]
) -> list[tuple[str, str]]:
    """(where, what) for every table of `want` (the pipeline's card) missing from `have` (the card
    on disk) or with a row that differs or is missing; tables, rows and prose added by hand are
    accepted. `where` is the heading, with the row's first cell when a row is meant."""
    out = []
    for (heading, header), rows in want.items():
        found = have.get((heading, header))
        if found is None:
            out.append((heading, f"table ({' | '.join(header)}) is missing"))
            continue
        by_first = {row[0]: row for row in found}
        for row in rows:
            if row in found:
                continue
            if row[0] in by_first:
                out.append((f"{heading}: {row[0]}", f"row is {' | '.join(by_first[row[0]])}, the files give {' | '.join(row)}"))
            else:
                out.append((f"{heading}: {row[0]}", f"row is missing (the files give {' | '.join(row)})"))
    return out


def parquet_columns(layout: DatasetLayout) -> dict[str, list[dict[str, str | None]]]:
    """relpath -> [{name, type, description}] from the files' own schemas."""
    out: dict[str, list[dict[str, str | None]]] = {}
    for path in layout.data_files():
        rel = layout.relative(path)
        docs = COLUMN_DOCS.get(file_kind(rel), {})
        schema = read_schema(path)
        out[rel] = [{"name": f.name, "type": type_name(f.type), "description": docs.get(f.name)} for f in schema]
    return out


def parquet_rows(layout: DatasetLayout) -> dict[str, int]:
    return {layout.relative(p): read_row_count(p) for p in layout.data_files()}


def _card_environment() -> JinjaEnvironment:
    return JinjaEnvironment(
        loader=PackageLoader("apor", "templates"),
        undefined=StrictUndefined,
        keep_trailing_newline=True,
        trim_blocks=True,
        lstrip_blocks=True,
        autoescape=False,
    )


@dataclass(frozen=True)
class CardFacts:
    """What the card and the manifest say beyond the files: the run's canonical config and hash,
    the generating model and dialect, the license and the complexity formula. The manifest
    stores them under the same names (complexity_doc as `complexity_formula`), so a validator
    reads them back with `from_manifest` and renders the card again."""

    config: Mapping
    config_hash: str
    llm: Mapping[str, str]
    license: str
    complexity_doc: str
    license_name: str | None = None
    license_link: str | None = None
    #: the config's card_metadata overlay; not in the manifest (the validator checks owned keys only)
    card_metadata: Mapping[str, object] = field(default_factory=dict)

    @classmethod
    def from_config(cls, config, llm: Mapping[str, str], complexity_doc: str) -> CardFacts:  # config: RunConfig
        return cls(
            config=json.loads(config.canonical_json()),
            config_hash=config.config_hash(),
            llm=llm,
            license=config.license,
            complexity_doc=complexity_doc,
            license_name=config.license_name,
            license_link=config.license_link,
            card_metadata=dict(config.card_metadata),
        )

    @classmethod
    def from_manifest(cls, manifest: Mapping) -> CardFacts:
        return cls(
            config=manifest["config"],
            config_hash=str(manifest.get("config_hash")),
            llm=llm_record(manifest["llm"]),
            license=str(manifest.get("license")),
            complexity_doc=str(manifest.get("complexity_formula")),
            license_name=manifest.get("license_name"),
            license_link=manifest.get("license_link"),
        )


def render_card(layout: DatasetLayout, *, stats: Mapping, facts: CardFacts) -> str:
    """The README.md of the dataset: everything comes from stats (computed from the files; the
    profiles' names too, from its fidelity report), the files' schemas and row counts (their
    footers), and the facts the manifest records; so the validator can render it again from the
    folder alone and compare."""
    config, config_hash, llm, license = facts.config, facts.config_hash, facts.llm, facts.license
    complexity_doc = facts.complexity_doc
    reduced = layout.reduced_variant
    g = stats["global"]
    rv = stats["by_variant"][reduced]
    report = FidelityReport.from_stats(stats)
    unplaced_ratio = {reduced: report.overall["gt_unplaced_ratio_all_objects"], RAW: report.overall["raw_unplaced_ratio"]}
    # the report names every profile of profiles.parquet and of the arrangements
    profile_names = {pid: p.name for pid, p in report.profiles.items()}
    global_rows = [
        ("Profiles", fmt(g["profiles"]), PAPER_GLOBAL["profiles"]),
        ("Room types", fmt(g["room_types"]), PAPER_GLOBAL["room_types"]),
        ("Users per profile", _fmt_span(g["users_per_profile"]), PAPER_GLOBAL["users_per_profile"]),
        ("Users total", fmt(g["users"]), PAPER_GLOBAL["users"]),
        ("Furniture total (catalog)", fmt(g["furniture_catalog"]), PAPER_GLOBAL["furniture_catalog"]),
        ("Furniture per environment", _fmt_span(g["furniture_per_env"]), PAPER_GLOBAL["furniture_per_env"]),
        ("Environments", fmt(g["environments"]), PAPER_GLOBAL["environments"]),
        ("Arrangements per (u, e)", _fmt_span(g["arrangements_per_env"]), PAPER_GLOBAL["arrangements_per_env"]),
        ("Arrangements total", fmt(stats["by_variant"][RAW]["arrangements"]), PAPER_GLOBAL["arrangements"]),
        ("Env. complexity score (observed range)", _fmt_span(g["complexity"]), PAPER_GLOBAL["complexity"]),
        ("Object vocabulary (catalog)", fmt(g["object_vocabulary"]), PAPER_GLOBAL["object_vocabulary"]),
        (
            "Objects per arrangement",
            f"up to {fmt(g['objects_per_arrangement']['max'])}",
            PAPER_GLOBAL["objects_per_arrangement"],
        ),
        ("Scenarios (w/out errors)", fmt(rv["scenarios"]["clean"]), PAPER_GLOBAL["scenarios_clean"]),
        ("Scenarios (w/ errors)", fmt(rv["scenarios"]["errors"]), PAPER_GLOBAL["scenarios_errors"]),
        ("Total scenarios", fmt(rv["scenarios"]["total"]), PAPER_GLOBAL["scenarios_total"]),
        (f"Overall {UNPLACED_SHARE_OF_ALL_OBJECTS}", fmt(unplaced_ratio[reduced]), PAPER_GLOBAL["gt_unplaced_ratio"]),
        (UNPLACED_SHARE_OF_ACTIONABLE, fmt(rv["gt_unplaced_ratio"]), "–"),
    ]
    profile_rows = []
    for pid in sorted(set(rv["profiles"]) | set(profile_names)):
        ours = rv["profiles"].get(pid, {"clean": 0})
        faithful = report.profiles.get(pid)
        paper = PAPER_PROFILES.get(pid.lower())
        profile_rows.append(
            (
                profile_names.get(pid) or pid,
                pid,
                fmt(ours["clean"]),
                fmt(faithful.by_variant[reduced]["unp_ratio_actionable"] if faithful else None),
                str(paper[1]) if paper else "–",
                f"{paper[2]:.2f}" if paper else "–",
            )
        )
    mode_rows = [
        (m, *(fmt(stats["by_variant"][v]["modes"][m]) for v in layout.variants)) for m in MODES
    ]
    variant_rows = [  # one arrangement count: both variants hold the raw arrangements
        (
            v,
            fmt(stats["by_variant"][RAW]["arrangements"]),
            fmt(stats["by_variant"][v]["objects"]),
            fmt(stats["by_variant"][v]["unplaced"]),
            fmt(unplaced_ratio[v], 3),
            fmt(stats["by_variant"][v]["scenarios"]["clean"]),
            fmt(stats["by_variant"][v]["scenarios"]["errors"]),
            fmt(stats["by_variant"][v]["gt_unplaced_ratio"], 3),
        )
        for v in layout.variants
    ]
    columns = parquet_columns(layout)
    column_groups: list[tuple[list[str], list]] = []  # files of one schema share one table
    for rel, cols in columns.items():
        if column_groups and file_kind(column_groups[-1][0][0]) == file_kind(rel) and column_groups[-1][1] == cols:
            column_groups[-1][0].append(rel)
        else:
            column_groups.append(([rel], cols))
    rows = parquet_rows(layout)
    meta = front_matter(layout, stats, facts)
    return _card_environment().get_template("dataset_card.md.j2").render(
        front_matter=yaml.safe_dump(meta, sort_keys=False, allow_unicode=True, width=1000),
        pretty_name=meta["pretty_name"],
        citation=PAPER_BIBTEX,
        name=config.get("name", layout.root.name),
        reduced=reduced,
        ratio=config.get("abstention_ratio"),
        seed=config.get("seed"),
        config=config,
        config_hash=config_hash,
        llm=llm,
        license=license,
        license_name=facts.license_name,
        license_link=facts.license_link,
        schema_version=stats["schema_version"],
        stats=stats,
        generation=stats["generation"],
        global_rows=global_rows,
        profile_rows=profile_rows,
        mode_rows=mode_rows,
        variant_rows=variant_rows,
        variants=list(layout.variants),
        files=[(rel, rows[rel]) for rel in rows],
        column_groups=column_groups,
        complexity_doc=complexity_doc.strip("\n"),
        scenario_files={v: {s: layout.relative(layout.scenarios(v, s)) for s in SPLITS} for v in layout.variants},
        empty_files=empty_files(layout),
        fidelity_section=render_markdown(
            report,
            chart=layout.relative(layout.fidelity_chart) if layout.fidelity_chart.exists() else None,
        ),
    )


