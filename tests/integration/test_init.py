"""`apor init` is all or nothing: a folder it cannot use (read-only, a dangling symbolic link, an
input folder already there as a dangling link) is one line naming the path, exit 2, and nothing
is written. Real `apor init` subprocesses on real folders (read-only for root too: chattr +i)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from integration.test_run_faults import _read_only

from apor.bundled import INPUT_DIRS


def apor_init(folder: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "apor", "init", str(folder)], capture_output=True, text=True, timeout=120)


def tree(folder: Path) -> list[str]:
    """Every path below `folder` (links not followed), as text."""
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*"))


def assert_one_line(run: subprocess.CompletedProcess, starting: str) -> None:
    """Exit 2, nothing on stdout, one error line starting with `starting` (it names the path)."""
    assert run.returncode == 2 and run.stdout == "", run.stdout + run.stderr[-3000:]
    assert "Traceback" not in run.stderr and len(run.stderr.strip().splitlines()) == 1, run.stderr
    assert run.stderr.startswith(f"error: {starting}"), run.stderr


def test_init_fills_a_folder_and_leaves_nothing_else(tmp_path):
    work = tmp_path / "new" / "work"  # parents made as needed
    run = apor_init(work)
    assert run.returncode == 0, run.stderr
    assert sorted(p.name for p in work.iterdir()) == sorted(INPUT_DIRS)  # no staging folder left behind


def init_with_read_only(read_only: Path, dest: Path) -> subprocess.CompletedProcess:
    """`apor init dest` while the existing folder `read_only` refuses new files."""
    undo = _read_only(read_only)
    try:
        return apor_init(dest)
    finally:
        undo()


def test_init_into_a_read_only_folder_writes_nothing(tmp_path):
    work = tmp_path / "work"
    work.mkdir()
    run = init_with_read_only(work, work)
    assert_one_line(run, f"cannot write to {work}: ")
    assert tree(work) == []


def test_init_below_a_read_only_folder_creates_nothing(tmp_path):
    parent = tmp_path / "parent"
    parent.mkdir()
    run = init_with_read_only(parent, parent / "a" / "work")
    assert_one_line(run, f"cannot write to {parent / 'a' / 'work'}: ")
    assert tree(parent) == []


def test_init_into_a_dangling_symbolic_link_writes_nothing(tmp_path):
    link = tmp_path / "work"
    link.symlink_to(tmp_path / "gone")
    run = apor_init(link)
    assert_one_line(run, f"{link}: ")
    assert "symbolic link" in run.stderr and str(tmp_path / "gone") in run.stderr
    assert tree(tmp_path) == ["work"] and os.readlink(link) == str(tmp_path / "gone")


def test_an_input_folder_that_is_a_dangling_link_stops_init_before_any_copy(tmp_path):
    """`profiles` comes after `catalogs`: the copy of catalogs/ used to be made before the refusal."""
    work = tmp_path / "work"
    work.mkdir()
    (work / "profiles").symlink_to(tmp_path / "gone")
    run = apor_init(work)
    assert_one_line(run, f"{work / 'profiles'}: ")
    assert "symbolic link" in run.stderr
    assert tree(work) == ["profiles"] and not (tmp_path / "gone").exists()
