"""A throw-away copy of the project's inputs (configs, catalogs, profiles, prompts) under tmp_path,
so tests can corrupt or extend inputs and run stages without touching the checkout.

Tests of the shipped profiles hold the paper's ten (PAPER_PROFILE_IDS), selected by id: a copy
holds those ten only, and a test reading the checkout's profiles/ takes them with
`paper_profiles`, so a profile added as profiles/README.md shows fails no test
(`with_readme_profile` makes such a checkout, and the tests run on it too)."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

from apor.inputs import load_profiles
from apor.models import Profile
from apor.paper import PAPER_PROFILES

ROOT = Path(__file__).resolve().parents[2]
INPUT_DIRS = ("configs", "catalogs", "profiles", "prompts")
PAPER_PROFILE_IDS: tuple[str, ...] = tuple(PAPER_PROFILES)


def _other_profiles(folder: str, names: list[str]) -> set[str]:
    """copytree's ignore: in profiles/, the YAML files of profiles that are not the paper's."""
    return {n for n in names if n.endswith(".yaml") and n.removesuffix(".yaml") not in PAPER_PROFILE_IDS}


def copy_project(dest: Path, source: Path = ROOT) -> Path:
    """`source`'s input folders under `dest`; of its profiles, the paper's ten."""
    for name in INPUT_DIRS:
        shutil.copytree(source / name, dest / name, ignore=_other_profiles if name == "profiles" else None)
    return dest


def paper_profiles(folder: Path) -> list[Profile]:
    """The paper's ten profiles of a profiles/ folder, whatever else it holds."""
    profiles = [p for p in load_profiles(folder) if p.id in PAPER_PROFILE_IDS]
    assert {p.id for p in profiles} == set(PAPER_PROFILE_IDS), f"{folder} lacks a paper profile"
    return profiles


def readme_profile() -> tuple[str, str]:
    """(id, YAML) of the minimal example profiles/README.md shows, read from it."""
    readme = (ROOT / "profiles" / "README.md").read_text(encoding="utf-8")
    found = re.search(r"### Minimal example\s+```yaml\n(.*?)```", readme, re.S)
    assert found, "profiles/README.md has no minimal example"
    text = found.group(1)
    return re.search(r"^id: (\S+)$", text, re.M).group(1), text


def with_readme_profile(dest: Path) -> Path:
    """A checkout's inputs under `dest`, every profile included, plus the README's example as a
    new profiles/<id>.yaml: what a user has after following profiles/README.md."""
    for name in INPUT_DIRS:
        shutil.copytree(ROOT / name, dest / name)
    profile_id, text = readme_profile()
    (dest / "profiles" / f"{profile_id}.yaml").write_text(text, encoding="utf-8")
    return dest
