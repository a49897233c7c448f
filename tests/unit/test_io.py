"""Atomic writes: all or nothing, deterministic bytes, ordinary permissions."""

from __future__ import annotations

import stat

import pyarrow as pa
import pytest

from apor.io import _UMASK, atomic_path, write_parquet, write_text


def test_written_files_have_ordinary_permissions(tmp_path):
    write_text("é ≥ ×\n", tmp_path / "card.md")
    write_parquet(pa.table({"a": [1, 2]}), tmp_path / "t.parquet")
    # What open() would give under the process umask, not mkstemp's owner-only 0600.
    for name in ("card.md", "t.parquet"):
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == 0o666 & ~_UMASK
    assert (tmp_path / "card.md").read_bytes() == "é ≥ ×\n".encode("utf-8")


def test_a_failed_write_leaves_the_old_file(tmp_path):
    target = tmp_path / "x.txt"
    write_text("old\n", target)
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("killed midway")
    assert target.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["x.txt"]


def test_same_table_same_bytes(tmp_path):
    table = pa.table({"a": [1, 2, 3], "b": ["x", "y", "z"]})
    write_parquet(table, tmp_path / "one.parquet")
    write_parquet(table, tmp_path / "two.parquet")
    assert (tmp_path / "one.parquet").read_bytes() == (tmp_path / "two.parquet").read_bytes()
