"""croissant.json: the dataset's Croissant (MLCommons, JSON-LD) description, derived from the
files of a dataset folder alone, like the card (the exporter writes it, the validator derives it
again and compares).

Every data file is in the distribution with its sha256; there is one record set per scenario
split of each variant (`reduced40_clean`, ...) and per arrangements file (`arrangements_raw`,
...), with a field per column of the file's own Arrow schema. Lists are `repeated` fields, struct
columns have a `subField` per member, read from the column with a JSON path. A scenario's
`history` (a list of lists of structs, which Croissant 1.0 readers cannot stream) is left out of
its record set: `history_ids` references `arrangement_id` of the variant's arrangements record
set, which holds the same placements. Column descriptions are the card's.
"""

from __future__ import annotations

from collections.abc import Mapping

import pyarrow as pa

from apor.card import COLUMN_DOCS, SCHEMA_VERSION, CardFacts, file_kind
from apor.dataset import DatasetLayout, read_schema
from apor.io import sha256_file
from apor.paper import PAPER_BIBTEX
from apor.schema import RAW, SPLITS

CONFORMS_TO = "http://mlcommons.org/croissant/1.0"
#: The context every Croissant 1.0 file carries (as mlcroissant writes it).
CONTEXT: dict[str, object] = {
    "@language": "en",
    "@vocab": "https://schema.org/",
    "citeAs": "cr:citeAs",
    "column": "cr:column",
    "conformsTo": "dct:conformsTo",
    "cr": "http://mlcommons.org/croissant/",
    "rai": "http://mlcommons.org/croissant/RAI/",
    "data": {"@id": "cr:data", "@type": "@json"},
    "dataType": {"@id": "cr:dataType", "@type": "@vocab"},
    "dct": "http://purl.org/dc/terms/",
    "equivalentProperty": "cr:equivalentProperty",
    "examples": {"@id": "cr:examples", "@type": "@json"},
    "extract": "cr:extract",
    "field": "cr:field",
    "fileProperty": "cr:fileProperty",
    "fileObject": "cr:fileObject",
    "fileSet": "cr:fileSet",
    "format": "cr:format",
    "includes": "cr:includes",
    "isLiveDataset": "cr:isLiveDataset",
    "jsonPath": "cr:jsonPath",
    "key": "cr:key",
    "md5": "cr:md5",
    "parentField": "cr:parentField",
    "path": "cr:path",
    "recordSet": "cr:recordSet",
    "references": "cr:references",
    "regex": "cr:regex",
    "repeated": "cr:repeated",
    "replace": "cr:replace",
    "samplingRate": "cr:samplingRate",
    "sc": "https://schema.org/",
    "separator": "cr:separator",
    "source": "cr:source",
    "subField": "cr:subField",
    "transform": "cr:transform",
}
PARQUET = "application/x-parquet"


def _data_type(dtype: pa.DataType) -> str:
    if pa.types.is_boolean(dtype):
        return "sc:Boolean"
    if pa.types.is_integer(dtype):
        return "sc:Integer"
    if pa.types.is_floating(dtype):
        return "sc:Float"
    if pa.types.is_string(dtype) or pa.types.is_large_string(dtype):
        return "sc:Text"
    raise ValueError(f"no Croissant data type for Arrow type {dtype}")


def _is_list(dtype: pa.DataType) -> bool:
    return pa.types.is_list(dtype) or pa.types.is_large_list(dtype)


def _field(field_id: str, name: str, dtype: pa.DataType, source: dict, description: str | None) -> dict:
    """One Croissant field for an Arrow type: lists repeated, structs with a subField per member,
    each member read from the same column through a JSON path."""
    out: dict[str, object] = {"@type": "cr:Field", "@id": field_id, "name": name}
    if description:
        out["description"] = description
    repeated = _is_list(dtype)
    item = dtype.value_type if repeated else dtype
    if pa.types.is_struct(item):
        out["subField"] = [
            _field(f"{field_id}/{member.name}", member.name, member.type, {**source, "transform": {"jsonPath": member.name}}, None)
            for member in (item.field(i) for i in range(item.num_fields))
        ]
    else:
        out["dataType"] = _data_type(item)
        out["source"] = source
    if repeated:
        out["repeated"] = True
    return out


def streamable(dtype: pa.DataType) -> bool:
    """False for a list of lists (of structs): Croissant 1.0 readers cannot stream those."""
    return not (_is_list(dtype) and _is_list(dtype.value_type))


def _record_set(layout: DatasetLayout, set_id: str, path, description: str, references: Mapping[str, str] | None = None) -> dict:
    rel = layout.relative(path)
    docs = COLUMN_DOCS.get(file_kind(rel), {})
    fields = []
    for f in read_schema(path):
        if not streamable(f.type):
            continue
        field = _field(f"{set_id}/{f.name}", f.name, f.type, {"fileObject": {"@id": rel}, "extract": {"column": f.name}}, docs.get(f.name))
        if references and f.name in references:
            field["references"] = {"field": {"@id": references[f.name]}}
        fields.append(field)
    return {"@type": "cr:RecordSet", "@id": set_id, "name": set_id, "description": description, "field": fields}


def record_sets(layout: DatasetLayout) -> list[dict]:
    sets = [
        _record_set(
            layout, f"{v}_{s}", layout.scenarios(v, s),
            f"Scenarios of the {v} variant, {s} split{' (injected errors)' if s == 'errors' else ''}; each history "
            f"arrangement (history_ids) is a record of arrangements_{v}.",
            references={"history_ids": f"arrangements_{v}/arrangement_id", "target_arrangement_id": f"arrangements_{v}/arrangement_id"},
        )
        for v in layout.variants
        for s in SPLITS
    ]
    sets += [
        _record_set(layout, f"arrangements_{v}", layout.arrangements(v), f"Arrangements of the {v} variant.")
        for v in (RAW, layout.reduced_variant)
    ]
    return sets


def croissant(layout: DatasetLayout, facts: CardFacts, description: str) -> dict:
    """The Croissant description of the folder `layout` (its Parquet files must exist)."""
    distribution = [
        {
            "@type": "cr:FileObject",
            "@id": layout.relative(path),
            "name": layout.relative(path),
            "contentUrl": layout.relative(path),
            "encodingFormat": PARQUET,
            "sha256": sha256_file(path),
        }
        for path in layout.data_files()
    ]
    name = str(facts.config.get("name", layout.root.name))
    return {
        "@context": CONTEXT,
        "@type": "sc:Dataset",
        "name": name,
        "description": description,
        "conformsTo": CONFORMS_TO,
        "license": facts.license_link or facts.license,
        "citeAs": PAPER_BIBTEX,
        "keywords": ["robotics", "object rearrangement", "personalization", "abstention", "synthetic", "LLM-generated"],
        "isAccessibleForFree": True,
        "version": f"{SCHEMA_VERSION}.0",  # the file contract's version, as semver
        "distribution": distribution,
        "recordSet": record_sets(layout),
    }


def description(facts: CardFacts, stats: Mapping) -> str:
    reduced = stats["evaluation_variant"]
    total = stats["by_variant"][reduced]["scenarios"]["total"]
    return (
        "APOR (Abstention-aware Personalized Object Rearrangement), regenerated by the apor pipeline: "
        f"{stats['by_variant'][RAW]['arrangements']} LLM-generated arrangements ({facts.llm.get('model', 'unknown model')}) "
        f"and {total} scenarios of the {reduced} variant, in which a household robot puts each object on one "
        "of a room's surfaces for a given user, or leaves it UNPLACED."
    )
