"""Reading the curated inputs (catalogs/ and profiles/): the pipeline's input edge.

Every file is validated by its record model; the first problem raises an InputError naming the
file and the field. Cross-file rules (unique ids, room rules naming known furniture types) are
checked here too, so no stage ever sees an inconsistent catalog.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

from pydantic import BaseModel, ValidationError

from apor.errors import InputError, format_validation_error
from apor.models import (
    CatalogObject,
    FurnitureFile,
    FurniturePiece,
    ObjectsFile,
    Profile,
    RoomRule,
    RoomsFile,
)
from apor.yamlfile import read_yaml

M = TypeVar("M", bound=BaseModel)

FURNITURE_FILE = "furniture.yaml"
ROOMS_FILE = "rooms.yaml"
OBJECTS_GLOB = "objects_*.yaml"
LLM_OBJECTS_FILE = "objects_llm.yaml"

# The JSON Schemas committed next to the inputs, generated from the records (`apor schemas`).
INPUT_SCHEMAS: dict[str, tuple[str, type[BaseModel]]] = {
    "furniture": ("catalogs/furniture.schema.json", FurnitureFile),
    "rooms": ("catalogs/rooms.schema.json", RoomsFile),
    "objects": ("catalogs/objects.schema.json", ObjectsFile),
    "profile": ("profiles/profile.schema.json", Profile),
}


@dataclass(frozen=True)
class Catalog:
    furniture: tuple[FurniturePiece, ...]
    rooms: dict[str, RoomRule]
    objects: tuple[CatalogObject, ...]  # sorted by object_id

    def pieces_of_type(self, furniture_type: str) -> list[FurniturePiece]:
        return [p for p in self.furniture if p.type == furniture_type]

    @property
    def piece_by_id(self) -> dict[str, FurniturePiece]:
        return {p.furniture_id: p for p in self.furniture}


def load_model(path: Path, model: type[M]) -> M:
    """Validate one YAML file against a record model; errors name the file and the field."""
    data = read_yaml(path)
    if not isinstance(data, dict):
        raise InputError(path, None, f"expected a mapping with the fields of {model.__name__}, got {type(data).__name__}")
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise InputError(path, *format_validation_error(exc)) from None


def _duplicates(values: list[str]) -> list[str]:
    seen: set[str] = set()
    return sorted({v for v in values if v in seen or seen.add(v)})


def load_catalog(catalogs_dir: Path) -> Catalog:
    furniture_path = catalogs_dir / FURNITURE_FILE
    furniture = load_model(furniture_path, FurnitureFile).furniture
    if dupes := _duplicates([p.furniture_id for p in furniture]):
        raise InputError(furniture_path, "furniture", f"duplicate furniture id(s) {dupes}")

    rooms_path = catalogs_dir / ROOMS_FILE
    rules = load_model(rooms_path, RoomsFile).rooms
    if dupes := _duplicates([r.room for r in rules]):
        raise InputError(rooms_path, "rooms", f"room(s) {dupes} defined twice")
    types = {p.type for p in furniture}
    for i, rule in enumerate(rules):
        if unknown := sorted(set(rule.allowed) - types):
            raise InputError(rooms_path, f"rooms.{i}.allowed", f"unknown furniture type(s) {unknown} in room {rule.room}")

    objects: list[CatalogObject] = []
    origin: dict[str, Path] = {}
    object_files = sorted(catalogs_dir.glob(OBJECTS_GLOB))
    if not object_files:
        raise InputError(catalogs_dir / "objects_ithor.yaml", None, "no objects_*.yaml file in the catalog folder")
    for path in object_files:
        for i, obj in enumerate(load_model(path, ObjectsFile).objects):
            if obj.object_id in origin:
                raise InputError(
                    path, f"objects.{i}.name", f"object id {obj.object_id!r} already defined in {origin[obj.object_id].name}"
                )
            origin[obj.object_id] = path
            objects.append(obj)
    objects.sort(key=lambda o: o.object_id)
    return Catalog(furniture=tuple(furniture), rooms={r.room: r for r in rules}, objects=tuple(objects))


def load_profiles(profiles_dir: Path, only: list[str] | None = None) -> list[Profile]:
    """Every profiles/*.yaml (the file stem is the profile id), or just those listed, sorted by id."""
    files = sorted(profiles_dir.glob("*.yaml"))
    profiles: list[Profile] = []
    for path in files:
        profile = load_model(path, Profile)
        if profile.id != path.stem:
            raise InputError(path, "id", f"id {profile.id!r} must equal the file name {path.stem!r}")
        profiles.append(profile)
    if not profiles:
        raise InputError(profiles_dir, None, "no profile files (*.yaml)")
    if only is not None:
        known = {p.id for p in profiles}
        if missing := sorted(set(only) - known):
            raise InputError(profiles_dir, "profiles", f"config names unknown profile(s) {missing}")
        profiles = [p for p in profiles if p.id in set(only)]
    return profiles


def check_run_rules(catalog: Catalog, profiles: list[Profile], *, rooms: list[str], catalogs_dir: Path, profiles_dir: Path) -> None:
    """Rules that hold only for a given run, checked before anything is generated: every room of
    the run has a rule in rooms.yaml, and in every room some surface of the furniture it allows is
    one each profile's signatures let it use."""
    rooms_path = catalogs_dir / ROOMS_FILE
    if missing := [r for r in rooms if r not in catalog.rooms]:
        raise InputError(rooms_path, "rooms", f"no rule for room(s) {missing}, which the run config lists")
    surfaces = {room: [s for t in catalog.rooms[room].allowed for p in catalog.pieces_of_type(t) for s in p.surfaces]
                for room in rooms}
    for profile in profiles:
        for room in rooms:
            if not any(profile.signatures.allows(s) for s in surfaces[room]):
                raise InputError(
                    profiles_dir / f"{profile.id}.yaml", "signatures",
                    f"no surface of the furniture a {room} may hold is one these signatures let the user use",
                )


def input_schemas() -> dict[str, str]:
    """Relative path -> JSON Schema text of every YAML input, generated from the records."""
    return {
        rel: json.dumps(model.model_json_schema(), indent=2, sort_keys=True) + "\n"
        for rel, model in INPUT_SCHEMAS.values()
    }
