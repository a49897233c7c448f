"""Every figure of stats.json has one route and one copy (issue 20, item 1): the card's Table I and the
fidelity report are computed from one reading of the files (apor.figures), and stats.json (layout
version 3) keeps each figure once."""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterator
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from apor.card import STATS_VERSION, compute_stats
from apor.checks.dataset import validate_dataset
from apor.dataset import DatasetLayout
from apor.errors import InputError
from apor.fidelity import FidelityReport, fidelity_report
from apor import figures
from apor.figures import read_figures
from apor.models import UNPLACED


@pytest.fixture(scope="module")
def dataset(synthetic_dataset: Path) -> Path:
    return synthetic_dataset


def _unplaced_actionable_by_hand(layout: DatasetLayout, variant: str) -> dict[str, list[int]]:
    """profile -> [actionable objects whose target surface is UNPLACED, actionable objects], over the
    clean scenarios, straight from the Parquet rows (the definition, not the package's code)."""
    targets = {
        a["arrangement_id"]: {p["instance_id"] for p in a["placements"] if p["surface_id"] == UNPLACED}
        for a in pq.read_table(layout.arrangements(variant)).to_pylist()
    }
    out: dict[str, list[int]] = {}
    clean = pq.read_table(layout.scenarios(variant, "clean"), columns=["profile_id", "target_arrangement_id", "actionable"])
    for s in clean.to_pylist():
        counts = out.setdefault(s["profile_id"], [0, 0])
        counts[0] += sum(a["instance_id"] in targets[s["target_arrangement_id"]] for a in s["actionable"])
        counts[1] += len(s["actionable"])
    return out


def _leaves(data: object, path: str = "") -> Iterator[tuple[str, object]]:
    """(key path, value) of every number of a JSON document (lists by index)."""
    if isinstance(data, dict):
        for key, value in data.items():
            yield from _leaves(value, f"{path}.{key}" if path else key)
    elif isinstance(data, list):
        for i, value in enumerate(data):
            yield from _leaves(value, f"{path}[{i}]")
    elif isinstance(data, (int, float)) and not isinstance(data, bool):
        yield path, data


def test_stats_json_keeps_each_figure_once(dataset: Path):
    stats = json.loads((dataset / "stats.json").read_text())
    assert stats["stats_version"] == STATS_VERSION == 3
    for counts in stats["by_variant"].values():
        assert "unplaced_ratio" not in counts  # the fidelity report's overall holds it
        assert all(set(p) == {"clean", "errors"} for p in counts["profiles"].values())  # unp_ratio: the report's
    overall, separability = stats["fidelity"]["overall"], stats["fidelity"]["separability"]
    assert "gt_unplaced_ratio_actionable" not in overall  # by_variant's gt_unplaced_ratio
    # the raw arrangement count: by_variant.raw.arrangements, once
    arrangements = stats["by_variant"]["raw"]["arrangements"]
    assert [k for k, v in _leaves(stats) if v == arrangements and k.endswith("arrangements")] == ["by_variant.raw.arrangements",
                                                                                                "by_variant.reduced40.arrangements"]
    assert "arrangements" not in stats["global"] and "arrangements" not in overall and "arrangements" not in separability
    # read back, the whole report is what the files give (signatures: tests/integration/test_fidelity.py)
    report = fidelity_report(dataset)
    assert FidelityReport.from_stats(stats).to_json() == report.to_json()
    assert report.overall["arrangements"] == report.separability.arrangements == arrangements
    card = (dataset / "README.md").read_text()
    assert "`stats.json` layout version: **3**" in card
    assert f"| Arrangements total | {arrangements} | 900 |" in card


def test_the_figures_do_not_depend_on_how_the_files_are_batched(dataset: Path, monkeypatch: pytest.MonkeyPatch):
    """Batches of 7 rows (an arrangement file of the fixture spans several; an environment's
    arrangements are split across batches) give the stats.json of one batch per file."""
    whole = compute_stats(DatasetLayout.discover(dataset))
    monkeypatch.setattr(figures, "FIGURES_BATCH_ROWS", 7)
    assert compute_stats(DatasetLayout.discover(dataset)) == whole
    assert whole == json.loads((dataset / "stats.json").read_text())


def test_the_unplaced_shares_are_counted_as_defined_by_one_route(dataset: Path, tmp_path: Path):
    """A clean scenario whose actionable list lost an UNPLACED object (an invalid file, which the
    validator reports) still gets one figure: the card's Table I and the fidelity report count the
    same objects, the actionable ones whose target is UNPLACED. Before, the card counted those and
    the report counted the target's UNPLACED objects, so the two copies disagreed."""
    copy = tmp_path / "dataset"
    shutil.copytree(dataset, copy)
    layout = DatasetLayout.discover(copy)
    reduced = layout.reduced_variant
    path = layout.scenarios(reduced, "clean")
    table = pq.read_table(path)
    rows = table.to_pylist()
    targets = {a["arrangement_id"]: a for a in pq.read_table(layout.arrangements(reduced)).to_pylist()}
    for row in rows:  # the first scenario with an UNPLACED actionable object and another one
        unplaced = {p["instance_id"] for p in targets[row["target_arrangement_id"]]["placements"] if p["surface_id"] == UNPLACED}
        dropped = next((a for a in row["actionable"] if a["instance_id"] in unplaced), None)
        if dropped is not None and len(row["actionable"]) >= 2:
            row["actionable"] = [a for a in row["actionable"] if a is not dropped]
            profile = row["profile_id"]
            break
    else:
        pytest.fail("the fixture has no scenario with an UNPLACED actionable object")
    pq.write_table(pa.Table.from_pylist(rows, schema=table.schema), path)

    by_hand = _unplaced_actionable_by_hand(layout, reduced)
    assert {p: list(c) for p, c in read_figures(layout).scenarios[reduced].actionable.items()} == by_hand
    stats = compute_stats(layout)
    unp, act = by_hand[profile]
    assert stats["fidelity"]["profiles"][profile][reduced]["unp_ratio_actionable"] == round(unp / act, 6)
    pooled = sum(u for u, _ in by_hand.values()) / sum(n for _, n in by_hand.values())
    assert stats["by_variant"][reduced]["gt_unplaced_ratio"] == round(pooled, 6)
    assert any("has target UNPLACED but is not actionable" in v.message for v in validate_dataset(copy))


def test_read_figures_names_a_missing_file(dataset: Path, tmp_path: Path):
    copy = tmp_path / "dataset"
    shutil.copytree(dataset, copy)
    layout = DatasetLayout.discover(copy)
    layout.users.unlink()
    with pytest.raises(InputError) as caught:
        read_figures(layout)
    assert caught.value.path == layout.users and "not a complete dataset folder" in caught.value.message
