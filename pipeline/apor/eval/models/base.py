"""What an evaluated model is (EvalModel) and what it gets (EvalContext) and gives (ModelRun).

A model is a class with a name, a label, whether it needs the LLM and whether its predictions
depend on the seed, built with the run's EvalContext; `predict(scenarios, seed)` returns a
ModelRun: one prediction row per actionable object it answers (scenario_id, instance_id,
surface_id, plus any column of its own) and the seconds attributed to each scenario. A missing
row counts as a wrong answer. Models built on others ask the context for them
(`context.model("pem")`: one instance per run, so shared work such as PEM's training or CSLM's
summaries is done once) or for their answers (`await context.answers("cslm", scenarios, seed)`:
one ModelRun per model and seed, or per model for one whose answers ignore the seed).

A model whose answer for a scenario depends on that scenario (and the seed) alone subclasses
`ScenarioModel` and writes both `answer(scenario, seed)` (the rule on one record, what `predict`
calls) and `answer_table(table, seed)` (the same answers on a batch's Arrow columns): `apor eval`
then streams it (eval.stream, through `answer_table`), a batch of scenarios at a time, never
holding every scenario or every answer as Python objects.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar, Protocol

import numpy as np
import pandas as pd
import pyarrow as pa

from apor.eval.codeform.texts import ParsecTexts, load_texts
from apor.eval.config import EvalConfig
from apor.eval.score import PREDICTION_COLUMNS
from apor.llm.client import LLMClient
from apor.llm.prompts import PromptLibrary
from apor.models import Scenario
from apor.parsec.source import locate

#: Model name -> its class (the run's registry; apor.eval.models.REGISTRY by default).
Registry = dict[str, type["EvalModel"]]


@dataclass(frozen=True)
class RuntimeRow:
    """One row of the runtime table: seconds per evaluated case (mean, std over seeds)."""

    key: str  # in eval.json's runtime
    label: str
    mean: float | None
    std: float | None
    what: str  # what is timed


@dataclass
class ModelRun:
    """A model's answers for one seed."""

    predictions: pd.DataFrame  # PREDICTION_COLUMNS first; one row per answered actionable object
    t_s: Mapping[str, float]  # scenario_id -> seconds attributed to it
    n_routed: Mapping[str, int] = field(default_factory=dict)  # scenario_id -> objects sent to the LLM
    info: dict[str, object] = field(default_factory=dict)  # this seed's own figures, for eval.json
    # scenario_id -> seconds with every step the scenario needs counted in full, as if it ran
    # alone (a step shared with other scenarios counted for each of them; t_s splits it). None:
    # the model shares no work between scenarios, so t_s is already the full time.
    t_full: Mapping[str, float] | None = None

    @property
    def full_seconds(self) -> Mapping[str, float]:
        """scenario_id -> the scenario's full time (t_full, or t_s when nothing is shared)."""
        return self.t_s if self.t_full is None else self.t_full


@dataclass
class EvalContext:
    """What every model of a run may use: the config, the LLM client (None when no model of
    the run needs it), the prompts, PARSEC's prompt texts (`parsec_texts`), the catalog's
    descriptions, and the other models."""

    config: EvalConfig
    registry: Registry
    client: LLMClient | None = None
    prompts: PromptLibrary | None = None
    parsec: ParsecTexts | None = None  # None: read on first use, from the checkout parsec_dir or the config names
    parsec_dir: Path | None = None  # `--parsec PATH`
    surface_info: Mapping[str, str] = field(default_factory=dict)
    object_info: Mapping[str, str] = field(default_factory=dict)
    progress: bool = False
    pem_workers: int | None = None  # PEM's worker processes (None: PEMConfig's default)
    _models: dict[str, EvalModel] = field(default_factory=dict)
    _answers: dict[tuple[str, int | None], ModelRun] = field(default_factory=dict)

    def parsec_texts(self) -> ParsecTexts:
        """PARSEC's prompt texts, from the checkout apor.parsec.source.locate finds (`parsec_dir`,
        APOR_PARSEC_DIR, the config's `parsec`, the cache or a clone), read once."""
        if self.parsec is None:
            self.parsec = load_texts(locate(self.config.parsec, self.parsec_dir, root=self.config.root))
        return self.parsec

    def model(self, name: str) -> EvalModel:
        """The run's one instance of the model `name`."""
        if name not in self._models:
            self._models[name] = self.registry[name](self)
        return self._models[name]

    async def answers(self, name: str, scenarios: Sequence[Scenario], seed: int) -> ModelRun:
        """The answers of model `name` on the run's `scenarios` for `seed`, computed on first
        use and kept: a model whose answers ignore the seed answers once for every seed, and a
        model built on another (APOLLO on PEM and CSLM) reuses the very answers the tables show."""
        model = self.model(name)
        key = (name, seed if model.seeded else None)
        if key not in self._answers:
            self._answers[key] = await model.predict(scenarios, seed)
        return self._answers[key]


