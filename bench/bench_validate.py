"""`apor validate` in bounded memory: today's validator against this tree's, in one run (issue 21).

Today's code is a git worktree of the base commit (--base, 12bb8a8: the validator before issue 21)
run with PYTHONPATH=<worktree>/pipeline and this same Python; the new code is this tree's pipeline/.
Each `apor validate` runs in its own child process, one at a time, and its peak RSS is that
child's own rusage (os.wait4). The datasets are bench_score.py's (paper scale and 10x, built with
the rule-following test server into --workdir, or reused from there: pass bench_score's --workdir
to reuse its datasets; they are never modified). Each is copied into a scratch folder twice, with
the same Parquet files, and the metadata of each copy (stats.json, card, croissant.json, manifest)
written again by one of the two trees: each validator checks the files its own export would have
written around the data (the layout of stats.json is not the validator's and may differ between
the trees, issue 20). Measured for each scale:

    one row group      the files as exported before issue 21 (one row group per file)
    8,192-row groups   the files of more than ROW_GROUP_ROWS rows written again by this tree's
                       apor.io.write_parquet, as its export writes them (the others keep their
                       bytes: tests/unit/test_io.py); written in one row group they must give the
                       exported bytes, which the bench checks

and both validators must give the same verdict and the same lines (the path of the copy aside).
Then both copies of the paper-scale dataset are corrupted the same way (one arrangement, four scenario rows: a history placement, the history
order, a partial scene's surface, a dropped row, each in another environment) and both validators
must list the same violations; where the two trees' stats.json differ, the lines about the files
the card layer renders (stats.json, README.md, croissant.json) are counted, not compared.
Targets (issue 21): at 10x at most 0.6 GB peak; at 1x no worse than today. The machine may be
shared: the load average is printed with the figures.

    .venv/bin/python bench/bench_validate.py [--workdir DIR] [--scales 1,10] [--repeat 1] [--base 12bb8a8]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

ROOT = Path(__file__).resolve().parents[1]
BASE_COMMIT = "12bb8a8"
#: Run by this tree's code: bench_score's dataset at a scale, built into a folder (or reused there).
BUILD_CHILD = """
import sys
from pathlib import Path
sys.path.insert(0, sys.argv[1])
from bench_score import build_dataset
print(build_dataset(Path(sys.argv[2]), int(sys.argv[3])))
"""
PAPER_SCALE = 1
#: Run by either tree: the metadata of a copied dataset written again by that tree's code.
METADATA_CHILD = """
import json, sys
from apor.card import CardFacts
from apor.dataset import DatasetLayout
from apor.stages.export import write_metadata
layout = DatasetLayout.discover(sys.argv[1])
write_metadata(layout, CardFacts.from_manifest(json.loads(layout.manifest.read_text())))
"""
#: Run by this tree's code: each data file of more than ROW_GROUP_ROWS rows written again by
#: apor.io.write_parquet, as the export writes it (the contract's schema: Parquet reads lists back
#: with other item names); written in one row group it must give the exported bytes, or the copy
#: would not be what this tree's export writes.
REGROUP_CHILD = """
import io, sys
import pyarrow.parquet as pq
from apor.dataset import DatasetLayout
from apor.io import ROW_GROUP_ROWS, arrow_schema, write_parquet
from apor.models import Arrangement, Environment, Scenario
layout = DatasetLayout.discover(sys.argv[1])
models = {layout.environments: Environment, **{layout.arrangements(v): Arrangement for v in layout.variants},
          **{layout.scenarios(v, s): Scenario for v in layout.variants for s in ("clean", "errors")}}
for path in layout.data_files():
    if pq.read_metadata(path).num_rows <= ROW_GROUP_ROWS:
        continue
    table = pq.read_table(path).cast(arrow_schema(models[path]))
    one_group = io.BytesIO()
    pq.write_table(table, one_group, compression="zstd", write_statistics=True, store_schema=True)
    if one_group.getvalue() != path.read_bytes():
        sys.exit(f"{path}: not the exported bytes when written again in one row group")
    write_parquet(table, path)
    print(layout.relative(path))
