"""The report's charts (PNG, matplotlib on the Agg backend; none when the `report` extra is absent)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from apor.eval.apollo import sweep_summary
from apor.eval.metrics import METRICS
from apor.eval.models.base import mean_std
from apor.eval.report.tables import Runs, display_names, profiles_of


def _pyplot():
    """matplotlib's pyplot on the Agg backend, or None when matplotlib (extra `report`) is absent."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    return plt


def profile_chart(runs: Runs, path: Path) -> Path | None:
    """Grouped bars: pa_mix per profile and model, error bars = std over seeds."""
    plt = _pyplot()
    profiles, labels = profiles_of(runs), list(runs)
    if plt is None or not profiles or not labels:
        return None
    fig, ax = plt.subplots(figsize=(max(6.0, 1.1 * len(profiles) + 2), 4.0), dpi=120)
    width = 0.8 / len(labels)
    x = np.arange(len(profiles))
    for j, label in enumerate(labels):
        stats = [mean_std([r.by_profile[p].pa_mix if p in r.by_profile else None for r in runs[label]]) for p in profiles]
        means = [v[0] if v[0] is not None else 0.0 for v in stats]
        errs = [v[1] or 0.0 for v in stats]
        ax.bar(x + (j - (len(labels) - 1) / 2) * width, means, width, yerr=errs, capsize=3, label=label)
    shown = display_names(runs)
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
