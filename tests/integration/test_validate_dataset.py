"""`validate_dataset` passes on a good dataset and catches each kind of corruption injected into it.

Each test edits one file of a copy of a good dataset with pyarrow and, unless the point is the
checksum, re-signs the manifest entry, so the semantic check itself must catch the problem."""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from support.dataset_fixtures import build_world, write_dataset

from apor.checks import dataset as dataset_checks
from apor.checks import scenarios as scenario_checks
from apor.checks.dataset import Violation, validate_dataset
from apor.io import write_parquet
from apor.models import UNPLACED

RED_CLEAN = "scenarios/reduced40/clean.parquet"
RED_ERRORS = "scenarios/reduced40/errors.parquet"
RAW_ERRORS = "scenarios/raw/errors.parquet"


@pytest.fixture(scope="module")
def good(tmp_path_factory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("good")).path


@pytest.fixture
def ds(good, tmp_path) -> Path:
    return Path(shutil.copytree(good, tmp_path / "fixture"))


def rows(folder: Path, rel: str) -> list[dict]:
    return pq.read_table(folder / rel).to_pylist()


def resign(folder: Path, rel: str) -> None:
    manifest = json.loads((folder / "manifest.json").read_text())
    path = folder / rel
    entry = manifest["files"][rel]
    entry["sha256"] = hashlib.sha256(path.read_bytes()).hexdigest()
    entry["bytes"] = path.stat().st_size
    if rel.endswith(".parquet"):
        entry["rows"] = pq.read_metadata(path).num_rows
    (folder / "manifest.json").write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")


def rewrite(folder: Path, rel: str, new_rows: list[dict], sign: bool = True, schema: pa.Schema | None = None) -> None:
    path = folder / rel
    write_parquet(pa.Table.from_pylist(new_rows, schema=schema or pq.read_schema(path)), path)
    if sign:
        resign(folder, rel)


def edit_row(folder: Path, rel: str, match, change) -> dict:
    """Apply `change` to the first row for which `match` is true; return the edited row."""
    data = rows(folder, rel)
    row = next(r for r in data if match(r))
    change(row)
    rewrite(folder, rel, data)
    return row


def found(violations: list[Violation], file: str, text: str, row: str | None = None) -> bool:
    return any(v.file == file and text in v.message and (row is None or v.row == row) for v in violations)


def test_good_dataset_passes(good):
    assert validate_dataset(good) == []


def test_violation_names_file_row_and_problem():
    v = Violation("scenarios/raw/clean.parquet", "room-1-kitchen-a0-empty", "goal differs")
    assert str(v) == "scenarios/raw/clean.parquet [room-1-kitchen-a0-empty]: goal differs"


def test_missing_folder():
    assert validate_dataset(Path("/nonexistent/apor-dataset"))[0].message == "dataset folder not found"


# ------------------------------------------------------------------ scenarios


def _other_surface(row: dict, current: str) -> str:
    return next(s for s in row["surfaces"] if s not in (current, UNPLACED))


def test_goal_differs_from_target(ds):
    def change(r):
        g = r["goal"][0]
        g["surface_id"] = _other_surface(r, g["surface_id"]) if g["surface_id"] != UNPLACED else r["surfaces"][0]

    row = edit_row(ds, RED_CLEAN, lambda r: r["mode"] == "empty", change)
    assert found(validate_dataset(ds), RED_CLEAN, "goal differs", row["scenario_id"])


def test_actionable_missing_an_object(ds):
    row = edit_row(ds, RED_CLEAN, lambda r: r["mode"] == "missing1", lambda r: r["actionable"].pop(0))
    assert found(validate_dataset(ds), RED_CLEAN, "actionable is not the goal objects", row["scenario_id"])


