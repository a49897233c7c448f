"""The Markdown documents: `apor score`'s report of one predictions file, and `apor eval`'s
report.md. Both are built from the tables of report.tables."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from apor.eval.apollo import best_tau
from apor.eval.models.base import RuntimeRow
from apor.eval.report.tables import (
    Runs,
    mode_detail,
    profile_detail,
    TABLE_II_COLUMNS,
    table_history,
    table_ii,
    table_ii_scenes,
    table_iii,
    table_iv,
    table_parsec,
    table_sweep,
    table_v,
    table_vi,
)
from apor.eval.score import ScoreReport


PARSEC_TITLE = ("PARSEC's metrics, clean scenarios (SED and IPC: objects, IGO: incorrectly grouped objects, "
                "per scenario; averaged per profile, then over profiles)")
HISTORY_TITLE = "Objects seen and unseen in the scenario's history (accuracy pooled over the clean scenarios' objects)"


def score_markdown(report: ScoreReport, label: str = "predictions") -> str:
    """`apor score`'s tables for one predictions file (no runtime: a file carries no timing)."""
    runs = {label: [report]}
    parts = [f"## APOR scores: {label}", "", *report.notes(), ""]
    parts += ["### Table III: by user profile (pa_mix; Average: pa_mix | pa_place | pa_abs)", "",
              table_iii(runs), "", profile_detail(report), ""]
    parts += ["### Table V: by environment complexity (pa_mix | pa_place | pa_abs)", "", table_v(runs), ""]
    parts += ["### Table VI: clean vs corrupted partial scenes (pa_mix; Δ = errors − correct)", "", table_vi(runs), ""]
    parts += [f"### {PARSEC_TITLE}", "", table_parsec(runs), ""]
    parts += [f"### {HISTORY_TITLE}", "", table_history(runs), ""]
    parts += ["### By mode", "", mode_detail(report), ""]
    return "\n".join(parts)


@dataclass
class EvalDocument:
    """What report.md shows: the run's facts, each model's reports over seeds, runtime rows, notes."""

    title: str  # the models' labels
    facts: str  # dataset, scenarios, seeds, tau
    runs: Runs  # label -> ScoreReports (one per seed)
    runtime: Sequence[RuntimeRow]
    notes: Sequence[str]  # the models' own lines (LLM counters, routing)
    tau: float
    llm: str | None = None  # "model `x` via y"
    sweep: pd.DataFrame | None = None
    charts: Sequence[str] = field(default_factory=list)  # paths relative to report.md
    parsec: bool = False  # a PARSEC dataset (scenario rule parsec): Table II instead of V, no Table VI
    routing: Sequence[str] = ()  # the routing models' routed shares (tables.routed_share), under Table II


TABLE_II_TITLE = ("Table II: PARSEC's placement accuracy by environment group, clean scenarios "
                  "(Average: over all scenes, scene-weighted)")
NO_TABLE_VI = ("PARSEC's scenarios are all clean (no corrupted partial scene), so Table VI (correct vs corrupted) "
               "has nothing to show and is left out.")


def table_ii_section(doc: EvalDocument) -> list[str]:
    """Table II with how many scenes each column averages and the routed shares under it."""
    first = next(iter(doc.runs.values()))[0]
    scenes = table_ii_scenes(first)
    counts = ", ".join(f"{column} {scenes[column]:,}" for column in TABLE_II_COLUMNS)
    return [f"## {TABLE_II_TITLE}", "", table_ii(doc.runs), "", f"Scenes: {counts}.", "",
            *(line for routed in doc.routing for line in (routed, ""))]


def eval_markdown(doc: EvalDocument) -> str:
    parts = [f"# APOR evaluation: {doc.title}", "", doc.facts, ""]
    if doc.llm:
        parts += [f"LLM: {doc.llm}.", ""]
    for line in doc.notes:
        parts += [line, ""]
    parts += ["## Table III: by user profile (pa_mix; Average: pa_mix | pa_place | pa_abs), clean scenarios", "",
              table_iii(doc.runs), ""]
    if doc.parsec:
        parts += table_ii_section(doc)
    parts += ["## Table IV: runtime per evaluated case", "", table_iv(doc.runtime), ""]
    if doc.parsec:  # Table II is the per-group table there: its groups are the terciles
        parts += [NO_TABLE_VI, ""]
    else:
        parts += ["## Table V: by environment complexity tercile (pa_mix | pa_place | pa_abs), clean scenarios", "",
                  table_v(doc.runs), ""]
        parts += ["## Table VI: clean vs corrupted partial scenes (pa_mix; Δ = errors − correct)", "",
                  table_vi(doc.runs), ""]
    parts += [f"## {PARSEC_TITLE}", "", table_parsec(doc.runs), ""]
    parts += [f"## {HISTORY_TITLE}", "", table_history(doc.runs), ""]
    if doc.sweep is not None:
        parts += ["## Offline tau sweep (fixed PEM and CSLM predictions, no LLM call)", "",
                  f"Best mean pa_mix at tau = {best_tau(doc.sweep):.2f}. A routed object takes CSLM's answer from its "
                  "full-scenario placement (an approximation of asking about the routed objects only).", "",
                  table_sweep(doc.sweep, doc.tau), ""]
    if doc.charts:
        parts += ["## Charts", ""] + [f"![{Path(p).stem}]({p})" for p in doc.charts] + [""]
    parts += [
        "## Notes", "",
        "- Metrics are scene-level macro averages, then the unweighted mean over profiles (eval.metrics); "
        "cells are mean ± sample std over seeds (no ± when every seed agrees).",
        "- A model that answers the same whatever the seed (CSLM, majority) runs once; its answers serve every seed. "
        "An object without an answer (e.g. a CSLM placement that still fails after its re-prompts) counts as wrong.",
        "- Tables III and V use the clean scenarios; Table VI pairs placed{k}_correct with placed{k}_err{e} (both files).",
        "- PARSEC's metrics (eval.parsec_metrics): SED counts the objects not on a goal-matching surface (UNPLACED "
        "included, twins matched by object), IPC the distinct objects among them, IGO the objects of a goal group "
        "missing from the predicted group it is best matched with (real surfaces only, so a missed abstention costs "
        "nothing there); placement accuracy (n - SED) / n over the n actionable objects equals pa_mix on clean scenarios. "
        "Seen / unseen: whether the object occurs anywhere in the scenario's history.",
        "- Runtime: LLM times are request latencies (kept in the cache, so a cached rerun reports the same), shared "
        "steps (a demonstration's rules, a history's merge) split equally among the scenarios using them. The "
        "estimate t_PEM + rho_obj t_CSLM scales CSLM's time by the share of routed objects; the measured APOLLO time "
        "charges what its routed scenarios need (the summaries of their histories and one placement call each), "
        "which does not shrink with the number of objects routed, so it can be well above the estimate.",
        "",
    ]
    return "\n".join(parts)


def sweep_markdown(frame: pd.DataFrame, tau: float, source: str, n_seeds: int) -> str:
    return "\n".join([
        "# APOLLO offline tau sweep", "",
        f"From {n_seeds} PEM seed(s) and CSLM's full-scenario answers in `{source}`; no LLM call. "
        f"Best mean pa_mix at tau = {best_tau(frame):.2f}.", "", table_sweep(frame, tau), "",
    ])
