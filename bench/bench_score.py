"""`apor score` in bounded memory: the columnar scorer against the pure-Python reference, in one run.

Builds the paper-scale dataset (configs/apor.yaml: 3 users per profile, 900 arrangements) and a
10x one (30 users per profile, 9,000 arrangements) end to end with `apor run`'s code against the
rule-following test server of tests/support/simulated_users.py on 127.0.0.1 (about 2 minutes at 10x),
once: a dataset already in --workdir is reused. For each it writes the majority model's
predictions for every reduced scenario (clean and corrupted), then scores them in child
processes, one at a time:

    reference   score_predictions(..., reference=True): today's scorer, every scenario row a
                pydantic Scenario, the pure-Python metrics per scenario (eval.metrics,
                eval.parsec_metrics), the Markdown report rendered as `apor score` renders it
    columnar    `apor score PREDICTIONS --dataset DATASET --json FILE` (eval.columnar: DuckDB
                over the Parquet files)

and prints each one's peak RSS (os.wait4's rusage of that child) and wall time, their ratios
(columnar / reference), and checks that both give the same figures (the JSON summaries, to
1e-12). Targets (issue 21): at 10x at most 1.0 GB and 0.3x the reference's time; at 1x no worse.
Then the slope of the columnar peak between 1x and 10x, and the scale at which it would reach
24 GB. The machine may be shared: say so with the figures.

    .venv/bin/python bench/bench_score.py [--workdir DIR] [--scales 1,10] [--repeat 1]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd
import pyarrow.parquet as pq

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from support.project_copy import copy_project  # noqa: E402
from support.simulated_users import faithful_server  # noqa: E402

from apor.config import load_config  # noqa: E402
from apor.dataset import SPLITS, DatasetLayout, row_to_record  # noqa: E402
from apor.eval.models.majority import majority_answers  # noqa: E402
from apor.models import Scenario  # noqa: E402
from apor.runner import run_all  # noqa: E402

PAPER_USERS_PER_PROFILE = 3
MACHINE_BYTES = 24 * 1024**3
#: The reference path in a child process, doing what `apor score --json` does with today's scorer.
REFERENCE_CHILD = """
import sys
from pathlib import Path
from apor.eval.report.documents import score_markdown
from apor.eval.score import score_predictions
report = score_predictions(sys.argv[1], sys.argv[2], reference=True)
sys.stdout.write(score_markdown(report))
Path(sys.argv[3]).write_text(report.to_json())
"""


def build_dataset(workdir: Path, scale: int) -> Path:
    """The dataset at `scale` x paper scale under `workdir` (generated once, then reused)."""
    project = workdir / f"project-{scale}x"
    done = project / "built"
    if done.is_file():
        return Path(done.read_text())
    if project.exists():
        raise SystemExit(f"{project}: a half-built dataset from an interrupted run; remove it and run again")
    copy_project(project)
    config_path = project / "configs" / "apor.yaml"
    text = config_path.read_text().replace(f"users_per_profile: {PAPER_USERS_PER_PROFILE}",
                                           f"users_per_profile: {PAPER_USERS_PER_PROFILE * scale}")
    config_path.write_text(text + "llm:\n  dialect: json_schema\n")  # the preset has no llm: section
    with faithful_server() as server:
        os.environ.update(APOR_LLM_URL=server.url, APOR_LLM_MODEL=server.model)
        os.environ.pop("APOR_LLM_API_KEY", None)
        started = time.perf_counter()
        dataset = run_all(load_config(config_path), progress=False).path
        print(f"{scale}x dataset generated and exported in {time.perf_counter() - started:.0f} s: {dataset}", flush=True)
    done.write_text(str(dataset))
    return dataset


def majority_predictions(dataset: Path) -> Path:
    """The majority model's answers for every reduced scenario, read batch by batch (bounded memory)."""
    layout = DatasetLayout.discover(dataset)
    out = dataset.parent / f"{dataset.name}-majority.parquet"
    if out.is_file():
        return out
    rows: list[tuple[str, str, str]] = []
    for split in SPLITS:
        with pq.ParquetFile(layout.scenarios(layout.reduced_variant, split)) as file:
            for batch in file.iter_batches(batch_size=1_000, columns=list(Scenario.model_fields)):
                for row in batch.to_pylist():
                    scenario = row_to_record(row, Scenario)
                    rows.extend((scenario.scenario_id, iid, surface) for iid, surface in majority_answers(scenario))
    pd.DataFrame(rows, columns=["scenario_id", "instance_id", "surface_id"]).to_parquet(out, index=False)
    return out