"""


@dataclass(frozen=True)
class Run:
    wall: float
    peak: int  # bytes
    code: int
    lines: tuple[str, ...]  # stdout then stderr, the scratch folder's path replaced


def child(tree: Path, args: list[str], scratch: Path) -> Run:
    """One child process on the code of `tree` (PYTHONPATH=<tree>/pipeline): wall time, its own peak
    RSS (os.wait4 reaps it: its output goes to files, so nothing else waits for it first) and output.
    Linux counts the parent's peak RSS at the fork into a child's, so this process stays small:
    every dataset is built, copied, regrouped and corrupted by children (or by file copies)."""
    env = {**os.environ, "PYTHONPATH": str(tree / "pipeline")}
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        started = time.perf_counter()
        process = subprocess.Popen([sys.executable, *args], stdout=out, stderr=err, env=env)
        _, status, usage = os.wait4(process.pid, 0)
        wall = time.perf_counter() - started
        text = []
        for stream in (out, err):
            stream.seek(0)
            text += stream.read().decode().replace(str(scratch), "<scratch>").splitlines()
    return Run(wall, usage.ru_maxrss * 1024, os.waitstatus_to_exitcode(status), tuple(text))


def prepared(tree: Path, args: list[str], scratch: Path) -> tuple[str, ...]:
    """The output lines of a preparing child, which must succeed."""
    run = child(tree, args, scratch)
    if run.code != 0:
        raise SystemExit(f"{args[:2]} on {tree} failed ({run.code}):\n" + "\n".join(run.lines[-20:]))
    return run.lines


@contextmanager
def base_tree(commit: str, given: Path | None):
    """A worktree of `commit` (or `given`, an existing one, kept)."""
    if given is not None:
        yield given
        return
    with tempfile.TemporaryDirectory(prefix="apor-bench-validate-base-") as tmp:
        tree = Path(tmp) / "tree"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tree), commit], check=True,
                       stdout=subprocess.DEVNULL)
        try:
            yield tree
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)], check=True)


#: The files whose content the card layer (card.py, figures.py, croissant.py) renders.
METADATA_FILES = ("stats.json", "README.md", "croissant.json")


def copies(source: Path, dest: Path, trees: dict[str, Path], scratch: Path) -> dict[str, Path]:
    """`source`'s data files in one copy per tree (`dest`-<label>), each with the metadata of its tree."""
    out = {}
    for label, tree in trees.items():
        out[label] = Path(shutil.copytree(source, f"{dest}-{label}", ignore=shutil.ignore_patterns("logs")))
        prepared(tree, ["-c", METADATA_CHILD, str(out[label])], scratch)
    return out


def regrouped(source: Path, dest: Path, scratch: Path) -> Path | None:
    """`source` with its files of more than ROW_GROUP_ROWS rows written in row groups by this tree's
    write_parquet (None when there is none: the copy would be `source` byte for byte)."""
    shutil.copytree(source, dest, ignore=shutil.ignore_patterns("logs"))
    if not prepared(ROOT, ["-c", REGROUP_CHILD, str(dest)], scratch):
        shutil.rmtree(dest)
        return None
    return dest


def corrupt(dataset: Path) -> None:
    """Break a few invariants of a copy, each in another environment (its manifest, stats and card
    then disagree with the files too)."""
    clean = dataset / "scenarios" / "reduced40" / "clean.parquet"
    rows = pq.read_table(clean).to_pylist()
    picked: dict[str, int] = {}  # env_id -> row
    for i, r in enumerate(rows):
        if len(r["history_ids"]) >= 2 and r["history"][0] and r["partial"] and r["mode"].endswith("_correct"):
            picked.setdefault(r["env_id"], i)
    a, b, c, dropped = list(picked.values())[:4]
    placement = rows[a]["history"][0][0]
    placement["surface_id"] = rows[a]["surfaces"][0] if placement["surface_id"] == "UNPLACED" else "UNPLACED"
    rows[b]["history_ids"].reverse()
    rows[c]["partial"][0]["surface_id"] = "nowhere.top"
    del rows[dropped]
    pq.write_table(pa.Table.from_pylist(rows, schema=pq.read_schema(clean)), clean, compression="zstd")
    raw = dataset / "arrangements" / "raw.parquet"
    arrangements = pq.read_table(raw).to_pylist()
    arrangements[-1]["index"] += 100
    pq.write_table(pa.Table.from_pylist(arrangements, schema=pq.read_schema(raw)), raw, compression="zstd")


