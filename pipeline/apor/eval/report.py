"""`apor eval`: PEM, CSLM and APOLLO on an exported dataset, scored and reported like the paper.

    result = run_eval("datasets/apor-mini", models=("pem", "cslm", "apollo"), seeds=range(42, 47),
                      llm_settings=config.llm, cache_path=config.path("cache"), out_dir=Path("eval"))

Protocol (paper *Implementation details*): PEM is trained and predicts once per seed (42-46);
CSLM runs once, its predictions fixed across seeds (the LLM answers come from the response
cache on any rerun); APOLLO combines each seed's PEM with CSLM's placement prompt for the
objects PEM is unsure of (margin < tau). Metrics per scenario (eval.metrics), tables as mean
+- std over seeds (sample std; none is shown when every seed agrees, as for CSLM).

Scenarios: the variant's clean and corrupted files. `limit` keeps the first N target
arrangements in profile-interleaved order (the first target of every profile, then the second
of every profile, ...; targets sorted by id within a profile), each with all its scenarios of
both files, so Table V keeps its pairs and every profile is represented early.

Written to `out_dir`:
    metrics.parquet         one row per (model, seed, scenario): model, seed, scenario_id, split,
                            profile_id, mode, tercile, pa_mix, pa_place, pa_abs, n_actionable,
                            n_routed (APOLLO; 0 otherwise), t_s (seconds attributed to the scenario:
                            PEM forward time (measured once, first seed), CSLM's amortised LLM
                            time, APOLLO's t_PEM + LLM time of its routed call and summaries).
                            CSLM's rows repeat its one set of predictions under every seed.
    predictions/            pem-seed<k>.parquet (surface_id, margin, probs), cslm.parquet,
                            apollo-seed<k>.parquet (surface_id, routed): `apor score` reads them
                            (objects without a CSLM answer have no row: use --allow-missing).
    sweep.parquet           the offline tau sweep (seed, tau, pa_*, rho_obj, rho_scen), when PEM
                            and CSLM both ran.
    report.md               Tables III, IV, V, the runtime table, routing, the sweep, notes.
    eval.json               the numbers behind the report (routing, runtime, CSLM counters).
    charts/*.png            per-profile pa_mix bars, tau sweep curve (when matplotlib imports).

Runtime (per evaluated case = scenario, seconds): CSLM is the LLM latency of its steps, shared
steps (a demonstration's rules, a history's merge) split equally among the scenarios that use
them (cslm.attribute); "standalone" is the full cost of every step a scenario needs. PEM is the
forward prediction time (trained models of the first seed, one problem at a time), next to the
amortised train+predict time. APOLLO measured = t_PEM + the LLM time its routed scenarios need
(shared steps split among the routed scenarios using them); estimated = t_PEM + rho_obj t_CSLM.
LLM times are request latencies (ChatResult.latency_s, kept in the cache), so a cached rerun
reports the same figures as the run that made the requests.
"""

from __future__ import annotations

import asyncio
import dataclasses
import math
import re
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from apor.config import LLMSettings
from apor.errors import AporError, InputError
from apor.eval import pem as pem_mod
from apor.eval.apollo import (
    DEFAULT_TAU,
    ApolloRun,
    ApolloScenario,
    best_tau,
    estimated_time,
    pem_decisions,
    routed_objects,
    run_apollo,
    sweep,
    sweep_summary,
)
from apor.eval.cslm import CSLM, CSLMRun, CSLMSettings, PROMPTS_DIR, run_cslm
from apor.eval.metrics import METRICS, ScenarioScore, score_scenario
from apor.eval.score import ScoreReport, build_report, load_scenarios
from apor.io import write_json, write_parquet, write_text
from apor.llm.client import LLMClient
from apor.llm.prompts import PromptLibrary
from apor.models import Scenario
from apor.paper import PROFILE_NAMES
from apor.progress import progress_bar
from apor.schema import DEFAULT_REDUCED, MODE_PAIRS, TERCILES

MODELS: tuple[str, ...] = ("pem", "cslm", "apollo")
LABELS: dict[str, str] = {"cslm": "CSLM", "pem": "PEM", "apollo": "APOLLO"}
TABLE_ORDER: tuple[str, ...] = ("cslm", "pem", "apollo")  # the paper's row order
DEFAULT_SEEDS: tuple[int, ...] = (42, 43, 44, 45, 46)
METRIC_COLUMNS: tuple[str, ...] = (
    "model", "seed", "scenario_id", "split", "profile_id", "mode", "tercile",
    "pa_mix", "pa_place", "pa_abs", "n_actionable", "n_routed", "t_s",
)
SWEEP_SHOWN: tuple[float, ...] = (0.0, 0.01, 0.02, 0.05, 0.1, 0.15, 0.2, 0.3, 0.5, 1.0, 1.01)


class EvalError(AporError):
    """An evaluation that cannot run as asked (unknown model, no scenario, missing predictions)."""


# ---------------------------------------------------------------- inputs


def parse_models(text: str | Iterable[str]) -> tuple[str, ...]:
    """"pem,cslm,apollo" -> ("pem", "cslm", "apollo"); EvalError for an unknown name."""
    names = [n.strip().lower() for n in (text.split(",") if isinstance(text, str) else text) if n.strip()]
    unknown = [n for n in names if n not in MODELS]
    if unknown or not names:
        raise EvalError(f"unknown model(s) {unknown or names!r}: choose from {', '.join(MODELS)}")
    return tuple(dict.fromkeys(names))


