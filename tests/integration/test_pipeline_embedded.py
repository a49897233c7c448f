"""A small real run: `apor run` against the embedded llama-cpp-python server with Gemma 3 270M
(started and stopped by the pipeline itself), then a rerun served from the cache alone."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from apor.checks.dataset import validate_dataset
from apor.config import load_config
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


def _llama_cpp_available() -> bool:
    try:
        import llama_cpp  # noqa: F401
    except ImportError:
        return False
    return True


@pytest.fixture
def tiny_project(tmp_path: Path) -> Path:
    if not _llama_cpp_available():
        if os.environ.get("CI"):
            pytest.fail("llama-cpp-python is not installed: `make install` installs the local extra")
        pytest.skip("llama-cpp-python is not installed (the `local` extra)")
    project = copy_project(tmp_path)
    (project / "configs/tiny.yaml").write_text(TINY)
    return project


def test_real_embedded_run(tiny_project: Path):
    env = {k: v for k, v in os.environ.items() if not k.startswith("APOR_LLM_")}
    command = [sys.executable, "-m", "apor", "run", "--config", str(tiny_project / "configs/tiny.yaml"), "--no-progress"]
    first = subprocess.run(command, env=env, capture_output=True, text=True, timeout=900)
    assert first.returncode == 0, first.stderr[-3000:]
    config = load_config(tiny_project / "configs/tiny.yaml")
    dataset = config.dataset_dir
    assert validate_dataset(dataset) == []

    arrangements = pq.read_table(dataset / "arrangements/raw.parquet").to_pylist()
    failures = pq.read_table(dataset / "failures.parquet").num_rows
    assert len(arrangements) + failures == 4
    assert arrangements, "the embedded model produced no usable arrangement"
    for a in arrangements:
        assert a["provenance"]["model"] == "gemma-3-270m-q4_k_m"
        assert a["provenance"]["dialect"] == "json_object"  # llama-cpp-python's dialect, found by the probe
        assert a["provenance"]["completion_tokens"] > 0
        assert len(a["placements"]) == 4
    card = (dataset / "README.md").read_text()
    assert "gemma-3-270m-q4_k_m" in card

    before = {p: p.read_bytes() for p in dataset.rglob("*") if p.is_file() and "logs" not in p.parts}
    second = subprocess.run(command, env=env, capture_output=True, text=True, timeout=300)
    assert second.returncode == 0, second.stderr[-3000:]
    after = {p: p.read_bytes() for p in dataset.rglob("*") if p.is_file() and "logs" not in p.parts}
    assert after == before
    log = pq.read_table(dataset / "logs/generation.parquet").to_pylist()
    assert all(row["requests_cached"] == row["requests_total"] for row in log), "the rerun sent requests"
