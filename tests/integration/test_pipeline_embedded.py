"""A small real run: `apor run` against the embedded llama.cpp server with Gemma 3 270M (started and
stopped by the pipeline itself), then a rerun served from the cache alone; and a second fresh
run, whose Parquet files are byte-identical to the first's."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from apor.checks.dataset import validate_dataset
from apor.config import load_config
from apor.llm import EmbeddedServerError
from apor.llm.embedded import ENGINE, check_engine
from support.project_copy import copy_project

pytestmark = pytest.mark.slow

TINY = """\
name: tiny
seed: 7
profiles: [room, lowreach]
users_per_profile: 1
rooms: [kitchen]
generation:
  arrangements_per_env: 2
  max_objects: 4
  max_repairs: 1
  max_restarts: 0
llm:
  max_tokens: 200
"""


ENV = {k: v for k, v in os.environ.items() if not k.startswith("APOR_LLM_")}


def _project(where: Path) -> Path:
    try:
        check_engine()
    except EmbeddedServerError as exc:
        if os.environ.get("CI"):
            pytest.fail(f"`make install` installs the engine, yet {exc}")
        pytest.skip(str(exc))
    project = copy_project(where)
    (project / "configs/tiny.yaml").write_text(TINY)
    return project


@pytest.fixture
def tiny_project(tmp_path: Path) -> Path:
    return _project(tmp_path / "first")


def _run(project: Path, timeout: float = 900) -> subprocess.CompletedProcess:
    command = [sys.executable, "-m", "apor", "run", "--config", str(project / "configs/tiny.yaml"), "--no-progress"]
    return subprocess.run(command, env=ENV, capture_output=True, text=True, timeout=timeout)


def _parquet_digests(dataset: Path) -> dict[str, str]:
    return {
        p.relative_to(dataset).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in dataset.rglob("*.parquet")
        if "logs" not in p.parts
    }


def test_real_embedded_run(tiny_project: Path, tmp_path: Path):
    first = _run(tiny_project)
    assert first.returncode == 0, first.stderr[-3000:]
    config = load_config(tiny_project / "configs/tiny.yaml")
    dataset = config.dataset_dir
    assert validate_dataset(dataset) == []

    arrangements = pq.read_table(dataset / "arrangements/raw.parquet").to_pylist()
    failures = pq.read_table(dataset / "failures.parquet").num_rows
    assert len(arrangements) + failures == 4
    assert arrangements, "the embedded model produced no usable arrangement"
    for a in arrangements:
        assert a["provenance"]["model"] == f"gemma-3-270m-q4_k_m+{ENGINE}"
        assert a["provenance"]["dialect"] == "json_schema"  # llama.cpp's server's dialect, found by the probe
        assert a["provenance"]["completion_tokens"] > 0
        assert len(a["placements"]) == 4
    card = (dataset / "README.md").read_text()
    assert f"gemma-3-270m-q4_k_m+{ENGINE}" in card

    before = {p: p.read_bytes() for p in dataset.rglob("*") if p.is_file() and "logs" not in p.parts}
    second = _run(tiny_project, timeout=300)
    assert second.returncode == 0, second.stderr[-3000:]
    after = {p: p.read_bytes() for p in dataset.rglob("*") if p.is_file() and "logs" not in p.parts}
    assert after == before
    log = pq.read_table(dataset / "logs/generation.parquet").to_pylist()
    assert all(row["requests_cached"] == row["requests_total"] for row in log), "the rerun sent requests"

    # A fresh run (another project, another cache): its requests land on other instances, in
    # whatever order, and give the same bytes.
    other = _project(tmp_path / "second")
    fresh = _run(other)
    assert fresh.returncode == 0, fresh.stderr[-3000:]
    assert _parquet_digests(load_config(other / "configs/tiny.yaml").dataset_dir) == _parquet_digests(dataset)
