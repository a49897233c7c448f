"""`apor eval`: (scenarios, models, seeds) -> every model's answers per seed, scored by
eval.score, rendered and written by eval.report.

    result = run_eval("datasets/apor-mini", load_eval_config(Path("configs/eval.yaml")))

Protocol (paper *Implementation details*): a seeded model (PEM, APOLLO, random) answers once
per seed; a model whose answers ignore the seed (CSLM, majority) answers once and that answer
serves every seed. Metrics per scenario (eval.metrics), tables as mean ± std over seeds.

Scenarios: the variant's clean and corrupted files. `limit` keeps the first N target
arrangements in profile-interleaved order (the first target of every profile, then the second
of every profile, ...; targets sorted by id within a profile), each with all its scenarios of
both files, so Table VI keeps its pairs and every profile is represented early.

Memory (issue 21): the scenarios are never all held as records unless a model needs them all at
once (PEM, the LLM models: EvalInputs.scenarios). The models that answer a scenario alone
(majority, random) answer a batch at a time, and every run is scored in one pass over the
scenario files (eval.stream, through eval.columnar, the one scorer).

Everything is checked before anything is written (model names, the config, the scenarios):
bad input leaves no file behind. What is written is listed in eval.layout.
"""

from __future__ import annotations

import asyncio
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd

from apor.dataset import DatasetLayout, read_table
from apor.errors import AporError, InputError
from apor.eval.apollo import best_tau, sweep
from apor.eval.config import EvalConfig, dataset_tau, system_turns
from apor.eval.kept import MODEL_REPORT_KEY, NOTHING_KEPT, SAME_SETTINGS, Kept, keep_earlier, model_report
from apor.eval.layout import EvalLayout
from apor.eval.metrics import HISTORY_COUNTS
from apor.eval.models import REGISTRY, EvalContext, ModelRun, RuntimeRow, check_models
from apor.eval.models.base import ScenarioModel, streams
from apor.eval.parsec_metrics import PARSEC_METRICS
from apor.eval.report.files import write_eval, write_sweep
from apor.eval.report.tables import table_ii_figures
from apor.eval.results import EvalInputs, EvalResult, ScoredEval, SweepResult
from apor.eval.score import ScoreReport, answers_by_scenario, answers_report, load_scenarios, profile_names_of
from apor.eval.stream import RunKey, ScenarioSource, score_runs
from apor.llm.client import LLMClient
from apor.llm.prompts import PromptLibrary

#: A scenario's own figures in metrics.parquet, as ScenarioScore.to_dict names them.
SCORE_COLUMNS: tuple[str, ...] = ("pa_mix", "pa_place", "pa_abs", "n_actionable", *PARSEC_METRICS, *HISTORY_COUNTS)
METRIC_COLUMNS: tuple[str, ...] = (
    "model", "seed", "scenario_id", "split", "profile_id", "mode", "tercile", *SCORE_COLUMNS[:4], "n_routed", "t_s",
    *SCORE_COLUMNS[4:],
)


class EvalError(AporError):
    """An evaluation that cannot run as asked (no scenario, missing predictions)."""


# ---------------------------------------------------------------- inputs


def surface_descriptions(layout: DatasetLayout) -> dict[str, str]:
    """surface_id -> "kind, level, open|enclosed" from catalog/surfaces.parquet (empty if absent)."""
    path = layout.catalog("surfaces")
    if not path.is_file():
        return {}
    t = read_table(path, ["surface_id", "kind", "level", "enclosed"]).to_pylist()
    return {r["surface_id"]: f"{r['kind'].replace('_', ' ')}, {r['level']}, {'enclosed' if r['enclosed'] else 'open'}" for r in t}


def object_descriptions(layout: DatasetLayout) -> dict[str, str]:
    """object_id -> its category (readable) from catalog/objects.parquet (empty if absent)."""
    path = layout.catalog("objects")
    if not path.is_file():
        return {}
    t = read_table(path, ["object_id", "category"]).to_pylist()
    return {r["object_id"]: str(r["category"]).replace("_", " ") for r in t}


