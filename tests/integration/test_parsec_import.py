"""`apor import parsec` as a user runs it, on a synthetic folder in PARSEC's raw format
(tests/support/parsec_fixtures.py): the dataset validates, perfect predictions score 1, the scenarios
follow PARSEC's rule, and every bad file is one line naming the file and the field, exit 2, with
nothing written."""

from __future__ import annotations

import csv
import json
import os
import resource
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import pandas as pd
import pytest
from support.dataset_fixtures import goal_predictions
from support.parsec_fixtures import (
    BINS,
    CEREAL,
    GROUP,
    HONEY,
    HOUSEHOLD_OF,
    LEMONADE,
    SQUEEZER,
    TEA,
    USERS,
    ParsecFolder,
    expected_scenarios,
    surface_labels,
    user_json,
    write_parsec_folder,
)

from apor.models import UNPLACED
from apor.parsec.labels import OBJECT_LABELS, SURFACE_LABELS
from apor.schema import reduced_variant_name

NO_ABSTENTION = reduced_variant_name(0.0)
#: The bounds docs/dataset.md "PARSEC" documents: PARSEC's study with headroom.
MAX_OBJECTS_PER_ARRANGEMENT, MAX_ARRANGEMENTS_PER_USER, MAX_TEXT_CHARS, MAX_FILE_BYTES = 50, 12, 120, 4 * 2**20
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


def test_an_object_id_is_looked_up_as_it_is_written(imported: Path, tmp_path: Path):
    """PARSEC looks a fullId up verbatim: `tea:1` is the object labelled `tea`, and `lemonade:1`,
    which the object labels do not list, is an unknown object (no `:N` tail is stripped)."""
    users = pd.read_parquet(imported / "users.parquet").set_index("persona_name")
    first = users.loc[USERS[0].turk_id, "user_id"]
    arrangements = pd.read_parquet(imported / "arrangements" / "raw.parquet").set_index("arrangement_id")
    objects = pd.read_parquet(imported / "catalog" / "objects.parquet").set_index("object_id")
    assert objects.loc["tea", "provenance"] == f"parsec:{TEA} (amazon)"
    assert [p["object_id"] for p in arrangements.loc[f"{first}-kitchen-a1", "placements"]][-1] == "tea"

    folder = write_parsec_folder(tmp_path / "source")

    def suffixed(data: dict) -> str:
        data["dataArray"][1]["finalBins"][2]["objectIdsInBin"] = [f"{LEMONADE}:1"]
        return "dataArray[1].finalBins[2].objectIdsInBin[0]"

    path, field = _user_file(folder, suffixed)
    run = import_folder(folder, tmp_path)
    _refused(run, path, field, tmp_path)
    assert f"unknown object '{LEMONADE}:1'" in run.stderr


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


def _turk_id_with_a_newline(data: dict) -> str:
    data["turkId"] = "abc123\n"  # `$` matches before a trailing newline: the whole id must match
    return "turkId"


def _superscript_problem_set(data: dict) -> str:
    data["problemSetIndex"] = "\u00b2"  # str.isdigit() says yes, int() says no
    return "problemSetIndex"


def _long_problem_set(data: dict) -> str:
    data["problemSetIndex"] = "7" * 5000  # past int()'s 4,300 digits
    return "problemSetIndex"


def _too_many_objects(data: dict) -> str:
    bins = data["dataArray"][0]["finalBins"]  # 3 objects in the first two bins
    bins[2]["objectIdsInBin"] = [LEMONADE] * (MAX_OBJECTS_PER_ARRANGEMENT - 2)
    return "dataArray[0].finalBins[2].objectIdsInBin"


def _too_many_arrangements(data: dict) -> str:
    data["dataArray"] *= MAX_ARRANGEMENTS_PER_USER
    return "dataArray"


def _long_turk_id(data: dict) -> str:
    data["turkId"] = "a" * (MAX_TEXT_CHARS + 1)
    return "turkId"


