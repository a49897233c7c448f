"""Atomic writes: all or nothing, deterministic bytes, ordinary permissions."""

from __future__ import annotations

import stat

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from apor.io import _UMASK, ROW_GROUP_ROWS, atomic_path, write_parquet, write_text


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


def _row_groups(path) -> list[int]:
    metadata = pq.read_metadata(path)
    return [metadata.row_group(i).num_rows for i in range(metadata.num_row_groups)]


def test_large_tables_are_written_in_bounded_row_groups(tmp_path):
    """A reader decodes a row group at a time: 20,000 rows make groups of ROW_GROUP_ROWS, however
    the table is chunked, and read back as they were."""
    rows = 2 * ROW_GROUP_ROWS + 3_616
    table = pa.table({"a": list(range(rows)), "b": [f"s{i % 97}" for i in range(rows)]})
    chunked = pa.concat_tables([table.slice(0, 5_000), table.slice(5_000)])  # chunks unlike the groups
    write_parquet(chunked, tmp_path / "big.parquet")
    assert _row_groups(tmp_path / "big.parquet") == [ROW_GROUP_ROWS, ROW_GROUP_ROWS, 3_616]
    assert pq.read_table(tmp_path / "big.parquet").equals(table)
    write_parquet(table, tmp_path / "again.parquet")  # the chunks do not change the bytes
    assert (tmp_path / "again.parquet").read_bytes() == (tmp_path / "big.parquet").read_bytes()


def test_tables_of_one_row_group_keep_their_bytes(tmp_path):
    """A table of at most ROW_GROUP_ROWS rows (every file of a paper-scale dataset) is written as it
    was before row groups were bounded: one group, the bytes of pyarrow's unbounded default."""
    table = pa.table({"a": list(range(ROW_GROUP_ROWS)), "b": [str(i % 13) for i in range(ROW_GROUP_ROWS)]})
    write_parquet(table, tmp_path / "bounded.parquet")
    pq.write_table(table, tmp_path / "before.parquet", compression="zstd", write_statistics=True, store_schema=True)
    assert _row_groups(tmp_path / "bounded.parquet") == [ROW_GROUP_ROWS]
    assert (tmp_path / "bounded.parquet").read_bytes() == (tmp_path / "before.parquet").read_bytes()
