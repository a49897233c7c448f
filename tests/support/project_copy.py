"""A throw-away copy of the project's inputs (configs, catalogs, profiles, prompts) under tmp_path,
so tests can corrupt or extend inputs and run stages without touching the checkout."""

from __future__ import annotations

import shutil
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
INPUT_DIRS = ("configs", "catalogs", "profiles", "prompts")


def copy_project(dest: Path) -> Path:
    for name in INPUT_DIRS:
        shutil.copytree(ROOT / name, dest / name)
    return dest
