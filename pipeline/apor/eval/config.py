"""EvalConfig: the whole evaluation in one validated file (configs/eval.yaml), like RunConfig.

    models, seeds, tau, limit, variant      what to evaluate (the CLI flags override them); tau
                                            unset (in neither the file nor a flag) is the dataset's
                                            default (DATASET_TAU: 0.05 on APOR, 0.15 on PARSEC),
                                            settled by for_dataset
    pem                                     PEM's hyper-parameters (paper, Implementation details)
    cslm                                    the two CSLMs' sampling per step, the paper's values by
                                            default (section "LLM-Based Models": max_new_tokens 2048,
                                            temperature 1 / top-p 1 for the summary and placement
                                            prompts, 0 / 1 for rule extraction); cslm-json's answer
                                            sizes and re-prompts
    tidybot, apricot                        TidyBot-Random's and APRICOT-NI's sampling per step
                                            (the paper is silent: PARSEC's code's values)
    samples                                 `per-scenario` (PARSEC's: every scenario its own sample
                                            of each sampled step) or `shared` (one sample per
                                            distinct prompt, for cost: eval/codeform/steps.py)
    parsec                                  where PARSEC's code is (apor.parsec.source: its git
                                            `source`, the pinned `commit`, a local `path`): the
                                            code-form baselines read their prompt texts from it
    llm                                     the eval endpoint when it is not the generation one,
                                            and how system turns are sent (`system_role`: keep)
    generation_config                       the run preset: its response cache, prompts folder and,
                                            unless overridden, its LLM endpoint

The eval endpoint: APOR_EVAL_LLM_URL / APOR_EVAL_LLM_MODEL, else this file's `llm`, else the
generation endpoint (the run preset's `llm` with APOR_LLM_URL / APOR_LLM_MODEL). The canonical
hash leaves out where files live (PARSEC's checkout and its source included) and how the
endpoint is reached, so it is the same on every machine; it goes into the eval folder's manifest
with the model names.

Every number has an upper bound (its field's description says it), so a typo is one line naming
the file and the field instead of a numpy allocation of terabytes or a run of years.

Outside a clone (no configs/eval.yaml in the current folder) `--config eval`, or no `--config`,
reads the eval config shipped with the package, and its run preset is the bundled `apor` one.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from apor.bundled import EVAL_CONFIG_NAME, bundled_dir, bundled_preset, preset_names
from apor.config import LLMSettings, RunConfig, config_root, load_config, split_urls
from apor.errors import AporError, InputError, format_validation_error
from apor.io import canonical_hash, canonical_json
from apor.llm.embedded import EMBEDDED_MODELS
from apor.parsec.source import ParsecSettings
from apor.yamlfile import read_yaml

DEFAULT_EVAL_CONFIG = Path("configs/eval.yaml")
#: At most this many seeds in one evaluation (the paper uses 5): every seed retrains PEM.
MAX_SEEDS = 1_000
#: A seed is below 2**32: what every seeded generator accepts, and it fits the int64 seed column.
SEED_LIMIT = 2**32
Seed = Annotated[int, Field(ge=0, lt=SEED_LIMIT)]
#: APOLLO's tau when neither the config file nor --tau sets it, by the dataset's scenario rule
#: (its manifest's config.scenario_rule): the paper's values, 0.05 on APOR and 0.15 on PARSEC.
DATASET_TAU: dict[str, float] = {"apor": 0.05, "parsec": 0.15}


class _Settings(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Sampling(_Settings):
    """How one LLM step of an evaluated model samples."""

    temperature: float = Field(1.0, ge=0.0, le=2.0)
    top_p: float = Field(1.0, gt=0.0, le=1.0)
    max_tokens: int = Field(2048, ge=16, le=131_072, description="Tokens per answer (at most; up to a 128k context).")


class CSLMSettings(_Settings):
    """CSLM's three steps (rules: one per demonstration, "rule extraction"; summary: the merge of
    a history's rules; placement). `rules`, `summary`, `placement` and `seed` serve both CSLMs:
    PARSEC's code-form `cslm` (its merge repair samples as `summary`) and our JSON `cslm-json`;
    the answer sizes and `max_reprompts` are cslm-json's only (PARSEC's CSLM neither bounds nor
    re-prompts an answer)."""

    max_rules: int = Field(6, ge=1, le=100, description="Rules per demonstration (at most; 1-100).")
    rule_chars: int = Field(120, ge=10, le=2_000, description="Characters per rule (at most; 10-2000).")
    summary_items: int = Field(10, ge=1, le=100, description="Rules per list of the merged summary (at most; 1-100).")
    max_reprompts: int = Field(2, ge=0, le=10, description="Re-prompts after a failed answer, per step (0-10).")
    rules: Sampling = Sampling(temperature=0.0)
    summary: Sampling = Sampling()
    placement: Sampling = Sampling()
    seed: int = Field(0, ge=0, lt=SEED_LIMIT, description="Master seed of the requests' seeds and of the code-form prompts' object orders (content-only derivations; 0 to 2**32 - 1).")


class TidyBotSettings(_Settings):
    """TidyBot-Random (PARSEC's run_tidybot.py: both calls at temperature 0, top-p 1, 1024 tokens)."""

    summary: Sampling = Sampling(temperature=0.0, max_tokens=1024)
    placement: Sampling = Sampling(temperature=0.0, max_tokens=1024)
    seed: int = Field(42, ge=0, lt=SEED_LIMIT, description="Seed of the demonstration drawn per (user, target), of the object orders and of the requests' seeds (PARSEC's SEED 42; 0 to 2**32 - 1).")


class APRICOTSettings(_Settings):
    """APRICOT-NI (PARSEC's run_apricot_noquery.py: both calls at temperature 1, top-p 1, 2048 tokens)."""

    preference: Sampling = Sampling()
    planning: Sampling = Sampling()
    seed: int = Field(0, ge=0, lt=SEED_LIMIT, description="Master seed of the requests' seeds (0 to 2**32 - 1).")


class PEMSettings(_Settings):
    """PEM's hyper-parameters (the seeds are EvalConfig.seeds). The upper bounds are far above the
    paper's values and keep a typo from asking numpy for terabytes or training for days."""

    dim: int = Field(32, ge=1, le=1_024, description="Embedding size (1-1024; the paper: 32).")
    epochs: int = Field(60, ge=1, le=10_000, description="Training epochs (1-10000).")
    batch_size: int = Field(16, ge=1, le=4_096, description="Minibatch size (1-4096).")
    lr: float = Field(0.01, gt=0.0, le=10.0, description="Learning rate (above 0, at most 10).")
    weight_decay: float = Field(0.001, ge=0.0, le=1.0, description="Weight decay (0-1).")
    c_max: int = Field(8, ge=1, le=64, description="Synthetic partial scenes per demonstration (at most; 1-64).")
    r_max: int = Field(6, ge=1, le=64, description="Removals per synthetic scene (at most; 1-64).")
    init_std: float = Field(0.1, gt=0.0, le=10.0, description="Std of the Gaussian start (above 0, at most 10).")


class EvalLLM(_Settings):
    """The eval endpoint where it differs from the generation one (None: the generation value),
    and how system turns are sent. `system_role` is not inherited: the generation default
    `merge` is meant for Gemma, and the baselines send system turns where PARSEC does. The
    embedded server's Gemma has no system role, so on it they are merged whatever this says."""

    base_urls: list[str] | None = None
    model: str | None = None
    dialect: Literal["auto", "json_schema", "json_object", "prompt"] | None = None
    system_role: Literal["merge", "keep"] = Field(
        "keep", description="keep: system turns are sent as such; merge: they become user text (a remote Gemma).")


class EvalConfig(_Settings):
    models: list[str] = Field(default_factory=lambda: ["random", "majority", "tidybot-random", "apricot-ni", "cslm", "pem", "apollo"],
                              min_length=1)
    seeds: list[Seed] = Field(default_factory=lambda: [42, 43, 44, 45, 46], min_length=1, max_length=MAX_SEEDS,
                              description=f"Seeds of the seeded models (1 to {MAX_SEEDS} seeds, each 0 to 2**32 - 1).")
    tau: float = Field(DATASET_TAU["apor"], ge=0.0, le=1.0, description="APOLLO routes objects whose PEM margin (0-1) is below tau; unset: the dataset's default (DATASET_TAU).")
    limit: int | None = Field(None, ge=1, le=1_000_000, description="Only the first N target arrangements (profile-interleaved).")
    variant: str | None = Field(None, description="Scenario variant; None = the dataset's reduced one.")
    pem: PEMSettings = PEMSettings()
    cslm: CSLMSettings = CSLMSettings()
    tidybot: TidyBotSettings = TidyBotSettings()
    apricot: APRICOTSettings = APRICOTSettings()
    samples: Literal["per-scenario", "shared"] = Field(
        "per-scenario", description="per-scenario: every scenario its own sample of each sampled LLM step "
        "(PARSEC's); shared: one sample serves every scenario with the same prompt (fewer requests, correlated answers).")
    parsec: ParsecSettings = ParsecSettings()
    llm: EvalLLM = EvalLLM()
    generation_config: Path = Field(Path("configs/apor.yaml"), description="The run preset (cache, prompts, endpoint): a file or a bundled preset's name.")
    root: Path = Field(Path("."), exclude=True, description="Project root; set by load_eval_config.")
    bundled: bool = Field(False, exclude=True, description="Read from the eval config shipped with the package; set by load_eval_config.")

    @field_validator("models")
    @classmethod
    def _normalised_models(cls, models: list[str]) -> list[str]:
        return list(dict.fromkeys(m.strip().lower() for m in models))

    @field_validator("seeds")
    @classmethod
    def _unique_seeds(cls, seeds: list[int]) -> list[int]:
        return list(dict.fromkeys(seeds))

    @property
    def explicit_tau(self) -> float | None:
        """`tau` as the file or a flag set it; None when neither did (then it is the dataset's).
        Told apart by what was given, not by the value: `tau: 0.05` in the file is 0.05 on PARSEC too."""
        return self.tau if "tau" in self.model_fields_set else None

    def for_dataset(self, scenario_rule: str, where: Path | str) -> EvalConfig:
        """This config with what it leaves to the dataset settled: an unset `tau` becomes the
        default of the dataset's scenario rule (DATASET_TAU). InputError naming `where` (the
        dataset's manifest) for a rule without one."""
        if self.explicit_tau is not None:
            return self
        return self.model_copy(update={"tau": dataset_tau(scenario_rule, where)})

    def path(self, p: Path) -> Path:
        return p if p.is_absolute() else self.root / p

    def run_config(self) -> RunConfig:
        """The generation preset (its cache, prompts and endpoint): the file `generation_config`
        names; else the bundled preset of that name (`mini`; for the bundled eval config, its
        `configs/apor.yaml` is the bundled `apor`), which reads the inputs shipped with the
        package and writes the response cache under the current folder, as `apor run` does."""
        path = self.path(self.generation_config)
        if path.exists():
            return load_config(path)
        preset = bundled_preset(self.generation_config.name if self.bundled else str(self.generation_config))
        if preset is None:
            raise InputError(path, None, f"run preset file not found (bundled presets: {', '.join(preset_names())})")
        return load_config(preset).model_copy(update={"output_root": Path.cwd()})

    def response_cache(self) -> Path | None:
        """The response cache the run preset names, which no output may replace; None when the
        preset cannot be read: an eval of models without an LLM never needs it (one with an LLM
        stops on it before writing), and apor.outputs then keeps clear of the default preset's."""
        try:
            return self.run_config().path("cache")
        except AporError:
            return None

    def llm_settings(self, generation: LLMSettings) -> LLMSettings:
        """The eval endpoint: APOR_EVAL_LLM_URL / APOR_EVAL_LLM_MODEL, else `llm`, else `generation`."""
        updates: dict[str, object] = {k: v for k, v in self.llm.model_dump().items() if v is not None}
        if urls := os.environ.get("APOR_EVAL_LLM_URL"):
            updates["base_urls"] = split_urls(urls)
        if model := os.environ.get("APOR_EVAL_LLM_MODEL"):
            updates["model"] = model
        if "base_urls" in updates and "model" not in updates:
            updates["model"] = None  # another server: learn its model, never send the generation one's
        settings = generation.model_copy(update=updates)
        if not settings.base_urls:  # the embedded server: its model's template decides
            settings = settings.model_copy(update={"system_role": EMBEDDED_MODELS[settings.embedded_model].system_role})
        return settings

    def canonical_json(self) -> str:
        """What determines the evaluation: not where files live, nor how the endpoint is reached."""
        return canonical_json(self._canonical_data())

    def config_hash(self) -> str:
        """sha256 of `canonical_json` (apor.io.canonical_hash, the run config's hash too)."""
        return canonical_hash(self._canonical_data())

    def _canonical_data(self) -> dict:
        return self.model_dump(mode="json", exclude={"root": True, "generation_config": True, "llm": True,
                                                  "parsec": {"source", "path"}})


def system_turns(settings: LLMSettings) -> str:
    """How the eval's system turns were sent, and why, for the report."""
    if settings.system_role == "keep":
        return "system turns sent as system turns (llm.system_role: keep)"
    if not settings.base_urls:
        return f"system turns merged into the user turn (the embedded {settings.embedded_model} has no system role)"
    return "system turns merged into the user turn (llm.system_role: merge)"


def dataset_tau(scenario_rule: str, where: Path | str) -> float:
    """APOLLO's default tau on a dataset of that scenario rule (DATASET_TAU); InputError naming
    `where` (the dataset's manifest) and its config.scenario_rule for a rule without one."""
    if scenario_rule not in DATASET_TAU:
        raise InputError(where, "config.scenario_rule", f"unknown scenario rule {scenario_rule!r} "
                         f"(known: {', '.join(DATASET_TAU)})")
    return DATASET_TAU[scenario_rule]


def eval_config_file(spec: Path | str) -> tuple[Path, bool]:
    """The eval config file `spec` names, and whether it is the bundled one: the file of that name
    if there is one; else, for `eval`, `eval.yaml` or the default configs/eval.yaml (absent outside
    a clone), the eval config shipped with the package."""
    path = Path(spec)
    if path.exists():
        return path, False
    if path == DEFAULT_EVAL_CONFIG or path.as_posix().removesuffix(".yaml") == EVAL_CONFIG_NAME:
        return bundled_dir("configs") / f"{EVAL_CONFIG_NAME}.yaml", True
    raise InputError(path, None, f"eval config file not found (the bundled one is `--config {EVAL_CONFIG_NAME}`)")


def load_eval_config(spec: Path | str, overrides: dict[str, object] | None = None) -> EvalConfig:
    """Read and validate the eval config `spec` names (eval_config_file), then apply `overrides`
    (the CLI flags, by field name, validated the same way); an error names the file and the field.
    The bundled config's relative paths resolve against the current folder, as a bundled run
    preset's outputs do."""
    path, bundled = eval_config_file(spec)
    raw = read_yaml(path)
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise InputError(path, None, "an eval config is a YAML mapping")
    try:
        config = EvalConfig.model_validate({**raw, **(overrides or {})})
    except ValidationError as exc:
        raise InputError(path, *format_validation_error(exc)) from None
    return config.model_copy(update={"root": Path.cwd() if bundled else config_root(path), "bundled": bundled})


__all__ = [
    "DATASET_TAU",
    "DEFAULT_EVAL_CONFIG",
    "APRICOTSettings",
    "CSLMSettings",
    "EvalConfig",
    "EvalLLM",
    "MAX_SEEDS",
    "PEMSettings",
    "SEED_LIMIT",
    "Sampling",
    "TidyBotSettings",
    "dataset_tau",
    "eval_config_file",
    "load_eval_config",
    "system_turns",
]
