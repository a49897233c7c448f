"""Stage 1: the catalogs as Parquet tables (catalog/objects, furniture, surfaces)."""

from __future__ import annotations

from dataclasses import dataclass

import pyarrow as pa
from pydantic import ValidationError

from apor.errors import AporError
from apor.inputs import Catalog
from apor.llm.client import ChatRequest, LLMClient
from apor.llm.prompts import PromptLibrary
from apor.models import ROOMS, CatalogObject, Profile, display_model
from apor.seeding import derive_seed


def catalog_tables(catalog: Catalog) -> dict[str, pa.Table]:
    """Flat, join-free tables of the catalog; keys are file stems under catalog/."""
    objects = pa.Table.from_pylist(
        [{"object_id": o.object_id, **o.model_dump(mode="json")} for o in catalog.objects],
        schema=pa.schema(
            [
                ("object_id", pa.string()),
                ("name", pa.string()),
                ("category", pa.string()),
                ("color", pa.string()),
                ("rooms", pa.list_(pa.string())),
                ("profiles", pa.list_(pa.string())),
                ("source", pa.string()),
                ("ithor_type", pa.string()),
                ("provenance", pa.string()),
            ]
        ),
    )
    furniture = pa.Table.from_pylist(
        [
            {
                "furniture_id": p.furniture_id,
                "type": p.type,
                "variant": p.variant,
                "description": p.description,
                "surface_ids": p.surface_ids(),
                "rooms": sorted(r for r, rule in catalog.rooms.items() if p.type in rule.allowed),
            }
            for p in catalog.furniture
        ],
        schema=pa.schema(
            [
                ("furniture_id", pa.string()),
                ("type", pa.string()),
                ("variant", pa.string()),
                ("description", pa.string()),
                ("surface_ids", pa.list_(pa.string())),
                ("rooms", pa.list_(pa.string())),
            ]
        ),
    )
    surfaces = pa.Table.from_pylist(
        [
            {"surface_id": f"{p.furniture_id}.{s.name}", "furniture_id": p.furniture_id, **s.model_dump(mode="json")}
            for p in catalog.furniture
            for s in p.surfaces
        ],
        schema=pa.schema(
            [
                ("surface_id", pa.string()),
                ("furniture_id", pa.string()),
                ("name", pa.string()),
                ("kind", pa.string()),
                ("level", pa.string()),
                ("enclosed", pa.bool_()),
            ]
        ),
    )
    return {"objects": objects, "furniture": furniture, "surfaces": surfaces}


# ---------------------------------------------------------------- catalog expansion (LLM)


@dataclass(frozen=True)
class Expansion:
    added: list[CatalogObject]
    rejected: list[str]  # one reason per proposal that was not kept
    requests: int


def expansion_schema(count: int, categories: list[str]) -> dict:
    item = {
        "type": "object",
        "properties": {
            "name": {"type": "string", "minLength": 2, "maxLength": 40},
            "category": {"type": "string", "enum": categories},
            "color": {"type": "string", "minLength": 2, "maxLength": 30},
            "rooms": {"type": "array", "items": {"type": "string", "enum": list(ROOMS)}, "minItems": 1, "maxItems": 3},
        },
        "required": ["name", "category", "color", "rooms"],
        "additionalProperties": False,
    }
    return {
        "type": "object",
        "properties": {"objects": {"type": "array", "items": item, "minItems": count, "maxItems": count}},
        "required": ["objects"],
        "additionalProperties": False,
    }


def _proposal(raw: object, profile: Profile, provenance: str) -> CatalogObject:
    if not isinstance(raw, dict):
        raise ValueError("not an object")
    name = " ".join(str(raw.get("name", "")).lower().split())
    return CatalogObject(
        name=name,
        category=raw.get("category"),
        color=raw.get("color"),
        rooms=sorted(set(raw.get("rooms") or []), key=ROOMS.index),
        profiles=[profile.id],
        source="llm",
        provenance=provenance,
    )


async def expand_catalog(
    client: LLMClient, prompts: PromptLibrary, catalog: Catalog, profile: Profile, count: int, master_seed: int, max_rounds: int = 3,
    temperature: float = 0.9, max_tokens: int = 2048,
) -> Expansion:
    """Ask the LLM for `count` new objects serving `profile`: schema-validated, de-duplicated by
    normalised name against the catalog and each other, tagged `source: llm` with provenance."""
    categories = sorted({o.category for o in catalog.objects})
    known = {o.object_id for o in catalog.objects}
    examples = [o.name for o in catalog.objects if profile.id in o.profiles][:60]
    added: list[CatalogObject] = []
    rejected: list[str] = []
    requests = 0
    for round_ in range(max_rounds):
        wanted = count - len(added)
        if wanted <= 0:
            break
        prompt = prompts.render(
            "catalog_expansion.md.j2", profile=profile, count=wanted, categories=categories,
            avoid=examples + [o.name for o in added],
        )
        request = ChatRequest(
            messages=[{"role": "user", "content": prompt}],
            schema=expansion_schema(wanted, categories),
            seed=derive_seed(master_seed, profile.id, "catalog-expand", count, round_) % (2**31),
            temperature=temperature, top_p=0.95, max_tokens=max_tokens, purpose="catalog-expand",
        )
        result = await client.complete(request)
        requests += 1
        if result.truncated:
            rejected.append(f"round {round_ + 1}: answer cut off at the token limit")
            continue
        try:
            proposals = result.parsed_json()["objects"]
        except (AporError, KeyError, TypeError) as exc:
            rejected.append(f"round {round_ + 1}: unusable answer ({exc})")
            continue
        provenance = f"model={display_model(result.model)}; request={result.request_hash[:16]}"
        for raw in proposals:
            try:
                obj = _proposal(raw, profile, provenance)
            except (ValueError, ValidationError) as exc:
                rejected.append(f"{raw!r}: {str(exc).splitlines()[0]}")
                continue
            if obj.object_id in known:
                rejected.append(f"{obj.name!r}: already in the catalog or proposed twice")
                continue
            known.add(obj.object_id)
            added.append(obj)
    return Expansion(added=added[:count], rejected=rejected, requests=requests)
