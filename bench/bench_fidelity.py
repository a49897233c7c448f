"""The fidelity report at paper scale: `fidelity_report` vs reading the dataset's Parquet files.

Generates a paper-scale dataset (configs/apor.yaml: 900 arrangements of 20 objects, every
scenario) end to end with `apor run`'s code against the simulated users of tests/support/simulated_users.py
on 127.0.0.1 (rule-following by default, `--users random` for uniform answers), in a temporary copy
of the project. Then, best of --repeat: the whole fidelity report (every figure, signatures,
separability) and the plain read of every Parquet file of the folder (pyarrow.parquet.read_table).
Prints both and their ratio. Aim: the report under 5 s.

    .venv/bin/python bench/bench_fidelity.py [--repeat 3] [--users faithful|random]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import pyarrow.parquet as pq

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from support.project_copy import copy_project  # noqa: E402
from support.simulated_users import faithful_server, random_server  # noqa: E402

from apor.config import load_config  # noqa: E402
from apor.dataset import DatasetLayout  # noqa: E402
from apor.fidelity import fidelity_report, verdict  # noqa: E402
from apor.runner import run_all  # noqa: E402


def best(repeat: int, fn) -> tuple[float, object]:
    times, result = [], None
    for _ in range(repeat):
        start = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - start)
    return min(times), result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--users", choices=("faithful", "random"), default="faithful")
    args = parser.parse_args()
    server_for = faithful_server if args.users == "faithful" else random_server
    with tempfile.TemporaryDirectory(prefix="apor-bench-fidelity-") as tmp, server_for() as server:
        project = copy_project(Path(tmp) / "project")
        config_path = project / "configs/apor.yaml"
        config_path.write_text(config_path.read_text() + "llm:\n  dialect: json_schema\n")  # preset has no llm: section
        os.environ.update(APOR_LLM_URL=server.url, APOR_LLM_MODEL=server.model)
        os.environ.pop("APOR_LLM_API_KEY", None)
        started = time.perf_counter()
        dataset = run_all(load_config(config_path), progress=False).path
        print(f"paper-scale dataset ({args.users} users) generated and exported in {time.perf_counter() - started:.1f} s")
        layout = DatasetLayout.discover(dataset)
        files = layout.data_files()
        read_s, _ = best(args.repeat, lambda: [pq.read_table(p) for p in files])
        report_s, report = best(args.repeat, lambda: fidelity_report(dataset))
    print(f"arrangements: {report.overall['arrangements']}, Parquet files: {len(files)}")
    print(verdict(report))
    print(f"fidelity report: {report_s:.2f} s (aim < 5 s); reading every Parquet file: {read_s:.2f} s")
    print(f"ratio fidelity / read: {report_s / read_s:.2f}")


if __name__ == "__main__":
    main()
