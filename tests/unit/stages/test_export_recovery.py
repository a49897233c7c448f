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
    _store(half, "reviews")  # moved into the new folder before the swap began
    recover_interrupted_swap(dest)
    assert (dest / "manifest.json").read_text() == "{}"
    assert (dest / "reviews" / "reviews.sqlite").read_text() == "reviews"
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


# ---------------------------------------------------------------- reviews and logs are never deleted (issue 17, item 1)
# The states a stop leaves at each step of the swap, built by hand (the real-run kills are in
# test_review_survival.py; the two-rename fallback's states cannot be reached there on Linux).


def _store(folder, text: str) -> None:
    (folder / "reviews").mkdir(parents=True)
    (folder / "reviews" / "reviews.sqlite").write_text(text)
    (folder / "logs").mkdir()
    (folder / "logs" / "generation.parquet").write_text(f"log of {text}")


def test_reviews_moved_into_the_new_folder_go_back_to_the_dataset(tmp_path):
    dest = tmp_path / "apor"
    dest.mkdir()
    (dest / "manifest.json").write_text("old")
    half = tmp_path / ".apor.new-4e5f6a7b"
    half.mkdir()
    _store(half, "2,546 reviews")
    recover_interrupted_swap(dest)
    assert (dest / "reviews" / "reviews.sqlite").read_text() == "2,546 reviews"
    assert (dest / "logs" / "generation.parquet").read_text() == "log of 2,546 reviews"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["apor"]


def test_reviews_stranded_beside_the_datasets_own_are_kept_under_a_named_folder(tmp_path, caplog):
    dest = tmp_path / "apor"
    dest.mkdir()
    _store(dest, "newer")
    half = tmp_path / ".apor.new-4e5f6a7b"
    half.mkdir()
    _store(half, "stranded")
    recover_interrupted_swap(dest)
    assert (dest / "reviews" / "reviews.sqlite").read_text() == "newer"
    kept = {p.name.rsplit("-", 1)[0]: p for p in tmp_path.iterdir() if p.name != "apor"}
    assert sorted(kept) == ["apor.kept-logs", "apor.kept-reviews"]
    assert (kept["apor.kept-reviews"] / "reviews.sqlite").read_text() == "stranded"
    assert str(kept["apor.kept-reviews"]) in caplog.text and "nothing was deleted" in caplog.text


def test_reviews_of_a_deleted_dataset_are_given_a_folder_again(tmp_path):
    """The dataset folder removed by hand after a killed run: its stranded reviews are still theirs."""
    half = tmp_path / ".apor.new-4e5f6a7b"
    half.mkdir()
    _store(half, "reviews")
    recover_interrupted_swap(tmp_path / "apor")
    assert (tmp_path / "apor" / "reviews" / "reviews.sqlite").read_text() == "reviews"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["apor"]
