"""Writing the eval folder (eval.layout) from a scored run (eval.results.ScoredEval): the answers,
the metrics, the report with its charts, eval.json, and last the manifest (the config, its hash,
the models, every file's sha256). Reads the run, never changes it: what it made comes back."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa

from apor.eval.kept import SCENARIO_FILES_KEY, scenario_digests
from apor.eval.layout import EVAL_KIND, EvalLayout
from apor.eval.models import REGISTRY
from apor.eval.report.charts import profile_chart, sweep_chart
from apor.eval.report.documents import EvalDocument, eval_markdown, sweep_markdown
from apor.eval.report.tables import routed_share
from apor.eval.results import ScoredEval
from apor.io import sha256_file, write_json, write_parquet, write_text
from apor.models import display_model


def _parquet(frame: pd.DataFrame, path: Path) -> Path:
    # A streamed model's answers hold their ids as categories (eval.stream): written as the text
    # columns every other frame has, so each file has one schema whichever way it was made.
    categorical = {c: "str" for c in frame.columns if isinstance(frame[c].dtype, pd.CategoricalDtype)}
    write_parquet(pa.Table.from_pandas(frame.astype(categorical).reset_index(drop=True), preserve_index=False), path)
    return path


def write_eval(scored: ScoredEval) -> tuple[str, list[Path], list[str]]:
    """Every file of the eval folder; returns the report's markdown, the files written (the
    manifest last; a kept model's predictions files, eval.kept, stay as they are and are listed)
    and the files removed: those an earlier run listed in its manifest that this run does not
    write (EvalLayout.remove_unlisted), just before the new manifest is written."""
    layout, inputs, config = scored.layout, scored.inputs, scored.config
    assert layout is not None, "an evaluation in memory has no folder to write"
    earlier = layout.listed_files()
    layout.root.mkdir(parents=True, exist_ok=True)
    files = [_parquet(scored.metrics, layout.metrics)]
    for name, by_seed in scored.runs.items():
        runs = by_seed.items() if REGISTRY[name].seeded else [(None, by_seed[config.seeds[0]])]
        for seed, run in runs:
            path = layout.predictions(name, seed)
            files.append(path if name in scored.kept else _parquet(run.predictions, path))
    if scored.sweep is not None:
        files.append(_parquet(scored.sweep, layout.sweep))

    runs = {REGISTRY[m].label: list(by_seed.values()) for m, by_seed in scored.reports.items()}
    charts = [profile_chart(runs, layout.chart("pa_mix_by_profile"))]
    if scored.sweep is not None:
        charts.append(sweep_chart(scored.sweep, config.tau, layout.chart("tau_sweep")))
    charts = [c for c in charts if c is not None]
    n = inputs.source.counts
    targets = scored.summary["targets"]
    facts = (f"Dataset `{inputs.dataset.root}`, variant {inputs.variant}: {n.get('clean', 0)} clean and "
             f"{n.get('errors', 0)} corrupted scenarios of {targets} target arrangements"
             + (f" (limit: the first {config.limit} targets, profile-interleaved)." if config.limit else ".")
             + f" Seeds {', '.join(map(str, config.seeds))}; tau = {config.tau:g}. Config hash {config.config_hash()[:12]}.")
    llm = scored.summary.get("llm")
    doc = EvalDocument(
        title=", ".join(REGISTRY[m].label for m in inputs.models),
        facts=facts,
        runs=runs,
        runtime=scored.runtime,
        notes=scored.notes,
        tau=config.tau,
        llm=f"model `{llm['model']}` via {llm['endpoint']}; {llm['system_turns']}" if llm else None,  # type: ignore[index]
        sweep=scored.sweep,
        charts=[layout.relative(c) for c in charts],
        parsec=inputs.parsec,
        routing=routing_lines(scored),
    )
    markdown = eval_markdown(doc)
    write_text(markdown, layout.report)
    write_json(jsonable(scored.summary), layout.summary)
    files += [*charts, layout.report, layout.summary]
    removed = layout.remove_unlisted(earlier, files)
    files.append(write_manifest(scored, files))
    return markdown, files, removed


def routing_lines(scored: ScoredEval) -> list[str]:
    """The routed shares of every model that routes (its runs' info has rho_obj: APOLLO, apollo-live)."""
    lines = []
    for name, by_seed in scored.runs.items():
        runs = list(by_seed.values())
        if runs and all("rho_obj" in run.info for run in runs):
            lines.append(routed_share(REGISTRY[name].label, [run.info["rho_obj"] for run in runs],  # type: ignore[misc]
                                      [run.info["rho_scen"] for run in runs]))  # type: ignore[misc]
    return lines


def write_manifest(scored: ScoredEval, files: list[Path]) -> Path:
    """manifest.json: what was evaluated, with what, and every file's sha256."""
    config, layout = scored.config, scored.layout
    llm = scored.summary.get("llm")
    manifest = {
        "kind": EVAL_KIND,
        "config": json.loads(config.canonical_json()),
        "config_hash": config.config_hash(),
        "models": scored.inputs.models,
        "llm_model": display_model(str(llm["model"])) if llm else None,  # type: ignore[index]
        "dataset": scored.inputs.dataset.root.name,
        "variant": scored.inputs.variant,
        SCENARIO_FILES_KEY: scenario_digests(scored.inputs),  # what a later run must match to keep these models
        "files": {layout.relative(p): sha256_file(p) for p in files},
    }
    write_json(manifest, layout.manifest)
    return layout.manifest


def write_sweep(layout: EvalLayout, frame: pd.DataFrame, tau: float, n_seeds: int) -> tuple[str, list[Path]]:
    """sweep.parquet, sweep.md and the sweep chart, then their sha256 added to the folder's
    manifest (when it is one of ours), so a later rerun knows them as its files."""
    markdown = sweep_markdown(frame, tau, str(layout.predictions_dir), n_seeds)
    files = [_parquet(frame, layout.sweep)]
    write_text(markdown, layout.sweep_report)
    files.append(layout.sweep_report)
    chart = sweep_chart(frame, tau, layout.chart("tau_sweep"))
    if chart is not None:
        files.append(chart)
    manifest = layout.marked_manifest()
    if manifest is not None and isinstance(manifest.get("files"), dict):
        manifest["files"].update({layout.relative(p): sha256_file(p) for p in files})
        write_json(manifest, layout.manifest)
    return markdown, files


def jsonable(value: object) -> object:
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, float) and math.isnan(value):
        return None
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    return value