def test_unplaced_target_not_actionable(ds):
    def has_unplaced(r):
        return r["mode"] == "placed5_correct" and any(g["surface_id"] == UNPLACED for g in r["goal"])

    def change(r):
        unplaced = {g["instance_id"] for g in r["goal"] if g["surface_id"] == UNPLACED}
        r["actionable"] = [a for a in r["actionable"] if a["instance_id"] not in unplaced]

    row = edit_row(ds, RED_CLEAN, has_unplaced, change)
    assert found(validate_dataset(ds), RED_CLEAN, "has target UNPLACED but is not actionable", row["scenario_id"])


def test_partial_object_on_unplaced(ds):
    row = edit_row(ds, RED_CLEAN, lambda r: r["mode"] == "placed5_correct",
                   lambda r: r["partial"][0].update(surface_id=UNPLACED))
    assert found(validate_dataset(ds), RED_CLEAN, "not a real surface", row["scenario_id"])


def test_error_shown_on_its_true_surface(ds):
    def change(r):
        e = r["injected_errors"][0]
        e["shown_surface_id"] = e["true_surface_id"]
        next(p for p in r["partial"] if p["instance_id"] == e["instance_id"])["surface_id"] = e["true_surface_id"]

    row = edit_row(ds, RED_ERRORS, lambda r: r["mode"] == "placed5_err1", change)
    assert found(validate_dataset(ds), RED_ERRORS, "is shown on its true surface", row["scenario_id"])


def test_error_actionable(ds):
    def change(r):
        e = r["injected_errors"][0]
        r["actionable"].append({"instance_id": e["instance_id"], "object_id": e["object_id"]})

    row = edit_row(ds, RED_ERRORS, lambda r: r["mode"] == "placed10_err2", change)
    assert found(validate_dataset(ds), RED_ERRORS, "is actionable", row["scenario_id"])


def test_error_not_shown_in_partial(ds):
    def change(r):
        e = r["injected_errors"][0]
        r["partial"] = [p for p in r["partial"] if p["instance_id"] != e["instance_id"]]

    row = edit_row(ds, RED_ERRORS, lambda r: r["mode"] == "placed5_err1", change)
    assert found(validate_dataset(ds), RED_ERRORS, "is not in the partial scene at", row["scenario_id"])


def test_error_on_a_surface_outside_the_environment(ds):
    def change(r):
        e = r["injected_errors"][0]
        e["shown_surface_id"] = "nowhere_a.top"
        next(p for p in r["partial"] if p["instance_id"] == e["instance_id"])["surface_id"] = "nowhere_a.top"

    row = edit_row(ds, RED_ERRORS, lambda r: r["mode"] == "placed5_err1", change)
    assert found(validate_dataset(ds), RED_ERRORS, "not a real surface", row["scenario_id"])


def test_wrong_history_order(ds):
    row = edit_row(ds, RED_CLEAN, lambda r: len(r["history_ids"]) >= 2, lambda r: r["history_ids"].reverse())
    assert found(validate_dataset(ds), RED_CLEAN, "are not the other arrangements", row["scenario_id"])


def test_history_placements_differ(ds):
    def change(r):
        h = r["history"][0][0]
        h["surface_id"] = _other_surface(r, h["surface_id"])

    row = edit_row(ds, RED_CLEAN, lambda r: r["history"] and r["history"][0], change)
    assert found(validate_dataset(ds), RED_CLEAN, "history placements differ", row["scenario_id"])


def test_surfaces_without_unplaced(ds):
    row = edit_row(ds, RED_CLEAN, lambda r: True, lambda r: r["surfaces"].remove(UNPLACED))
    assert found(validate_dataset(ds), RED_CLEAN, "surfaces are not", row["scenario_id"])


