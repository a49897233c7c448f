"""The review store through the commands and the viewer: `apor reviews export` never writes into a
dataset folder (the store itself, or a data file, would be replaced), and a store holding a row that
is not a valid review (it cannot be deleted: the store is append-only) still gives the good reviews
in `apor fidelity`, `apor reviews export` and the viewer, with the skipped row named. Real
subprocesses and a real `apor view` server on 127.0.0.1."""

from __future__ import annotations

import subprocess
import sys
from datetime import datetime, timezone
from pathlib import Path

import httpx2
import pyarrow.parquet as pq
import pytest
from support.dataset_fixtures import write_dataset
from unit.test_reviews import insert_raw
from support.view_fixtures import Viewer

from apor.dataset import DatasetLayout
from apor.models import Review
from apor.reviews import ReviewStore, arrangement_hashes

T0 = datetime(2026, 12, 15, 9, 0, tzinfo=timezone.utc)


def apor(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "apor", *args], capture_output=True, text=True, timeout=300)


@pytest.fixture
def reviewed(tmp_path: Path) -> Path:
    """A dataset (the fixture world, exported for real) with three reviews by two reviewers."""
    write_dataset(tmp_path)
    dataset = tmp_path / "datasets" / "fixture"
    layout = DatasetLayout.discover(dataset)
    hashes = arrangement_hashes(layout)
    first, second = sorted(hashes)[:2]
    store = ReviewStore.of(layout)
    for arrangement_id, reviewer in ((first, "ann"), (first, "bob"), (second, "ann")):
        store.add(Review(arrangement_id=arrangement_id, profile_id=arrangement_id.split("-")[0],
                         request_hash=hashes[arrangement_id], reviewer=reviewer, verdict="plausible", note="",
                         created_at=T0))
    return dataset


def contents(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("out", ["reviews/reviews.sqlite", "profiles.parquet", "reviews.parquet", "."])
def test_reviews_export_never_writes_into_the_dataset(reviewed, out):
    before = contents(reviewed)
    target = reviewed / out
    run = apor("reviews", "export", str(reviewed), "--out", str(target))
    assert run.returncode == 2 and run.stdout == "", run.stdout + run.stderr[-3000:]
    assert "Traceback" not in run.stderr and len(run.stderr.strip().splitlines()) == 1, run.stderr
    assert run.stderr.startswith(f"error: --out {target} is inside the dataset {reviewed.resolve()}"), run.stderr
    assert contents(reviewed) == before  # the store (every review) and the data files as they were
    assert len(ReviewStore(reviewed / "reviews" / "reviews.sqlite").reviews()) == 3


def add_bad_row(dataset: Path) -> int:
    """A row with created_at 'yesterday' and verdict 'maybe', as the issue found it; its row id."""
    insert_raw(dataset / "reviews" / "reviews.sqlite", verdict="maybe", created_at="yesterday")
    return 4


def one_text(stream: str) -> str:
    """`stream` with its line wrapping undone (rich wraps log lines at the console's width)."""
    return " ".join(stream.split())


def test_fidelity_and_export_count_the_good_reviews_and_name_the_skipped_row(reviewed, tmp_path):
    row = add_bad_row(reviewed)
    report = apor("fidelity", str(reviewed))
    assert report.returncode == 0 and "Traceback" not in report.stderr, report.stderr[-3000:]
    section = report.stdout.split("## Human reviews")[1]
    # one profile: 3 verdicts on 2 arrangements by 2 reviewers, all plausible, the pair agreeing
    assert "| 3 | 2 | 2 | 3 | 0 | 0 | 1.00 | 1.00 (1) |" in section, section
    said = one_text(section)  # in the report itself, not only in the warning on stderr
    assert f"1 stored row(s) that are not valid reviews (row {row}: field 'verdict': " in said, said

    out = tmp_path / "reviews.parquet"
    exported = apor("reviews", "export", str(reviewed), "--out", str(out))
    assert exported.returncode == 0 and "Traceback" not in exported.stderr, exported.stderr[-3000:]
    assert exported.stdout.startswith(f"3 review(s)  ->  {out}")
    assert pq.read_table(out).column("reviewer").to_pylist() == ["ann", "bob", "ann"]
    said = one_text(exported.stdout)
    assert f"1 stored row(s) that are not valid reviews (row {row}: field 'verdict': " in said, said


def test_the_viewer_serves_the_good_reviews_beside_a_row_that_is_not_one(reviewed):
    add_bad_row(reviewed)
    with Viewer(reviewed) as viewer:
        for page in ("", "review?reviewer=ann", "api/reviews"):
            answer = httpx2.get(viewer.url + page, timeout=30)
            assert answer.status_code == 200, (page, answer.text[-2000:])
        assert [r["reviewer"] for r in httpx2.get(f"{viewer.url}api/reviews", timeout=30).json()] == ["ann", "bob", "ann"]
        index = one_text(httpx2.get(viewer.url, timeout=30).text)
        assert "Not counted: 1 stored row(s) that are not valid reviews (row 4: field &#39;verdict&#39;: " in index, index[-3000:]
