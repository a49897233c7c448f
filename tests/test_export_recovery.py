"""A run killed in the middle of the dataset swap loses nothing: the next export recovers."""

from __future__ import annotations

from apor.stages.export import recover_interrupted_swap


def test_kill_between_the_two_renames_restores_the_previous_dataset(tmp_path):
    dest = tmp_path / "apor"
    old = tmp_path / ".apor.old-0a1b2c3d"
    old.mkdir()
    (old / "manifest.json").write_text("{}")
    half = tmp_path / ".apor.new-4e5f6a7b"
    half.mkdir()
    (half / "part.parquet").write_text("x")
    recover_interrupted_swap(dest)
    assert (dest / "manifest.json").read_text() == "{}"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["apor"]


def test_leftovers_beside_a_complete_dataset_are_removed(tmp_path):
    dest = tmp_path / "apor"
    dest.mkdir()
    (dest / "manifest.json").write_text("new")
    (tmp_path / ".apor.old-00000001").mkdir()
    (tmp_path / ".apor.new-00000002").mkdir()
    (tmp_path / ".other.new-00000003").mkdir()  # another dataset's: not ours to touch
    recover_interrupted_swap(dest)
    assert (dest / "manifest.json").read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == [".other.new-00000003", "apor"]


def test_a_dataset_whose_name_extends_ours_keeps_its_folders(tmp_path):
    """`.a.new-*` also matches `.a.new-b.new-<hex>`, the live folder of dataset `a.new-b`."""
    lookalike = tmp_path / ".apor.new-b.new-0000abcd"
    lookalike.mkdir()
    (tmp_path / ".apor.old-b.old-0000abcd").mkdir()
    recover_interrupted_swap(tmp_path / "apor")
    assert sorted(p.name for p in tmp_path.iterdir()) == [".apor.new-b.new-0000abcd", ".apor.old-b.old-0000abcd"]
