"""The one table renderer of `apor score` and `apor eval`, numbered as in the paper: Table II
(PARSEC's environment groups, on a PARSEC dataset), III (per profile), IV (runtime), V
(complexity terciles), VI (correct vs corrupted partial scenes); then PARSEC's metrics (SED, IPC,
IGO, placement accuracy) and the accuracy on objects seen and unseen in the history.

Every table takes `runs`: label -> the ScoreReports of that model, one per seed; a cell is the
mean ± sample std over them (no ± when they agree), so a single predictions file is a list of
one and prints plain values.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence

import pandas as pd

from apor.eval.apollo import best_tau, sweep_summary
from apor.eval.metrics import METRICS, Triplet
from apor.eval.models.apollo import percent
from apor.eval.models.base import RuntimeRow, mean_std
from apor.eval.parsec_metrics import PARSEC_METRICS
from apor.eval.score import ScoreReport
from apor.paper import PROFILE_NAMES
from apor.parsec.instances import GROUP_TERCILE, GROUPS
from apor.schema import MODE_PAIRS, TERCILES

Runs = Mapping[str, Sequence[ScoreReport]]
SWEEP_SHOWN: tuple[float, ...] = (0.0, 0.01, 0.02, 0.05, 0.1, 0.15, 0.2, 0.3, 0.5, 1.0, 1.01)
#: Table II's last column: the mean over every scenario of the groups (scene-weighted), as the paper's.
TABLE_II_AVERAGE = "Average"
TABLE_II_COLUMNS: tuple[str, ...] = (*GROUPS, TABLE_II_AVERAGE)


def fmt(mean: float | None, std: float | None = None, digits: int = 2) -> str:
    if mean is None:
        return "–"
    if not std:
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


def cell(values: Iterable[float | None], digits: int = 2) -> str:
    return fmt(*mean_std(list(values)), digits)


def row(cells: Sequence[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def header(cells: Sequence[str], text_last: bool = False) -> list[str]:
    align = [":--"] + ["--:"] * (len(cells) - 1)
    if text_last:
        align[-1] = ":--"
    return [row(cells), row(align)]


def _triplet_cells(reports: Sequence[ScoreReport], get: Callable[[ScoreReport], Triplet | None]) -> str:
    return " \\| ".join(
        cell((getattr(get(r), metric) if get(r) is not None else None) for r in reports) for metric in METRICS
    )


def profiles_of(runs: Runs) -> list[str]:
    present = {p for reports in runs.values() for r in reports for p in r.by_profile}
    return [p for p in PROFILE_NAMES if p in present] + sorted(present - set(PROFILE_NAMES))


def display_names(runs: Runs) -> dict[str, str]:
    return {**PROFILE_NAMES, **{k: v for reports in runs.values() for r in reports for k, v in r.profile_names.items()}}


def table_iii(runs: Runs) -> str:
    """Per profile pa_mix, then the average triplet (profile-balanced), clean scenarios."""
    profiles, names = profiles_of(runs), display_names(runs)
    lines = header(["Model", *(names.get(p, p) for p in profiles), "Average (mix \\| place \\| abs)"])
    for label, reports in runs.items():
        cells = [cell(r.by_profile[p].pa_mix if p in r.by_profile else None for r in reports) for p in profiles]
        lines.append(row([label, *cells, _triplet_cells(reports, lambda r: r.overall)]))
    return "\n".join(lines)


def _seconds(value: float | None) -> str:
    if value is None:
        return "–"
    return f"{value:.3g}" if value >= 0.001 else f"{value:.2e}"


def _speedup(reference: float | None, t: float | None) -> str:
    if not reference or not t:
        return "–"
    x = reference / t
    return f"{x / 1000:.1f}k×" if x >= 1000 else f"{x:.1f}×"


def table_ii_figures(report: ScoreReport) -> dict[str, float | None]:
    """One seed's Table II row: PARSEC's placement accuracy averaged over the clean scenarios of
    each environment group (a PARSEC scenario's complexity_tercile: apor.parsec.instances), and
    over all of them (TABLE_II_AVERAGE: scene-weighted, not the mean of the groups); None for a
    group without a scenario."""
    group_of = {tercile: group for group, tercile in GROUP_TERCILE.items()}
    values: dict[str, list[float]] = {column: [] for column in TABLE_II_COLUMNS}
    for s in report.scenarios:
        if s.split != "clean" or s.parsec is None or s.complexity_tercile not in group_of:
            continue
        values[group_of[s.complexity_tercile]].append(s.parsec.placement_accuracy)
        values[TABLE_II_AVERAGE].append(s.parsec.placement_accuracy)
    return {column: (sum(v) / len(v) if v else None) for column, v in values.items()}


def table_ii_scenes(report: ScoreReport) -> dict[str, int]:
    """How many clean scenarios each Table II column averages (the same for every seed)."""
    terciles = [s.complexity_tercile for s in report.scenarios if s.split == "clean"]
    counts = {group: terciles.count(tercile) for group, tercile in GROUP_TERCILE.items()}
    return {**counts, TABLE_II_AVERAGE: sum(counts.values())}


def table_ii(runs: Runs) -> str:
    """PARSEC's placement accuracy per environment group (U-1D, U-2D, Non-Uniform) and its
    scene-weighted Average, clean scenarios."""
    lines = header(["Model", *TABLE_II_COLUMNS])
    for label, reports in runs.items():
        figures = [table_ii_figures(r) for r in reports]
        lines.append(row([label, *(cell(f[column] for f in figures) for column in TABLE_II_COLUMNS)]))
    return "\n".join(lines)


def routed_share(label: str, rho_obj: Sequence[float], rho_scen: Sequence[float]) -> str:
    """The line under Table II for a routing model: its routed share of objects and of scenes."""
    return (f"{label} routes {percent(mean_std(list(rho_obj)))} % of the objects and "
            f"{percent(mean_std(list(rho_scen)))} % of the scenes to CSLM (mean ± std over seeds).")


def table_iv(rows: Sequence[RuntimeRow], reference_key: str = "cslm_s") -> str:
    """Seconds per evaluated case (scenario) and the speed-up relative to full CSLM reasoning."""
    reference = next((r.mean for r in rows if r.key == reference_key), None)
    lines = header(["Model", "s / case", "speed-up vs CSLM", "what is timed"], text_last=True)
    for r in rows:
        shown = _seconds(r.mean) + (f" ± {_seconds(r.std)}" if r.std else "")
        lines.append(row([r.label, shown, _speedup(reference, r.mean), r.what]))
    return "\n".join(lines)


def table_v(runs: Runs) -> str:
    """The triplet per environment complexity tercile, clean scenarios."""
    lines = header(["Model", *(t.capitalize() for t in TERCILES)])
    for label, reports in runs.items():
        lines.append(row([label, *(_triplet_cells(reports, lambda r, t=t: r.by_tercile.get(t)) for t in TERCILES)]))
    return "\n".join(lines)


def table_vi(runs: Runs) -> str:
    """pa_mix of placed{k}_correct next to its corrupted pair placed{k}_err{e}; Δ = errors − correct."""
    cols = ["Model"]
    for k, _, errors in MODE_PAIRS:
        e = errors.rsplit("err", 1)[1]
        cols += [f"k={k} correct", f"k={k} errors ({e})", f"k={k} Δ"]
    lines = header(cols)
    for label, reports in runs.items():
        cells = []
        for _, correct, errors in MODE_PAIRS:
            c = [r.by_mode[correct].pa_mix if correct in r.by_mode else None for r in reports]
            e = [r.by_mode[errors].pa_mix if errors in r.by_mode else None for r in reports]
            d = [None if a is None or b is None else b - a for a, b in zip(c, e)]
            cells += [cell(c, 3), cell(e, 3), cell(d, 3)]
        lines.append(row([label, *cells]))
    return "\n".join(lines)


def table_parsec(runs: Runs) -> str:
    """PARSEC's metrics, clean scenarios: per scenario, mean per profile, unweighted mean over profiles."""
    lines = header(["Model", "SED", "IPC", "IGO", "placement accuracy"])
    for label, reports in runs.items():
        lines.append(row([label, *(cell(r.parsec_overall[m] for r in reports) for m in PARSEC_METRICS)]))
    return "\n".join(lines)


def table_history(runs: Runs) -> str:
    """Accuracy on the actionable objects seen / unseen in the scenario's history, pooled over the
    clean scenarios' objects (how many in parentheses: the same for every seed)."""
    lines = header(["Model", "seen in the history", "unseen"])
    for label, reports in runs.items():
        cells = [f"{cell(r.history[kind]['accuracy'] for r in reports)} ({reports[0].history[kind]['objects']:,} objects)"
                 for kind in ("seen", "unseen")]
        lines.append(row([label, *cells]))
    return "\n".join(lines)


def profile_detail(report: ScoreReport) -> str:
    names = {**PROFILE_NAMES, **report.profile_names}
    lines = header(["Profile", "scenarios", "pa_mix", "pa_place", "pa_abs"])
    for p in profiles_of({"": [report]}):
        t = report.by_profile[p]
        lines.append(row([names.get(p, p), str(report.n_by_profile[p]), fmt(t.pa_mix), fmt(t.pa_place), fmt(t.pa_abs)]))
    return "\n".join(lines)


def mode_detail(report: ScoreReport) -> str:
    lines = header(["Mode", "scenarios", "pa_mix", "pa_place", "pa_abs"])
    for mode, t in report.by_mode.items():
        lines.append(row([mode, str(report.n_by_mode[mode]), *(fmt(v, digits=3) for v in (t.pa_mix, t.pa_place, t.pa_abs))]))
    return "\n".join(lines)


def table_sweep(frame: pd.DataFrame, tau: float) -> str:
    summary = sweep_summary(frame)
    shown = set(SWEEP_SHOWN) | {round(tau, 2), best_tau(frame)}
    lines = header(["tau", "pa_mix", "pa_place", "pa_abs", "rho_obj", "rho_scen"])
    for _, r in summary.iterrows():
        if not any(abs(r["tau"] - t) < 1e-9 for t in shown):
            continue
        cells = [fmt(r[f"{m}_mean"], r[f"{m}_std"], 3) if not math.isnan(r[f"{m}_mean"]) else "–"
                 for m in (*METRICS, "rho_obj", "rho_scen")]
        label = f"{r['tau']:.2f}" + (" (all routed)" if r["tau"] > 1.0 else "")
        lines.append(row([label, *cells]))
    return "\n".join(lines)
