"""`apor import parsec` as a user runs it, on a synthetic folder in PARSEC's raw format
(tests/support/parsec_fixtures.py): the dataset validates, perfect predictions score 1, the scenarios
follow PARSEC's rule, and every bad file is one line naming the file and the field, exit 2, with
nothing written."""

from __future__ import annotations

import json
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import pandas as pd
import pytest
from support.dataset_fixtures import goal_predictions
from support.parsec_fixtures import (
    BINS,
    GROUP,
    HOUSEHOLD_OF,
    LEMONADE,
    USERS,
    ParsecFolder,
    expected_scenarios,
    user_json,
    write_parsec_folder,
)

from apor.models import UNPLACED
from apor.schema import reduced_variant_name

NO_ABSTENTION = reduced_variant_name(0.0)
TERCILE_OF_GROUP = {"U-1D": "low", "U-2D": "mid", "Non-Uniform": "high"}
PASSING = [u for u in USERS if u.acq != "FAIL"]


def apor(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "apor", *args], capture_output=True, text=True, cwd=cwd, timeout=600)


def import_folder(folder: ParsecFolder, cwd: Path, *extra: str) -> subprocess.CompletedProcess:
    return apor("import", "parsec", str(folder.users), "--labels", str(folder.labels), *extra, cwd=cwd)


