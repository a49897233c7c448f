"""`apor view --predictions FILE`: a predictions file scored by the project's scorer.

The file is checked and scored by `apor.eval.score.score_predictions`, the function behind
`apor score`, so the viewer refuses exactly what `apor score` refuses, with the same message,
before the server starts. Each scenario page then shows the scenario's pa_mix / pa_place /
pa_abs from that report and colours each actionable object by `matched_instances`, the rule the
scores count.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from apor.eval.metrics import ScenarioScore, actionable_targets, matched_instances
from apor.eval.score import PREDICTION_COLUMNS, ScoreReport, read_predictions, score_predictions
from apor.models import Scenario


@dataclass(frozen=True)
class ScenarioPredictions:
    """The predictions of one scenario: surface per actionable instance, which are right, the scores."""

    surfaces: dict[str, str]
    right: set[str]
    score: ScenarioScore


@dataclass(frozen=True)
class Predictions:
    path: Path
    variant: str
    report: ScoreReport
    surfaces: dict[str, dict[str, str]]  # scenario_id -> instance_id -> predicted surface_id
    scores: dict[str, ScenarioScore]

    @classmethod
    def load(cls, dataset: Path, path: Path, variant: str) -> Predictions:
        """Score `path` on `dataset`'s `variant` scenarios as `apor score` does (raising its errors)."""
        report = score_predictions(dataset, path, variant=variant)
        frame = read_predictions(path)  # accepted by the scorer: one row per actionable object
        surfaces: dict[str, dict[str, str]] = {}
        for sid, iid, surface in zip(*(frame[c].astype(str).tolist() for c in PREDICTION_COLUMNS)):
            surfaces.setdefault(sid, {})[iid] = surface
        return cls(Path(path), variant, report, surfaces, {s.scenario_id: s for s in report.scenarios})

    def of(self, scenario: Scenario) -> ScenarioPredictions | None:
        """None when the scenario is of another variant or the file does not name it."""
        if scenario.variant != self.variant or scenario.scenario_id not in self.surfaces:
            return None
        chosen = self.surfaces[scenario.scenario_id]
        right = matched_instances(actionable_targets(scenario), chosen)
        return ScenarioPredictions(chosen, right, self.scores[scenario.scenario_id])
