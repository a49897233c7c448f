"""The curated inputs: counts and coverage, and every bad-input case named with file and field."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from apor.cli import app
from apor.config import load_config
from apor.errors import InputError
from apor.inputs import load_catalog, load_profiles
from apor.models import ROOMS
from support.project_copy import ROOT, copy_project, paper_profiles

PAPER_PROFILES = {
    "room", "frequency", "exclusionist", "cluttercore", "taxonomic",
    "efficient", "thematic", "ladybug", "lowreach", "highreach",
}


@pytest.fixture(scope="module")
def catalog():
    return load_catalog(ROOT / "catalogs")


def test_furniture_counts(catalog):
    assert len(catalog.furniture) == 60
    types = Counter(p.type for p in catalog.furniture)
    assert len(types) == 21
    assert max(types.values()) <= 3
    assert len({p.furniture_id for p in catalog.furniture}) == 60


def test_furniture_is_neutral(catalog):
    # No functional bias in names (the paper's "no vegetable drawer").
    biased = ("vegetable", "spice", "towel", "shoe", "book", "wine", "dish", "cutlery", "sock")
    for piece in catalog.furniture:
        for s in piece.surfaces:
            assert not any(word in s.name for word in biased), (piece.furniture_id, s.name)


def test_objects_counts_and_coverage(catalog):
    objects = catalog.objects
    assert len(objects) == 581
    assert Counter(o.source for o in objects) == {"ithor": 62, "curated": 519}
    reference = Path(__file__).resolve().parents[1] / "data/ithor_pickupable_types.txt"  # copy of the paper's reference list
    ithor_types = [line for line in reference.read_text().splitlines() if line and not line.startswith("#")]
    assert len(ithor_types) == 62
    assert sorted(o.ithor_type for o in objects if o.source == "ithor") == sorted(ithor_types)
    for room in ROOMS:
        assert sum(room in o.rooms for o in objects) >= 80, room
    for profile in PAPER_PROFILES:
        assert sum(profile in o.profiles for o in objects) >= 30, profile


def test_rooms_have_their_furniture(catalog):
    assert set(catalog.rooms) == set(ROOMS)
    bathroom = catalog.rooms["bathroom"]
    assert any({"shower", "bathtub"} <= set(group) for group in bathroom.required)
    for rule in catalog.rooms.values():
        assert rule.min_pieces >= 3 and rule.max_pieces <= 6


def test_profiles_are_the_papers(checkout):
    assert {p.id for p in load_profiles(checkout / "profiles")} >= PAPER_PROFILES
    profiles = paper_profiles(checkout / "profiles")
    assert all(len(p.users) == 3 for p in profiles)
    by_id = {p.id: p for p in profiles}
    assert by_id["lowreach"].signatures.high_share.max == 0.0
    assert all(p.signatures.declared() and p.abstention_share is not None for p in profiles)


def test_presets_validate():
    paper = load_config(ROOT / "configs/apor.yaml")
    mini = load_config(ROOT / "configs/mini.yaml")
    assert (paper.users_per_profile, len(paper.rooms), paper.generation.arrangements_per_env) == (3, 5, 6)
    assert paper.generation.max_objects == 20
    assert (paper.llm.concurrency, paper.llm.max_concurrency) == (None, 256)  # adaptive against a GPU server
    assert (mini.users_per_profile, mini.rooms, mini.generation.arrangements_per_env) == (1, ["kitchen"], 3)
    assert mini.generation.max_objects == 10


# ---------------------------------------------------------------- bad input


def _edit_yaml(path: Path, edit) -> None:
    data = yaml.safe_load(path.read_text())
    edit(data)
    path.write_text(yaml.safe_dump(data, sort_keys=False))


def _append_bytes(path: Path, data: bytes) -> None:
    path.write_bytes(path.read_bytes() + data)


def _replace_by_folder(path: Path) -> None:
    path.unlink()
    path.mkdir()


def _first_profile(project: Path) -> Path:
    return sorted((project / "profiles").glob("*.yaml"))[0]


BAD_INPUTS = {
    "malformed yaml": (lambda p: (p / "catalogs/rooms.yaml").write_text("rooms: [kitchen\n  - oops: ]"), "rooms.yaml", None),
    "unknown field": (
        lambda p: _edit_yaml(p / "catalogs/furniture.yaml", lambda d: d["furniture"][0].update(colour="red")),
        "furniture.yaml", "furniture.0.colour",
    ),
    "duplicate furniture id": (
        lambda p: _edit_yaml(p / "catalogs/furniture.yaml", lambda d: d["furniture"].append(d["furniture"][0])),
        "furniture.yaml", "furniture",
    ),
    "surface without level": (
        lambda p: _edit_yaml(p / "catalogs/furniture.yaml", lambda d: d["furniture"][1]["surfaces"][0].pop("level")),
        "furniture.yaml", "furniture.1.surfaces.0.level",
    ),
    "room rule with unknown type": (
        lambda p: _edit_yaml(p / "catalogs/rooms.yaml", lambda d: d["rooms"][0]["allowed"].append("hovercraft")),
        "rooms.yaml", "rooms.0.allowed",
    ),
    "duplicate object": (
        lambda p: _edit_yaml(
            p / "catalogs/objects_curated.yaml",
            lambda d: d["objects"].append({**d["objects"][0], "name": d["objects"][0]["name"].upper()}),
        ),
        "objects_curated.yaml", "objects.519.name",
    ),
    "profile without principles": (
        lambda p: _edit_yaml(_first_profile(p), lambda d: d.pop("principles")),
        ".yaml", "principles",
    ),
    "profile with empty principles": (
        lambda p: _edit_yaml(_first_profile(p), lambda d: d.update(principles=[])),
        ".yaml", "principles",
    ),
    "profile id differs from file": (
        lambda p: _edit_yaml(_first_profile(p), lambda d: d.update(id="someone_else")),
        ".yaml", "id",
    ),
    "bad level value": (
        lambda p: _edit_yaml(p / "catalogs/furniture.yaml", lambda d: d["furniture"][2]["surfaces"][0].update(level="attic")),
        "furniture.yaml", "furniture.2.surfaces.0.level",
    ),
    "profile file is a list": (lambda p: _first_profile(p).write_text("- just\n- a list\n"), ".yaml", None),
    # issue 8, item 9: rules the run depends on, checked up front
    "config room without a rule": (
        lambda p: _edit_yaml(p / "catalogs/rooms.yaml", lambda d: d.update(rooms=[r for r in d["rooms"] if r["room"] != "kitchen"])),
        "rooms.yaml", "rooms",
    ),
    "min_pieces above the allowed types": (
        lambda p: _edit_yaml(p / "catalogs/rooms.yaml", lambda d: d["rooms"][0].update(min_pieces=30, max_pieces=30)),
        "rooms.yaml", "rooms.0",
    ),
    # item 11: unreadable inputs
    "non-UTF-8 byte in a profile": (lambda p: _append_bytes(_first_profile(p), b"# caf\xe9\n"), ".yaml", None),
    "non-UTF-8 byte in the config": (lambda p: _append_bytes(p / "configs/mini.yaml", b"# caf\xe9\n"), "mini.yaml", None),
    "a folder where a catalog file goes": (lambda p: _replace_by_folder(p / "catalogs/rooms.yaml"), "rooms.yaml", None),
    # item 13: duplicate keys
    "duplicate key in a profile": (lambda p: _append_bytes(_first_profile(p), b"name: Someone Else\n"), ".yaml", "name"),
    "duplicate key in the config": (lambda p: _append_bytes(p / "configs/mini.yaml", b"seed: 7\n"), "mini.yaml", "seed"),
    "duplicate nested key": (
        lambda p: (p / "catalogs/rooms.yaml").write_text(
            (p / "catalogs/rooms.yaml").read_text().replace("min_pieces:", "max_pieces: 6\n    min_pieces:", 1)
        ),
        "rooms.yaml", "max_pieces",
    ),
    # item 14: signatures no arrangement can meet
    "level shares whose minimums exceed 1": (
        lambda p: _edit_yaml(_first_profile(p), lambda d: d.update(signatures={"low_share": {"min": 0.6}, "mid_share": {"min": 0.6}})),
        ".yaml", "signatures",
    ),
    "every level capped at zero": (
        lambda p: _edit_yaml(_first_profile(p), lambda d: d.update(
            signatures={f"{level}_share": {"max": 0.0} for level in ("low", "mid", "high")})),
        ".yaml", "signatures",
    ),
    "a share above 1": (
        lambda p: _edit_yaml(_first_profile(p), lambda d: d.update(signatures={"unplaced_ratio": {"min": 1.5}})),
        ".yaml", "signatures",
    ),
    "no surface of the room a profile may use": (
        lambda p: _edit_yaml(p / "catalogs/furniture.yaml", lambda d: [
            s.update(level="high") for piece in d["furniture"] for s in piece["surfaces"]]),
        "lowreach.yaml", "signatures",  # lowreach caps high_share at 0
    ),
    "pinned concurrency above the maximum": (
        lambda p: (p / "configs/mini.yaml").write_text(
            (p / "configs/mini.yaml").read_text().replace("concurrency: 2", "concurrency: 300")
        ),
        "mini.yaml", "llm.concurrency",
    ),
    "config with unknown field": (
        lambda p: (p / "configs/mini.yaml").write_text((p / "configs/mini.yaml").read_text() + "colour: blue\n"),
        "mini.yaml", "colour",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
def test_bad_input_is_named_and_writes_nothing(tmp_path, case):
    project = copy_project(tmp_path)
    corrupt, file_part, field = BAD_INPUTS[case]
    corrupt(project)
    config = project / "configs/mini.yaml"
    with pytest.raises(InputError) as err:
        from apor.runner import load_inputs

        load_inputs(load_config(config))
    assert file_part in str(err.value.path)
    if field:
        assert err.value.field == field, str(err.value)

    runner = CliRunner()
    for command in ("validate-inputs", "catalogs", "environments"):
        result = runner.invoke(app, [command, "--config", str(config)])
        assert result.exit_code != 0, (command, result.output)
        assert isinstance(result.exception, InputError)
    assert not (project / "datasets").exists(), "bad input must leave no output"


def test_cli_reports_bad_input_in_one_line(tmp_path):
    import subprocess
    import sys

    project = copy_project(tmp_path)
    _edit_yaml(_first_profile(project), lambda d: d.pop("principles"))
    proc = subprocess.run(
        [sys.executable, "-m", "apor", "validate-inputs", "--config", str(project / "configs/mini.yaml")],
        capture_output=True, text=True,
    )
    assert proc.returncode == 2
    assert "field 'principles'" in proc.stderr and ".yaml" in proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize("target", ["configs", "configs/missing.yaml"])
def test_a_config_that_is_a_folder_or_missing_is_one_line(tmp_path, target):
    import subprocess
    import sys

    project = copy_project(tmp_path)
    proc = subprocess.run(
        [sys.executable, "-m", "apor", "validate-inputs", "--config", str(project / target)],
        capture_output=True, text=True,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert str(project / target) in proc.stderr


def test_committed_schemas_are_current():
    result = CliRunner().invoke(app, ["schemas", "--check", "--root", str(ROOT)])
    assert result.exit_code == 0, result.output


def test_a_config_outside_configs_resolves_inputs_beside_itself(tmp_path):
    project = copy_project(tmp_path)
    own = project / "my-run.yaml"
    own.write_text((project / "configs/mini.yaml").read_text())
    assert load_config(own).root == project.resolve()
    assert load_config(project / "configs/mini.yaml").root == project.resolve()