def parse_seeds(text: str | Iterable[int]) -> tuple[int, ...]:
    """"42-46" -> (42, ..., 46); "42,44" -> (42, 44); EvalError otherwise."""
    if not isinstance(text, str):
        seeds = tuple(int(s) for s in text)
    else:
        seeds = ()
        for part in text.split(","):
            part = part.strip()
            if m := re.fullmatch(r"(\d+)\s*-\s*(\d+)", part):
                lo, hi = int(m.group(1)), int(m.group(2))
                if hi < lo:
                    raise EvalError(f"seed range {part!r} is empty")
                seeds += tuple(range(lo, hi + 1))
            elif part.isdigit():
                seeds += (int(part),)
            else:
                raise EvalError(f"bad seeds {text!r}: use a range like 42-46 or a list like 42,43")
    if not seeds:
        raise EvalError("no seed given")
    return tuple(dict.fromkeys(seeds))


def select_targets(scenarios: Mapping[str, Sequence[Scenario]], limit: int | None) -> dict[str, list[Scenario]]:
    """The scenarios of the first `limit` targets in profile-interleaved order (all when None)."""
    if limit is None:
        return {split: list(rows) for split, rows in scenarios.items()}
    if limit < 1:
        raise EvalError(f"limit must be at least 1, got {limit}")
    targets: dict[str, set[str]] = {}
    for rows in scenarios.values():
        for s in rows:
            targets.setdefault(s.profile_id, set()).add(s.target_arrangement_id)
    queues = [sorted(targets[p]) for p in sorted(targets)]
    order = [q[i] for i in range(max(map(len, queues), default=0)) for q in queues if i < len(q)]
    keep = set(order[:limit])
    return {split: [s for s in rows if s.target_arrangement_id in keep] for split, rows in scenarios.items()}


def surface_descriptions(dataset_dir: Path) -> dict[str, str]:
    """surface_id -> "kind, level, open|enclosed" from catalog/surfaces.parquet (empty if absent)."""
    path = Path(dataset_dir) / "catalog" / "surfaces.parquet"
    if not path.is_file():
        return {}
    t = pq.read_table(path, columns=["surface_id", "kind", "level", "enclosed"]).to_pylist()
    return {r["surface_id"]: f"{r['kind'].replace('_', ' ')}, {r['level']}, {'enclosed' if r['enclosed'] else 'open'}" for r in t}


def object_descriptions(dataset_dir: Path) -> dict[str, str]:
    """object_id -> its category (readable) from catalog/objects.parquet (empty if absent)."""
    path = Path(dataset_dir) / "catalog" / "objects.parquet"
    if not path.is_file():
        return {}
    t = pq.read_table(path, columns=["object_id", "category"]).to_pylist()
    return {r["object_id"]: str(r["category"]).replace("_", " ") for r in t}


def profile_names(dataset_dir: Path) -> dict[str, str]:
    path = Path(dataset_dir) / "profiles.parquet"
    if not path.is_file():
        return {}
    t = pq.read_table(path, columns=["id", "name"])
    return dict(zip(t.column("id").to_pylist(), t.column("name").to_pylist()))


# ---------------------------------------------------------------- PEM


@dataclass
class PEMRun:
    frame: pd.DataFrame  # predict_seeds: scenario_id, instance_id, surface_id, margin, probs, seed
    wall_s: float  # predict_seeds (training + prediction, every seed)
    t_forward: dict[str, float]  # scenario_id -> forward seconds (first seed's trained models)
    n_scenarios: int
    seeds: tuple[int, ...]

    @property
    def t_train_predict(self) -> float:
        """Training + prediction seconds per scenario and seed (amortised)."""
        return self.wall_s / (len(self.seeds) * self.n_scenarios) if self.n_scenarios else 0.0


def run_pem(scenarios: Sequence[Scenario], seeds: Sequence[int], config: pem_mod.PEMConfig | None = None) -> PEMRun:
    """PEM for every seed (pem.predict_seeds), plus its forward time: the first seed's models are
    trained once more (pem.train_models) and each problem's scenarios predicted alone, timed."""
    config = dataclasses.replace(config or pem_mod.PEMConfig(), seeds=tuple(seeds))
    problems = pem_mod.build_problems(scenarios)
    start = time.perf_counter()
    frame = pem_mod.predict_seeds(problems, config)
    wall = time.perf_counter() - start
    t_forward: dict[str, float] = {}
    for model in pem_mod.train_models(problems, config, config.seeds[0]):
        t0 = time.perf_counter()
        pem_mod.predict_one(model)
        share = (time.perf_counter() - t0) / len(model.problem.queries)
        t_forward.update({q.scenario_id: share for q in model.problem.queries})
    return PEMRun(frame, wall, t_forward, len(scenarios), tuple(seeds))


def pem_predictions(frame: pd.DataFrame, seed: int) -> dict[str, dict[str, str | None]]:
    rows = frame[frame["seed"] == seed]
    out: dict[str, dict[str, str | None]] = {}
    for sid, iid, surface in zip(rows["scenario_id"], rows["instance_id"], rows["surface_id"]):
        out.setdefault(sid, {})[iid] = surface
    return out


# ---------------------------------------------------------------- scoring


