"""The curated inputs shipped inside the package: presets (configs/), prompts/, catalogs/ and
profiles/, so an installed wheel works outside a clone.

In a clone, `apor/_inputs/<name>` are symbolic links to the project's own folders (one copy of
every input, edited where it always was); a wheel holds real copies. `apor init DIR` copies them
into a working folder that then behaves like a clone: edit a profile, run a preset.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from apor.errors import InputError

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
    Refuses, before copying anything, when one of them already exists in `dest`."""
    dest = Path(dest)
    if dest.exists() and not dest.is_dir():
        raise InputError(dest, None, "exists and is not a folder")
    taken = [dest / name for name in INPUT_DIRS if (dest / name).exists()]
    if taken:
        raise InputError(taken[0], None, "already exists; `apor init` never overwrites (choose an empty folder)")
    made = []
    for name in INPUT_DIRS:
        made.append(Path(shutil.copytree(bundled_dir(name), dest / name, ignore=shutil.ignore_patterns("__pycache__"))))
    return made