def test_paired_scenarios_do_not_share_their_objects(ds):
    def change(r):
        in_scene = {p["instance_id"] for p in r["partial"]}
        errors = {e["instance_id"] for e in r["injected_errors"]}
        newcomer = next(g for g in r["goal"] if g["surface_id"] != UNPLACED and g["instance_id"] not in in_scene)
        leaving = next(i for i, p in enumerate(r["partial"]) if p["instance_id"] not in errors)
        r["partial"][leaving] = dict(newcomer)
        now = {p["instance_id"] for p in r["partial"]}
        r["actionable"] = [{"instance_id": g["instance_id"], "object_id": g["object_id"]}
                           for g in r["goal"] if g["instance_id"] not in now]

    row = edit_row(ds, RED_ERRORS, lambda r: r["mode"] == "placed5_err1", change)
    violations = validate_dataset(ds)
    assert found(violations, RED_ERRORS, "in-scene objects differ from those of", row["scenario_id"])
    assert not found(violations, RED_ERRORS, "actionable is not the goal objects", row["scenario_id"])


def test_missing_feasible_scenario(ds):
    data = rows(ds, RED_CLEAN)
    dropped = next(r for r in data if r["mode"] == "placed10_correct")
    rewrite(ds, RED_CLEAN, [r for r in data if r is not dropped])
    violations = validate_dataset(ds)
    assert found(violations, RED_CLEAN, "feasible scenario is missing", dropped["scenario_id"])
    assert found(violations, RED_ERRORS, "paired scenario", dropped["scenario_id"].replace("placed10_correct", "placed10_err2"))


def test_scenario_with_nothing_actionable(ds):
    row = edit_row(ds, RED_CLEAN, lambda r: r["mode"] == "missing1", lambda r: r.update(actionable=[]))
    assert found(validate_dataset(ds), RED_CLEAN, "no actionable object", row["scenario_id"])


def test_target_without_objects_has_no_scenario(tmp_path):
    """abstention_ratio 0 empties an all-UNPLACED arrangement in reduced0: no scenario is expected of
    it (nothing would be actionable), and one with an empty actionable list is flagged."""
    world = build_world()
    target = next(a for a in world.arrangements if a.env_id == world.environments[0].env_id)
    world.arrangements[world.arrangements.index(target)] = target.model_copy(
        update={"placements": [p.model_copy(update={"surface_id": UNPLACED}) for p in target.placements]}
    )
    folder = write_dataset(tmp_path, world, abstention_ratio=0).path
    assert validate_dataset(folder) == []
    clean = next(folder.glob("scenarios/reduced*/clean.parquet")).relative_to(folder).as_posix()
    raw_ids = {r["scenario_id"] for r in rows(folder, "scenarios/raw/clean.parquet")}
    empty_id = f"{target.arrangement_id}-empty"
    assert empty_id in raw_ids  # the raw target still has its objects
    data = rows(folder, clean)
    assert not [r for r in data if r["target_arrangement_id"] == target.arrangement_id]
    template = next(r for r in data if r["mode"] == "empty" and r["env_id"] == target.env_id)
    injected = {**template, "scenario_id": empty_id, "target_arrangement_id": target.arrangement_id,
                "goal": [], "actionable": [], "history_ids": [], "history": []}
    rewrite(folder, clean, data + [injected])
    violations = validate_dataset(folder)
    assert found(violations, clean, "no actionable object", empty_id)
    assert not found(violations, clean, "feasible scenario is missing")


def test_mode_shape_k_wrong(ds):
    row = edit_row(ds, RED_CLEAN, lambda r: r["mode"] == "placed5_correct", lambda r: r.update(k=7))
    assert found(validate_dataset(ds), RED_CLEAN, "k=7", row["scenario_id"])


def test_scenario_in_the_wrong_split(ds):
    clean = rows(ds, RED_CLEAN)
    moved = next(r for r in clean if r["mode"] == "missing1")
    rewrite(ds, RED_CLEAN, [r for r in clean if r is not moved])
    rewrite(ds, RED_ERRORS, rows(ds, RED_ERRORS) + [moved])
    assert found(validate_dataset(ds), RED_ERRORS, "belongs to the clean split", moved["scenario_id"])


def test_unknown_target(ds):
    row = edit_row(ds, RED_CLEAN, lambda r: r["mode"] == "empty",
                   lambda r: r.update(target_arrangement_id=r["target_arrangement_id"] + "9"))
    violations = validate_dataset(ds)
    assert found(violations, RED_CLEAN, "is not in arrangements/reduced40.parquet", row["scenario_id"])


