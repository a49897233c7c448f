"""`score_predictions`: reading a dataset and a predictions file, refusing bad rows, the report."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from apor.errors import AporError, InputError
from apor.eval.command import run_score_command
from apor.eval.report.documents import score_markdown
from apor.eval.score import InvalidPredictionsError, ScoreReport, score_predictions
from apor.models import UNPLACED
from support.parquet_footer import claim_rows
from support.scenario_fixtures import make_scenario, write_dataset

U = UNPLACED
SURF = ["shelf", "drawer", "top"]


def _dataset(tmp_path):
    goal_a = {"mug": "shelf", "mug#2": "drawer", "pen": U, "key": "top", "cup": "top", "box": "shelf"}
    clean = [
        # room, low tercile: all 6 actionable (4 placed targets, 1... see below)
        make_scenario("room-1-kitchen-a0-empty", goal_a, list(goal_a), surfaces=SURF, mode="empty",
                      profile_id="room", complexity_tercile="low"),
        make_scenario("room-1-kitchen-a0-placed2_correct", goal_a, ["mug", "mug#2", "pen", "cup"], surfaces=SURF,
                      mode="placed2_correct", profile_id="room", complexity_tercile="low"),
        make_scenario("exclusionist-1-kitchen-a0-empty", {"pen": U, "cup": U}, ["pen", "cup"], surfaces=SURF,
                      mode="empty", profile_id="exclusionist", complexity_tercile="high"),
    ]
    errors = [
        make_scenario("room-1-kitchen-a0-placed2_err1", goal_a, ["mug", "mug#2", "pen", "cup"], surfaces=SURF,
                      shown={"key": "drawer"}, mode="placed2_err1", profile_id="room", complexity_tercile="low"),
    ]
    return write_dataset(tmp_path / "ds", clean, errors)


PERFECT = [
    ("room-1-kitchen-a0-empty", "mug", "drawer"),  # twins swapped: still correct
    ("room-1-kitchen-a0-empty", "mug#2", "shelf"),
    ("room-1-kitchen-a0-empty", "pen", U),
    ("room-1-kitchen-a0-empty", "key", "top"),
    ("room-1-kitchen-a0-empty", "cup", "top"),
    ("room-1-kitchen-a0-empty", "box", "shelf"),
    ("room-1-kitchen-a0-placed2_correct", "mug", "shelf"),
    ("room-1-kitchen-a0-placed2_correct", "mug#2", "drawer"),
    ("room-1-kitchen-a0-placed2_correct", "pen", "top"),  # wrong: abstention missed
    ("room-1-kitchen-a0-placed2_correct", "cup", "shelf"),  # wrong
    ("exclusionist-1-kitchen-a0-empty", "pen", U),
    ("exclusionist-1-kitchen-a0-empty", "cup", "drawer"),  # wrong
    ("room-1-kitchen-a0-placed2_err1", "mug", "shelf"),
    ("room-1-kitchen-a0-placed2_err1", "mug#2", "shelf"),  # wrong (shelf already taken by mug's target count)
    ("room-1-kitchen-a0-placed2_err1", "pen", U),
    ("room-1-kitchen-a0-placed2_err1", "cup", "top"),
]


def _write(tmp_path, rows, name="preds.csv"):
    frame = pd.DataFrame(rows, columns=["scenario_id", "instance_id", "surface_id"])
    path = tmp_path / name
    if name.endswith(".csv"):
        frame.to_csv(path, index=False)
    else:
        frame.to_parquet(path)
    return path


@pytest.mark.parametrize("name", ["preds.csv", "preds.parquet"])
def test_scores_by_hand(tmp_path, name):
    ds = _dataset(tmp_path)
    report = score_predictions(ds, _write(tmp_path, PERFECT, name))
    assert isinstance(report, ScoreReport)
    assert report.n_scenarios == 4 and report.n_scenarios_available == 4 and not report.subset
    # room clean: empty (1, 1, 1); placed2_correct mix 2/4, place 2/3, abs 0/1 -> room (0.75, 5/6, 0.5)
    room = report.by_profile["room"]
    assert (room.pa_mix, room.pa_place, room.pa_abs) == pytest.approx((0.75, 5 / 6, 0.5))
    # exclusionist: mix 1/2, place undefined, abs 1/2
    excl = report.by_profile["exclusionist"]
    assert excl.pa_place is None and excl.pa_mix == pytest.approx(0.5) and excl.pa_abs == pytest.approx(0.5)
    # overall = unweighted mean over the two profiles; pa_place only from room
    assert report.overall.pa_mix == pytest.approx((0.75 + 0.5) / 2)
    assert report.overall.pa_place == pytest.approx(5 / 6)
    assert report.overall.pa_abs == pytest.approx((0.5 + 0.5) / 2)
    # errors split is not in the main tables but in by_mode / by_split
    assert report.by_mode["placed2_err1"].pa_mix == pytest.approx(3 / 4)
    assert report.by_split["errors"].pa_mix == pytest.approx(3 / 4)
    assert report.n_by_split == {"clean": 3, "errors": 1, "all": 4}
    assert report.by_tercile["high"].pa_mix == pytest.approx(0.5)
    assert report.by_tercile["low"].pa_mix == pytest.approx(0.75)


def test_parsec_metrics_by_hand(tmp_path):
    report = score_predictions(_dataset(tmp_path), _write(tmp_path, PERFECT))
    # room empty: all right (twins swapped) -> 0, 0, 0, 1.
    # room placed2_correct (shown: key top, box shelf): pen (goal UNPLACED) on top and cup (goal top) on shelf:
    #   SED 2, IPC 2; IGO 1: the goal groups shelf {mug, box}, drawer {mug#2}, top {key, cup} are best kept
    #   on their own surfaces, where only cup is missing; placement accuracy (4 - 2) / 4.
    # exclusionist empty: cup (goal UNPLACED) on drawer: SED 1, IPC 1, IGO 0 (no goal group), 1/2.
    assert report.parsec_by_profile == {
        "exclusionist": {"sed": 1.0, "ipc": 1.0, "igo": 0.0, "placement_accuracy": 0.5},
        "room": {"sed": 1.0, "ipc": 1.0, "igo": 0.5, "placement_accuracy": 0.75},
    }
    assert report.parsec_overall == {"sed": 1.0, "ipc": 1.0, "igo": 0.25, "placement_accuracy": 0.625}
    assert report.parsec_overall["placement_accuracy"] == pytest.approx(report.overall.pa_mix)  # on clean scenarios
    # The corrupted scenario (key shown on drawer, goal top) is scored but not averaged: key and mug#2 off.
    err = next(s for s in report.scenarios if s.split == "errors")
    assert (err.parsec.sed, err.parsec.ipc) == (2, 2)


def test_subset_is_scored_and_said(tmp_path):
    ds = _dataset(tmp_path)
    rows = [r for r in PERFECT if r[0] == "exclusionist-1-kitchen-a0-empty"]
    report = score_predictions(ds, _write(tmp_path, rows))
    assert report.n_scenarios == 1 and report.subset
    assert list(report.by_profile) == ["exclusionist"]
    assert "subset" in score_markdown(report)
    assert report.to_dict()["subset"] is True


def _refused(tmp_path, rows, allow_missing=False):
    ds = _dataset(tmp_path)
    path = _write(tmp_path, rows)
    with pytest.raises(InvalidPredictionsError) as info:
        score_predictions(ds, path, allow_missing=allow_missing)
    assert str(path) in str(info.value)
    assert isinstance(info.value, AporError)
    return info.value


def test_unknown_scenario_refused_with_rows_and_count(tmp_path):
    rows = [*PERFECT, ("nobody-a0-empty", "mug", "shelf"), ("nobody-a0-empty", "pen", U)]
    err = _refused(tmp_path, rows)
    (problem,) = err.problems
    assert problem.kind == "unknown scenario_id" and problem.count == 2
    assert f"row {len(PERFECT) + 1} ('nobody-a0-empty')" in str(err)


def test_unknown_and_non_actionable_instances_refused(tmp_path):
    rows = [*PERFECT, ("room-1-kitchen-a0-placed2_correct", "key", "top"),  # in the partial scene
            ("room-1-kitchen-a0-empty", "ghost", "top")]
    err = _refused(tmp_path, rows)
    kinds = {p.kind: p.count for p in err.problems}
    assert kinds == {
        "instance not actionable in its scenario (it lies in the partial scene)": 1,
        "unknown instance_id for its scenario": 1,
    }
    assert "'ghost'" in str(err) and "'key'" in str(err)


def test_surface_outside_s_plus_refused(tmp_path):
    rows = [r if r[1] != "box" else (r[0], r[1], "fridge_a.shelf_1") for r in PERFECT]
    err = _refused(tmp_path, rows)
    (problem,) = err.problems
    assert problem.kind.startswith("surface_id outside") and problem.count == 1
    assert "'fridge_a.shelf_1'" in str(err)


def test_duplicate_rows_refused_even_when_they_agree(tmp_path):
    rows = [*PERFECT, PERFECT[0], PERFECT[1]]
    err = _refused(tmp_path, rows)
    (problem,) = err.problems
    assert problem.kind == "duplicated (scenario_id, instance_id)" and problem.count == 2
    assert "same as row 1" in str(err)


def test_missing_objects_refused_unless_allowed(tmp_path):
    rows = [r for r in PERFECT if not (r[0] == "room-1-kitchen-a0-empty" and r[1] in ("box", "key"))]
    err = _refused(tmp_path, rows)
    (problem,) = err.problems
    assert problem.kind.startswith("actionable object without a prediction") and problem.count == 2

    ds = tmp_path / "ds"
    report = score_predictions(ds, tmp_path / "preds.csv", allow_missing=True)
    assert report.n_missing_predictions == 2
    empty = next(s for s in report.scenarios if s.scenario_id == "room-1-kitchen-a0-empty")
    assert (empty.correct_place, empty.n_place) == (3, 5)  # key and box count as wrong
    assert "no prediction" in score_markdown(report)


def test_many_problems_listed_together_and_capped(tmp_path):
    rows = [*PERFECT] + [("nobody", f"x{i}", "shelf") for i in range(9)] + [("room-1-kitchen-a0-empty", "pen", "roof")]
    err = _refused(tmp_path, rows)
    text = str(err)
    assert "unknown scenario_id: 9" in text and "(4 more)" in text
    assert "surface_id outside" in text  # pen's row: first bad surface; the first good pen row stays
    assert len(err.problems) == 2


def test_bad_files(tmp_path):
    ds = _dataset(tmp_path)
    bad = tmp_path / "preds.csv"
    bad.write_text("scenario_id,instance\nroom-1-kitchen-a0-empty,mug\n")
    with pytest.raises(InputError, match="surface_id|instance_id"):
        score_predictions(ds, bad)
    with pytest.raises(InputError, match="not found"):
        score_predictions(ds, tmp_path / "absent.csv")
    (tmp_path / "preds.txt").write_text("x")
    with pytest.raises(InputError, match="unknown predictions format"):
        score_predictions(ds, tmp_path / "preds.txt")
    with pytest.raises(InputError, match="missing scenario file"):
        score_predictions(ds, _write(tmp_path, PERFECT), variant="raw")
    empty = tmp_path / "empty.csv"
    empty.write_text("scenario_id,instance_id,surface_id\n")
    with pytest.raises(InputError, match="no prediction rows"):
        score_predictions(ds, empty)
    blank = tmp_path / "blank.csv"
    blank.write_text("scenario_id,instance_id,surface_id\nroom-1-kitchen-a0-empty,mug,\n")
    with pytest.raises(InvalidPredictionsError, match="empty scenario_id, instance_id or surface_id"):
        score_predictions(ds, blank, allow_missing=True)


def test_markdown_and_json(tmp_path):
    ds = _dataset(tmp_path)
    preds = _write(tmp_path, PERFECT)
    out = tmp_path / "report.json"
    md = run_score_command(preds, ds, json_path=out)
    assert "Table III" in md and "Table V" in md and "Table VI" in md
    assert "Table IV" not in md  # the runtime table: a predictions file carries no timing
    # Table III row: Room 0.75, Exclusionist 0.50, average triplet
    assert "| preds | 0.75 | 0.50 | 0.62 \\| 0.83 \\| 0.50 |" in md
    assert "| Model | Room | Exclusionist |" in md
    data = json.loads(out.read_text())
    assert data["overall"]["pa_mix"] == pytest.approx(0.625)
    assert data["by_profile"]["exclusionist"]["pa_place"] is None
    assert data["counts"]["by_mode"]["placed2_err1"] == 1
    assert data["parsec"]["overall"] == {"sed": 1.0, "ipc": 1.0, "igo": 0.25, "placement_accuracy": 0.625}
    assert set(data["parsec"]["by_profile"]) == {"room", "exclusionist"}
    assert data["history"] == {"seen": {"accuracy": None, "objects": 0}, "unseen": {"accuracy": 0.75, "objects": 12}}
    assert "| preds | 1.00 | 1.00 | 0.25 | 0.62 |" in md  # PARSEC's metrics
    assert "| preds | – (0 objects) | 0.75 (12 objects) |" in md  # seen / unseen
    frame = ScoreReport.per_scenario_frame(score_predictions(ds, preds))
    assert len(frame) == 4 and frame["pa_place"].isna().sum() == 1
    assert dict(zip(frame["scenario_id"], frame["sed"])) == {
        "exclusionist-1-kitchen-a0-empty": 1, "room-1-kitchen-a0-empty": 0,
        "room-1-kitchen-a0-placed2_correct": 2, "room-1-kitchen-a0-placed2_err1": 2,
    }
    assert frame["n_unseen"].sum() == 16


def test_a_scenario_file_read_as_records_names_the_bad_row_and_field_or_the_absent_column(synthetic_dataset, tmp_path):
    """read_scenario_file goes through the dataset's one conversion (dataset.scenario_records)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from apor.eval.score import read_scenario_file

    table = pq.read_table(synthetic_dataset / "scenarios" / "reduced40" / "clean.parquet")
    path = tmp_path / "clean.parquet"
    pq.write_table(table, path)
    assert [s.scenario_id for s in read_scenario_file(path)] == table["scenario_id"].to_pylist()
    rooms = table["room"].to_pylist()
    rooms[2] = "garage"
    pq.write_table(table.set_column(table.schema.get_field_index("room"), "room", pa.array(rooms, pa.string())), path)
    with pytest.raises(InputError) as caught:
        read_scenario_file(path)
    assert (caught.value.path, caught.value.field) == (path, "room") and caught.value.message.startswith("row 2: ")
    pq.write_table(table.drop_columns(["goal", "history"]), path)
    with pytest.raises(InputError) as caught:
        read_scenario_file(path)
    assert (caught.value.path, caught.value.field) == (path, "history") and "(and 1 more)" in caught.value.message


@pytest.mark.parametrize("group_rows", [None, 2**40], ids=["row groups honest", "row groups claim too many"])
def test_a_parquet_footer_that_understates_its_rows_is_refused_once_the_rows_pass_the_bound(tmp_path, group_rows):
    """The footer says 16 rows (the count of a valid file) over 200,000 real ones: the rows are
    counted as they are decoded, whatever the file's or its row groups' counts say."""
    ds = _dataset(tmp_path)
    path = _write(tmp_path, PERFECT * 12_500, "lying.parquet")
    claim_rows(path, len(PERFECT), group_rows)
    with pytest.raises(InputError, match=r"lying\.parquet: its footer says 16 rows, but it holds more than 1,016"):
        score_predictions(ds, path)
