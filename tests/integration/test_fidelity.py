"""Profile fidelity (`apor fidelity`, stats.json `fidelity`, the card's section): the figures on
hand-made arrangements, and the report telling a faithful dataset from a random one, both
generated end to end by `apor run` against simulated users over real HTTP on 127.0.0.1."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from apor.checks.dataset import validate_dataset
from apor.config import load_config
from apor.dataset import DatasetLayout
from apor.fidelity import FidelityReport, compute_fidelity, fidelity_report, judge, render_markdown, verdict
from apor.figures import ArrangementRow, ObjectFacts, ScenarioCounts, SurfaceFacts, count_arrangements, tally_arrangement
from apor.models import UNPLACED, Profile, ProfileSignatures, SignatureBound
from apor.runner import run_all
from support.fault_server import FaultServer
from support.project_copy import copy_project
from support.simulated_users import faithful_server, random_server

SURFACES = {
    "shelf.low": SurfaceFacts("low", False),
    "shelf.high": SurfaceFacts("high", False),
    "cabinet.drawer": SurfaceFacts("mid", True),
    "counter.top": SurfaceFacts("mid", False),
}
OBJECTS = {
    "mug": ObjectFacts("kitchenware", frozenset({"kitchen"})),
    "plate": ObjectFacts("kitchenware", frozenset({"kitchen"})),
    "pen": ObjectFacts("stationery", frozenset({"office"})),
    "stapler": ObjectFacts("stationery", frozenset({"office"})),
}


def figures(placements, room="kitchen"):
    return tally_arrangement(placements, room, SURFACES, OBJECTS).figures()


def test_figures_of_one_arrangement():
    f = figures([("mug", "shelf.high"), ("mug#2", UNPLACED), ("plate", "shelf.high"), ("pen", "shelf.high"),
                 ("stapler", "cabinet.drawer")])
    assert f["objects"] == 5 and f["unplaced_ratio"] == 0.2
    assert (f["low_share"], f["mid_share"], f["high_share"], f["enclosed_share"]) == (0.0, 0.25, 0.75, 0.25)
    assert f["distinct_surfaces"] == 2
    assert f["category_purity"] == round(2 / 3, 6)  # shelf.high: 2 kitchenware, 1 stationery; the drawer holds one
    assert f["lone_object_share"] == 0.25
    assert f["off_room_unplaced_ratio"] == 0.0 and f["in_room_unplaced_ratio"] == round(1 / 3, 6)
    assert f["spare_unplaced_ratio"] == 1.0
    assert f["degenerate"] == 0 and f["consistency"] is None


def test_degenerate_answers():
    assert figures([("mug", UNPLACED), ("pen", UNPLACED)])["degenerate"] == 1
    five_on_one = [(o, "counter.top") for o in ("mug", "mug#2", "plate", "pen", "stapler")]
    assert figures(five_on_one)["degenerate"] == 1
    assert figures(five_on_one[:4])["degenerate"] == 0  # fewer than five placed: not counted
    nothing = figures([])
    assert nothing["degenerate"] == 0 and nothing["unplaced_ratio"] is None and nothing["category_purity"] is None


def test_consistency_counts_pairs_of_arrangements_of_one_environment_in_any_order():
    a = [("mug", "shelf.low"), ("pen", UNPLACED)]
    b = [("mug", "shelf.low"), ("pen", "counter.top")]
    c = [("mug", "shelf.high"), ("pen", UNPLACED), ("plate", "shelf.low")]
    # mug: 3 pairs, 1 same; pen: 3 pairs, 1 same (UNPLACED twice); plate: once, no pair
    rows = [_row(f"u-1-a{i}", "u-1", "up", p) for i, p in enumerate((a, b, c))]
    # another environment of the same profile between them (a file need not be sorted): its pairs are its own
    other = [_row(f"u-2-a{i}", "u-2", "up", [("mug", "shelf.low")]) for i in range(2)]
    counts, unplaced = count_arrangements([rows[0], other[0], rows[1], other[1], rows[2]], SURFACES, OBJECTS,
                                          keep_tallies=True)
    up = counts.per_profile["up"]
    assert (up.pairs, up.same_pairs) == (6 + 1, 2 + 1)
    assert counts.per_env == {"u-1-kitchen": 3, "u-2-kitchen": 2}
    assert [t.arrangement_id for t in counts.tallies] == ["u-1-a0", "u-2-a0", "u-1-a1", "u-2-a1", "u-1-a2"]
    assert unplaced["u-1-a0"] == unplaced["u-1-a2"] == {"pen"} and unplaced["u-1-a1"] == frozenset()
    assert counts.sizes == {1, 2, 3}  # objects per arrangement, as the card's span reads them
    assert (counts.total.pairs, counts.total.same_pairs) == (0, 0)  # consistency is counted per profile only


@pytest.mark.parametrize(
    "value, bound, others, expected",
    [
        (0.0, {"max": 0.0}, None, True),
        (0.1, {"max": 0.0}, None, False),
        (0.5, {"min": 0.45, "vs_others": "above"}, 0.2, True),
        (0.5, {"min": 0.45, "vs_others": "above"}, 0.6, False),
        (0.5, {"vs_others": "below"}, None, None),
        (None, {"min": 0.1}, None, None),
    ],
)
def test_judging_a_signature(value, bound, others, expected):
    assert judge(value, SignatureBound(**bound), others) is expected


def _row(aid, user, profile, placements):
    return ArrangementRow(aid, f"{user}-kitchen", user, profile, "kitchen", tuple(placements))


def _profile(pid, **signatures):
    return Profile(id=pid, name=pid.title(), summary="A test profile.", description="A test profile for fidelity.",
                   traits=["x"], principles=["x"], abstention="Never leaves anything.",
                   signatures=ProfileSignatures.model_validate(signatures))


def test_report_shape_signatures_and_round_trip():
    high = [("mug", "shelf.high"), ("pen", "shelf.high")]
    low = [("mug", "shelf.low"), ("pen", UNPLACED)]
    rows = [_row(f"{u}-a{i}", u, p, pl) for p, pl in (("up", high), ("down", low)) for u in (f"{p}-1", f"{p}-2")
            for i in range(2)]
    profiles = [_profile("up", high_share={"min": 0.9, "vs_others": "above"}), _profile("down", high_share={"max": 0.0},
                                                                                      consistency={"min": 0.5})]
    counts, _ = count_arrangements(rows, SURFACES, OBJECTS, keep_tallies=True)
    actionable = ScenarioCounts(actionable={"up": (0, 8), "down": (4, 8)})
    report = compute_fidelity({"raw": counts, "reduced40": counts}, profiles, {"raw": actionable, "reduced40": actionable},
                              ("reduced40", "raw"))
    data = report.to_json()
    assert set(data) == {"variants", "profiles", "separability", "overall"}
    up = data["profiles"]["up"]
    assert {"raw", "reduced40", "signatures", "signatures_passed", "signatures_total"} <= set(up)
    assert up["signatures"] == [{"name": "high_share", "value": 1.0, "pass": True,
                                 "expected": ">= 0.9, above the other profiles' mean (0.00)"}]
    down = data["profiles"]["down"]
    assert (down["signatures_passed"], down["signatures_total"]) == (2, 2)
    assert down["reduced40"]["unp_ratio_actionable"] == 0.5 and down["raw"]["consistency"] == 1.0
    assert data["separability"] == {"accuracy": 1.0, "chance": 0.5, "scheme": "leave-one-user-out", "variant": "raw",
                                    "arrangements": 8, "features": list(report.separability.features)}
    assert data["overall"]["signatures_passed"] == data["overall"]["signatures_total"] == 3
    assert data["overall"]["gt_unplaced_ratio_all_objects"] == 0.25
    assert data["overall"]["gt_unplaced_ratio_actionable"] == 0.25
    again = FidelityReport.from_json(json.loads(json.dumps(data)))
    assert again.to_json() == data and render_markdown(again) == render_markdown(report)
    # stats.json keeps each figure once: a signature's value is its profile's raw figure, the pooled
    # GT-unplaced ratio and the raw arrangements are by_variant's
    stored = report.stored_json()
    assert stored["profiles"]["up"]["signatures"] == [{"name": "high_share", "pass": True,
                                                       "expected": ">= 0.9, above the other profiles' mean (0.00)"}]
    assert "arrangements" not in stored["separability"] and "arrangements" not in stored["overall"]
    # ... the reduced variant's arrangements per profile are the raw ones, the profile count is how many the report holds
    assert all("arrangements" not in p["reduced40"] and "arrangements" in p["raw"] for p in stored["profiles"].values())
    assert "profiles" not in stored["overall"]
    assert "gt_unplaced_ratio_actionable" not in stored["overall"]
    by_variant = {"raw": {"arrangements": 8}, "reduced40": {"gt_unplaced_ratio": 0.25}}
    assert FidelityReport.from_stats({"fidelity": json.loads(json.dumps(stored)), "by_variant": by_variant}).to_json() == data
    assert verdict(report).startswith("profile fidelity: 3/3 signatures pass (2 of 2 profiles pass all)")


# ------------------------------------------------------------------ end to end: faithful vs random


def _generate(tmp_path: Path, server: FaultServer, monkeypatch: pytest.MonkeyPatch) -> Path:
    project = copy_project(tmp_path / "project")
    (project / "configs/fidelity.yaml").write_text(
        "name: fidelity\nusers_per_profile: 2\nrooms: [kitchen, office]\n"
        "generation: {arrangements_per_env: 6, max_objects: 12}\nllm: {dialect: json_schema}\n"
    )
    monkeypatch.setenv("APOR_LLM_URL", server.url)
    monkeypatch.setenv("APOR_LLM_MODEL", server.model)
    monkeypatch.delenv("APOR_LLM_API_KEY", raising=False)
    config = load_config(project / "configs/fidelity.yaml")
    result = run_all(config, progress=False)
    assert validate_dataset(result.path) == []
    return result.path


@pytest.fixture(scope="module")
def faithful(tmp_path_factory) -> Path:
    with pytest.MonkeyPatch.context() as mp, faithful_server() as server:
        return _generate(tmp_path_factory.mktemp("faithful"), server, mp)


@pytest.fixture(scope="module")
def random_data(tmp_path_factory) -> Path:
    with pytest.MonkeyPatch.context() as mp, random_server() as server:
        return _generate(tmp_path_factory.mktemp("random"), server, mp)


def test_faithful_users_pass_every_signature_and_are_separable(faithful: Path):
    report = fidelity_report(faithful)
    for p in report.profiles.values():
        assert p.signatures_total >= 1
        failed = [s for s in p.signatures if s.passed is not True]
        assert not failed, f"{p.profile_id}: {failed}"
    s = report.separability
    assert s.scheme == "leave-one-user-out" and s.chance == 0.1
    assert s.accuracy >= 0.6, s  # six times chance; frequency and room leave similar traces in these features
    stats = json.loads((faithful / "stats.json").read_text())
    assert stats["fidelity"] == report.stored_json()  # the export wrote what the files give, each figure once
    assert FidelityReport.from_stats(stats).to_json() == report.to_json()


def test_random_users_fail_most_signatures_and_are_not_separable(random_data: Path):
    report = fidelity_report(random_data)
    o = report.overall
    assert o["signatures_passed"] <= 0.3 * o["signatures_total"], o
    failing = [p.profile_id for p in report.profiles.values() if p.signatures_passed < p.signatures_total]
    assert len(failing) == len(report.profiles)  # every profile has a signature that random answers fail
    s = report.separability
    assert abs(s.accuracy - s.chance) <= 0.12, s


def test_the_card_shows_the_section_and_chart(faithful: Path):
    card = (faithful / "README.md").read_text()
    assert "## Profile fidelity" in card and "(fidelity.png)" in card
    assert (faithful / "fidelity.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    manifest = json.loads((faithful / "manifest.json").read_text())
    assert "fidelity.png" in manifest["files"]


def test_validator_recomputes_the_fidelity(faithful: Path, tmp_path: Path):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(faithful, copy)
    stats = json.loads((copy / "stats.json").read_text())
    stats["fidelity"]["separability"]["accuracy"] = 0.99
    stats["fidelity"]["profiles"]["lowreach"]["signatures"][0]["pass"] = False
    (copy / "stats.json").write_text(json.dumps(stats, indent=2, sort_keys=True) + "\n")
    messages = [str(v) for v in validate_dataset(copy)]
    assert any("fidelity.separability.accuracy" in m for m in messages), messages
    assert any("fidelity.profiles.lowreach.signatures" in m for m in messages), messages


# ------------------------------------------------------------------ the command line


def apor(*args: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if not k.startswith("APOR_")}
    return subprocess.run([sys.executable, "-m", "apor", *args], capture_output=True, text=True, env=env, timeout=300)


def test_cli_prints_the_report_and_writes_the_json(faithful: Path, tmp_path: Path):
    out = tmp_path / "fidelity.json"
    done = apor("fidelity", str(faithful), "--json", str(out))
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("## Profile fidelity") and "profile fidelity:" in done.stdout
    stats = json.loads((faithful / "stats.json").read_text())
    assert json.loads(out.read_text()) == FidelityReport.from_stats(stats).to_json()  # the whole report


def test_cli_refuses_a_folder_without_arrangements(faithful: Path, tmp_path: Path):
    import shutil

    broken = tmp_path / "broken"
    shutil.copytree(faithful, broken)
    (broken / "arrangements/raw.parquet").unlink()
    out = tmp_path / "out.json"
    done = apor("fidelity", str(broken), "--json", str(out))
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "arrangements/raw.parquet" in lines[0], done.stderr
    assert not out.exists()


def test_a_malformed_signature_is_refused_naming_file_and_field(tmp_path: Path):
    project = copy_project(tmp_path / "project")
    path = project / "profiles/lowreach.yaml"
    path.write_text(path.read_text().replace("high_share: {max: 0.0}", "high_share: {max: 0.0, min: 0.5}"))
    done = apor("validate-inputs", "--config", str(project / "configs/mini.yaml"))
    assert done.returncode == 2
    assert "lowreach.yaml" in done.stderr and "signatures.high_share" in done.stderr and "min 0.5 > max 0.0" in done.stderr
    path.write_text(path.read_text().replace("high_share: {max: 0.0, min: 0.5}", "hihg_share: {max: 0.0}"))
    done = apor("run", "--config", str(project / "configs/mini.yaml"), "--no-progress")
    assert done.returncode == 2 and "signatures.hihg_share" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1
    assert not (project / "datasets").exists()  # nothing written


def test_a_dataset_profile_row_with_a_bad_signature_is_named(faithful: Path, tmp_path: Path):
    import shutil

    import pyarrow as pa
    import pyarrow.parquet as pq

    broken = tmp_path / "broken"
    shutil.copytree(faithful, broken)
    layout = DatasetLayout.discover(broken)
    rows = pq.read_table(layout.profiles).to_pylist()
    rows[0]["signatures"]["unplaced_ratio"] = {"min": None, "max": None, "vs_others": "sideways"}
    pq.write_table(pa.Table.from_pylist(rows, schema=pq.read_schema(layout.profiles)), layout.profiles)
    done = apor("fidelity", str(broken))
    assert done.returncode == 2 and "profiles.parquet" in done.stderr and "signatures.unplaced_ratio" in done.stderr


@pytest.mark.parametrize("profile_checks", ["report", "reprompt"])
def test_profile_checks_report_measures_and_reprompt_enforces(profile_checks, tmp_path: Path, monkeypatch):
    """Random answers put LowReach objects on high surfaces: `report` keeps every first answer,
    `reprompt` re-prompts each miss and flags what survives (random answers rarely fix it)."""
    import pyarrow.parquet as pq

    project = copy_project(tmp_path / "project")
    (project / "configs/checks.yaml").write_text(
        "name: checks\nprofiles: [lowreach]\nusers_per_profile: 1\nrooms: [kitchen, office]\n"
        f"generation: {{arrangements_per_env: 3, max_objects: 12, max_repairs: 1, profile_checks: {profile_checks}}}\n"
        "llm: {dialect: json_schema}\n"
    )
    with random_server() as server:
        monkeypatch.setenv("APOR_LLM_URL", server.url)
        monkeypatch.setenv("APOR_LLM_MODEL", server.model)
        dataset = run_all(load_config(project / "configs/checks.yaml"), progress=False).path
    provenance = pq.read_table(dataset / "arrangements/raw.parquet").column("provenance").to_pylist()
    attempts = [p["attempts"] for p in provenance]
    flags = [f for p in provenance for f in p["flags"]]
    if profile_checks == "report":
        assert attempts == [1] * 6 and flags == []
    else:
        assert max(attempts) > 1
        assert flags and all("high surfaces is <= 0" in f or "left unplaced" in f for f in flags), flags