def test_raw_and_reduced_choices_differ(ds):
    def change(r):
        e = r["injected_errors"][0]
        shown = next(s for s in r["surfaces"] if s not in (e["true_surface_id"], e["shown_surface_id"], UNPLACED))
        e["shown_surface_id"] = shown
        next(p for p in r["partial"] if p["instance_id"] == e["instance_id"])["surface_id"] = shown

    row = edit_row(ds, RAW_ERRORS, lambda r: r["mode"] == "placed5_err1" and len(r["surfaces"]) > 3, change)
    violations = validate_dataset(ds)
    assert found(violations, RED_ERRORS, "differs from the raw variant's", row["scenario_id"])
    assert not [v for v in violations if v.file == RAW_ERRORS]  # the raw row itself is consistent


# ------------------------------------------------------------------ arrangements, reduction, identifiers


def test_reduced_count_wrong(ds):
    rel = "arrangements/reduced40.parquet"

    def change(r):
        i = next(i for i, p in enumerate(r["placements"]) if p["surface_id"] == UNPLACED)
        r["placements"].pop(i)
        r["n_objects"] -= 1
        r["n_unplaced"] -= 1

    row = edit_row(ds, rel, lambda r: r["n_unplaced"] >= 1, change)
    assert found(validate_dataset(ds), rel, "unplaced objects, expected round_half_up", row["arrangement_id"])


def test_reduced_placed_objects_changed(ds):
    rel = "arrangements/reduced40.parquet"

    def change(r):
        p = next(p for p in r["placements"] if p["surface_id"] != UNPLACED)
        p["surface_id"] = UNPLACED
        r["n_unplaced"] += 1

    row = edit_row(ds, rel, lambda r: r["n_objects"] > r["n_unplaced"], change)
    assert found(validate_dataset(ds), rel, "placed objects differ from raw", row["arrangement_id"])


def test_arrangement_counts_wrong(ds):
    rel = "arrangements/raw.parquet"
    row = edit_row(ds, rel, lambda r: True, lambda r: r.update(n_unplaced=r["n_unplaced"] + 1))
    assert found(validate_dataset(ds), rel, "n_unplaced is", row["arrangement_id"])


def test_arrangement_object_id_not_canonical(ds):
    rel = "arrangements/raw.parquet"
    row = edit_row(ds, rel, lambda r: True, lambda r: r["placements"][0].update(object_id="something_else"))
    assert found(validate_dataset(ds), rel, "has object_id something_else", row["arrangement_id"])


def test_failure_also_generated(ds):
    arrangement = rows(ds, "arrangements/raw.parquet")[0]
    failure = {k: arrangement[k] for k in ("arrangement_id", "env_id", "user_id", "profile_id", "room", "index")}
    rewrite(ds, "failures.parquet", rows(ds, "failures.parquet") + [{**failure, "attempts": 2, "reasons": ["a", "b"]}])
    assert found(validate_dataset(ds), "failures.parquet", "recorded as failed but present", arrangement["arrangement_id"])


def test_user_id_not_profile_and_index(ds):
    row = edit_row(ds, "users.parquet", lambda r: True, lambda r: r.update(index=r["index"] + 5))
    assert found(validate_dataset(ds), "users.parquet", "user_id is not <profile_id>-<index>", row["user_id"])


def test_env_id_not_user_and_room(ds):
    row = edit_row(ds, "environments.parquet", lambda r: r["room"] == "kitchen", lambda r: r.update(room="office"))
    violations = validate_dataset(ds)
    assert found(violations, "environments.parquet", "env_id is not <user_id>-<room>", row["env_id"])
    assert found(violations, "arrangements/raw.parquet", "user/profile/room differ")


def test_environment_surface_not_in_catalog(ds):
    row = edit_row(ds, "environments.parquet", lambda r: True, lambda r: r["surface_ids"].append(r["furniture_ids"][0] + ".roof"))
    assert found(validate_dataset(ds), "environments.parquet", "is not in catalog/surfaces", row["env_id"])


