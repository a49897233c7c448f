"""Every record of the pipeline, in one place.

Inputs (YAML in catalogs/ and profiles/) are validated by these models and their JSON Schemas
are generated from them (`apor schemas`). Outputs (Parquet) are rows of these models.

Identifiers (DESIGN.md, "Identifiers and determinism"):
    object_id       coffee_mug            instance_id  coffee_mug, coffee_mug#2
    furniture_id    bookshelf_b           surface_id   bookshelf_b.shelf_3  (or UNPLACED)
    user_id         lowreach-2            env_id       lowreach-2-kitchen
    arrangement_id  lowreach-2-kitchen-a0 scenario_id  lowreach-2-kitchen-a0-missing1
"""

from __future__ import annotations

import gc
import re
import unicodedata
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import datetime
from pathlib import Path, PureWindowsPath
from typing import Annotated, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    StringConstraints,
    computed_field,
    field_validator,
    model_validator,
)

UNPLACED = "UNPLACED"

Room = Literal["kitchen", "bathroom", "living_room", "bedroom", "office"]
ROOMS: tuple[str, ...] = ("kitchen", "bathroom", "living_room", "bedroom", "office")
Level = Literal["low", "mid", "high"]
LEVELS: tuple[str, ...] = ("low", "mid", "high")
SurfaceKind = Literal[
    "top", "open_shelf", "closed_shelf", "drawer", "door_shelf", "rack", "inside", "hook", "ledge", "seat", "floor"
]
ObjectSource = Literal["ithor", "curated", "llm"]
Tercile = Literal["low", "mid", "high"]

SLUG = r"^[a-z0-9]+(?:_[a-z0-9]+)*$"
PROFILE_ID = r"^[a-z0-9]+(?:_[a-z0-9]+)*$"


def slugify(name: str) -> str:
    """`Coffee Mug` -> `coffee_mug`; the object_id of an object's unique name."""
    return re.sub(r"[^a-z0-9]+", "_", name.lower()).strip("_")


def display_model(model: str) -> str:
    """A model name fit for data files: llama-cpp-python names a model by its file path, which
    would put a machine's absolute path into the dataset, so a path keeps its file name only."""
    if model.startswith(("/", "~", "\\")) or re.match(r"^[A-Za-z]:[\\/]", model):
        return PureWindowsPath(model).name if "\\" in model else Path(model).name
    return model


def canonical_object_id(instance_id: str) -> str:
    """`coffee_mug#2` -> `coffee_mug`."""
    return instance_id.split("#", 1)[0]


class Record(BaseModel):
    """Strict and immutable: unknown fields in an input file are errors, not silently dropped."""

    model_config = ConfigDict(extra="forbid", frozen=True)


# ---------------------------------------------------------------- catalogs (stage 1)


class Surface(Record):
    name: str = Field(pattern=SLUG, description="Neutral name, unique within the piece (shelf_3, top).")
    kind: SurfaceKind
    level: Level = Field(description="Height band: low (below about 0.6 m), mid (0.6 to 1.5 m), high (above 1.5 m, needs reaching up).")
    enclosed: bool = Field(description="Behind a door or inside a drawer (not visible from the room).")


class FurniturePiece(Record):
    type: str = Field(pattern=SLUG, description="Furniture type (bookshelf).")
    variant: str = Field(pattern=r"^[a-c]$", description="Variant letter of this type (a, b or c).")
    description: str = Field(min_length=10, description="Neutral description, no functional bias.")
    surfaces: list[Surface] = Field(min_length=1)

    @property
    def furniture_id(self) -> str:
        return f"{self.type}_{self.variant}"

    def surface_ids(self) -> list[str]:
        return [f"{self.furniture_id}.{s.name}" for s in self.surfaces]

    @model_validator(mode="after")
    def _unique_surface_names(self) -> FurniturePiece:
        names = [s.name for s in self.surfaces]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise ValueError(f"duplicate surface name(s) {dupes} in {self.furniture_id}")
        return self


class FurnitureFile(Record):
    furniture: list[FurniturePiece] = Field(min_length=1)


class RoomRule(Record):
    room: Room
    allowed: list[str] = Field(min_length=1, description="Furniture types that may appear in this room.")
    required: list[list[str]] = Field(
        default_factory=list,
        description="Groups of furniture types; every environment holds at least one type of each group.",
    )
    min_pieces: int = Field(3, ge=1)
    max_pieces: int = Field(6, ge=1)

    @model_validator(mode="after")
    def _consistent(self) -> RoomRule:
        if self.min_pieces > self.max_pieces:
            raise ValueError(f"min_pieces {self.min_pieces} > max_pieces {self.max_pieces}")
        for group in self.required:
            outside = sorted(set(group) - set(self.allowed))
            if outside:
                raise ValueError(f"required types {outside} are not in allowed")
        if len(self.required) > self.max_pieces:
            raise ValueError("more required groups than max_pieces")
        if dupes := sorted({t for t in self.allowed if self.allowed.count(t) > 1}):
            raise ValueError(f"allowed lists {dupes} twice")
        if self.min_pieces > len(self.allowed):
            raise ValueError(
                f"min_pieces {self.min_pieces} > the {len(self.allowed)} allowed furniture types "
                "(an environment holds pieces of distinct types)"
            )
        return self