def score_model(
    scenarios: Mapping[str, Sequence[Scenario]],
    predictions: Mapping[str, Mapping[str, str | None]],
    *,
    label: str,
    dataset: str = "",
    variant: str = DEFAULT_REDUCED,
    names: Mapping[str, str] | None = None,
) -> ScoreReport:
    """Every scenario scored (a missing or None prediction is wrong), as a ScoreReport."""
    scores: list[ScenarioScore] = []
    missing = 0
    for split, rows in scenarios.items():
        for s in rows:
            predicted = predictions.get(s.scenario_id, {})
            missing += sum(predicted.get(a.instance_id) is None for a in s.actionable)
            scores.append(score_scenario(s, predicted, split))
    n = sum(len(rows) for rows in scenarios.values())
    return build_report(scores, predictions=label, dataset=dataset, variant=variant, allow_missing=True,
                        n_available=n, n_missing=missing, profile_names=names)


# ---------------------------------------------------------------- result


@dataclass
class EvalResult:
    out_dir: Path
    models: tuple[str, ...]
    seeds: tuple[int, ...]
    tau: float
    metrics: pd.DataFrame  # one row per (model, seed, scenario): METRIC_COLUMNS
    reports: dict[str, dict[int, ScoreReport]]  # model -> seed -> report
    summary: dict[str, object]  # what eval.json holds
    markdown: str
    files: list[Path] = field(default_factory=list)
    sweep: pd.DataFrame | None = None
    pem: PEMRun | None = None
    cslm: CSLMRun | None = None
    apollo: dict[int, ApolloRun] = field(default_factory=dict)

    @property
    def report_path(self) -> Path:
        return self.out_dir / "report.md"


# ---------------------------------------------------------------- the LLM part


async def _llm_runs(
    all_scenarios: list[Scenario],
    models: tuple[str, ...],
    pem: PEMRun | None,
    seeds: tuple[int, ...],
    tau: float,
    settings: LLMSettings,
    cache_path: Path,
    cslm_settings: CSLMSettings,
    prompts: PromptLibrary,
    surface_info: Mapping[str, str],
    object_info: Mapping[str, str],
    progress: bool,
) -> tuple[CSLMRun | None, dict[int, ApolloRun], dict[str, object]]:
    async with LLMClient.open(settings, cache_path) as client:
        cslm = CSLM(client, settings, cslm_settings, prompts, surface_info, object_info)
        cslm_run = None
        if "cslm" in models:
            plan = cslm.plan(all_scenarios)
            with progress_bar("CSLM", sum(plan.values()), client.stats.as_dict, progress) as advance:
                cslm.on_step = lambda record: advance(not record.ok)
                cslm_run = await run_cslm(cslm, all_scenarios)
            cslm.on_step = None
        apollo: dict[int, ApolloRun] = {}
        if "apollo" in models:
            assert pem is not None
            for seed in seeds:
                decisions = pem_decisions(pem.frame, seed)
                n_routed = sum(bool(routed_objects(s, decisions.get(s.scenario_id, {}), tau)) for s in all_scenarios)
                with progress_bar(f"APOLLO seed {seed}", n_routed, client.stats.as_dict, progress) as advance:

                    def done(r: ApolloScenario, advance=advance) -> None:
                        if r.routed:  # the bar counts the scenarios that ask the LLM
                            advance(r.placement is not None and not r.placement.ok)

                    apollo[seed] = await run_apollo(cslm, all_scenarios, decisions, seed=seed, tau=tau, on_scenario=done)
        info = {
            "model": client.endpoint.model or settings.model,
            "endpoint": client.endpoint.describe(),
            "client": client.stats.as_dict(),
            "steps": cslm.stats.as_dict(),  # CSLM and APOLLO together
            "temperature": {"rules": 0.0, "merge": 0.0, "place": settings.temperature
                            if cslm_settings.place_temperature is None else cslm_settings.place_temperature},
        }
        if cslm_run is not None:
            info["cslm"] = cslm_run.stats
        return cslm_run, apollo, info


# ---------------------------------------------------------------- entry point


def default_out_dir(dataset_dir: Path | str) -> Path:
    """`<dataset>.eval` beside the dataset folder (never inside it: the dataset is exported atomically)."""
    dataset_dir = Path(dataset_dir)
    return dataset_dir.parent / f"{dataset_dir.name}.eval"