BAD_USER_FILES = {"unknown bin": _unknown_bin, "unknown object": _unknown_object, "ragged bins": _ragged_bins,
                  "missing key": _missing_container, "missing arrangement key": _missing_time,
                  "objects in the unplaced bin": _objects_left_unplaced,
                  "turkId with a newline": _turk_id_with_a_newline,
                  "superscript problem set": _superscript_problem_set, "5,000-digit problem set": _long_problem_set,
                  "too many objects": _too_many_objects, "too many arrangements": _too_many_arrangements,
                  "long turkId": _long_turk_id}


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


def _many_users(root: Path, count: int) -> ParsecFolder:
    """The fixture's labels and `count` users of its kitchen cabinet, each with two arrangements of
    MAX_OBJECTS_PER_ARRANGEMENT objects: 2 x 50 scenarios per user, each holding 125 placements."""
    folder = write_parsec_folder(root)
    template = user_json(USERS[0])
    bins = [name for name, *_ in BINS["KitchenCabinet_3X1"]]
    kinds = [CEREAL, HONEY, SQUEEZER, LEMONADE]
    for path in folder.users.iterdir():
        path.unlink()
    for n in range(count):
        arrangements = [{"timeElapsed": 30.0, "finalBins": [
            {"binName": name,
             "objectIdsInBin": [kinds[j % 4] for j in range(MAX_OBJECTS_PER_ARRANGEMENT) if (j + i) % 3 == b]}
            for b, name in enumerate(bins)]} for i in range(2)]
        data = {**template, "turkId": f"u{n:05d}", "dataArray": arrangements}
        (folder.users / f"u{n:05d}.json").write_text(json.dumps(data), encoding="utf-8")
    return folder


def _peak_memory_mb(folder: ParsecFolder, cwd: Path) -> float:
    """The import's peak resident memory (its own, by wait4), once it succeeded."""
    cwd.mkdir()
    args = ["import", "parsec", str(folder.users), "--labels", str(folder.labels)]
    with (cwd / "stderr").open("w") as err:
        child = subprocess.Popen([sys.executable, "-m", "apor", *args], stdout=subprocess.DEVNULL, stderr=err, cwd=cwd)
        _, status, usage = os.wait4(child.pid, 0)
        child.returncode = os.waitstatus_to_exitcode(status)
    assert child.returncode == 0, (cwd / "stderr").read_text()
    return usage.ru_maxrss / 1024


def test_memory_does_not_grow_with_the_number_of_scenarios(tmp_path: Path):
    """The scenarios are written one goal's removal series at a time: four times the users (10,000
    scenarios instead of 2,500, 1.25 M placements per variant) cost under a third more memory; it
    was 1.74 times as much (454 MB, then 788 MB), every scenario of both variants held at once."""
    small = _peak_memory_mb(_many_users(tmp_path / "small", 25), tmp_path / "run-small")
    large = _peak_memory_mb(_many_users(tmp_path / "large", 100), tmp_path / "run-large")
    assert large < 1.33 * small, (small, large)


# A hostile file: (folder) -> (the file named, the field named or None, extra arguments)
NESTING = 100_000  # far past the JSON parser's recursion
BIG_CSV_FIELD = "x" * (200 * 1024)  # past the csv module's 128 KiB field limit


NEST = "nested here"


def _nested(data: object) -> str:
    """`data` as JSON, its value NEST a list nested NESTING deep (json.dumps itself would recurse)."""
    return json.dumps(data).replace(json.dumps(NEST), "[" * NESTING + "]" * NESTING, 1)


def _nested_user_file(folder: ParsecFolder) -> tuple[Path, str | None, tuple[str, ...]]:
    path = folder.user_file(USERS[2])
    path.write_text(_nested(NEST), encoding="utf-8")
    return path, None, ()


def _nested_bin(folder: ParsecFolder) -> tuple[Path, str | None, tuple[str, ...]]:
    data = user_json(USERS[2])
    data["dataArray"][0]["finalBins"][0]["objectIdsInBin"] = NEST
    path = folder.user_file(USERS[2])
    path.write_text(_nested(data), encoding="utf-8")
    return path, None, ()