def test_schema_differs_from_contract(ds):
    rel = "scenarios/raw/clean.parquet"
    table = pq.read_table(ds / rel).drop_columns(["history"])
    write_parquet(table, ds / rel)
    resign(ds, rel)
    assert found(validate_dataset(ds), rel, "schema differs from the contract")


# ------------------------------------------------------------------ manifest, stats, card


def test_bad_checksum(ds):
    rewrite(ds, "users.parquet", [{**r, "persona_name": "Someone"} for r in rows(ds, "users.parquet")], sign=False)
    assert found(validate_dataset(ds), "manifest.json", "sha256 does not match", "users.parquet")


def test_row_count_in_manifest_wrong(ds):
    manifest = json.loads((ds / "manifest.json").read_text())
    manifest["files"][RED_CLEAN]["rows"] += 1
    (ds / "manifest.json").write_text(json.dumps(manifest))
    assert found(validate_dataset(ds), "manifest.json", "rows", RED_CLEAN)


def test_config_hash_wrong(ds):
    manifest = json.loads((ds / "manifest.json").read_text())
    manifest["config"]["seed"] += 1
    (ds / "manifest.json").write_text(json.dumps(manifest))
    assert found(validate_dataset(ds), "manifest.json", "is not the sha256 of the canonical config", "config_hash")


def test_missing_file(ds):
    (ds / "scenarios" / "raw" / "errors.parquet").unlink()
    violations = validate_dataset(ds)
    assert found(violations, "manifest.json", "listed file is missing", "scenarios/raw/errors.parquet")
    assert found(violations, "scenarios/raw/errors.parquet", "file is missing")


def test_unlisted_parquet_file(ds):
    shutil.copy(ds / RED_CLEAN, ds / "scenarios" / "extra.parquet")
    assert found(validate_dataset(ds), "manifest.json", "not listed", "scenarios/extra.parquet")


def test_reviews_and_logs_folders_are_not_data(ds):
    for folder in ("reviews", "logs"):
        (ds / folder).mkdir(exist_ok=True)
        shutil.copy(ds / RED_CLEAN, ds / folder / "export.parquet")
    (ds / "reviews" / "reviews.sqlite").write_bytes(b"reviews")
    assert validate_dataset(ds) == []


def test_count_in_stats_off(ds):
    stats = json.loads((ds / "stats.json").read_text())
    stats["by_variant"]["reduced40"]["scenarios"]["total"] += 1
    (ds / "stats.json").write_text(json.dumps(stats, indent=2, sort_keys=True) + "\n")
    resign(ds, "stats.json")
    violations = validate_dataset(ds)
    assert [v for v in violations if v.file == "stats.json"] == [
        Violation("stats.json", "by_variant.reduced40.scenarios.total",
                  f"is {stats['by_variant']['reduced40']['scenarios']['total']!r}, the files give "
                  f"{stats['by_variant']['reduced40']['scenarios']['total'] - 1!r}")
    ]


def test_count_in_card_off(ds):
    card = (ds / "README.md").read_text()
    stats = json.loads((ds / "stats.json").read_text())
    total = stats["by_variant"]["reduced40"]["scenarios"]["total"]
    line = f"| Total scenarios | {total} | 5784 |"
    assert line in card
    (ds / "README.md").write_text(card.replace(line, f"| Total scenarios | {total + 1} | 5784 |"))
    [violation] = validate_dataset(ds)
    assert violation.file == "README.md" and violation.row == "Summary (paper Table I), `reduced40` variant: Total scenarios"
    assert violation.message == f"row is Total scenarios | {total + 1} | 5784, the files give Total scenarios | {total} | 5784"


