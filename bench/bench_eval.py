"""`apor eval --models majority,random` in bounded memory: today's code against the streamed eval, in one run.

Uses the datasets bench/bench_score.py builds (paper scale and 10x, with the rule-following test
server; reused from --workdir when already there). For each scale it runs, in child processes one
at a time, from the dataset's project folder (so both read the same configs/eval.yaml: seeds 42-46):

    base   `apor eval --dataset D --models majority,random --out DIR --no-progress` with today's
           code: a git worktree of --base (default 12bb8a8, the commit before the streamed eval)
           on PYTHONPATH, the same .venv python; every scenario a pydantic record, each run
           scored on its own
    new    the same command with this checkout's code (eval.stream: batches of light rows, one
           scoring pass for every run)

and prints each one's peak RSS (os.wait4's rusage of that child) and wall time, their ratios
(new / base), and checks that both wrote the same figures: eval.json (runtime left out) to 1e-12,
metrics.parquet row for row (t_s left out) and every predictions file's rows. Targets (issue 21):
at 10x at most 1.0 GB and 0.3x the base's time; at 1x no worse. Then the slope of the new peak
between the scales and the size at which it would reach 24 GB. The machine may be shared: the
load average is printed with the figures.

    .venv/bin/python bench/bench_eval.py [--workdir DIR] [--scales 1,10] [--base 12bb8a8] [--base-tree DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pyarrow.parquet as pq

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

from bench_score import build_dataset, measured, print_slopes, same_figures  # noqa: E402

MODELS = "majority,random"


def base_checkout(workdir: Path, commit: str, tree: Path | None) -> Path:
    """`tree`, else a worktree of `commit` under `workdir` (made once, detached: no branch is touched)."""
    if tree is not None:
        return tree
    tree = workdir / f"base-{commit}"
    if not (tree / "pipeline" / "apor").is_dir():
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tree), commit], check=True,
                       stdout=subprocess.DEVNULL)
    return tree


def eval_command(dataset: Path, out: Path, pipeline: Path) -> tuple[list[str], dict[str, str]]:
    env = {**os.environ, "PYTHONPATH": str(pipeline)}
    return [sys.executable, "-m", "apor", "eval", "--dataset", str(dataset), "--models", MODELS,
            "--out", str(out), "--no-progress"], env


def differences(base: Path, new: Path) -> list[str]:
    """Where the two eval folders' figures differ (an empty list: the same)."""
    def summary(folder: Path) -> dict:
        facts = json.loads((folder / "eval.json").read_text())
        facts.pop("runtime")
        return facts

    found = same_figures(summary(base), summary(new))
    a, b = pq.read_table(base / "metrics.parquet"), pq.read_table(new / "metrics.parquet")
    if not a.drop(["t_s"]).equals(b.drop(["t_s"])):
        found.append("metrics.parquet rows differ (t_s left out)")
    names = sorted(p.name for p in (base / "predictions").iterdir())
    if names != sorted(p.name for p in (new / "predictions").iterdir()):
        found.append(f"predictions files differ: {names}")
    found += [f"predictions/{n} rows differ" for n in names
              if not pq.read_table(base / "predictions" / n).equals(pq.read_table(new / "predictions" / n))]
    return found


def bench_scale(workdir: Path, scale: int, base: Path) -> dict[str, tuple[float, int]]:
    dataset = build_dataset(workdir, scale)
    project = dataset.parents[1]
    n = {split: pq.ParquetFile(dataset / "scenarios" / "reduced40" / f"{split}.parquet").metadata.num_rows
         for split in ("clean", "errors")}
    print(f"\n{scale}x: {n['clean']:,} clean + {n['errors']:,} corrupted scenarios; apor eval --models {MODELS} "
          f"(seeds of {project / 'configs' / 'eval.yaml'})", flush=True)
    results: dict[str, tuple[float, int]] = {}
    outs = {"base": workdir / f"eval-base-{scale}x", "new": workdir / f"eval-new-{scale}x"}
    for name, pipeline in (("base", base / "pipeline"), ("new", ROOT / "pipeline")):
        shutil.rmtree(outs[name], ignore_errors=True)
        command, env = eval_command(dataset, outs[name], pipeline)
        results[name] = measured(command, workdir, env=env, cwd=project)
        wall, peak = results[name]
        print(f"  {name:4s}  {wall:6.1f} s  {peak / 1e9:5.2f} GB peak RSS", flush=True)
    found = differences(outs["base"], outs["new"])
    if found:
        raise SystemExit(f"the two evals disagree at {scale}x: {found[:5]}")
    (base_s, base_peak), (new_s, new_peak) = results["base"], results["new"]
    print(f"  ratio new / base: time {new_s / base_s:.2f}x, peak {new_peak / base_peak:.2f}x "
          "(same figures: eval.json to 1e-12, metrics.parquet and every predictions file row for row)", flush=True)
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workdir", type=Path, help="where the datasets are built and kept (default: a temporary folder)")
    parser.add_argument("--scales", default="1,10", help="comma-separated multiples of the paper scale")
    parser.add_argument("--base", default="12bb8a8", help="the commit whose code is today's")
    parser.add_argument("--base-tree", type=Path, help="an existing worktree of --base (default: one made under --workdir)")
    args = parser.parse_args()
    scales = sorted({int(s) for s in args.scales.split(",")})
    load = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="apor-bench-eval-") as tmp:
        workdir = (args.workdir or Path(tmp)).resolve()
        workdir.mkdir(parents=True, exist_ok=True)
        base = base_checkout(workdir, args.base, args.base_tree)
        results = {scale: bench_scale(workdir, scale, base) for scale in scales}
    end = os.getloadavg()
    print(f"\nload average (1, 5, 15 min) at start {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}, at the end "
          f"{end[0]:.1f} {end[1]:.1f} {end[2]:.1f}, on {os.cpu_count()} cores")
    print_slopes(results, ("base", "new"))

if __name__ == "__main__":
    main()