class RoomsFile(Record):
    rooms: list[RoomRule] = Field(min_length=1)


class CatalogObject(Record):
    name: str = Field(min_length=2, description="Unique human-readable name; its slug is the object_id.")
    category: str = Field(pattern=SLUG, description="Taxonomic category (kitchenware, produce, stationery, ...).")
    color: str = Field(min_length=2)
    rooms: list[Room] = Field(description="Room hints: rooms where this object is commonly found.")
    profiles: list[str] = Field(default_factory=list, description="Profiles this object was added to serve.")
    source: ObjectSource
    ithor_type: str | None = Field(None, description="AI2-THOR object type, for source ithor.")
    provenance: str | None = Field(None, description="How an llm-sourced object was obtained (model, prompt hash).")

    @property
    def object_id(self) -> str:
        return slugify(self.name)

    @model_validator(mode="after")
    def _source_fields(self) -> CatalogObject:
        if self.source == "ithor" and not self.ithor_type:
            raise ValueError("an ithor object needs ithor_type")
        if not slugify(self.name):
            raise ValueError(f"name {self.name!r} has no letters or digits")
        return self


class ObjectsFile(Record):
    objects: list[CatalogObject] = Field(min_length=1)


# ---------------------------------------------------------------- profiles and users (stage 2)


class SignatureBound(Record):
    """What a profile's figure must be: at least `min`, at most `max`, and/or above or below the
    mean of the other profiles' values in the same dataset (`vs_others`)."""

    min: float | None = Field(None, description="The figure is at least this.")
    max: float | None = Field(None, description="The figure is at most this.")
    vs_others: Literal["above", "below"] | None = Field(
        None, description="The figure is above (or below) the mean of the other profiles' figures."
    )

    @model_validator(mode="after")
    def _meaningful(self) -> SignatureBound:
        if self.min is None and self.max is None and self.vs_others is None:
            raise ValueError("a signature needs min, max or vs_others")
        if self.min is not None and self.max is not None and self.min > self.max:
            raise ValueError(f"min {self.min} > max {self.max}")
        return self

    @property
    def absolute(self) -> bool:
        """Checkable on its own, without the other profiles' figures."""
        return self.vs_others is None


#: Signature figures that are shares or ratios, so lie in [0, 1] (distinct_surfaces is a count).
SHARE_FIGURES: frozenset[str] = frozenset({
    "unplaced_ratio", "low_share", "mid_share", "high_share", "enclosed_share", "category_purity",
    "lone_object_share", "consistency", "off_room_unplaced_ratio", "in_room_unplaced_ratio", "spare_unplaced_ratio",
})