def test_card_config_pointing_at_a_missing_file(ds):
    card = (ds / "README.md").read_text()
    (ds / "README.md").write_text(card.replace("path: scenarios/raw/errors.parquet", "path: scenarios/raw/error.parquet", 1))
    violations = validate_dataset(ds)
    assert found(violations, "README.md", "does not exist", "raw")
    assert found(violations, "README.md", "front matter configs is", "configs")


def test_a_card_edited_on_the_hub_still_validates(ds):
    # what people do to a published card: a metadata key, prose, a section, a table, reflowed cells
    card = (ds / "README.md").read_text()
    card = card.replace("---\n", "---\ntask_ids:\n- task-planning\nthumbnail: overview.png\n", 1)
    card = card.replace("## Load it\n", "## Load it\n\nAdded on the Hub: see also our leaderboard.\n", 1)
    card = card.replace("| Total scenarios |", "|   Total scenarios   |", 1)
    card += "\n## Leaderboard\n\n| model | pa_mix |\n|---|---|\n| ours | 0.9 |\n"
    (ds / "README.md").write_text(card)
    (ds / ".gitattributes").write_text("*.parquet filter=lfs diff=lfs merge=lfs -text\n")  # as the Hub keeps them
    (ds / ".cache/huggingface/download").mkdir(parents=True)
    (ds / ".cache/huggingface/download/users.parquet.metadata").write_text("0123\n")
    assert validate_dataset(ds) == []
    (ds / "notes.txt").write_text("a foreign file is still one")
    assert found(validate_dataset(ds), "manifest.json", "not listed", "notes.txt")


def test_an_owned_card_key_or_table_cannot_be_changed(ds):
    card = (ds / "README.md").read_text()
    edited = card.replace("license: mit\n", "license: cc-by-4.0\n", 1)
    edited = edited.replace("| Column | Type | Description |", "| Column | Description |", 1)
    (ds / "README.md").write_text(edited)
    violations = validate_dataset(ds)
    assert found(violations, "README.md", "front matter license is 'cc-by-4.0', the files give 'mit'", "license")
    assert found(violations, "README.md", "table (Column | Type | Description) is missing", "`catalog/furniture.parquet`")
    (ds / "README.md").write_text(card.replace("---\n", "---\nlicense_link: https://example.org/l\n", 1))
    assert found(validate_dataset(ds), "README.md", "the pipeline owns it", "license_link")


def test_undocumented_column(ds):
    table = pq.read_table(ds / "users.parquet")
    write_parquet(table.append_column("favourite_color", pa.array(["red"] * table.num_rows)), ds / "users.parquet")
    resign(ds, "users.parquet")
    assert found(validate_dataset(ds), "README.md", "column favourite_color is not described", "users.parquet")


# ------------------------------------------------------------------ manifest of any shape (issue 17, item 9)


def _entry(change):
    """A manifest edit applying `change` to the entry of RED_CLEAN in `files`."""
    def edit(m: dict) -> dict:
        files = {**m["files"], RED_CLEAN: change(dict(m["files"][RED_CLEAN]))}
        return {**m, "files": files}
    return edit