def measured(command: list[str], logs: Path, *, env: dict[str, str] | None = None,
             cwd: Path | None = None) -> tuple[float, int]:
    """(wall seconds, peak RSS bytes) of one child process (in `cwd`, with `env` when given):
    os.wait4 reaps it and returns its own rusage (its output goes to files, so nothing else waits
    for it first)."""
    started = time.perf_counter()
    with open(logs / "stdout", "w") as out, open(logs / "stderr", "w") as err:
        child = subprocess.Popen(command, stdout=out, stderr=err, env=env, cwd=cwd)
        _, status, usage = os.wait4(child.pid, 0)
    wall = time.perf_counter() - started
    child.returncode = os.waitstatus_to_exitcode(status)
    if child.returncode != 0:
        raise SystemExit(f"{' '.join(command[:4])} ... failed ({child.returncode}):\n{(logs / 'stderr').read_text()}")
    return wall, usage.ru_maxrss * 1024


def same_figures(a: object, b: object, path: str = "") -> list[str]:
    """Where two JSON summaries differ (numbers to 1e-12; the predictions path is left out)."""
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            return [f"{path}: keys {sorted(set(a) ^ set(b))}"]
        return [d for k in a if k != "predictions" for d in same_figures(a[k], b[k], f"{path}.{k}")]
    if isinstance(a, list) and isinstance(b, list):
        return [f"{path}: lengths"] if len(a) != len(b) else [d for i, (x, y) in enumerate(zip(a, b)) for d in same_figures(x, y, f"{path}[{i}]")]
    if isinstance(a, float) or isinstance(b, float):
        return [] if a is not None and b is not None and math.isclose(a, b, rel_tol=0, abs_tol=1e-12) else [f"{path}: {a} != {b}"]
    return [] if a == b else [f"{path}: {a!r} != {b!r}"]


def bench_scale(workdir: Path, scale: int, repeat: int) -> dict[str, tuple[float, int]]:
    dataset = build_dataset(workdir, scale)
    predictions = majority_predictions(dataset)
    layout = DatasetLayout.discover(dataset)
    n = {split: pq.ParquetFile(layout.scenarios(layout.reduced_variant, split)).metadata.num_rows for split in SPLITS}
    parquet_mb = sum(layout.scenarios(layout.reduced_variant, s).stat().st_size for s in SPLITS) / 1e6
    print(f"\n{scale}x: {n['clean']:,} clean + {n['errors']:,} corrupted scenarios ({parquet_mb:.0f} MB of scenario "
          f"Parquet), {pq.ParquetFile(predictions).metadata.num_rows:,} majority prediction rows", flush=True)
    commands = {
        "reference": [sys.executable, "-c", REFERENCE_CHILD, str(dataset), str(predictions), str(workdir / "reference.json")],
        "columnar": [sys.executable, "-m", "apor", "score", str(predictions), "--dataset", str(dataset),
                     "--json", str(workdir / "columnar.json")],
    }
    results: dict[str, tuple[float, int]] = {}
    for name, command in commands.items():
        runs = [measured(command, workdir) for _ in range(repeat)]
        wall, peak = min(r[0] for r in runs), max(r[1] for r in runs)
        results[name] = (wall, peak)
        print(f"  {name:9s}  {wall:6.1f} s  {peak / 1e9:5.2f} GB peak RSS", flush=True)
    differences = same_figures(json.loads((workdir / "reference.json").read_text()),
                               json.loads((workdir / "columnar.json").read_text()))
    if differences:
        raise SystemExit(f"the two scorers disagree at {scale}x: {differences[:5]}")
    (ref_s, ref_peak), (col_s, col_peak) = results["reference"], results["columnar"]
    print(f"  ratio columnar / reference: time {col_s / ref_s:.2f}x, peak {col_peak / ref_peak:.2f}x "
          f"(same figures to 1e-12)", flush=True)
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workdir", type=Path, help="where the datasets are built and kept (default: a temporary folder)")
    parser.add_argument("--scales", default="1,10", help="comma-separated multiples of the paper scale")
    parser.add_argument("--repeat", type=int, default=1, help="runs per scorer (best time, highest peak)")
    args = parser.parse_args()
    scales = sorted({int(s) for s in args.scales.split(",")})
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="apor-bench-score-") as tmp:
        workdir = (args.workdir or Path(tmp)).resolve()
        workdir.mkdir(parents=True, exist_ok=True)
        results = {scale: bench_scale(workdir, scale, args.repeat) for scale in scales}
    print(f"\nload average at start {load:.1f} on {os.cpu_count()} cores, {os.getloadavg()[0]:.1f} at the end")
    print_slopes(results, ("reference", "columnar"))


def print_slopes(results: dict[int, dict[str, tuple[float, int]]], names: tuple[str, ...]) -> None:
    """For each of `names`, the growth of its peak between the lowest and the highest scale
    measured (scale -> name -> (seconds, peak bytes)), and the scale at which it reaches 24 GB."""
    scales = sorted(results)
    if len(scales) < 2:
        return
    low, high = scales[0], scales[-1]
    for name in names:
        slope = (results[high][name][1] - results[low][name][1]) / (high - low)
        base = results[low][name][1] - slope * low
        fits = (MACHINE_BYTES - base) / slope if slope > 0 else math.inf
        print(f"{name}: peak grows {slope / 1e6:.0f} MB per paper-scale unit; 24 GB holds about {fits:,.0f}x")


if __name__ == "__main__":
    main()