def run_eval(
    dataset_dir: Path | str,
    models: Sequence[str] | str = MODELS,
    seeds: Sequence[int] | str = DEFAULT_SEEDS,
    variant: str = DEFAULT_REDUCED,
    limit: int | None = None,
    tau: float = DEFAULT_TAU,
    llm_settings: LLMSettings | None = None,
    cache_path: Path | str | None = None,
    out_dir: Path | str | None = None,
    progress: bool = True,
    *,
    cslm_settings: CSLMSettings = CSLMSettings(),
    pem_config: pem_mod.PEMConfig | None = None,
    prompts_dir: Path | str | None = None,
) -> EvalResult:
    """Evaluate `models` on `dataset_dir/scenarios/<variant>/`; write the files listed in the module
    docstring to `out_dir` (default: `<dataset_dir>.eval` beside the dataset) and return them."""
    dataset_dir = Path(dataset_dir)
    models, seeds = parse_models(models), parse_seeds(seeds)
    if not 0.0 <= tau:
        raise EvalError(f"tau must be >= 0, got {tau}")
    out = Path(out_dir) if out_dir is not None else default_out_dir(dataset_dir)
    needs_llm = "cslm" in models or "apollo" in models
    if needs_llm and (llm_settings is None or cache_path is None):
        raise EvalError("CSLM and APOLLO need llm_settings and cache_path (from the run config)")
    scenarios = select_targets(load_scenarios(dataset_dir, variant), limit)
    all_scenarios = [s for rows in scenarios.values() for s in rows]
    if not all_scenarios:
        raise EvalError(f"no scenario to evaluate in {dataset_dir} (variant {variant})")
    names = profile_names(dataset_dir)

    pem = run_pem(all_scenarios, seeds, pem_config) if ("pem" in models or "apollo" in models) else None
    cslm_run, apollo, llm_info = None, {}, {}
    if needs_llm:
        cslm_run, apollo, llm_info = asyncio.run(_llm_runs(
            all_scenarios, models, pem, seeds, tau, llm_settings, Path(cache_path), cslm_settings,  # type: ignore[arg-type]
            PromptLibrary(prompts_dir or PROMPTS_DIR), surface_descriptions(dataset_dir), object_descriptions(dataset_dir),
            progress,
        ))

    predictions: dict[str, dict[int, dict[str, dict[str, str | None]]]] = {}
    if "pem" in models and pem is not None:
        predictions["pem"] = {seed: pem_predictions(pem.frame, seed) for seed in seeds}
    if cslm_run is not None:
        fixed = {sid: p.predictions for sid, p in cslm_run.predictions.items()}
        predictions["cslm"] = {seed: fixed for seed in seeds}
    if apollo:
        predictions["apollo"] = {seed: run.predictions() for seed, run in apollo.items()}
    common = dict(dataset=str(dataset_dir), variant=variant, names=names)
    reports = {
        m: {seed: score_model(scenarios, preds, label=f"{LABELS[m]} seed {seed}", **common) for seed, preds in by_seed.items()}
        for m, by_seed in predictions.items()
    }

    swept = None
    if pem is not None and cslm_run is not None:
        swept = sweep(scenarios, pem.frame, {sid: p.predictions for sid, p in cslm_run.predictions.items()})

    metrics = _metrics_frame(reports, pem, cslm_run, apollo)
    runtime = runtime_summary(pem, cslm_run, apollo)
    summary = _summary(dataset_dir, variant, limit, models, seeds, tau, scenarios, pem, cslm_run, apollo, runtime,
                       llm_info, swept, reports)
    result = EvalResult(out, models, seeds, tau, metrics, reports, summary, "", sweep=swept, pem=pem, cslm=cslm_run,
                        apollo=apollo)
    result.files = _write(result, names)
    return result


# ---------------------------------------------------------------- frames and summaries


def _metrics_frame(reports, pem: PEMRun | None, cslm_run: CSLMRun | None, apollo: Mapping[int, ApolloRun]) -> pd.DataFrame:
    rows = []
    for model, by_seed in reports.items():
        for seed, report in by_seed.items():
            for s in report.scenarios:
                n_routed, t = 0, math.nan
                if model == "pem" and pem is not None:
                    t = pem.t_forward.get(s.scenario_id, math.nan)
                elif model == "cslm" and cslm_run is not None:
                    t = cslm_run.t_amortised[s.scenario_id]
                elif model == "apollo":
                    run = apollo[seed]
                    n_routed = len(run.scenarios[s.scenario_id].routed)
                    t = (pem.t_forward.get(s.scenario_id, 0.0) if pem else 0.0) + run.t_llm[s.scenario_id]
                rows.append({
                    "model": model, "seed": seed, "scenario_id": s.scenario_id, "split": s.split,
                    "profile_id": s.profile_id, "mode": s.mode, "tercile": s.complexity_tercile,
                    "pa_mix": s.pa_mix, "pa_place": s.pa_place, "pa_abs": s.pa_abs,
                    "n_actionable": s.n_actionable, "n_routed": n_routed, "t_s": t,
                })
    frame = pd.DataFrame(rows, columns=list(METRIC_COLUMNS))
    return frame.astype({"seed": "int64", "pa_mix": float, "pa_place": float, "pa_abs": float,
                         "n_actionable": "int64", "n_routed": "int64", "t_s": float})


def _mean_std(values: Iterable[float | None]) -> tuple[float | None, float | None]:
    v = [x for x in values if x is not None and not (isinstance(x, float) and math.isnan(x))]
    if not v:
        return None, None
    std = float(np.std(v, ddof=1)) if len(v) > 1 else 0.0
    return float(np.mean(v)), (std if std > 1e-12 else 0.0)  # identical seeds: no rounding noise


def runtime_summary(pem: PEMRun | None, cslm_run: CSLMRun | None, apollo: Mapping[int, ApolloRun]) -> dict[str, object]:
    """Per-case seconds (mean over scenarios; APOLLO mean +- std over seeds) and routing."""
    out: dict[str, object] = {}
    t_pem = float(np.mean(list(pem.t_forward.values()))) if pem and pem.t_forward else None
    t_cslm = float(np.mean(list(cslm_run.t_amortised.values()))) if cslm_run and cslm_run.t_amortised else None
    if pem is not None:
        out["pem_forward_s"] = t_pem
        out["pem_train_predict_s"] = pem.t_train_predict
        out["pem_wall_s"] = pem.wall_s
    if cslm_run is not None:
        out["cslm_s"] = t_cslm
        out["cslm_standalone_s"] = float(np.mean(list(cslm_run.t_standalone.values())))
        out["cslm_wall_s"] = cslm_run.wall_s
        out["cslm_wall_per_scenario_s"] = cslm_run.wall_s / len(cslm_run.predictions)
        requests = cslm_run.stats["requests"]
        out["cslm_requests_per_scenario"] = sum(requests.values()) / len(cslm_run.predictions)  # type: ignore[union-attr]
    if apollo:
        seeds = sorted(apollo)
        measured = [float(np.mean([(pem.t_forward.get(sid, 0.0) if pem else 0.0) + t for sid, t in apollo[s].t_llm.items()]))
                    for s in seeds]
        out["apollo_measured_s"] = _mean_std(measured)
        out["rho_obj"] = _mean_std([apollo[s].rho_obj for s in seeds])
        out["rho_scen"] = _mean_std([apollo[s].rho_scen for s in seeds])
        out["apollo_failed_objects"] = {s: apollo[s].failed_objects for s in seeds}
        if t_pem is not None and t_cslm is not None:
            out["apollo_estimated_s"] = _mean_std([estimated_time(t_pem, apollo[s].rho_obj, t_cslm) for s in seeds])
    return out