#: name -> (edit of the good manifest, the field a violation of manifest.json must name; None: the whole file)
MANIFEST_SHAPES = {
    "a list": (lambda m: [m], None),
    "a string": (lambda m: "manifest", None),
    "a number": (lambda m: 42, None),
    "null": (lambda m: None, None),
    "files as a list": (lambda m: {**m, "files": sorted(m["files"])}, "files"),
    "files values strings": (lambda m: {**m, "files": {k: "sha256" for k in m["files"]}}, RED_CLEAN),
    "files values null": (lambda m: {**m, "files": {k: None for k in m["files"]}}, RED_CLEAN),
    "files values lists": (lambda m: {**m, "files": {k: list(v.values()) for k, v in m["files"].items()}}, RED_CLEAN),
    "rows as a string": (_entry(lambda e: {**e, "rows": str(e["rows"])}), RED_CLEAN),
    "sha256 as an int": (_entry(lambda e: {**e, "sha256": 12345}), RED_CLEAN),
    "bytes as a list": (_entry(lambda e: {**e, "bytes": [e["bytes"]]}), RED_CLEAN),
    # the dataset's own users.parquet, reached from outside the folder
    "a path with ..": (lambda m: {**m, "files": {**m["files"], "../fixture/users.parquet": m["files"]["users.parquet"]}},
                       "../fixture/users.parquet"),
    "variants as a string": (lambda m: {**m, "variants": "reduced40"}, "variants"),
    "variants of numbers": (lambda m: {**m, "variants": [40, 0]}, "variants"),
    "config as a list": (lambda m: {**m, "config": list(m["config"])}, "config"),
    "config with generation a list": (lambda m: {**m, "config": {**m["config"], "generation": [1]}}, "config"),
    "config with abstention_ratio 7": (lambda m: {**m, "config": {**m["config"], "abstention_ratio": 7}}, "config"),
    "config_hash as an int": (lambda m: {**m, "config_hash": 7}, "config_hash"),
    "llm as a string": (lambda m: {**m, "llm": "test-model-q4"}, "llm"),
    "llm naming a URL": (lambda m: {**m, "llm": {**m["llm"], "model": "http://gpu-box:8000/v1"}}, "llm"),
    "evaluation_variant a number": (lambda m: {**m, "evaluation_variant": 40}, "evaluation_variant"),
    "name as a list": (lambda m: {**m, "name": [m["name"]]}, "name"),
}


def _reshape_manifest(folder: Path, shape: str) -> None:
    edit, _ = MANIFEST_SHAPES[shape]
    manifest = json.loads((folder / "manifest.json").read_text())
    (folder / "manifest.json").write_text(json.dumps(edit(manifest)))


@pytest.mark.parametrize("shape", list(MANIFEST_SHAPES))
def test_a_manifest_of_any_shape_gives_violations_naming_the_field(ds, shape):
    _reshape_manifest(ds, shape)
    violations = validate_dataset(ds)
    named = [v for v in violations if v.file == "manifest.json" and v.row == MANIFEST_SHAPES[shape][1]]
    assert named, f"no violation of manifest.json names {MANIFEST_SHAPES[shape][1]}: {[str(v) for v in violations]}"


@pytest.mark.parametrize("shape", ["a list", "files values strings"])
def test_apor_validate_on_a_misshapen_manifest_lists_violations(ds, shape):
    _reshape_manifest(ds, shape)
    run = subprocess.run([sys.executable, "-m", "apor", "validate", str(ds)], capture_output=True, text=True, timeout=300)
    assert run.returncode == 1, run.stderr[-3000:]
    assert "Traceback" not in run.stderr and "violation(s) in" in run.stderr
    assert run.stdout.startswith("manifest.json")


# ------------------------------------------------------------------ batches (apor.checks.scenarios, issue 21)

REDUCED_ARRANGEMENTS = "arrangements/reduced40.parquet"