@pytest.fixture(scope="module")
def imported(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The fixture folder imported with its user log: datasets/parsec."""
    root = tmp_path_factory.mktemp("parsec")
    folder = write_parsec_folder(root / "source")
    run = import_folder(folder, root, "--user-log", str(folder.log))
    assert run.returncode == 0, run.stderr
    return root / "datasets" / "parsec"


def scenarios(dataset: Path, variant: str = NO_ABSTENTION, split: str = "clean") -> pd.DataFrame:
    return pd.read_parquet(dataset / "scenarios" / variant / f"{split}.parquet")


def test_the_import_validates_and_perfect_predictions_score_one(imported: Path, tmp_path: Path):
    run = apor("validate", str(imported), cwd=tmp_path)
    assert run.returncode == 0, run.stdout + run.stderr
    predictions = tmp_path / "perfect.csv"
    goal_predictions(imported, NO_ABSTENTION).to_csv(predictions, index=False)
    run = apor("score", str(predictions), "--dataset", str(imported), "--json", str(tmp_path / "s.json"), cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["overall"]["pa_mix"] == 1.0 and summary["overall"]["pa_abs"] is None  # nothing to abstain on
    assert summary["parsec"]["overall"]["placement_accuracy"] == 1.0


def test_the_scenario_count_is_parsecs_rule(imported: Path):
    """n scenarios per kept goal of n objects, users with two kept arrangements or more, the user
    that failed the attention check left out; the raw variant is the same, nothing in errors."""
    for variant in (NO_ABSTENTION, "raw"):
        assert len(scenarios(imported, variant)) == expected_scenarios(PASSING)
        assert len(scenarios(imported, variant, "errors")) == 0
    users = pd.read_parquet(imported / "users.parquet")
    assert sorted(users.persona_name) == sorted(u.turk_id for u in PASSING)


def test_each_goal_is_a_seeded_removal_series_over_the_other_arrangements(imported: Path):
    frame = scenarios(imported)
    arrangements = pd.read_parquet(imported / "arrangements" / "raw.parquet")
    by_env = arrangements.groupby("env_id").arrangement_id.apply(list).to_dict()
    series = defaultdict(dict)
    for s in frame.itertuples():
        series[s.target_arrangement_id][s.mode] = s
    for goal_id, modes in series.items():
        goal = modes["removed1"].goal
        n = len(goal)
        assert sorted(modes) == sorted(f"removed{m}" for m in range(1, n + 1))
        removed: set[str] = set()
        for m in range(1, n + 1):
            s = modes[f"removed{m}"]
            actionable = {a["instance_id"] for a in s.actionable}
            assert removed < actionable and len(actionable) == m  # one more object out each step
            removed = actionable
            assert s.k == n - m and len(s.partial) == n - m
            truth = {g["instance_id"]: g["surface_id"] for g in goal}
            assert all(truth[p["instance_id"]] == p["surface_id"] for p in s.partial)
            assert list(s.history_ids) == [a for a in by_env[s.env_id] if a != goal_id]
        assert UNPLACED not in {g["surface_id"] for g in goal}


def test_instances_households_and_groups_are_recorded(imported: Path):
    """S+ is the instance's bins (PARSEC's order) plus UNPLACED; the furniture piece is the instance
    (variant letter = household); the Table II group is the complexity tercile."""
    envs = pd.read_parquet(imported / "environments.parquet")
    furniture = pd.read_parquet(imported / "catalog" / "furniture.parquet").set_index("furniture_id")
    users = pd.read_parquet(imported / "users.parquet").set_index("user_id")
    surfaces = pd.read_parquet(imported / "catalog" / "surfaces.parquet").set_index("surface_id")
    by_turk = {u.turk_id: u for u in USERS}
    frame = scenarios(imported)
    for env in envs.itertuples():
        user = by_turk[users.loc[env.user_id, "persona_name"]]
        (piece,) = env.furniture_ids
        assert user.instance in furniture.loc[piece, "description"]
        assert piece.endswith("_" + "abc"[HOUSEHOLD_OF[user.instance] - 1])
        assert [surfaces.loc[s, "name"] for s in env.surface_ids] == [text for _, text, _, _ in BINS[user.instance]]
        assert env.complexity_tercile == TERCILE_OF_GROUP[GROUP[user.instance]]
        rows = frame[frame.env_id == env.env_id]
        assert all(list(s) == [*env.surface_ids, UNPLACED] for s in rows.surfaces)
        assert set(rows.complexity_tercile) <= {env.complexity_tercile}
    assert set(frame.complexity_tercile) == {"low", "mid", "high"}


def test_the_filter_drops_are_recorded_and_duplicates_kept(imported: Path):
    users = pd.read_parquet(imported / "users.parquet").set_index("persona_name")
    second = users.loc[USERS[1].turk_id, "user_id"]
    failures = pd.read_parquet(imported / "failures.parquet")
    reasons = {f.arrangement_id: list(f.reasons) for f in failures.itertuples()}
    assert set(reasons) == {f"{second}-kitchen-a1", f"{second}-kitchen-a3"}
    assert "fewer than 2 distinct objects" in reasons[f"{second}-kitchen-a1"][0]
    assert f"{second}-kitchen-a0" in reasons[f"{second}-kitchen-a3"][0]
    arrangements = pd.read_parquet(imported / "arrangements" / "raw.parquet").set_index("arrangement_id")
    first = users.loc[USERS[0].turk_id, "user_id"]
    objects = pd.read_parquet(imported / "catalog" / "objects.parquet").set_index("object_id")
    lemonade = objects.index[objects.provenance.str.startswith(f"parsec:{LEMONADE} ")][0]
    instances = [p["instance_id"] for p in arrangements.loc[f"{first}-kitchen-a0", "placements"]]
    assert instances.count(lemonade) == 1 and f"{lemonade}#2" in instances  # the id repeated: two instances
    assert lemonade in [p["object_id"] for p in arrangements.loc[f"{first}-kitchen-a1", "placements"]]  # `:1` stripped


def test_without_a_user_log_every_user_is_imported_and_the_seed_decides_the_orders(tmp_path: Path):
    folder = write_parsec_folder(tmp_path / "source")
    for name, seed in (("a", "42"), ("b", "42"), ("c", "7")):
        run = import_folder(folder, tmp_path, "--name", name, "--seed", seed)
        assert run.returncode == 0, run.stderr
    files = {name: json.loads((tmp_path / "datasets" / name / "manifest.json").read_text())["files"] for name in "abc"}
    clean = f"scenarios/{NO_ABSTENTION}/clean.parquet"
    assert files["a"][clean]["rows"] == expected_scenarios(USERS)
    assert files["a"][clean]["sha256"] == files["b"][clean]["sha256"]
    assert files["a"][clean]["sha256"] != files["c"][clean]["sha256"]


# ------------------------------------------------------------------ bad files


def _user_file(folder: ParsecFolder, change) -> tuple[Path, str]:
    user = USERS[0]
    data = user_json(user)
    field = change(data)
    folder.user_file(user).write_text(json.dumps(data), encoding="utf-8")
    return folder.user_file(user), field


def _unknown_bin(data: dict) -> str:
    data["dataArray"][1]["finalBins"][0]["binName"] = "kitchen-cabinet-9X9-shelf-top"
    return "dataArray[1].finalBins[0].binName"


def _unknown_object(data: dict) -> str:
    data["dataArray"][2]["finalBins"][1]["objectIdsInBin"][1] = "no_such_object"
    return "dataArray[2].finalBins[1].objectIdsInBin[1]"


def _ragged_bins(data: dict) -> str:
    del data["dataArray"][3]["finalBins"][1]
    return "dataArray[3].finalBins"


def _missing_container(data: dict) -> str:
    del data["containerType"]
    return "containerType"


def _missing_time(data: dict) -> str:
    del data["dataArray"][0]["timeElapsed"]
    return "dataArray[0].timeElapsed"


def _objects_left_unplaced(data: dict) -> str:
    data["dataArray"][0]["finalBins"].append({"binName": "unplaced_surface", "objectIdsInBin": [LEMONADE]})
    return "dataArray[0].finalBins[3].objectIdsInBin"


BAD_USER_FILES = {"unknown bin": _unknown_bin, "unknown object": _unknown_object, "ragged bins": _ragged_bins,
                  "missing key": _missing_container, "missing arrangement key": _missing_time,
                  "objects in the unplaced bin": _objects_left_unplaced}


def _refused(run: subprocess.CompletedProcess, path: Path, field: str | None, cwd: Path) -> None:
    assert run.returncode == 2, run.stdout + run.stderr
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in run.stderr, run.stderr
    assert str(path) in lines[0] and (field is None or f"'{field}'" in lines[0]), lines[0]
    assert not (cwd / "datasets").exists()  # nothing written, not even the lock file


@pytest.mark.parametrize("change", BAD_USER_FILES.values(), ids=BAD_USER_FILES.keys())
def test_a_bad_user_file_is_one_line_naming_file_and_field(tmp_path: Path, change):
    folder = write_parsec_folder(tmp_path / "source")
    path, field = _user_file(folder, change)
    _refused(import_folder(folder, tmp_path), path, field, tmp_path)


def test_a_file_that_is_not_json_is_named(tmp_path: Path):
    folder = write_parsec_folder(tmp_path / "source")
    path = folder.user_file(USERS[2])
    path.write_text('{"turkId": "c3d4e5f6", "dataArray": [', encoding="utf-8")
    run = import_folder(folder, tmp_path)
    _refused(run, path, None, tmp_path)
    assert "not valid JSON" in run.stderr


def test_a_label_file_without_a_column_is_named(tmp_path: Path):
    folder = write_parsec_folder(tmp_path / "source")
    path = folder.labels / "object_labels_2024_06_26.csv"
    path.write_text(path.read_text(encoding="utf-8").replace(",text,", ",label,", 1), encoding="utf-8")
    _refused(import_folder(folder, tmp_path), path, "text", tmp_path)


def test_a_user_log_without_the_attention_check_is_named(tmp_path: Path):
    folder = write_parsec_folder(tmp_path / "source")
    folder.log.write_text(folder.log.read_text(encoding="utf-8").replace("ACQ", "Check", 1), encoding="utf-8")
    _refused(import_folder(folder, tmp_path, "--user-log", str(folder.log)), folder.log, "ACQ", tmp_path)


def test_the_validator_holds_a_parsec_dataset_to_parsecs_rule(imported: Path, tmp_path: Path):
    """A removal series with a scenario missing, one whose removed objects are not the previous
    ones plus one, and an APOR mode are each named (a copy of the dataset, its manifest left stale)."""
    import shutil

    import pyarrow as pa
    import pyarrow.parquet as pq

    copy = tmp_path / "parsec"
    shutil.copytree(imported, copy)
    path = copy / "scenarios" / NO_ABSTENTION / "clean.parquet"
    rows = pq.read_table(path).to_pylist()
    goal = rows[0]["target_arrangement_id"]
    kept = [r for r in rows if r["scenario_id"] != f"{goal}-removed2"]  # a gap in the series
    third = next(r for r in kept if r["scenario_id"] == f"{goal}-removed3")
    third["mode"], third["scenario_id"] = "empty", f"{goal}-empty"  # an APOR mode
    other = next(r for r in kept if r["target_arrangement_id"] != goal and r["mode"] == "removed2" and len(r["goal"]) >= 3)
    first = next(r for r in kept if r["scenario_id"] == f"{other['target_arrangement_id']}-removed1")
    (x,) = (a["instance_id"] for a in first["actionable"])
    out = [p["instance_id"] for p in other["goal"] if p["instance_id"] != x][:2]  # two others out, x still shown
    other["partial"] = [p for p in other["goal"] if p["instance_id"] not in out]
    other["actionable"] = [{"instance_id": p["instance_id"], "object_id": p["object_id"]}
                           for p in other["goal"] if p["instance_id"] in out]
    pq.write_table(pa.Table.from_pylist(kept, schema=pq.read_schema(path)), path)
    run = apor("validate", str(copy), cwd=tmp_path)
    assert run.returncode == 1
    assert f"[{goal}-removed2]: feasible scenario is missing" in run.stdout
    assert f"[{goal}-empty]: unknown mode 'empty'" in run.stdout
    assert f"[{other['scenario_id']}]: does not remove the objects of {first['scenario_id']}" in run.stdout


def test_fidelity_and_the_viewer_work_on_it_unchanged(imported: Path, tmp_path: Path):
    """`apor fidelity` measures it (no signatures declared: nothing to judge) and `apor view`
    serves its pages, as on any dataset."""
    import httpx2
    from support.view_fixtures import Viewer

    run = apor("fidelity", str(imported), cwd=tmp_path)
    assert run.returncode == 0 and "PARSEC participant" in run.stdout, run.stderr
    scenario = scenarios(imported).iloc[0]
    with Viewer(imported) as viewer:
        for page in ("", "arrangements", "scenarios", f"scenario/{scenario.scenario_id}",
                     f"arrangement/{scenario.target_arrangement_id}", f"environment/{scenario.env_id}"):
            answer = httpx2.get(viewer.url + page, timeout=60)
            assert answer.status_code == 200, (page, answer.text[-1000:])
