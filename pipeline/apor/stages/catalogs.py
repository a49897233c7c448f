"""Stage 1: the catalogs as Parquet tables (catalog/objects, furniture, surfaces)."""

from __future__ import annotations

from dataclasses import dataclass

import pyarrow as pa
from pydantic import ValidationError

from apor.errors import AporError
from apor.inputs import Catalog
from apor.llm.client import ChatRequest, ChatResult, LLMClient
from apor.llm.conversation import Verdict, converse, user_turn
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
    rejected: list[str]  # one reason per proposal that was not kept, and per round that failed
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


class _ExpansionTask:
    """Catalog expansion as a conversation: each round (a restart, new seed) asks for the objects
    still wanted, avoiding every name known so far; the valid new proposals of every answer are
    kept, so an answer is accepted once the count is reached."""

    max_repairs = 0

    def __init__(
        self, client: LLMClient, prompts: PromptLibrary, catalog: Catalog, profile: Profile, count: int,
        master_seed: int, max_rounds: int, temperature: float, max_tokens: int,
    ):
        self.settings, self.prompts, self.profile, self.count, self.master_seed = (
            client.settings, prompts, profile, count, master_seed
        )
        self.max_restarts = max_rounds - 1
        self.temperature, self.max_tokens = temperature, max_tokens
        self.categories = sorted({o.category for o in catalog.objects})
        self.known = {o.object_id for o in catalog.objects}
        self.examples = [o.name for o in catalog.objects if profile.id in o.profiles][:60]
        self.added: list[CatalogObject] = []
        self.rejected: list[str] = []  # proposals refused, with why

    @property
    def wanted(self) -> int:
        return self.count - len(self.added)

    def opening(self, restart: int) -> list[dict]:
        return user_turn(self.prompts.render(
            "catalog_expansion.md.j2", profile=self.profile, count=self.wanted, categories=self.categories,
            avoid=self.examples + [o.name for o in self.added],
        ))

    def request(self, messages: list[dict], restart: int, repair: int) -> ChatRequest:
        return ChatRequest.from_settings(
            self.settings, messages, expansion_schema(self.wanted, self.categories),
            derive_seed(self.master_seed, self.profile.id, "catalog-expand", self.count, restart) % (2**31),
            purpose="catalog-expand", temperature=self.temperature, top_p=0.95, max_tokens=self.max_tokens,
        )

    def check(self, result: ChatResult) -> Verdict[list[CatalogObject]]:
        if result.truncated:
            return Verdict.reject("answer cut off at the token limit")
        try:
            proposals = result.parsed_json()["objects"]
        except (AporError, KeyError, TypeError) as exc:
            return Verdict.reject(f"unusable answer ({exc})")
        provenance = f"model={display_model(result.answered_by)}; request={result.request_hash[:16]}"
        for raw in proposals:
            try:
                obj = _proposal(raw, self.profile, provenance)
            except (ValueError, ValidationError) as exc:
                self.rejected.append(f"{raw!r}: {str(exc).splitlines()[0]}")
                continue
            if obj.object_id in self.known:
                self.rejected.append(f"{obj.name!r}: already in the catalog or proposed twice")
                continue
            self.known.add(obj.object_id)
            self.added.append(obj)
        if self.wanted > 0:
            return Verdict.reject(f"{self.wanted} of {self.count} objects still wanted")
        return Verdict.accept(self.added[: self.count])

    def repair_turn(self, verdict: Verdict) -> str:
        raise AssertionError("catalog expansion restarts, it never re-prompts (max_repairs = 0)")


async def expand_catalog(
    client: LLMClient, prompts: PromptLibrary, catalog: Catalog, profile: Profile, count: int, master_seed: int, max_rounds: int = 3,
    temperature: float = 0.9, max_tokens: int = 2048,
) -> Expansion:
    """Ask the LLM for `count` new objects serving `profile`: schema-validated, de-duplicated by
    normalised name against the catalog and each other, tagged `source: llm` with provenance.
    Up to `max_rounds` requests; a round that fails (cut off, not JSON, no answer) is one reason
    in `rejected`."""
    task = _ExpansionTask(client, prompts, catalog, profile, count, master_seed, max_rounds, temperature, max_tokens)
    outcome = await converse(client, task)
    return Expansion(added=task.added[:count], rejected=[*task.rejected, *outcome.reasons], requests=len(outcome.results))
