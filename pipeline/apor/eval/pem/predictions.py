"""PEM's answers: one PEMPrediction per actionable instance (probabilities over S+, the argmax
surface, the margin p1 - p2, the seed), built from a model's probabilities by `predictions_of`
(either trainer), and `predictions_frame`, the columns score_predictions reads plus PEM's
uncertainty."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from apor.eval.pem.problems import PEMProblem, PEMQuery

@dataclass(frozen=True)
class PEMPrediction:
    """PEM's output for one actionable instance: probabilities over S+, argmax, margin p1 - p2."""

    scenario_id: str
    instance_id: str
    surface_id: str
    margin: float
    probs: tuple[float, ...]  # aligned with surfaces
    surfaces: tuple[str, ...] = field(repr=False)
    seed: int = 0


def predictions_of(problem: PEMProblem, query: PEMQuery, probs: np.ndarray, seed: int) -> list[PEMPrediction]:
    """One prediction per actionable instance of `query`, from probs (instances, |S+|)."""
    out = []
    for iid, p in zip(query.instance_ids, probs):
        p = np.asarray(p, dtype=np.float64)
        top = np.sort(p)[::-1]
        margin = float(top[0] - top[1]) if len(top) > 1 else float(top[0])
        out.append(PEMPrediction(
            scenario_id=query.scenario_id,
            instance_id=iid,
            surface_id=problem.surfaces[int(np.argmax(p))],
            margin=margin,
            probs=tuple(float(v) for v in p),
            surfaces=problem.surfaces,
            seed=seed,
        ))
    return out


def predictions_frame(predictions: Iterable[PEMPrediction]) -> pd.DataFrame:
    """scenario_id, instance_id, surface_id, margin, probs (list aligned with the scenario's
    `surfaces`), seed: the columns `score_predictions` reads, plus PEM's uncertainty."""
    rows = [
        {"scenario_id": p.scenario_id, "instance_id": p.instance_id, "surface_id": p.surface_id,
         "margin": p.margin, "probs": list(p.probs), "seed": p.seed}
        for p in predictions
    ]
    return pd.DataFrame(rows, columns=["scenario_id", "instance_id", "surface_id", "margin", "probs", "seed"])

