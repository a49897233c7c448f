"""What a rerun of `apor eval` into an eval folder keeps of the folder's earlier run (issue 29).

`apor eval --models cslm` into a folder that holds PEM's answers adds CSLM and keeps PEM, and the
report, metrics.parquet and eval.json cover both, when the two runs evaluated the same thing:

    the scenario files (their sha256), the variant, and the config with its model list aside
    (limit, seeds, tau, every model's settings; where files live and how the endpoint is reached
    are never part of it: EvalConfig.canonical_json)

When they differ, the run refuses, in one line naming the first difference, if the folder holds
a model it does not rerun; a run that reruns every model the folder holds replaces it, and the
files of the earlier run it no longer writes are removed and named (EvalResult.removed), never
silently.

A kept model's answers are read back from its predictions files and rescored by the one scorer,
so its figures are the ones it had; its seconds per scenario and routed objects come from
metrics.parquet, its own figures, runtime rows and report notes from eval.json, as its run
measured them. Every file read is first checked against the sha256 the manifest lists: one
changed or gone since is refused, naming it, before anything runs or is written.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from apor.dataset import read_table
from apor.errors import AporError
from apor.eval.config import EvalConfig
from apor.eval.echo import shown
from apor.eval.layout import EvalLayout
from apor.eval.models import REGISTRY, ModelRun, RuntimeRow
from apor.eval.results import EvalInputs
from apor.eval.stream import RunKey
from apor.io import sha256_file

#: The manifest's record of what was scored: split -> sha256 of the variant's scenario file.
SCENARIO_FILES_KEY = "scenario_files"
#: eval.json's record, per model, of what the report shows of it besides its scores.
MODEL_REPORT_KEY = "model_report"
#: What must match for a run to keep the earlier one's models (the message names it).
SAME_SETTINGS = "dataset, variant, limit, seeds and config"


class KeptFilesError(AporError):
    """An eval folder whose earlier results cannot be kept: other settings, or a changed file."""


@dataclass(frozen=True)
class Kept:
    """The earlier run's models this run keeps (in table order), their answers per run key, and
    the runtime rows and notes their run wrote; `replaced` names how the earlier run differed
    when this run replaces it instead (every model it held is rerun)."""

    models: tuple[str, ...] = ()
    runs: dict[RunKey, ModelRun] = field(default_factory=dict)
    runtime: dict[str, list[RuntimeRow]] = field(default_factory=dict)
    notes: dict[str, list[str]] = field(default_factory=dict)
    llm: dict | None = None  # the earlier run's LLM (eval.json `llm`) when a kept model used one
    replaced: str | None = None


NOTHING_KEPT = Kept()


def scenario_digests(inputs: EvalInputs) -> dict[str, str]:
    """split -> sha256 of the scenario file evaluated: the manifest's SCENARIO_FILES_KEY."""
    return {split: sha256_file(path) for split, path in sorted(inputs.source.files.items())}


def model_report(runtime: Mapping[str, list[RuntimeRow]], notes: Mapping[str, list[str]]) -> dict[str, dict]:
    """eval.json's MODEL_REPORT_KEY: each model's runtime rows and notes, as a later run keeps them."""
    return {m: {"runtime": [dataclasses.asdict(r) for r in rows], "notes": list(notes.get(m, []))}
            for m, rows in runtime.items()}


def keep_earlier(layout: EvalLayout, inputs: EvalInputs, config: EvalConfig) -> Kept:
    """What this run keeps of the folder's earlier run (NOTHING_KEPT for a new or empty folder,
    or one whose manifest is not marked: apor never knew its files); KeptFilesError when the
    earlier run has other settings and holds a model this run does not rerun, or a file it
    would keep changed since it was written."""
    manifest = layout.marked_manifest()
    if manifest is None:
        return NOTHING_KEPT
    earlier = [str(m) for m in manifest.get("models", [])] if isinstance(manifest.get("models"), list) else []
    unknown = [m for m in earlier if m not in REGISTRY]
    if unknown:
        raise KeptFilesError(f"{layout.manifest}: results of model(s) this apor does not know "
                             f"({shown(', '.join(unknown))}); choose another --out, or remove {layout.root} first")
    others = [m for m in REGISTRY if m in earlier and m not in inputs.models]
    difference = _difference(manifest, scenario_digests(inputs), inputs.variant, config)
    if difference is None:
        return _read_kept(layout, manifest, others, config) if others else NOTHING_KEPT
    if others:
        option = "the default --out" if layout.default else "--out"
        raise KeptFilesError(
            f"{option} {layout.root} holds results of {', '.join(REGISTRY[m].label for m in others)} from a run with "
            f"other settings ({difference}); apor eval adds models to an eval folder only when the {SAME_SETTINGS} "
            f"match, so choose another --out, rerun those models too, or remove {layout.root} first")
    return Kept(replaced=difference)