class ProfileSignatures(Record):
    """Measurable traces a profile leaves in its arrangements: the fidelity report (`apor fidelity`)
    measures each declared figure over the profile's raw arrangements and says pass or fail. One
    field per figure (its definition: apor/fidelity.py); ratios and shares are in [0, 1]."""

    unplaced_ratio: SignatureBound | None = Field(None, description="Share of objects left UNPLACED.")
    low_share: SignatureBound | None = Field(None, description="Share of placed objects on low surfaces.")
    mid_share: SignatureBound | None = Field(None, description="Share of placed objects on mid-level surfaces.")
    high_share: SignatureBound | None = Field(None, description="Share of placed objects on high surfaces.")
    enclosed_share: SignatureBound | None = Field(
        None, description="Share of placed objects on enclosed surfaces (drawers, behind doors)."
    )
    distinct_surfaces: SignatureBound | None = Field(None, description="Surfaces used per arrangement (mean).")
    category_purity: SignatureBound | None = Field(
        None, description="Mean over surfaces holding >= 2 objects of the majority category's share."
    )
    lone_object_share: SignatureBound | None = Field(
        None, description="Share of placed objects alone on their surface."
    )
    consistency: SignatureBound | None = Field(
        None,
        description="For an object in several arrangements of one (user, environment), the share of "
        "pairs of arrangements where it is on the same surface (UNPLACED included).",
    )
    off_room_unplaced_ratio: SignatureBound | None = Field(
        None, description="Share of objects whose room hints exclude the room that are left UNPLACED."
    )
    in_room_unplaced_ratio: SignatureBound | None = Field(
        None, description="Share of objects whose room hints name the room that are left UNPLACED."
    )
    spare_unplaced_ratio: SignatureBound | None = Field(
        None, description="Of the objects present twice in an arrangement, the share with an instance left UNPLACED."
    )

    def declared(self) -> list[tuple[str, SignatureBound]]:
        """(figure, bound) of every declared signature, in field order."""
        return [(name, bound) for name in type(self).model_fields if (bound := getattr(self, name)) is not None]

    @model_validator(mode="after")
    def _satisfiable(self) -> ProfileSignatures:
        # Bounds no arrangement can meet. What a room's surfaces allow is checked per run (inputs.py).
        for name, bound in self.declared():
            if name in SHARE_FIGURES and ((bound.min or 0.0) > 1.0 or (bound.max if bound.max is not None else 1.0) < 0.0):
                raise ValueError(f"{name}: a share lies in [0, 1], no figure meets min {bound.min} / max {bound.max}")
        levels = [getattr(self, f"{level}_share") for level in LEVELS]
        low_sum = sum((b.min or 0.0) if b else 0.0 for b in levels)
        high_sum = sum((b.max if b.max is not None else 1.0) if b else 1.0 for b in levels)
        if low_sum > 1.0 + 1e-9:
            raise ValueError(f"low_share, mid_share and high_share minimums add up to {low_sum:g} > 1: they cannot all hold")
        if high_sum < 1.0 - 1e-9:
            raise ValueError(
                f"low_share, mid_share and high_share maximums add up to {high_sum:g} < 1: no object could be placed"
            )
        return self

    def allows(self, surface: Surface) -> bool:
        """Whether this user may ever use `surface`: its level's share and, for an enclosed one,
        the enclosed share are not capped at 0."""
        capped = [getattr(self, f"{surface.level}_share")] + ([self.enclosed_share] if surface.enclosed else [])
        return not any(b is not None and b.max is not None and b.max <= 0.0 for b in capped)


class Persona(Record):
    name: str = Field(min_length=2)
    description: str = Field(min_length=10)


class Profile(Record):
    id: str = Field(pattern=PROFILE_ID, description="Short id used in user ids (lowreach).")
    name: str = Field(min_length=2)
    summary: str = Field(min_length=10)
    description: str = Field(min_length=20)
    traits: list[str] = Field(min_length=1)
    principles: list[str] = Field(min_length=1, description="Organising principles.")
    abstention: str = Field(min_length=10, description="When this user leaves an object unplaced.")
    abstention_share: float | None = Field(
        None,
        ge=0.0,
        le=1.0,
        description="Share of a mixed object list this user leaves UNPLACED before the controlled-abstention "
        "reduction; the prompt states it. Calibrated so that after the reduction Table I is reproduced.",
    )
    signatures: ProfileSignatures = Field(default_factory=ProfileSignatures)
    users: list[Persona] = Field(default_factory=list, description="Optional personas, one per synthetic user.")


class User(Record):
    user_id: str
    profile_id: str
    index: int = Field(ge=1)
    persona_name: str | None = None
    persona_description: str | None = None


class Environment(Record):
    env_id: str
    user_id: str
    profile_id: str
    room: Room
    furniture_ids: list[str]
    surface_ids: list[str] = Field(description="Real surfaces of the environment, without UNPLACED.")
    complexity: float = Field(ge=0.0, le=1.0)
    complexity_tercile: Tercile


# ---------------------------------------------------------------- arrangements (stage 3)


class ObjectInstance(Record):
    instance_id: str
    object_id: str


class Placement(Record):
    instance_id: str
    object_id: str
    surface_id: str


class Provenance(Record):
    model: str
    dialect: str
    request_hash: str = Field(description="sha256 of the canonical request that produced the kept answer.")
    attempts: int = Field(ge=1)
    flags: list[str] = Field(default_factory=list, description="Soft-constraint misses kept after retries.")
    prompt_tokens: int = 0
    completion_tokens: int = 0
    # Wall-clock latency is not here on purpose: it differs between runs, and a rerun or a resumed
    # run must reproduce every data file byte for byte. Timing goes to logs/ (see stages/generate.py).


class Arrangement(Record):
    arrangement_id: str
    env_id: str
    user_id: str
    profile_id: str
    room: Room
    index: int = Field(ge=0)
    placements: list[Placement]
    provenance: Provenance

    @computed_field
    @property
    def n_objects(self) -> int:
        return len(self.placements)

    @computed_field
    @property
    def n_unplaced(self) -> int:
        return sum(p.surface_id == UNPLACED for p in self.placements)

    @field_validator("placements")
    @classmethod
    def _unique_instances(cls, placements: list[Placement]) -> list[Placement]:
        ids = [p.instance_id for p in placements]
        if len(ids) != len(set(ids)):
            raise ValueError("an instance is placed twice")
        return placements


