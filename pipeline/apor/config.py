"""The run configuration: one validated YAML file describes a whole run (configs/*.yaml).

Relative paths in a config are resolved against the project root: the parent of a `configs/`
folder holding the config (configs/apor.yaml -> ./catalogs, ./profiles, ...), otherwise the
folder of the config file itself (./my-run.yaml -> ./catalogs).
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, ValidationInfo, field_validator, model_validator

from apor.errors import InputError, SettingError, format_validation_error
from apor.io import canonical_hash, canonical_json
from apor.models import ROOMS, Room, display_model
from apor.schema import DEFAULT_ABSTENTION_RATIO, DEFAULT_REDUCED, reduced_variant_name
from apor.yamlfile import read_yaml


#: Environment variables naming the endpoint and its key, the project's own first.
URL_VARIABLES = ("APOR_LLM_URL", "OPENAI_BASE_URL")
API_KEY_VARIABLES = ("APOR_LLM_API_KEY", "OPENAI_API_KEY")


def _first_env(names: tuple[str, ...]) -> str | None:
    return next((value for name in names if (value := os.environ.get(name))), None)


def split_urls(text: str) -> list[str]:
    """A URL variable's comma-separated list, each without spaces or a trailing slash."""
    return [u.strip().rstrip("/") for u in text.split(",") if u.strip()]