def scenario_rule(dataset: DatasetLayout) -> str:
    """How the dataset's scenarios were built: its manifest's config.scenario_rule (`parsec` for
    `apor import parsec`); `apor` when the manifest does not say (an APOR run records the rule
    only when it is not the default, and a bare folder of scenario files has no manifest)."""
    try:
        manifest = json.loads(dataset.manifest.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return "apor"
    config = manifest.get("config") if isinstance(manifest, dict) else None
    rule = config.get("scenario_rule", "apor") if isinstance(config, dict) else "apor"
    return rule if isinstance(rule, str) else "apor"


def check_inputs(dataset_dir: Path | str, config: EvalConfig, where: str = "models") -> EvalInputs:
    """The scenarios and models to evaluate; an error naming the file (or `where`, for the models)
    when a model is unknown or the dataset has no scenario to evaluate. The scenario files are
    opened, checked and counted, not read as records (EvalInputs.scenarios reads them if asked)."""
    dataset = DatasetLayout.discover(dataset_dir)
    variant = config.variant or dataset.reduced_variant
    models = check_models(config.models, where)
    if config.limit is not None and config.limit < 1:
        raise EvalError(f"limit must be at least 1, got {config.limit}")
    source = ScenarioSource.open(dataset.root, variant, config.limit)
    if not any(source.counts.values()):
        raise InputError(source.files["clean"], None, f"no scenario to evaluate (variant {variant}, limit {config.limit})")
    return EvalInputs(dataset, variant, source, models, scenario_rule(dataset))


# ---------------------------------------------------------------- running the models


def streamed_runs(inputs: EvalInputs, seeds: Sequence[int], context: EvalContext) -> dict[RunKey, tuple[ScenarioModel, int]]:
    """run -> (model, the seed it answers with) of the models eval.stream runs a batch at a time;
    a model whose answers ignore the seed answers once, with the first seed."""
    runs = {}
    for name in inputs.models:
        model = context.model(name)
        if streams(type(model)):
            runs.update({(name, seed): (model, seed) for seed in seeds} if model.seeded else {(name, None): (model, seeds[0])})
    return runs


async def run_models(inputs: EvalInputs, seeds: Sequence[int], context: EvalContext) -> dict[RunKey, ModelRun]:
    """run -> its answers, for the models that answer every scenario at once (on the records), in
    table order; a model whose answers ignore the seed answers once for all seeds (run key
    (name, None); EvalContext.answers keeps every answer, so a model built on another uses the same one)."""
    runs: dict[RunKey, ModelRun] = {}
    for name in inputs.models:
        model = context.model(name)
        if not streams(type(model)):
            for seed in seeds if model.seeded else seeds[:1]:
                runs[(name, seed if model.seeded else None)] = await context.answers(name, inputs.all_scenarios, seed)
    return runs


async def _with_context(inputs: EvalInputs, config: EvalConfig, progress: bool, pem_workers: int | None,
                        parsec_dir: Path | None):
    context = EvalContext(
        config, REGISTRY, progress=progress, pem_workers=pem_workers, parsec_dir=parsec_dir,
        surface_info=surface_descriptions(inputs.dataset), object_info=object_descriptions(inputs.dataset),
    )
    if inputs.needs_parsec:
        context.parsec_texts()  # a missing or wrong PARSEC checkout stops the run before anything is written
    if not inputs.needs_llm:
        return context, await run_models(inputs, config.seeds, context), None
    run_config = config.run_config()
    context.prompts = PromptLibrary(run_config.path("prompts"))
    async with LLMClient.open(config.llm_settings(run_config.llm), run_config.path("cache")) as client:
        context.client = client
        runs = await run_models(inputs, config.seeds, context)
        llm = {"model": client.endpoint.model or client.settings.model, "endpoint": client.endpoint.describe(),
               "system_turns": system_turns(client.settings), "client": client.stats.as_dict()}
    return context, runs, llm


def score_every_run(inputs: EvalInputs, config: EvalConfig, context: EvalContext,
                    whole: Mapping[RunKey, ModelRun], kept: Kept = NOTHING_KEPT,
                    ) -> tuple[dict[str, dict[int, ModelRun]], dict[str, dict[int, ScoreReport]]]:
    """(model -> seed -> answers, model -> seed -> report), models in table order, the kept ones
    (eval.kept: answers read back) among them: the streamed models answer and every run is scored
    in one pass (eval.stream); the report of a model whose answers ignore the seed is computed
    once and labelled per seed."""
    scored = score_runs(inputs.source, streamed_runs(inputs, config.seeds, context), {**whole, **kept.runs},
                        where=str(inputs.dataset.root))
    names = profile_names_of(inputs.dataset.root)
    runs: dict[str, dict[int, ModelRun]] = {}
    reports: dict[str, dict[int, ScoreReport]] = {}
    for name in check_models([*inputs.models, *kept.models], "models"):
        label = REGISTRY[name].label
        for seed in config.seeds:
            key = (name, seed) if REGISTRY[name].seeded else (name, None)
            runs.setdefault(name, {})[seed] = scored.runs[key]
            first = reports.get(name, {}).get(config.seeds[0]) if key[1] is None else None
            reports.setdefault(name, {})[seed] = (
                replace(first, predictions=f"{label} seed {seed}") if first is not None else
                answers_report(scored.scores[key], label=f"{label} seed {seed}", dataset=str(inputs.dataset.root),
                               variant=inputs.variant, profile_names=names))
    return runs, reports


# ---------------------------------------------------------------- the result


def metrics_frame(runs: Mapping[str, Mapping[int, ModelRun]], reports: Mapping[str, Mapping[int, ScoreReport]]) -> pd.DataFrame:
    """One row per (model, seed, scenario) (METRIC_COLUMNS), built column by column: the scores'
    counts gathered once per report, the figures derived from them as ScenarioScore derives them."""
    parts = []
    for model, by_seed in reports.items():
        for seed, report in by_seed.items():
            run, scores = runs[model][seed], report.scenarios
            count = {name: np.fromiter((getattr(s, name) for s in scores), np.int64, len(scores))
                     for name in ("n_place", "n_abs", "correct_place", "correct_abs")}
            parsec = {name: np.fromiter((getattr(s.parsec, name) for s in scores), np.int64, len(scores))
                      for name in ("n_removed", "sed", "ipc", "igo")}
            n = count["n_place"] + count["n_abs"]
            with np.errstate(divide="ignore", invalid="ignore"):
                figures = {
                    "pa_mix": (count["correct_place"] + count["correct_abs"]) / n,
                    "pa_place": np.where(count["n_place"] > 0, count["correct_place"] / count["n_place"], np.nan),
                    "pa_abs": np.where(count["n_abs"] > 0, count["correct_abs"] / count["n_abs"], np.nan),
                    "sed": parsec["sed"].astype(float), "ipc": parsec["ipc"].astype(float), "igo": parsec["igo"].astype(float),
                    "placement_accuracy": (parsec["n_removed"] - parsec["sed"]) / parsec["n_removed"],
                }
            ids = [s.scenario_id for s in scores]
            parts.append(pd.DataFrame({
                "model": model, "seed": np.full(len(scores), seed, np.int64), "scenario_id": ids,
                "split": [s.split for s in scores], "profile_id": [s.profile_id for s in scores],
                "mode": [s.mode for s in scores], "tercile": [s.complexity_tercile for s in scores],
                "pa_mix": figures["pa_mix"], "pa_place": figures["pa_place"], "pa_abs": figures["pa_abs"], "n_actionable": n,
                "n_routed": np.fromiter((run.n_routed.get(sid, 0) for sid in ids), np.int64, len(ids)),
                "t_s": np.fromiter((run.t_s.get(sid, math.nan) for sid in ids), float, len(ids)),
                **{name: figures[name] for name in PARSEC_METRICS},
                **{name: pd.array([getattr(s.history, name) for s in scores], dtype="Int64") for name in HISTORY_COUNTS},
            }, columns=list(METRIC_COLUMNS)))
    if not parts:
        return pd.DataFrame(columns=list(METRIC_COLUMNS))
    return pd.concat(parts, ignore_index=True)


def run_eval(
    dataset_dir: Path | str,
    config: EvalConfig,
    out_dir: Path | str | None = None,
    *,
    progress: bool = True,
    pem_workers: int | None = None,
    where: str = "models",
    parsec_dir: Path | None = None,
) -> EvalResult:
    """Evaluate `config.models` on the dataset; write the eval folder (default `<dataset>.eval`
    beside it; EvalLayout.refuse_foreign says where it may be) and return what it holds: the
    earlier run's other models too when its settings match (eval.kept). `where` names the models' origin in errors (a flag or the file).
    `parsec_dir` (`--parsec`): the PARSEC checkout the code-form baselines read their texts from.
    An unset `config.tau` is the dataset's default (EvalConfig.for_dataset); the result's config has it set."""
    inputs = check_inputs(dataset_dir, config, where)
    config = config.for_dataset(inputs.scenario_rule, inputs.dataset.manifest)  # tau unset: the dataset's
    layout = EvalLayout(out_dir) if out_dir is not None else EvalLayout.beside(inputs.dataset.root)
    layout.refuse_foreign(config.response_cache())
    scored = evaluate_checked(inputs, config, layout, keep_earlier(layout, inputs, config), progress, pem_workers,
                              parsec_dir)
    markdown, files, removed = write_eval(scored)
    return EvalResult.written(scored, markdown, files, removed)


def evaluate_in_memory(dataset_dir: Path | str, config: EvalConfig, *, progress: bool = False,
                       pem_workers: int | None = None, parsec_dir: Path | None = None) -> ScoredEval:
    """run_eval without a file written: the scored run (its layout None), for notebooks (apor.evaluate)."""
    inputs = check_inputs(dataset_dir, config)
    config = config.for_dataset(inputs.scenario_rule, inputs.dataset.manifest)
    return evaluate_checked(inputs, config, None, NOTHING_KEPT, progress, pem_workers, parsec_dir)


def evaluate_checked(inputs: EvalInputs, config: EvalConfig, layout: EvalLayout | None, kept: Kept, progress: bool,
                     pem_workers: int | None, parsec_dir: Path | None) -> ScoredEval:
    """Run the models of checked inputs, score them with the `kept` ones, and gather what the
    report shows: the sweep (when PEM and CSLM are both there), runtime rows, notes, eval.json."""
    context, whole, llm = asyncio.run(_with_context(inputs, config, progress, pem_workers, parsec_dir))
    runs, reports = score_every_run(inputs, config, context, whole, kept)
    inputs = inputs.with_models(list(runs))
    swept = None
    if "pem" in runs and "cslm" in runs:
        pem_frame = pd.concat([run.predictions for run in runs["pem"].values()], ignore_index=True)  # every seed's rows
        swept = sweep(inputs.scenarios, pem_frame, answers_by_scenario(runs["cslm"][config.seeds[0]].predictions))
    runtime = {m: kept.runtime[m] if m in kept.models else context.model(m).runtime(by_seed) for m, by_seed in runs.items()}
    notes = {m: kept.notes[m] if m in kept.models else context.model(m).notes(by_seed) for m, by_seed in runs.items()}
    rows = [row for model_rows in runtime.values() for row in model_rows]
    facts = summary(inputs, config, runs, reports, rows, swept, llm or kept.llm)
    facts[MODEL_REPORT_KEY] = model_report(runtime, notes)
    lines = [line for m in runs for line in notes[m]]
    if kept.models:
        lines.append(f"{', '.join(REGISTRY[m].label for m in kept.models)}: kept from the earlier run in this folder "
                     f"(same {SAME_SETTINGS}); answers rescored, runtime rows and notes as that run measured them.")
    if kept.llm and llm and kept.llm.get("model") != llm.get("model"):
        lines.append(f"The kept LLM models were answered by model `{kept.llm.get('model')}`, this run's by `{llm.get('model')}`.")
    return ScoredEval(inputs, config, layout, runs, reports, metrics_frame(runs, reports), facts, swept, rows, lines,
                      kept.models, kept.replaced)


def summary(
    inputs: EvalInputs,
    config: EvalConfig,
    runs: Mapping[str, Mapping[int, ModelRun]],
    reports: Mapping[str, Mapping[int, ScoreReport]],
    runtime: Sequence[RuntimeRow],
    sweep_frame: pd.DataFrame | None,
    llm: dict | None,
) -> dict[str, object]:
    """eval.json: the run's facts, each model's overall triplet per seed, runtime rows, model figures;
    on a PARSEC dataset, `table_ii`: each model's Table II row per seed (tables.table_ii_figures)."""
    out: dict[str, object] = {
        "dataset": str(inputs.dataset.root),
        "variant": inputs.variant,
        "limit_targets": config.limit,
        "models": inputs.models,
        "seeds": list(config.seeds),
        "tau": config.tau,
        "config_hash": config.config_hash(),
        "scenarios": dict(inputs.source.counts),
        "targets": inputs.source.n_targets,
        "overall": {m: {str(seed): r.overall.to_dict() for seed, r in by_seed.items()} for m, by_seed in reports.items()},
        "parsec": {m: {str(seed): r.parsec_overall for seed, r in by_seed.items()} for m, by_seed in reports.items()},
        "history": {m: {str(seed): r.history for seed, r in by_seed.items()} for m, by_seed in reports.items()},
        "runtime": {row.key: [row.mean, row.std] for row in runtime},
        "per_model": {m: {str(seed): run.info for seed, run in by_seed.items() if run.info}
                      for m, by_seed in runs.items()},
    }
    if inputs.parsec:
        out["table_ii"] = {m: {str(seed): table_ii_figures(r) for seed, r in by_seed.items()} for m, by_seed in reports.items()}
    if llm:
        out["llm"] = llm
    if sweep_frame is not None:
        out["sweep_best_tau"] = best_tau(sweep_frame)
    return out


# ---------------------------------------------------------------- the sweep alone


def run_sweep(
    dataset_dir: Path | str,
    layout: EvalLayout,
    variant: str | None = None,
    tau: float | None = None,
    taus: Sequence[float] | None = None,
    cache: Path | None = None,
) -> SweepResult:
    """The offline tau sweep from a previous run_eval's PEM and CSLM answers in `layout`: no LLM
    client, no request. Writes sweep.parquet, sweep.md and the sweep chart (when matplotlib imports).
    `tau` (the one marked) None: the dataset's default (DATASET_TAU). `cache`: the run preset's
    response cache, which the sweep never writes onto (None: the default preset's)."""
    dataset = DatasetLayout.discover(dataset_dir)
    variant = variant or dataset.reduced_variant
    tau = dataset_tau(scenario_rule(dataset), dataset.manifest) if tau is None else tau
    layout.refuse_foreign(cache)
    pem_files, cslm_file = layout.seeded_predictions("pem"), layout.predictions("cslm", None)
    if not pem_files or not cslm_file.is_file():
        raise EvalError(f"{layout.root}: no PEM and CSLM predictions to sweep "
                        f"(run `apor eval --models pem,cslm --out {layout.root}` first)")
    pem_frame = pd.concat([read_table(p).to_pandas() for p in pem_files], ignore_index=True)
    named = set(pem_frame["scenario_id"])
    scenarios = {split: [s for s in rows if s.scenario_id in named]
                 for split, rows in load_scenarios(dataset.root, variant).items()}
    if sum(map(len, scenarios.values())) != len(named):
        raise InputError(pem_files[0], "scenario_id", f"predictions name scenarios that {dataset.root} (variant {variant}) lacks")
    frame = sweep(scenarios, pem_frame, answers_by_scenario(read_table(cslm_file).to_pandas()), *(() if taus is None else (taus,)))
    markdown, files = write_sweep(layout, frame, tau, len(pem_files))
    return SweepResult(frame, best_tau(frame), markdown, files)


__all__ = [
    "METRIC_COLUMNS",
    "EvalError",
    "check_inputs",
    "evaluate_checked",
    "evaluate_in_memory",
    "metrics_frame",
    "run_eval",
    "run_models",
    "score_every_run",
    "run_sweep",
    "scenario_rule",
]