class GenerationFailure(Record):
    arrangement_id: str
    env_id: str
    user_id: str
    profile_id: str
    room: Room
    index: int
    attempts: int
    reasons: list[str] = Field(description="One reason per failed attempt, in order.")


# ---------------------------------------------------------------- scenarios (stage 5)


class ActionableObject(Record):
    instance_id: str
    object_id: str


class InjectedError(Record):
    instance_id: str
    object_id: str
    true_surface_id: str
    shown_surface_id: str


class Scenario(Record):
    scenario_id: str
    variant: str
    mode: str
    k: int | None
    n_errors: int
    user_id: str
    profile_id: str
    env_id: str
    room: Room
    complexity: float
    complexity_tercile: Tercile
    target_arrangement_id: str
    surfaces: list[str] = Field(description="S+: the environment's surfaces and UNPLACED.")
    history_ids: list[str]
    history: list[list[Placement]]
    partial: list[Placement] = Field(description="What lies on real surfaces, injected errors included.")
    actionable: list[ActionableObject]
    goal: list[Placement]
    injected_errors: list[InjectedError]


# ---------------------------------------------------------------- human reviews (apor view)


Verdict = Literal["plausible", "implausible", "unsure"]
VERDICTS: tuple[str, ...] = ("plausible", "implausible", "unsure")

#: Unicode categories no reviewer name may hold: invisible, so `alice` and `alice\u200b` would be
#: two reviewers who look the same, or able to drive a terminal (ESC) or break text (NUL, surrogates).
_REFUSED_IN_NAMES = {"Cc": "control", "Cf": "format", "Cs": "surrogate"}
#: Notes are free text over several lines: only control and surrogate characters are refused.
_REFUSED_IN_NOTES = {"Cc": "control", "Cs": "surrogate"}
_NOTE_LAYOUT = "\n\t"


def _refuse_characters(text: str, refused: dict[str, str], allowed: str = "") -> str:
    """`text`, or ValueError naming the first character whose category is in `refused`."""
    for char in text:
        kind = refused.get(unicodedata.category(char))
        if kind is not None and char not in allowed:
            raise ValueError(f"holds the {kind} character U+{ord(char):04X}, which is not allowed")
    return text


def reviewer_name(name: str) -> str:
    """`name` NFKC-normalised and stripped (one person is one reviewer however their keyboard or
    input method spelled it); ValueError when it is then empty or holds a control, format
    (zero-width, bidi) or surrogate character."""
    name = _refuse_characters(unicodedata.normalize("NFKC", name).strip(), _REFUSED_IN_NAMES)
    if not name:
        raise ValueError("is empty")
    return name


def review_note(note: str) -> str:
    """`note` as is; ValueError when it holds a control character other than newline and tab, or a surrogate."""
    return _refuse_characters(note, _REFUSED_IN_NOTES, allowed=_NOTE_LAYOUT)


ReviewerName = Annotated[str, StringConstraints(min_length=1, max_length=80), AfterValidator(reviewer_name)]
ReviewNote = Annotated[str, StringConstraints(max_length=2000), AfterValidator(review_note)]


class ReviewRequest(Record):
    """What a reviewer sends (`POST /api/reviews`): is this arrangement plausible for its profile?"""

    arrangement_id: str = Field(min_length=1, max_length=200)
    reviewer: ReviewerName
    verdict: Verdict
    note: ReviewNote = ""


class Review(Record):
    """One stored verdict (reviews/reviews.sqlite, `apor reviews export`). Reviews are append-only:
    a reviewer who changes their mind adds a row, and the latest row of (arrangement, reviewer) counts."""

    arrangement_id: str
    profile_id: str
    request_hash: str = Field(
        description="The arrangement's provenance.request_hash when reviewed: a rerun that regenerates it makes the review stale."
    )
    reviewer: ReviewerName
    verdict: Verdict
    note: ReviewNote
    created_at: datetime = Field(description="When the review was stored (UTC).")

    @field_validator("created_at")
    @classmethod
    def _utc(cls, value: datetime) -> datetime:
        if value.tzinfo is None:
            raise ValueError("needs a time zone")
        return value


@contextmanager
def cyclic_gc_paused() -> Iterator[None]:
    """Pause Python's cyclic garbage collector while building or reading many records.

    Records and their lists hold no reference cycles (reference counting frees them), but the
    collector still walks every live container each time a generation fills up; with hundreds of
    thousands of placements alive that made scenario building grow faster than linearly (4x the
    arrangements took ~7x the time, ~3.3x with the collector paused). Process-wide, restored on
    exit, and nesting-safe; usable as a decorator."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()