def _difference(manifest: Mapping, digests: Mapping[str, str], variant: str, config: EvalConfig) -> str | None:
    """The first setting in which the earlier run differs from this one, as `what: there, now`."""
    if SCENARIO_FILES_KEY not in manifest:
        return "its scenario files unrecorded: an older apor wrote it"
    if manifest[SCENARIO_FILES_KEY] != digests:
        return "the dataset's scenario files differ (sha256)"
    if manifest.get("variant") != variant:
        return f"variant: {_value(manifest.get('variant'))} there, {_value(variant)} now"
    there = manifest.get("config") if isinstance(manifest.get("config"), dict) else {}
    now = json.loads(config.canonical_json())
    first = ("limit", "seeds")  # the usual differences, named first
    for key in [*first, *sorted((there.keys() | now.keys()) - {"models", *first})]:
        found = _first_difference(key, there.get(key), now.get(key))
        if found is not None:
            return found
    return None


def _first_difference(path: str, there: object, now: object) -> str | None:
    if isinstance(there, dict) and isinstance(now, dict):
        for key in sorted(there.keys() | now.keys()):
            found = _first_difference(f"{path}.{key}", there.get(key), now.get(key))
            if found is not None:
                return found
        return None
    return None if there == now else f"{path}: {_value(there)} there, {_value(now)} now"


def _value(value: object) -> str:
    if value is None:
        return "none"
    if isinstance(value, list):
        return shown(", ".join(map(str, value)))
    return shown(value)


def _read_kept(layout: EvalLayout, manifest: Mapping, models: list[str], config: EvalConfig) -> Kept:
    """The kept models' answers (predictions files), seconds and routed objects (metrics.parquet),
    figures, runtime rows and notes (eval.json), each file checked against the manifest first."""
    listed = manifest.get("files") if isinstance(manifest.get("files"), dict) else {}
    summary = json.loads(_checked(layout, listed, layout.summary).read_text(encoding="utf-8"))
    reports = summary.get(MODEL_REPORT_KEY, {})
    metrics = read_table(_checked(layout, listed, layout.metrics), ["model", "seed", "scenario_id", "t_s", "n_routed"]
                         ).to_pandas()
    runs: dict[RunKey, ModelRun] = {}
    for name in models:
        if name not in reports:
            raise KeptFilesError(f"{layout.summary}: no report of {REGISTRY[name].label} to keep ('{MODEL_REPORT_KEY}'); "
                                 f"an older apor wrote it, so choose another --out or rerun that model too")
        seeds = list(config.seeds) if REGISTRY[name].seeded else [None]
        for seed in seeds:
            path = _checked(layout, listed, layout.predictions(name, seed))
            rows = metrics[(metrics["model"] == name) & (metrics["seed"] == (config.seeds[0] if seed is None else seed))]
            info = summary.get("per_model", {}).get(name, {}).get(str(config.seeds[0] if seed is None else seed), {})
            runs[(name, seed)] = ModelRun(read_table(path).to_pandas(), _by_scenario(rows, "t_s", float),
                                          _by_scenario(rows, "n_routed", int), dict(info))
    return Kept(
        models=tuple(models), runs=runs,
        runtime={m: [RuntimeRow(**row) for row in reports[m]["runtime"]] for m in models},
        notes={m: list(reports[m]["notes"]) for m in models},
        llm=summary.get("llm") if any(REGISTRY[m].needs_llm for m in models) else None,
    )


def _by_scenario(rows: pd.DataFrame, column: str, kind: type) -> dict:
    return {sid: kind(v) for sid, v in zip(rows["scenario_id"], rows[column]) if not pd.isna(v)}


def _checked(layout: EvalLayout, listed: Mapping[str, object], path: Path) -> Path:
    """`path`, if the manifest lists it with the sha256 it has now; KeptFilesError naming it otherwise."""
    rel = layout.relative(path)
    if not path.is_file() or listed.get(rel) != sha256_file(path):
        raise KeptFilesError(f"{path}: changed or gone since apor eval wrote it (its sha256 in {layout.manifest} "
                             "differs), so its results cannot be kept; choose another --out or rerun its model too")
    return path


__all__ = ["MODEL_REPORT_KEY", "NOTHING_KEPT", "SAME_SETTINGS", "SCENARIO_FILES_KEY", "Kept", "KeptFilesError",
           "keep_earlier", "model_report", "scenario_digests"]