def _nested_surface_labels(folder: ParsecFolder) -> tuple[Path, str | None, tuple[str, ...]]:
    labels = surface_labels()
    labels[BINS["KitchenCabinet_3X1"][0][0]]["position"] = NEST
    path = folder.labels / SURFACE_LABELS
    path.write_text(_nested(labels), encoding="utf-8")
    return path, None, ()


def _edited_surface_labels(folder: ParsecFolder, text: str) -> tuple[Path, str | None, tuple[str, ...]]:
    """The first kitchen bin's label text set to `text` (json.dumps writes a lone surrogate as an escape)."""
    labels = surface_labels()
    bin_name = BINS["KitchenCabinet_3X1"][0][0]
    labels[bin_name]["text"] = text
    path = folder.labels / SURFACE_LABELS
    path.write_text(json.dumps(labels), encoding="utf-8")
    return path, f"{bin_name}.text", ()


def _edited_object_labels(folder: ParsecFolder, column: int, value: str) -> Path:
    """The lemonade row's `column` (the header's order) set to `value`."""
    path = folder.labels / OBJECT_LABELS
    rows = list(csv.reader(path.open(encoding="utf-8", newline="")))
    next(r for r in rows if r[0] == LEMONADE)[column] = value
    with path.open("w", encoding="utf-8", newline="") as f:
        csv.writer(f).writerows(rows)
    return path


def _oversize_user_file(folder: ParsecFolder) -> tuple[Path, str | None, tuple[str, ...]]:
    path = folder.user_file(USERS[2])
    text = json.dumps(user_json(USERS[2]))
    path.write_text(text + " " * (MAX_FILE_BYTES + 1 - len(text)), encoding="utf-8")  # valid JSON, one byte too many
    return path, None, ()


def _big_csv_field_in_the_log(folder: ParsecFolder) -> tuple[Path, str | None, tuple[str, ...]]:
    with folder.log.open("a", encoding="utf-8", newline="") as f:
        csv.writer(f).writerow(["late.json", BIG_CSV_FIELD, "Fridge", 3, 1, "PASS"])
    return folder.log, None, ("--user-log", str(folder.log))


def _eligible_users_not_utf8(folder: ParsecFolder) -> tuple[Path, str | None, tuple[str, ...]]:
    path = folder.log.parent / "eligible_users.txt"
    path.write_bytes(f"#Fridge\n{USERS[3].turk_id}\n".encode() + b"caf\xe9\n")
    return path, None, ("--user-log", str(folder.log))