def compare(name: str, datasets: dict[str, Path], trees: dict[str, Path], repeat: int, scratch: Path) -> None:
    """Each tree's validator on its copy, `repeat` times (best time, highest peak); they must agree."""
    runs = {}
    for label, tree in trees.items():
        dataset = datasets[label]
        measured = [child(tree, ["-m", "apor", "validate", str(dataset)], scratch) for _ in range(repeat)]
        lines = tuple(line.replace(str(dataset).replace(str(scratch), "<scratch>"), "<dataset>") for line in measured[0].lines)
        runs[label] = Run(min(r.wall for r in measured), max(r.peak for r in measured), measured[0].code, lines)
    today, new = runs["today"], runs["new"]
    same_metadata = (datasets["today"] / "stats.json").read_bytes() == (datasets["new"] / "stats.json").read_bytes()

    def compared(run: Run) -> tuple[str, ...]:
        return run.lines if same_metadata else tuple(line for line in run.lines if not line.startswith(METADATA_FILES))

    if (today.code, compared(today)) != (new.code, compared(new)):
        shown = "\n".join(f"  today: {t}\n  new:   {n}" for t, n in zip(compared(today), compared(new)) if t != n)
        raise SystemExit(f"{name}: the validators disagree (exit {today.code} vs {new.code}):\n{shown[:4000]}")
    verdict = "sound" if new.code == 0 else f"exit {new.code}, {len(new.lines) - 1} violation(s)"
    if not same_metadata and new.code:
        counts = [sum(line.startswith(METADATA_FILES) for line in run.lines) for run in (today, new)]
        verdict += f"; stats.json layouts differ: {counts[0]} vs {counts[1]} lines on the card's files not compared"
    print(f"  {name:18s} today {today.wall:5.1f} s {today.peak / 1e9:5.2f} GB | new {new.wall:5.1f} s "
          f"{new.peak / 1e9:5.2f} GB | new/today: time {new.wall / today.wall:.2f}x, peak {new.peak / today.peak:.2f}x "
          f"| same verdict and lines ({verdict})", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workdir", type=Path, help="bench_score's folder of datasets (built there when absent)")
    parser.add_argument("--scales", default="1,10", help="comma-separated multiples of the paper scale")
    parser.add_argument("--repeat", type=int, default=1, help="runs per validator (best time, highest peak)")
    parser.add_argument("--base", default=BASE_COMMIT, help="the commit of today's code")
    parser.add_argument("--base-tree", type=Path, help="an existing worktree of --base (else one is made and removed)")
    parser.add_argument("--corrupt", type=Path, help=argparse.SUPPRESS)  # the child that corrupts a copy
    args = parser.parse_args()
    if args.corrupt:
        return corrupt(args.corrupt)
    scales = sorted({int(s) for s in args.scales.split(",")})
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="apor-bench-validate-") as tmp, base_tree(args.base, args.base_tree) as base:
        scratch = Path(tmp)
        workdir = (args.workdir or scratch / "built").resolve()
        workdir.mkdir(parents=True, exist_ok=True)
        for scale in scales:
            source = Path(prepared(ROOT, ["-c", BUILD_CHILD, str(ROOT / "bench"), str(workdir), str(scale)],
                                   scratch)[-1])
            print(f"\n{scale}x ({source}):", flush=True)
            trees = {"today": base, "new": ROOT}
            good = copies(source, scratch / f"good-{scale}x", trees, scratch)
            compare("one row group", good, trees, args.repeat, scratch)
            grouped = regrouped(source, scratch / f"regrouped-{scale}x", scratch)
            if grouped is None:
                print("  8,192-row groups   no file has more rows: the same bytes as above")
            else:
                compare("8,192-row groups", copies(grouped, grouped, trees, scratch), trees, args.repeat, scratch)
            if scale == PAPER_SCALE:
                corrupted = copies(source, scratch / f"corrupted-{scale}x", trees, scratch)
                for copy in corrupted.values():
                    prepared(ROOT, [__file__, "--corrupt", str(copy)], scratch)
                compare("corrupted copy", corrupted, trees, 1, scratch)
            for folder in scratch.glob(f"*-{scale}x*"):
                shutil.rmtree(folder)
    print(f"\nload average at start {load:.1f} on {os.cpu_count()} cores, {os.getloadavg()[0]:.1f} at the end")


if __name__ == "__main__":
    main()