class EvalModel(Protocol):
    name: ClassVar[str]  # what --models and the files call it
    label: ClassVar[str]  # what the tables call it
    needs_llm: ClassVar[bool]
    needs_parsec: ClassVar[bool]  # sends PARSEC's prompt texts (EvalContext.parsec_texts)
    seeded: ClassVar[bool]  # False: one answer serves every seed (one predictions file)
    description: ClassVar[str]  # one line for `apor eval --list-models`

    def __init__(self, context: EvalContext) -> None: ...

    async def predict(self, scenarios: Sequence[Scenario], seed: int) -> ModelRun: ...

    def runtime(self, runs: Mapping[int, ModelRun]) -> list[RuntimeRow]:
        """Rows of the runtime table, from this model's runs (seed -> run)."""

    def notes(self, runs: Mapping[int, ModelRun]) -> list[str]:
        """Lines the report adds under the tables (routing, LLM counters...)."""


class Model:
    """Defaults for an EvalModel: the runtime row is the mean seconds per scenario, no notes."""

    needs_llm: ClassVar[bool] = False
    needs_parsec: ClassVar[bool] = False
    seeded: ClassVar[bool] = True
    label: ClassVar[str]
    name: ClassVar[str]
    timed: ClassVar[str] = "prediction"

    def __init__(self, context: EvalContext) -> None:
        self.context = context

    def runtime(self, runs: Mapping[int, ModelRun]) -> list[RuntimeRow]:
        mean, std = mean_std([per_case(r.t_s) for r in runs.values()])
        return [RuntimeRow(f"{self.name}_s", self.label, mean, std, self.timed)]

    def notes(self, runs: Mapping[int, ModelRun]) -> list[str]:
        return []


class ScenarioModel(Model):
    """A model that answers each scenario from that scenario and the seed alone, so eval.stream
    runs it a batch at a time on the scenarios' columns (`answer_table`) and `predict` on records
    gives the very same answers (`answer`). Subclasses write both: `answer` is the rule as it
    reads, scenario by scenario (the reference tests/unit/eval/test_stream.py holds the streamed
    answers to), `answer_table` the same answers computed on Arrow columns, with no Python object
    per placement (issue 21: building them was most of a streamed eval's time)."""

    streams: ClassVar[bool] = True

    def answer(self, scenario: Scenario, seed: int) -> list[tuple[str, str]]:
        """(instance_id, surface_id) for the actionable objects of `scenario` it answers."""
        raise NotImplementedError

    def answer_table(self, table: pa.Table, seed: int) -> tuple[pa.Array, pa.Array, pa.Array]:
        """`answer` for every scenario of `table` (rows of dataset.read_scenario_tables, checked by
        dataset.check_scenario_table): (scenario_id, instance_id, surface_id) string arrays,
        scenario by scenario in file order, each scenario's rows in `answer`'s order."""
        raise NotImplementedError

    async def predict(self, scenarios: Sequence[Scenario], seed: int) -> ModelRun:
        t_s: dict[str, float] = {}
        with timed_per_scenario(scenarios, t_s):
            frame = by_object(lambda s: self.answer(s, seed), scenarios)
        return ModelRun(frame, t_s)


def streams(model: type) -> bool:
    """Whether eval.stream runs `model` a batch at a time (a ScenarioModel)."""
    return bool(getattr(model, "streams", False))


def per_case(t_s: Mapping[str, float]) -> float | None:
    return float(np.mean(list(t_s.values()))) if t_s else None


def mean_std(values: Sequence[float | None]) -> tuple[float | None, float | None]:
    """Mean and sample std of the defined values (std 0 when every value agrees)."""
    v = [x for x in values if x is not None and not (isinstance(x, float) and np.isnan(x))]
    if not v:
        return None, None
    std = float(np.std(v, ddof=1)) if len(v) > 1 else 0.0
    return float(np.mean(v)), (std if std > 1e-12 else 0.0)  # identical seeds: no rounding noise


def prediction_frame(rows: Sequence[tuple[str, str, str]]) -> pd.DataFrame:
    return pd.DataFrame(list(rows), columns=list(PREDICTION_COLUMNS))


@contextmanager
def timed_per_scenario(scenarios: Sequence[Scenario], into: dict[str, float]) -> Iterator[None]:
    """Time the block and share its seconds equally among `scenarios` (into[scenario_id])."""
    start = time.perf_counter()
    yield
    share = (time.perf_counter() - start) / max(1, len(scenarios))
    into.update({s.scenario_id: share for s in scenarios})


def by_object(rows: Callable[[Scenario], Sequence[tuple[str, str]]], scenarios: Sequence[Scenario]) -> pd.DataFrame:
    """A prediction frame from `rows(scenario)` -> [(instance_id, surface_id), ...]."""
    return prediction_frame([(s.scenario_id, iid, surface) for s in scenarios for iid, surface in rows(s)])
