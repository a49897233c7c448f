"""Human reviews survive a run killed inside its export swap, and the rerun (issue 17, item 1).

The export moves the old dataset's reviews/ and logs/ into the new folder, then swaps the folders. A real `apor run` is stopped right after each of those renames (tests/support/paused_apor.py),
killed with SIGKILL, and run again: every review written into the dataset's real review store is
found afterwards, and no stale folder is left."""

from __future__ import annotations

import signal
from datetime import datetime, timedelta, timezone
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from apor.checks.dataset import validate_dataset
from apor.config import load_config
from apor.models import Review
from apor.reviews import ReviewStore
from integration.test_run_faults import _apor, _leftovers, _paused, _wait_for, project, server  # noqa: F401 (fixtures)

T0 = datetime(2026, 12, 15, 9, 0, tzinfo=timezone.utc)

#: Right after each step of the export's swap that a real run reaches: the reviews moved into the
#: new folder; the new folder and the dataset traded places (RENAME_EXCHANGE), the old not yet deleted.
#: (The two-rename fallback's window, no dataset folder at all, is built by hand in tests/unit/stages/test_export_recovery.py.)
KILL_POINTS = {
    "reviews moved into the new folder": "rename:*/.apor-mini.new-*/reviews",
    "folders exchanged, old one not yet deleted": "exchange",
}


def write_reviews(dataset: Path, reviewer: str, count: int) -> list[Review]:
    """`count` reviews of the dataset's real arrangements, stored as the viewer stores them."""
    table = pq.read_table(dataset / "arrangements/raw.parquet", columns=["arrangement_id", "profile_id", "provenance"])
    rows = table.to_pylist()
    store = ReviewStore(dataset / "reviews/reviews.sqlite")
    written = []
    for i in range(count):
        row = rows[i % len(rows)]
        review = Review(arrangement_id=row["arrangement_id"], profile_id=row["profile_id"],
                        request_hash=row["provenance"]["request_hash"], reviewer=reviewer,
                        verdict=("plausible", "implausible", "unsure")[i % 3], note=f"note {i}",
                        created_at=T0 + timedelta(seconds=i))
        store.add(review)
        written.append(review)
    return written


def kill_at(project: Path, server, tmp_path: Path, stop: str, command: str = "run") -> None:
    """Run `apor <command>` until the paused_apor.py `stop`, then SIGKILL it there."""
    marker = tmp_path / "stopped"
    proc = _paused(project, server, marker, stop, command)
    _wait_for(marker, proc)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGKILL


@pytest.fixture
def reviewed(project, server) -> tuple[Path, list[Review]]:
    """A mini dataset from a real run, holding 60 reviews in reviews/reviews.sqlite."""
    first = _apor(project, server)
    assert first.returncode == 0, first.stderr[-3000:]
    dataset = load_config(project / "configs/mini.yaml").dataset_dir
    return dataset, write_reviews(dataset, "ann", 60)


@pytest.mark.parametrize("stop", list(KILL_POINTS.values()), ids=list(KILL_POINTS))
def test_a_run_killed_inside_its_swap_then_rerun_keeps_every_review(project, server, tmp_path, reviewed, stop):
    dataset, written = reviewed
    kill_at(project, server, tmp_path, stop)

    rerun = _apor(project, server)
    assert rerun.returncode == 0, rerun.stderr[-3000:]
    assert ReviewStore(dataset / "reviews/reviews.sqlite").reviews() == written
    assert (dataset / "logs/generation.parquet").exists()
    assert validate_dataset(dataset) == []
    assert _leftovers(dataset.parent) == []


def test_reviews_of_a_killed_swap_beside_newer_reviews_are_kept_under_a_named_folder(project, server, tmp_path,
                                                                                       reviewed):
    """Killed after reviews/ moved into the new folder; a reviewer then starts a new store in the
    dataset before the rerun. The rerun keeps the dataset's store and puts the stranded one beside
    the dataset, saying where: neither is deleted."""
    dataset, written = reviewed
    kill_at(project, server, tmp_path, KILL_POINTS["reviews moved into the new folder"])
    assert not (dataset / "reviews").exists()
    newer = write_reviews(dataset, "bob", 5)

    rerun = _apor(project, server)
    assert rerun.returncode == 0, rerun.stderr[-3000:]
    assert ReviewStore(dataset / "reviews/reviews.sqlite").reviews() == newer
    kept = sorted(dataset.parent.glob("apor-mini.kept-reviews-*"))
    assert len(kept) == 1, sorted(p.name for p in dataset.parent.iterdir())
    assert ReviewStore(kept[0] / "reviews.sqlite").reviews() == written
    said = "".join(rerun.stderr.split())  # the log handler wraps long lines
    assert kept[0].name in said and "reviews" in said, rerun.stderr
    assert validate_dataset(dataset) == []