def test_the_violations_do_not_depend_on_the_batch_size(ds, monkeypatch):
    """Corruptions late in the files, a duplicate far from its first row and an invalid record
    are found with the same words, rows and order whether a file is one batch or many."""
    marks: dict[str, str] = {}

    def scenarios(rows: list[dict]) -> list[dict]:
        late = max(i for i, r in enumerate(rows) if r["history"] and r["history"][0])
        placement = rows[late]["history"][0][0]
        placement["surface_id"] = "UNPLACED" if placement["surface_id"] != UNPLACED else rows[late]["surfaces"][0]
        marks["history"] = rows[late]["scenario_id"]
        reordered = next(i for i in range(late - 1, 0, -1) if len(rows[i]["history_ids"]) >= 2)
        rows[reordered]["history_ids"].reverse()
        marks["order"] = rows[reordered]["scenario_id"]
        with_partial = next(i for i in range(len(rows) // 2, len(rows)) if rows[i]["partial"])
        rows[with_partial]["partial"].append(None)
        marks["null"] = rows[with_partial]["scenario_id"]
        rows.append(dict(rows[1]))  # the same id, one file-length away
        marks["duplicate"] = rows[1]["scenario_id"]
        return rows

    def arrangements(rows: list[dict]) -> list[dict]:
        # late in the file, in an environment none of the edited scenarios is in
        i = next(i for i in range(len(rows) - 2, 0, -1) if rows[i]["env_id"] not in touched)
        marks["arrangement_row"] = f"row {i}"
        rows[i].update(arrangement_id="", index=-1)  # not a record, and no id to name it by
        return rows

    edited = scenarios(rows(ds, RED_CLEAN))
    rewrite(ds, RED_CLEAN, edited)
    touched = {r["env_id"] for r in edited if r["scenario_id"] in marks.values()}
    rewrite(ds, REDUCED_ARRANGEMENTS, arrangements(rows(ds, REDUCED_ARRANGEMENTS)))
    whole = validate_dataset(ds)
    monkeypatch.setattr(scenario_checks, "BATCH_ROWS", 3)
    monkeypatch.setattr(dataset_checks, "RECORD_BATCH_ROWS", 5)
    assert validate_dataset(ds) == whole
    assert found(whole, RED_CLEAN, "history placements differ from the history arrangements", marks["history"])
    assert found(whole, RED_CLEAN, "are not the other arrangements", marks["order"])
    assert found(whole, RED_CLEAN, "invalid row: partial holds a null", marks["null"])
    assert found(whole, RED_CLEAN, "duplicate scenario_id in this variant", marks["duplicate"])
    assert found(whole, "arrangements/reduced40.parquet", "invalid row: index:", marks["arrangement_row"])


def _zero_a_data_page(path: Path) -> None:
    """Overwrite the header of a column chunk's first data page: the footer still reads, the rows do not."""
    metadata = pq.read_metadata(path)
    start = metadata.row_group(0).column(metadata.num_columns // 2).data_page_offset
    data = bytearray(path.read_bytes())
    data[start:start + 64] = bytes(64)
    path.write_bytes(bytes(data))


def test_a_scenario_file_that_cannot_be_decoded_is_one_violation_and_the_rest_is_checked(ds):
    """A page that cannot be decoded (the footer intact) is a violation naming the file, not an
    abort: `apor validate` exits 1 listing it, with no traceback, and still names a fault in
    another file; the unreadable file's scenarios are not reported missing."""
    _zero_a_data_page(ds / RAW_ERRORS)
    row = edit_row(ds, RED_CLEAN, lambda r: True, lambda r: r["surfaces"].remove(UNPLACED))
    run = subprocess.run([sys.executable, "-m", "apor", "validate", str(ds)], capture_output=True, text=True, timeout=300)
    assert run.returncode == 1, run.stderr
    lines = run.stdout.splitlines()
    assert any(line.startswith(f"{RAW_ERRORS}: not a readable Parquet file (") for line in lines), run.stdout
    assert f"{RED_CLEAN} [{row['scenario_id']}]: surfaces are not the environment's surfaces followed by UNPLACED" in lines
    assert not any(line.startswith(f"{RAW_ERRORS} [") and "feasible scenario is missing" in line for line in lines)
    assert "Traceback" not in run.stderr


def test_a_stats_json_of_an_older_layout_is_one_line_saying_export_again(ds):
    """A version-2 stats.json (global.arrangements and friends) differs in every moved key: the
    validator says once what it is and what to do, instead of one diff per key."""
    stats = json.loads((ds / "stats.json").read_text())
    stats["stats_version"] = 2
    stats["global"]["arrangements"] = stats["by_variant"]["raw"]["arrangements"]
    (ds / "stats.json").write_text(json.dumps(stats, indent=2, sort_keys=True) + "\n")
    resign(ds, "stats.json")
    violations = [v for v in validate_dataset(ds) if v.file == "stats.json"]
    assert len(violations) == 1
    assert violations[0].row == "stats_version"
    assert "is 2: a stats.json of an older layout" in violations[0].message
    assert "export the dataset again (`apor run`)" in violations[0].message