def _summary(dataset_dir, variant, limit, models, seeds, tau, scenarios, pem, cslm_run, apollo, runtime, llm_info,
             swept, reports) -> dict[str, object]:
    def triplets(report_by_seed: Mapping[int, ScoreReport]) -> dict[str, object]:
        return {str(seed): r.overall.to_dict() for seed, r in report_by_seed.items()}

    out: dict[str, object] = {
        "dataset": str(dataset_dir),
        "variant": variant,
        "limit_targets": limit,
        "models": list(models),
        "seeds": list(seeds),
        "tau": tau,
        "scenarios": {split: len(rows) for split, rows in scenarios.items()},
        "targets": len({s.target_arrangement_id for rows in scenarios.values() for s in rows}),
        "overall": {m: triplets(r) for m, r in reports.items()},
        "runtime": runtime,
    }
    if llm_info:
        out["llm"] = llm_info
    if cslm_run is not None:
        out["cslm_failed_scenarios"] = cslm_run.failed_scenarios
    if apollo:
        out["routing"] = {str(s): {"rho_obj": r.rho_obj, "rho_scen": r.rho_scen, "routed_objects": r.n_routed,
                                   "objects": r.n_objects, "failed_objects": r.failed_objects} for s, r in apollo.items()}
    if swept is not None:
        out["sweep_best_tau"] = best_tau(swept)
    return out


# ---------------------------------------------------------------- Markdown


def _fmt(mean: float | None, std: float | None, digits: int = 2) -> str:
    if mean is None:
        return "–"
    if not std:
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


def _cell(values: Iterable[float | None], digits: int = 2) -> str:
    return _fmt(*_mean_std(values), digits)