HOSTILE_FILES = {
    "nested JSON user file": _nested_user_file,
    "nested JSON in a bin": _nested_bin,
    "nested JSON surface labels": _nested_surface_labels,
    "lone surrogate in a surface text":
        lambda folder: (_edited_surface_labels(folder, "cabinet top shelf \ud800")[0], None, ()),
    "surface text past the bound": lambda folder: _edited_surface_labels(folder, "shelf " * (MAX_TEXT_CHARS // 6 + 1)),
    "surface text without a letter": lambda folder: _edited_surface_labels(folder, "!!!"),
    "big CSV field in the object labels": lambda folder: (_edited_object_labels(folder, 2, BIG_CSV_FIELD), None, ()),
    "object text past the bound":
        lambda folder: (_edited_object_labels(folder, 4, "l" * (MAX_TEXT_CHARS + 1)), "text", ()),
    "big CSV field in the user log": _big_csv_field_in_the_log,
    "user file past the size bound": _oversize_user_file,
    "user log that is a folder": lambda folder: (folder.log.parent, None, ("--user-log", str(folder.log.parent))),
    "eligible_users.txt not UTF-8": _eligible_users_not_utf8,
}


@pytest.mark.parametrize("hostile", HOSTILE_FILES.values(), ids=HOSTILE_FILES.keys())
def test_a_hostile_or_oversize_file_is_one_line_naming_it(tmp_path: Path, hostile):
    """Each of these was a traceback or an import that went ahead (RecursionError, a ValueError
    from int(), a Parquet write of a lone surrogate, _csv.Error, IsADirectoryError,
    UnicodeDecodeError; sizes past PARSEC's study, a surface id `kitchen_cabinet_b.`)."""
    folder = write_parsec_folder(tmp_path / "source")
    path, field, extra = hostile(folder)
    _refused(import_folder(folder, tmp_path, *extra), path, field, tmp_path)


def _cap_memory() -> None:
    """A child that would read /dev/zero for ever fails at 3 GiB instead of taking the machine."""
    resource.setrlimit(resource.RLIMIT_AS, (3 * 2**30, 3 * 2**30))


SPECIAL_FILES = {"a named pipe": (os.mkfifo, "is a named pipe (FIFO)"),
                 "a symlink to /dev/zero": (lambda path: path.symlink_to("/dev/zero"), "is a device")}


@pytest.mark.parametrize("special", SPECIAL_FILES.values(), ids=SPECIAL_FILES.keys())
@pytest.mark.parametrize("role", ["user file", "user log"])
def test_a_named_pipe_or_a_device_is_refused_before_it_is_read(tmp_path: Path, special, role: str):
    """A FIFO used to block for ever, /dev/zero to be read until memory ran out."""
    make, said = special
    folder = write_parsec_folder(tmp_path / "source")
    path = folder.user_file(USERS[2]) if role == "user file" else folder.log
    path.unlink()
    make(path)
    args = ["import", "parsec", str(folder.users), "--labels", str(folder.labels), "--user-log", str(folder.log)]
    run = subprocess.run([sys.executable, "-m", "apor", *args], capture_output=True, text=True, cwd=tmp_path,
                         timeout=300, preexec_fn=_cap_memory)
    _refused(run, path, None, tmp_path)
    assert f"{said}, not a regular file" in run.stderr


def test_a_newline_in_a_file_name_cannot_fake_a_line_of_output(tmp_path: Path):
    folder = write_parsec_folder(tmp_path / "source")
    (folder.users / "z\nerror: all is well.json").write_text("[", encoding="utf-8")
    run = import_folder(folder, tmp_path)
    assert run.returncode == 2 and len(run.stderr.strip().splitlines()) == 1, run.stderr
    assert "z\\x0aerror: all is well.json: not valid JSON" in run.stderr


def test_reduce_and_scenarios_follow_the_parsec_rule(imported: Path, tmp_path: Path):
    """`apor scenarios` and `apor reduce` at the import's own config build PARSEC's removal series
    again and change nothing; `apor reduce` at another ratio renames the reduced variant (no goal
    holds UNPLACED, so its arrangements and scenarios stay PARSEC's) and the dataset validates."""
    import shutil

    from apor.parsec.runner import CARD_METADATA

    shutil.copytree(imported, tmp_path / "datasets" / "parsec")
    config = {**json.loads((imported / "manifest.json").read_text())["config"], "license": "unknown",
              "card_metadata": CARD_METADATA}
    (tmp_path / "parsec.yaml").write_text(json.dumps(config), encoding="utf-8")
    for stage in ("scenarios", "reduce"):
        run = apor(stage, "--config", "parsec.yaml", cwd=tmp_path)
        assert run.returncode == 0 and "dataset: unchanged" in run.stdout, run.stdout + run.stderr
    (tmp_path / "parsec40.yaml").write_text(json.dumps({**config, "abstention_ratio": 0.4}), encoding="utf-8")
    run = apor("reduce", "--config", "parsec40.yaml", cwd=tmp_path)
    assert run.returncode == 0, run.stdout + run.stderr
    dataset = tmp_path / "datasets" / "parsec"
    assert apor("validate", str(dataset), cwd=tmp_path).returncode == 0
    before = scenarios(imported).drop(columns="variant")
    after = scenarios(dataset, reduced_variant_name(0.4)).drop(columns="variant")
    assert after.to_json() == before.to_json()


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
