"""The curated inputs shipped inside the package: presets (configs/), prompts/, catalogs/ and
profiles/, so an installed wheel works outside a clone.

In a clone, `apor/_inputs/<name>` are symbolic links to the project's own folders (one copy of
every input, edited where it always was); a wheel holds real copies. `apor init DIR` copies them
into a working folder that then behaves like a clone: edit a profile, run a preset.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from contextlib import suppress
from pathlib import Path

from apor.errors import InputError, OutputError

#: The editable input folders, as they lie at the root of a clone or of an `apor init` folder.
INPUT_DIRS: tuple[str, ...] = ("catalogs", "profiles", "prompts", "configs")
BUNDLED = Path(__file__).resolve().parent / "_inputs"


def bundled_dir(name: str) -> Path:
    if name not in INPUT_DIRS:
        raise ValueError(f"unknown input folder {name!r}; bundled are {', '.join(INPUT_DIRS)}")
    return BUNDLED / name


#: configs/ also holds the eval config (`apor eval --config`), which is not a run preset.
EVAL_CONFIG_NAME = "eval"


def preset_names() -> list[str]:
    """The bundled run presets (`apor run --config NAME`)."""
    return sorted(p.stem for p in bundled_dir("configs").glob("*.yaml") if p.stem != EVAL_CONFIG_NAME)


def bundled_preset(name: str) -> Path | None:
    """The bundled preset `name` (`mini` or `mini.yaml`), None when there is no such preset."""
    if "/" in name or "\\" in name:
        return None  # a path, not a name
    stem = name.removesuffix(".yaml")
    path = bundled_dir("configs") / f"{stem}.yaml"
    return path if stem != EVAL_CONFIG_NAME and path.is_file() else None


def init_project(dest: Path) -> list[Path]:
    """Copy every bundled input folder into `dest` (created if needed); returns the folders made.

    All or nothing: everything is checked before anything is written (`dest` a folder or absent,
    not a dangling symbolic link, none of the input folders there, not even as a dangling link),
    then the copies are made in a hidden folder inside `dest` (which proves it writable with room
    enough) and renamed into place. A refusal is an InputError (`dest` in the way) or an
    OutputError (cannot be written) naming the path, and leaves `dest` as it was."""
    dest = Path(dest)
    _refuse_unusable(dest)
    created = _missing_ancestors(dest)
    staging = None
    placed: list[Path] = []
    try:
        dest.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=".apor-init-", dir=dest))
        for name in INPUT_DIRS:
            shutil.copytree(bundled_dir(name), staging / name, ignore=shutil.ignore_patterns("__pycache__"))
        for name in INPUT_DIRS:
            os.rename(staging / name, dest / name)
            placed.append(dest / name)
    except OSError as exc:
        with suppress(OSError):  # best effort: what cannot move back stays, and the error says so
            for path in placed:
                os.rename(path, staging / path.name)
            placed = []
        raise OutputError(f"cannot write to {dest}: {exc.strerror or exc}") from None
    finally:
        if staging is not None:
            shutil.rmtree(staging, ignore_errors=True)
        if not placed:
            with suppress(OSError):
                for folder in created:  # innermost first, empty again
                    folder.rmdir()
    return placed


def _refuse_unusable(dest: Path) -> None:
    """InputError naming the path when `dest` or one of its input folders is in the way."""
    if dest.is_symlink() and not dest.exists():
        raise InputError(dest, None, f"is a symbolic link to {os.readlink(dest)}, which does not exist")
    if dest.exists() and not dest.is_dir():
        raise InputError(dest, None, "exists and is not a folder")
    for name in INPUT_DIRS:
        taken = dest / name
        if taken.is_symlink() and not taken.exists():
            raise InputError(taken, None, f"is a symbolic link to {os.readlink(taken)}, which does not exist; "
                             "`apor init` never overwrites (remove it or choose an empty folder)")
        if taken.exists():
            raise InputError(taken, None, "already exists; `apor init` never overwrites (choose an empty folder)")


def _missing_ancestors(dest: Path) -> list[Path]:
    """The folders `dest.mkdir(parents=True)` would create, innermost first."""
    missing = []
    for folder in (dest.absolute(), *dest.absolute().parents):
        if folder.exists() or folder.is_symlink():
            break
        missing.append(folder)
    return missing
