"""A run killed in the middle of the dataset swap loses nothing: the next export recovers."""

from __future__ import annotations

from apor.stages.export import recover_interrupted_swap


def test_kill_between_the_two_renames_restores_the_previous_dataset(tmp_path):
    dest = tmp_path / "apor"
    old = tmp_path / ".apor.old-abc"
    old.mkdir()
    (old / "manifest.json").write_text("{}")
    half = tmp_path / ".apor.new-def"
    half.mkdir()
    (half / "part.parquet").write_text("x")
    recover_interrupted_swap(dest)
    assert (dest / "manifest.json").read_text() == "{}"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["apor"]


def test_leftovers_beside_a_complete_dataset_are_removed(tmp_path):
    dest = tmp_path / "apor"
    dest.mkdir()
    (dest / "manifest.json").write_text("new")
    (tmp_path / ".apor.old-1").mkdir()
    (tmp_path / ".apor.new-2").mkdir()
    (tmp_path / ".other.new-3").mkdir()  # another dataset's: not ours to touch
    recover_interrupted_swap(dest)
    assert (dest / "manifest.json").read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == [".other.new-3", "apor"]