class Settings(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class LLMSettings(Settings):
    """How to reach the model. Environment variables win over the file (see `with_environment`)."""

    base_urls: list[str] = Field(
        default_factory=list, description="OpenAI-compatible base URLs; empty = start the embedded server."
    )
    model: str | None = Field(None, description="Model name sent to the server; None = the server's first model.")
    embedded_model: Literal["gemma3-270m", "smollm2-135m"] = "gemma3-270m"
    dialect: Literal["auto", "json_schema", "json_object", "prompt"] = "auto"
    temperature: float = Field(0.7, ge=0.0, le=2.0)
    top_p: float = Field(0.95, gt=0.0, le=1.0)
    max_tokens: int = Field(1024, ge=16)
    rationale: bool = Field(False, description="Add a short leading `rationale` property to the answer schema.")
    rationale_max_chars: int = Field(300, ge=20)
    request_timeout_s: float = Field(300.0, gt=0, description="Bound on one whole HTTP exchange, body included.")
    max_response_bytes: int = Field(
        4_000_000, ge=1024, description="Largest response body read, raw or decompressed; a larger one is a failed attempt."
    )
    max_concurrency: int = Field(256, ge=1, description="The most requests in flight per remote URL.")
    concurrency: int | None = Field(
        None,
        ge=1,
        description="Requests in flight per remote URL, pinned (e.g. on a shared rate-limited API); None = adaptive "
        "(llm/limiter.py) up to max_concurrency. The embedded server takes one request per instance (APOR_LLM_SERVERS) either way.",
    )
    max_attempts_per_request: int = Field(6, ge=1, description="Transport attempts of one request (errors, 5xx).")
    rate_limit_wait_s: float = Field(
        600.0,
        ge=0,
        description="Time one request may spend on HTTP 429 answers with Retry-After (a busy server: 'later', "
        "not a failed attempt) before they count as failed attempts.",
    )
    backoff_base_s: float = Field(0.5, ge=0)
    backoff_max_s: float = Field(30.0, ge=0)
    early_stop_failures: int = Field(
        8, ge=1, description="Stop the run when this many requests in a row fail at the transport level."
    )

    system_role: Literal["merge", "keep"] = Field(
        "merge",
        description="merge: system text becomes user text (Gemma-family models have no system role); "
        "keep: system turns are sent as such.",
    )

    @field_validator("concurrency")
    @classmethod
    def _within_the_maximum(cls, concurrency: int | None, info: ValidationInfo) -> int | None:
        most = info.data.get("max_concurrency")
        if concurrency is not None and most is not None and concurrency > most:
            raise ValueError(f"{concurrency} is above max_concurrency ({most})")
        return concurrency

    @property
    def api_key(self) -> str | None:
        """Read from the environment only (APOR_LLM_API_KEY, else OPENAI_API_KEY), never from a
        file, never stored; surrounding whitespace (a pasted newline) is dropped. SettingError,
        naming the variable but not the key, when what is left cannot travel in an HTTP header
        (visible ASCII only)."""
        variable = next((name for name in API_KEY_VARIABLES if os.environ.get(name, "").strip()), None)
        if variable is None:
            return None
        key = os.environ[variable].strip()
        bad = next((i for i, c in enumerate(key) if not "!" <= c <= "~"), None)
        if bad is not None:
            kind = "a character that is not ASCII" if not key[bad].isascii() else "a space or control character"
            raise SettingError(variable, f"holds {kind} at position {bad + 1}; an HTTP header carries visible ASCII only")
        return key

    def with_environment(self) -> LLMSettings:
        """The URLs from APOR_LLM_URL, else OPENAI_BASE_URL (the variable every OpenAI-compatible
        tool honours), and the model from APOR_LLM_MODEL, over what the file says."""
        updates: dict[str, object] = {}
        if urls := _first_env(URL_VARIABLES):
            updates["base_urls"] = split_urls(urls)
        if model := os.environ.get("APOR_LLM_MODEL"):
            updates["model"] = model
        return self.model_copy(update=updates)


class GenerationSettings(Settings):
    arrangements_per_env: int = Field(6, ge=2, le=50)
    max_objects: int = Field(20, ge=1, le=60)
    room_relevant_fraction: float = Field(0.5, ge=0.0, le=1.0)
    max_instances_per_object: int = Field(2, ge=1, le=2)
    duplicate_probability: float = Field(
        0.1, ge=0.0, le=1.0, description="Chance that a drawn object gets a second instance."
    )
    history_in_prompt: int = Field(3, ge=0)
    max_repairs: int = Field(2, ge=0, description="Re-prompts with the errors before a restart.")
    max_restarts: int = Field(2, ge=0, description="Restarts with a new seed after the repairs ran out.")
    profile_checks: Literal["report", "reprompt"] = Field(
        "report",
        description="report (the paper): answers are checked for structure only and the profiles' signatures "
        "are measured in the fidelity report; reprompt: an answer missing a signature that one arrangement "
        "can show is re-prompted like a structural error, then kept and flagged.",
    )


class PathSettings(Settings):
    catalogs: Path = Path("catalogs")
    profiles: Path = Path("profiles")
    prompts: Path = Path("prompts")
    datasets: Path = Path("datasets")
    cache: Path = Path("datasets/.cache/responses.sqlite")


#: Paths a run writes to: for a bundled preset they resolve against the current folder.
OUTPUT_PATHS = ("datasets", "cache")

# LLM settings that change how requests travel, never what is answered.
TRANSPORT_SETTINGS = (
    "base_urls", "concurrency", "max_concurrency", "request_timeout_s", "max_response_bytes",
    "max_attempts_per_request", "rate_limit_wait_s", "backoff_base_s", "backoff_max_s", "early_stop_failures",
)


DATASET_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")
#: Far below the 255 bytes of a file name, leaving room for `.<name>.new-12345678` and `<name>.eval`.
MAX_NAME_LENGTH = 64

#: Card front-matter keys the pipeline computes (from the files, or from the license settings),
#: which a `card_metadata` overlay may not set; it may add or replace any other key.
OWNED_CARD_KEYS: tuple[str, ...] = ("configs", "size_categories", "dataset_info", "license", "license_name", "license_link")
#: How the dataset is published, not what it holds: left out of the config hash.
PUBLICATION_SETTINGS: tuple[str, ...] = ("license", "license_name", "license_link", "card_metadata")
LICENSE_ID = re.compile(r"[a-z0-9][a-z0-9.+-]*")

# Settings added after datasets were published, left out of the canonical config at the value
# that reproduces the earlier behaviour: existing config hashes, and so every file, stay the same.
OMITTED_AT_DEFAULT: dict[tuple[str, ...], object] = {("llm", "system_role"): "merge", ("scenario_rule",): "apor"}


class RunConfig(Settings):
    name: str = Field(
        description=f"Dataset folder name under datasets/: a letter or digit first, then letters, digits, "
        f"'_', '.' or '-', at most {MAX_NAME_LENGTH} characters."
    )
    seed: int = 20260101
    profiles: list[str] | None = Field(None, description="Profile ids to use; None = every file in profiles/.")
    users_per_profile: int = Field(3, ge=1)
    rooms: list[Room] = Field(default_factory=lambda: list(ROOMS))
    scenario_rule: Literal["apor", "parsec"] = Field(
        "apor",
        description="apor: the scenario modes of stage 5; parsec: PARSEC's removal series (written by "
        "`apor import parsec`; the validator checks the rule the dataset's config names).",
    )
    abstention_ratio: float = Field(
        DEFAULT_ABSTENTION_RATIO, ge=0.0, le=1.0, description=f"Share of UNPLACED objects kept ({DEFAULT_REDUCED})."
    )
    generation: GenerationSettings = Field(default_factory=GenerationSettings)
    llm: LLMSettings = Field(default_factory=LLMSettings)
    paths: PathSettings = Field(default_factory=PathSettings)
    license: str = Field("mit", description="The dataset's license: a Hugging Face license id (mit, cc-by-4.0, other, ...).")
    license_name: str | None = Field(None, description="Short name of the license when `license` is other.")
    license_link: str | None = Field(None, description="Link to the license text: needed when `license` is other.")
    card_metadata: dict[str, Any] = Field(
        default_factory=dict,
        description="Extra dataset-card front matter (task_ids, tags, pretty_name, ...) merged over the "
        f"defaults; the computed keys ({', '.join(OWNED_CARD_KEYS)}) are refused.",
    )
    root: Path = Field(Path("."), exclude=True, description="Project root; set by load_config.")
    output_root: Path | None = Field(
        None, exclude=True, description="Where relative datasets/ and cache paths resolve, if not the root."
    )

    @field_validator("name")
    @classmethod
    def _folder_name(cls, name: str) -> str:
        # The export replaces datasets/<name> wholesale: `.`, `..`, `.cache` or `a/b` would point
        # it at the datasets folder itself, the response cache or somewhere else entirely.
        if not DATASET_NAME.fullmatch(name):
            raise ValueError(
                f"{name!r} is not a dataset folder name: start with a letter or digit, then use only "
                "letters, digits, '_', '.' and '-'"
            )
        if len(name) > MAX_NAME_LENGTH:
            raise ValueError(f"a dataset name has at most {MAX_NAME_LENGTH} characters, this one {len(name)}")
        return name

    @field_validator("license")
    @classmethod
    def _license_id(cls, license: str) -> str:
        if not LICENSE_ID.fullmatch(license):
            raise ValueError(f"{license!r} is not a license id (lower case, as on the Hub: mit, cc-by-4.0, apache-2.0, other)")
        return license

    @field_validator("card_metadata")
    @classmethod
    def _overlay_keys(cls, overlay: dict[str, Any]) -> dict[str, Any]:
        for key in overlay:
            if key in OWNED_CARD_KEYS:
                how = "set it with the config's own license fields" if key.startswith("license") else "computed from the files"
                raise ValueError(f"{key!r} is owned by the pipeline ({how}); card_metadata may not set it")
        return overlay

    @model_validator(mode="after")
    def _other_license_is_named(self) -> RunConfig:
        if self.license == "other" and not (self.license_name and self.license_link):
            raise ValueError("license 'other' needs license_name and license_link (the Hub shows them)")
        return self

    @field_validator("rooms")
    @classmethod
    def _unique_rooms(cls, rooms: list[str]) -> list[str]:
        if len(rooms) != len(set(rooms)):
            raise ValueError("a room is listed twice")
        return rooms

    def path(self, name: str) -> Path:
        p = getattr(self.paths, name)
        if p.is_absolute():
            return p
        writes_here = name in OUTPUT_PATHS and self.output_root is not None
        return (self.output_root if writes_here else self.root) / p

    @property
    def dataset_dir(self) -> Path:
        return self.path("datasets") / self.name

    @property
    def reduced_variant(self) -> str:
        return reduced_variant_name(self.abstention_ratio)

    def canonical_json(self) -> str:
        """`canonical_data` as the canonical JSON text (apor.io.canonical_json)."""
        return canonical_json(self.canonical_data())

    def canonical_data(self) -> dict:
        """What determines the data: the config without where things live (root, paths),
        without how the endpoint is reached (TRANSPORT_SETTINGS) and without how the dataset is
        published (PUBLICATION_SETTINGS), so the hash is the same on every machine and does not
        change with a timeout or a license."""
        data = self.model_dump(mode="json", exclude={"root", "output_root", "paths", *PUBLICATION_SETTINGS})
        for transport_only in TRANSPORT_SETTINGS:
            data["llm"].pop(transport_only, None)
        for (*sections, key), default in OMITTED_AT_DEFAULT.items():
            holder = data
            for section in sections:
                holder = holder[section]
            if holder.get(key) == default:
                del holder[key]
        if data["llm"]["model"]:
            data["llm"]["model"] = display_model(data["llm"]["model"])
        return data

    def config_hash(self) -> str:
        """The sha256 of the canonical config (apor.io.canonical_hash): what the manifest records."""
        return canonical_hash(self.canonical_data())


def config_root(path: Path) -> Path:
    """The project root a config file's relative paths resolve against: the parent of configs/,
    else the file's own folder."""
    folder = Path(path).resolve().parent
    return folder.parent if folder.name == "configs" else folder


DEFAULT_CONFIG = Path("configs/apor.yaml")


def load_run_config(spec: Path | str | None) -> RunConfig:
    """The config a command names: a YAML file; else (no file of that name) a bundled preset by
    name (`mini`, `apor`); with no `--config`, configs/apor.yaml of the current folder if there is
    one, else the bundled `apor` preset. A bundled preset reads the inputs shipped with the
    package and writes datasets/ (and the response cache) under the current folder."""
    from apor.bundled import EVAL_CONFIG_NAME, bundled_preset, preset_names

    path = Path(spec) if spec is not None else DEFAULT_CONFIG
    if path.exists():
        return load_config(path)
    preset = bundled_preset(str(spec) if spec is not None else DEFAULT_CONFIG.stem)
    if preset is None:
        eval_config = str(spec).removesuffix(".yaml") == EVAL_CONFIG_NAME
        hint = "eval.yaml is an eval config (`apor eval --config configs/eval.yaml`), not a run preset; " if eval_config else ""
        raise InputError(path, None, f"config file not found ({hint}bundled presets: {', '.join(preset_names())})")
    return load_config(preset).model_copy(update={"output_root": Path.cwd()})


def load_config(path: Path) -> RunConfig:
    """Read and validate a preset; an error names the file and the field."""
    path = Path(path)
    raw = read_yaml(path)
    if not isinstance(raw, dict):
        raise InputError(path, None, "a config is a YAML mapping")
    try:
        config = RunConfig.model_validate(raw)
    except ValidationError as exc:
        raise InputError(path, *format_validation_error(exc)) from None
    config = config.model_copy(update={"root": config_root(path), "llm": config.llm.with_environment()})
    if config.path("cache").resolve().is_relative_to(config.dataset_dir.resolve()):
        raise InputError(path, "paths.cache", f"the response cache must not live inside the dataset folder {config.dataset_dir}, which every run replaces")
    return config