def _row(cells: Sequence[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def _header(cells: Sequence[str], text_last: bool = False) -> list[str]:
    align = [":--"] + ["--:"] * (len(cells) - 1)
    if text_last:
        align[-1] = ":--"
    return [_row(cells), _row(align)]


def _ordered(reports: Mapping[str, object]) -> list[str]:
    return [m for m in TABLE_ORDER if m in reports]


def _profiles(reports: Mapping[str, Mapping[int, ScoreReport]]) -> list[str]:
    present = {p for by_seed in reports.values() for r in by_seed.values() for p in r.by_profile}
    return [p for p in PROFILE_NAMES if p in present] + sorted(present - set(PROFILE_NAMES))


def _triplet_cells(by_seed: Mapping[int, ScoreReport], get: Callable[[ScoreReport], object]) -> str:
    parts = []
    for metric in METRICS:
        parts.append(_cell(getattr(get(r), metric) if get(r) is not None else None for r in by_seed.values()))
    return " \\| ".join(parts)


def table_iii(reports: Mapping[str, Mapping[int, ScoreReport]], names: Mapping[str, str]) -> str:
    """Per profile pa_mix, then the average triplet (profile-balanced), clean scenarios."""
    profiles = _profiles(reports)
    shown = {**PROFILE_NAMES, **names}
    lines = _header(["Model", *(shown.get(p, p) for p in profiles), "Average (mix \\| place \\| abs)"])
    for m in _ordered(reports):
        by_seed = reports[m]
        cells = [_cell(r.by_profile[p].pa_mix if p in r.by_profile else None for r in by_seed.values()) for p in profiles]
        lines.append(_row([LABELS[m], *cells, _triplet_cells(by_seed, lambda r: r.overall)]))
    return "\n".join(lines)


def table_iv(reports: Mapping[str, Mapping[int, ScoreReport]]) -> str:
    lines = _header(["Model", "Low", "Mid", "High"])
    for m in _ordered(reports):
        by_seed = reports[m]
        lines.append(_row([LABELS[m], *(_triplet_cells(by_seed, lambda r, t=t: r.by_tercile.get(t)) for t in TERCILES)]))
    return "\n".join(lines)


def table_v(reports: Mapping[str, Mapping[int, ScoreReport]]) -> str:
    header = ["Model"]
    for k, _, errors in MODE_PAIRS:
        e = errors.rsplit("err", 1)[1]
        header += [f"k={k} correct", f"k={k} errors ({e})", f"k={k} Δ"]
    lines = _header(header)
    for m in _ordered(reports):
        cells = []
        for _, correct, errors in MODE_PAIRS:
            c = [r.by_mode[correct].pa_mix if correct in r.by_mode else None for r in reports[m].values()]
            e = [r.by_mode[errors].pa_mix if errors in r.by_mode else None for r in reports[m].values()]
            d = [None if a is None or b is None else b - a for a, b in zip(c, e)]
            cells += [_cell(c, 3), _cell(e, 3), _cell(d, 3)]
        lines.append(_row([LABELS[m], *cells]))
    return "\n".join(lines)


def _seconds(value: float | None) -> str:
    if value is None:
        return "–"
    return f"{value:.3g}" if value >= 0.001 else f"{value:.2e}"


def _speedup(t_cslm: float | None, t: float | None) -> str:
    if not t_cslm or not t:
        return "–"
    x = t_cslm / t
    return f"{x / 1000:.1f}k×" if x >= 1000 else f"{x:.1f}×"


def table_runtime(runtime: Mapping[str, object]) -> str:
    """Per evaluated case (scenario) seconds and the speed-up relative to full CSLM reasoning."""
    t_cslm = runtime.get("cslm_s")
    lines = _header(["Model", "s / case", "speed-up vs CSLM", "what is timed"], text_last=True)

    def add(label: str, value: object, what: str) -> None:
        mean, std = value if isinstance(value, tuple) else (value, None)
        shown = _seconds(mean) + (f" ± {_seconds(std)}" if std else "")
        lines.append(_row([label, shown, _speedup(t_cslm, mean), what]))  # type: ignore[arg-type]

    if "cslm_s" in runtime:
        add("CSLM", runtime["cslm_s"], "LLM latency of its steps; shared rules/merge split among the scenarios using them")
        add("CSLM (standalone)", runtime["cslm_standalone_s"], "every step the scenario needs, in full (rules of each demonstration, merge, placement)")
    if "pem_forward_s" in runtime:
        add("PEM", runtime["pem_forward_s"], "forward prediction (trained models, first seed)")
        add("PEM (train + predict)", runtime["pem_train_predict_s"], "training from the history + prediction, per scenario and seed")
    if "apollo_estimated_s" in runtime:
        add("APOLLO (estimated)", runtime["apollo_estimated_s"], "t_PEM + rho_obj * t_CSLM")
    if "apollo_measured_s" in runtime:
        add("APOLLO (measured)", runtime["apollo_measured_s"], "t_PEM + LLM latency of the routed scenarios' steps")
    return "\n".join(lines)


def table_sweep(frame: pd.DataFrame, tau: float) -> str:
    summary = sweep_summary(frame)
    shown = set(SWEEP_SHOWN) | {round(tau, 2), best_tau(frame)}
    lines = _header(["tau", "pa_mix", "pa_place", "pa_abs", "rho_obj", "rho_scen"])
    for _, r in summary.iterrows():
        if not any(abs(r["tau"] - t) < 1e-9 for t in shown):
            continue
        cells = [_fmt(r[f"{m}_mean"], r[f"{m}_std"], 3) if not math.isnan(r[f"{m}_mean"]) else "–"
                 for m in (*METRICS, "rho_obj", "rho_scen")]
        label = f"{r['tau']:.2f}" + (" (all routed)" if r["tau"] > 1.0 else "")
        lines.append(_row([label, *cells]))
    return "\n".join(lines)


def _step_line(label: str, c: Mapping[str, Mapping[str, int]]) -> str:
    def counts(key: str) -> str:
        return ", ".join(f"{k.removeprefix('cslm_')} {v}" for k, v in c[key].items())

    return (f"{label}: steps {counts('steps')}; requests {counts('requests')} "
            f"(answered from the cache: {sum(c['cached'].values())}); re-prompts {sum(c['reprompts'].values())}; "
            f"failed steps {counts('failed')}; objects without an answer (counted wrong): {c['failed_objects']}.")


def render_markdown(result: EvalResult, names: Mapping[str, str], charts: Sequence[Path]) -> str:
    s = result.summary
    n = s["scenarios"]
    parts = [
        "# APOR evaluation: " + ", ".join(LABELS[m] for m in _ordered({m: 0 for m in result.models})),
        "",
        f"Dataset `{s['dataset']}`, variant {s['variant']}: {n.get('clean', 0)} clean and {n.get('errors', 0)} corrupted "
        f"scenarios of {s['targets']} target arrangements"
        + (f" (limit: the first {s['limit_targets']} targets, profile-interleaved)." if s["limit_targets"] else ".")
        + f" Seeds {', '.join(map(str, result.seeds))}; tau = {result.tau:g}.",
        "",
    ]
    llm = s.get("llm")
    if llm:
        parts += [f"LLM: model `{llm['model']}` via {llm['endpoint']}.", ""]  # type: ignore[index]
        if "cslm" in llm:  # type: ignore[operator]
            parts += [_step_line("CSLM", llm["cslm"]), ""]  # type: ignore[index]
        if result.apollo:
            parts += [_step_line("CSLM and APOLLO together", llm["steps"]), ""]  # type: ignore[index]
    parts += ["## Table III: by user profile (pa_mix; Average: pa_mix | pa_place | pa_abs), clean scenarios", "",
              table_iii(result.reports, names), ""]
    parts += ["## Table IV: by environment complexity tercile (pa_mix | pa_place | pa_abs), clean scenarios", "",
              table_iv(result.reports), ""]
    parts += ["## Table V: clean vs corrupted partial scenes (pa_mix; Δ = errors − correct)", "",
              table_v(result.reports), ""]
    rt = s["runtime"]
    parts += ["## Runtime per evaluated case", "", table_runtime(rt), ""]  # type: ignore[arg-type]
    if "rho_obj" in rt:  # type: ignore[operator]
        ro, rs = rt["rho_obj"], rt["rho_scen"]  # type: ignore[index]
        parts += [f"APOLLO routes {_fmt(ro[0] * 100, (ro[1] or 0) * 100, 1)} % of the actionable objects across "
                  f"{_fmt(rs[0] * 100, (rs[1] or 0) * 100, 1)} % of the scenarios (tau = {result.tau:g}, mean ± std over seeds).", ""]
    if "cslm_requests_per_scenario" in rt:  # type: ignore[operator]
        parts += [f"CSLM: {rt['cslm_requests_per_scenario']:.2f} LLM requests per scenario (rules and merges shared), "  # type: ignore[index]
                  f"{rt['cslm_wall_per_scenario_s']:.3g} s wall time per scenario in this run "  # type: ignore[index]
                  "(cache hits cost no wall time; the table uses request latencies).", ""]
    if result.sweep is not None:
        parts += ["## Offline tau sweep (fixed PEM and CSLM predictions, no LLM call)", "",
                  f"Best mean pa_mix at tau = {best_tau(result.sweep):.2f}. A routed object takes CSLM's answer from its "
                  "full-scenario placement (an approximation of asking about the routed objects only).", "",
                  table_sweep(result.sweep, result.tau), ""]
    if charts:
        parts += ["## Charts", ""] + [f"![{p.stem}]({p.relative_to(result.out_dir).as_posix()})" for p in charts] + [""]
    parts += [
        "## Notes", "",
        "- Metrics are scene-level macro averages, then the unweighted mean over profiles (eval.metrics); "
        "cells are mean ± sample std over seeds (no ± when every seed agrees).",
        "- CSLM runs once; its predictions are fixed across seeds, as in the paper. A CSLM placement that still fails "
        "after its re-prompts leaves its objects without a prediction: they count as wrong.",
        "- Tables III and IV use the clean scenarios; Table V pairs placed{k}_correct with placed{k}_err{e} (both files).",
        "- Runtime: see the module docstring of apor.eval.report for how shared LLM steps are attributed. The "
        "estimate t_PEM + rho_obj t_CSLM scales CSLM's time by the share of routed objects; the measured APOLLO time "
        "charges what its routed scenarios need (the summaries of their histories and one placement call each), "
        "which does not shrink with the number of objects routed, so it can be well above the estimate.",
    ]
    if llm and "temperature" in llm:  # type: ignore[operator]
        temps = llm["temperature"]  # type: ignore[index]
        parts.append(f"- Sampling: rules and merge at temperature {temps['rules']:g}, placement at {temps['place']:g} "
                     "(the paper used 0 for rule extraction and 1 for the summary and placement prompts).")
    parts.append("")
    return "\n".join(parts)


# ---------------------------------------------------------------- charts


def _pyplot():
    """matplotlib's pyplot on the Agg backend, or None when matplotlib (extra `report`) is absent."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    return plt


def profile_chart(reports: Mapping[str, Mapping[int, ScoreReport]], names: Mapping[str, str], path: Path) -> Path | None:
    """Grouped bars: pa_mix per profile and model, error bars = std over seeds."""
    plt = _pyplot()
    profiles, models = _profiles(reports), _ordered(reports)
    if plt is None or not profiles or not models:
        return None
    fig, ax = plt.subplots(figsize=(max(6.0, 1.1 * len(profiles) + 2), 4.0), dpi=120)
    width = 0.8 / len(models)
    x = np.arange(len(profiles))
    for j, m in enumerate(models):
        stats = [_mean_std(r.by_profile[p].pa_mix if p in r.by_profile else None for r in reports[m].values()) for p in profiles]
        means = [v[0] if v[0] is not None else 0.0 for v in stats]
        errs = [v[1] or 0.0 for v in stats]
        ax.bar(x + (j - (len(models) - 1) / 2) * width, means, width, yerr=errs, capsize=3, label=LABELS[m])
    shown = {**PROFILE_NAMES, **names}
    ax.set_xticks(x, [shown.get(p, p) for p in profiles], rotation=30, ha="right")
    ax.set_ylabel("pa_mix (clean scenarios)")
    ax.set_ylim(0, 1)
    ax.set_title("APOR: pa_mix by user profile (mean ± std over seeds)")
    ax.legend()
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def sweep_chart(frame: pd.DataFrame, tau: float, path: Path) -> Path | None:
    """pa_mix, pa_place, pa_abs against tau (mean over seeds), rho_obj on the right axis."""
    plt = _pyplot()
    if plt is None or frame.empty:
        return None
    summary = sweep_summary(frame)
    summary = summary[summary["tau"] <= 1.0]
    fig, ax = plt.subplots(figsize=(7.0, 4.0), dpi=120)
    for m in METRICS:
        ax.plot(summary["tau"], summary[f"{m}_mean"], label=m)
    ax.axvline(tau, color="grey", linestyle="--", linewidth=1, label=f"tau = {tau:g}")
    ax.set_xlabel("tau (route objects with PEM margin < tau)")
    ax.set_ylabel("accuracy (clean scenarios)")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax2 = ax.twinx()
    ax2.plot(summary["tau"], summary["rho_obj_mean"], color="black", linestyle=":", label="rho_obj (right)")
    ax2.set_ylabel("fraction of objects routed")
    ax2.set_ylim(0, 1)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, loc="upper left", fontsize=8)
    ax.set_title("APOLLO offline tau sweep (fixed PEM and CSLM predictions)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def _charts(result: EvalResult, names: Mapping[str, str]) -> list[Path]:
    charts = [profile_chart(result.reports, names, result.out_dir / "charts" / "pa_mix_by_profile.png")]
    if result.sweep is not None:
        charts.append(sweep_chart(result.sweep, result.tau, result.out_dir / "charts" / "tau_sweep.png"))
    return [c for c in charts if c is not None]


# ---------------------------------------------------------------- files


def _table(frame: pd.DataFrame) -> pa.Table:
    return pa.Table.from_pandas(frame.reset_index(drop=True), preserve_index=False)


def _write(result: EvalResult, names: Mapping[str, str]) -> list[Path]:
    out = result.out_dir
    out.mkdir(parents=True, exist_ok=True)
    files = []

    def parquet(frame: pd.DataFrame, rel: str) -> None:
        write_parquet(_table(frame), out / rel)
        files.append(out / rel)

    parquet(result.metrics, "metrics.parquet")
    if result.pem is not None and "pem" in result.models:
        for seed in result.seeds:
            parquet(result.pem.frame[result.pem.frame["seed"] == seed], f"predictions/pem-seed{seed}.parquet")
    if result.cslm is not None:
        rows = [{"scenario_id": sid, "instance_id": iid, "surface_id": surface}
                for sid, p in result.cslm.predictions.items() for iid, surface in p.predictions.items() if surface is not None]
        parquet(pd.DataFrame(rows, columns=["scenario_id", "instance_id", "surface_id"]), "predictions/cslm.parquet")
    for seed, run in result.apollo.items():
        rows = [{"scenario_id": sid, "instance_id": iid, "surface_id": surface, "routed": iid in s.routed, "seed": seed}
                for sid, s in run.scenarios.items() for iid, surface in s.predictions.items() if surface is not None]
        parquet(pd.DataFrame(rows, columns=["scenario_id", "instance_id", "surface_id", "routed", "seed"]),
                f"predictions/apollo-seed{seed}.parquet")
    if result.sweep is not None:
        parquet(result.sweep, "sweep.parquet")
    charts = _charts(result, names)
    files += charts
    result.markdown = render_markdown(result, names, charts)
    write_text(result.markdown, out / "report.md")
    write_json(_jsonable(result.summary), out / "eval.json")
    files += [out / "report.md", out / "eval.json"]
    return files


def _jsonable(value: object) -> object:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, float) and math.isnan(value):
        return None
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    return value


# ---------------------------------------------------------------- the sweep alone


@dataclass
class SweepResult:
    frame: pd.DataFrame
    best_tau: float
    markdown: str
    files: list[Path]


def run_sweep(
    dataset_dir: Path | str,
    out_dir: Path | str,
    variant: str = DEFAULT_REDUCED,
    tau: float = DEFAULT_TAU,
    taus: Iterable[float] | None = None,
) -> SweepResult:
    """The offline tau sweep from a previous `run_eval`'s predictions in `out_dir`
    (predictions/pem-seed*.parquet and predictions/cslm.parquet): no LLM client, no request.
    Writes sweep.parquet, sweep.md and charts/tau_sweep.png (when matplotlib imports)."""
    out = Path(out_dir)
    pem_files = sorted((out / "predictions").glob("pem-seed*.parquet"))
    cslm_file = out / "predictions" / "cslm.parquet"
    if not pem_files or not cslm_file.is_file():
        raise EvalError(f"{out}: no PEM and CSLM predictions to sweep (run `apor eval --models pem,cslm` with --out {out} first)")
    pem_frame = pd.concat([pd.read_parquet(p) for p in pem_files], ignore_index=True)
    cslm_frame = pd.read_parquet(cslm_file)
    cslm_predictions: dict[str, dict[str, str | None]] = {}
    for sid, iid, surface in zip(cslm_frame["scenario_id"], cslm_frame["instance_id"], cslm_frame["surface_id"]):
        cslm_predictions.setdefault(sid, {})[iid] = surface
    named = set(pem_frame["scenario_id"])
    scenarios = {split: [s for s in rows if s.scenario_id in named] for split, rows in load_scenarios(dataset_dir, variant).items()}
    if sum(map(len, scenarios.values())) != len(named):
        raise InputError(pem_files[0], "scenario_id", f"predictions name scenarios that {dataset_dir} (variant {variant}) lacks")
    frame = sweep(scenarios, pem_frame, cslm_predictions, *(() if taus is None else (taus,)))
    best = best_tau(frame)
    write_parquet(_table(frame), out / "sweep.parquet")
    markdown = "\n".join([
        "# APOLLO offline tau sweep", "",
        f"From {len(pem_files)} PEM seed(s) and CSLM's full-scenario answers in `{out / 'predictions'}`; no LLM call. "
        f"Best mean pa_mix at tau = {best:.2f}.", "", table_sweep(frame, tau), "",
    ])
    write_text(markdown, out / "sweep.md")
    files = [out / "sweep.parquet", out / "sweep.md"]
    chart = sweep_chart(frame, tau, out / "charts" / "tau_sweep.png")
    if chart is not None:
        files.append(chart)
    return SweepResult(frame, best, markdown, files)


__all__ = [
    "DEFAULT_SEEDS",
    "LABELS",
    "METRIC_COLUMNS",
    "MODELS",
    "EvalError",
    "EvalResult",
    "PEMRun",
    "SweepResult",
    "default_out_dir",
    "parse_models",
    "parse_seeds",
    "render_markdown",
    "run_eval",
    "run_pem",
    "run_sweep",
    "runtime_summary",
    "score_model",
    "select_targets",
    "table_iii",
    "table_iv",
    "table_runtime",
    "table_sweep",
    "table_v",
]
