"""Every figure of stats.json has one route and one copy (issue 20, item 1): the card's Table I and the
fidelity report are computed from one reading of the files (apor.figures), and stats.json (layout
version 3) keeps each figure once."""

from __future__ import annotations

import itertools
import json
import shutil
from collections.abc import Iterator
from pathlib import Path

import numpy as np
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
from apor.schema import SPLITS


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
    # the arrangement count: by_variant.raw.arrangements, once (the reduced variant holds the same
    # arrangements, which the validator checks), and per profile under the raw figures only
    arrangements = stats["by_variant"]["raw"]["arrangements"]
    assert [k for k, v in _leaves(stats) if v == arrangements and k.endswith("arrangements")] == ["by_variant.raw.arrangements"]
    assert "arrangements" not in stats["global"] and "arrangements" not in overall and "arrangements" not in separability
    for p in stats["fidelity"]["profiles"].values():
        assert "arrangements" in p["raw"] and "arrangements" not in p["reduced40"]
    # the profile count: global.profiles, once (the report's own count is how many profiles it holds)
    assert "profiles" not in overall
    assert [k for k, _ in _leaves(stats) if k.endswith(".profiles")] == ["global.profiles"]
    assert stats["global"]["profiles"] == len(stats["fidelity"]["profiles"])
    # read back, the whole report is what the files give (signatures: tests/integration/test_fidelity.py)
    report = fidelity_report(dataset)
    assert FidelityReport.from_stats(stats).to_json() == report.to_json()
    assert report.overall["arrangements"] == report.separability.arrangements == arrangements
    assert report.overall["profiles"] == stats["global"]["profiles"]
    card = (dataset / "README.md").read_text()
    assert "`stats.json` layout version: **3**" in card
    assert f"| Arrangements total | {arrangements} | 900 |" in card
    variant_rows = [line for line in card.splitlines() if line.startswith(("| raw |", "| reduced40 |"))]
    assert len(variant_rows) == 2 and all(line.split("|")[2].strip() == str(arrangements) for line in variant_rows)


def test_the_figures_do_not_depend_on_how_the_files_are_batched(dataset: Path, monkeypatch: pytest.MonkeyPatch):
    """Batches of 7 rows (an arrangement file of the fixture spans several; an environment's
    arrangements are split across batches) give the stats.json of one batch per file."""
    whole = compute_stats(DatasetLayout.discover(dataset))
    monkeypatch.setattr(figures, "FIGURES_BATCH_ROWS", 7)
    assert compute_stats(DatasetLayout.discover(dataset)) == whole
    assert whole == json.loads((dataset / "stats.json").read_text())


def test_the_figures_do_not_depend_on_the_order_of_the_rows(dataset: Path, tmp_path: Path):
    """The arrangement and scenario files with their rows shuffled (each file its own order, an
    environment's arrangements scattered) and rewritten in row groups of 5 give the same
    stats.json: every figure, consistency and category purity included, is a sum of counts."""
    copy = tmp_path / "dataset"
    shutil.copytree(dataset, copy)
    layout = DatasetLayout.discover(copy)
    rng = np.random.default_rng(20)
    shuffled = [layout.arrangements(v) for v in layout.variants] + [layout.scenarios(v, s) for v in layout.variants
                                                                   for s in SPLITS]
    for path in shuffled:
        table = pq.read_table(path)
        order = rng.permutation(table.num_rows)
        assert table.num_rows < 10 or (order != np.arange(table.num_rows)).any()
        pq.write_table(table.take(order), path, row_group_size=5)
        assert pq.ParquetFile(path).metadata.num_row_groups > 1 or table.num_rows <= 5
    assert compute_stats(layout) == compute_stats(DatasetLayout.discover(dataset))


def test_category_purity_is_summed_exactly_whatever_the_order():
    """Three arrangements whose purities (2/3, 3/5, 4/7) add up to three different floats in
    different orders: the pooled sum is exact, so every order gives the same figure."""
    surfaces = {"shelf.top": figures.SurfaceFacts("mid", False)}
    objects = {"a": figures.ObjectFacts("kitchenware", frozenset()), "b": figures.ObjectFacts("stationery", frozenset())}

    def one_surface(kitchenware: int, stationery: int) -> figures.Tally:
        placed = [f"a#{i}" for i in range(kitchenware)] + [f"b#{i}" for i in range(stationery)]
        return figures.tally_arrangement([(i, "shelf.top") for i in placed], "kitchen", surfaces, objects)

    tallies = [one_surface(2, 1), one_surface(3, 2), one_surface(4, 3)]
    assert len({sum(p) for p in itertools.permutations([2 / 3, 3 / 5, 4 / 7])}) > 1  # floats would differ
    pooled = []
    for order in itertools.permutations(tallies):
        total = figures.Tally()
        for t in order:
            total.add(t)
        pooled.append((total.purity_sum, total.figures()))
    assert all(p == pooled[0] for p in pooled)
    assert pooled[0][1]["category_purity"] == round((2 / 3 + 3 / 5 + 4 / 7) / 3, 6)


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
