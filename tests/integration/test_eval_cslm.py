"""Our JSON CSLM (eval/cslm.py; registered as `cslm-json`, PARSEC's code-form one being `cslm`)
end to end against the fault-injecting server (real HTTP on 127.0.0.1), and once against the
embedded Gemma 3 270M server (slow)."""

from __future__ import annotations

import asyncio
import doctest
import os
from pathlib import Path

import pytest
from support.eval_fixtures import demonstration_contents, fast_settings, fixture_dataset, scenarios_of, sent_request
from support.scenario_fixtures import make_scenario

from apor.config import LLMSettings
from apor.eval import cslm as cslm_module
from apor.eval.apollo import PEMDecision, run_apollo
from apor.eval.config import Sampling
from apor.eval.models import REGISTRY
from apor.eval.models.contextsortlm import ContextSortLMModel
from apor.eval.models.cslm import CSLMModel
from apor.eval.cslm import (
    CSLM,
    MERGE,
    PLACE,
    RULES,
    CSLMError,
    CSLMSettings,
    Summary,
    attribute,
    parse_placement,
    parse_rules,
    parse_summary,
    run_cslm,
    standalone,
)
from apor.llm import AnswerError, LLMClient, ResponseCache, endpoint_for, read_json
from apor.llm.embedded import check_engine
from apor.llm.errors import EmbeddedServerError
from apor.models import UNPLACED

ENV = "cluttercore-1-kitchen"  # six arrangements in the fixture world: six targets share demonstrations


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return fixture_dataset(tmp_path_factory.mktemp("eval_cslm"))


async def _run(settings: LLMSettings, cache_path: Path, scenarios, cslm_settings: CSLMSettings = CSLMSettings()):
    async with LLMClient(settings, ResponseCache(cache_path), endpoint_for(settings)) as client:
        cslm = CSLM(client, settings, cslm_settings)
        plan = cslm.plan(scenarios)
        run = await run_cslm(cslm, scenarios)
        return cslm, plan, run


def _check_answers(scenarios, run) -> None:
    for s in scenarios:
        p = run.predictions[s.scenario_id]
        assert set(p.predictions) == {a.instance_id for a in s.actionable}
        if p.placement.ok:
            assert all(v in s.surfaces for v in p.predictions.values())
        else:
            assert all(v is None for v in p.predictions.values())


def test_a_shared_demonstration_is_summarised_once_and_a_rerun_is_free(dataset, fault_server, tmp_path, no_llm_env):
    scenarios = scenarios_of(dataset, ENV, targets=3)
    demos = demonstration_contents(scenarios)
    targets = {s.target_arrangement_id for s in scenarios}
    assert len(demos) < 5 * len(targets), "the fixture should share demonstrations between targets"
    server = fault_server()
    settings = fast_settings(server)

    cslm, plan, run = asyncio.run(_run(settings, tmp_path / "cache.sqlite", scenarios))
    assert plan == {RULES: len(demos), MERGE: len(targets), PLACE: len(scenarios)}
    stats = server.stats
    # No fault: one request per demonstration, per history and per distinct placement prompt
    # (two scenarios of one target can show the same scene, e.g. missing1 and placed10_correct).
    distinct_placements = {p.placement.record.key for p in run.predictions.values()}
    assert run.stats["requests"] == {RULES: len(demos), MERGE: len(targets), PLACE: len(scenarios)}
    assert stats.answered == len(demos) + len(targets) + len(distinct_placements)
    assert run.stats["failed"] == {RULES: 0, MERGE: 0, PLACE: 0}
    _check_answers(scenarios, run)
    summaries = {p.summary for p in run.predictions.values()}
    assert all(s.placement_rules or s.abstention_rules for s in summaries)
    assert len({p.merge_key for p in run.predictions.values()}) == len(targets)

    server.reset_stats()
    _, _, again = asyncio.run(_run(settings, tmp_path / "cache.sqlite", scenarios))
    assert server.stats.completions == 0
    assert {k: p.predictions for k, p in again.predictions.items()} == {k: p.predictions for k, p in run.predictions.items()}
    assert again.t_amortised == run.t_amortised  # latencies come back from the cache: runtime survives a rerun


def test_answer_faults_are_reprompted_within_the_bound(dataset, fault_server, tmp_path, no_llm_env):
    scenarios = scenarios_of(dataset, ENV, targets=2)
    server = fault_server(malformed_json=0.25, truncated=0.15, missing_object=0.15, unknown_surface=0.15, schema_violation=0.1)
    settings = fast_settings(server)
    cache_path = tmp_path / "cache.sqlite"
    cslm, _, run = asyncio.run(_run(settings, cache_path, scenarios, CSLMSettings(max_reprompts=2)))

    records = list(cslm.records.values())
    assert all(1 <= r.requests <= 3 for r in records if r.request_hashes)
    assert sum(run.stats["reprompts"].values()) > 0, "the faults should have caused re-prompts"
    assert server.stats.answered == sum(r.requests for r in records) - sum(r.cached for r in records)
    _check_answers(scenarios, run)
    failed = [p for p in run.predictions.values() if not p.placement.ok]
    assert run.stats["failed_objects"] == sum(len(p.placement.instance_ids) for p in failed)

    # A re-prompt carries the refused answer as the assistant turn and the problem as the user turn.
    repaired = next(r for r in records if r.requests > 1)
    first = sent_request(cache_path, repaired.request_hashes[0])
    second = sent_request(cache_path, repaired.request_hashes[1])
    assert second["messages"][0] == first["messages"][0]
    assert second["messages"][1]["role"] == "assistant"
    assert second["messages"][2]["role"] == "user" and "cannot be used" in second["messages"][2]["content"]
    assert repaired.problems and repaired.problems[0].startswith("attempt 1:")


def test_always_truncated_answers_fail_every_step_after_the_bound(dataset, fault_server, tmp_path, no_llm_env):
    scenarios = scenarios_of(dataset, ENV, targets=1)
    demos = demonstration_contents(scenarios)
    server = fault_server(truncated=1.0)
    reprompts = 1
    cslm, _, run = asyncio.run(_run(fast_settings(server), tmp_path / "c.sqlite", scenarios, CSLMSettings(max_reprompts=reprompts)))
    # Rules: every demonstration tried 1 + reprompts times; merge: nothing to merge, no request;
    # placement: 1 + reprompts requests per distinct prompt, then every object has no answer.
    distinct_placements = {p.placement.record.key for p in run.predictions.values()}
    assert server.stats.answered == (reprompts + 1) * (len(demos) + len(distinct_placements))
    assert run.stats["failed"] == {RULES: len(demos), MERGE: 1, PLACE: len(scenarios)}
    assert all(p.summary == Summary() for p in run.predictions.values())
    assert run.stats["failed_objects"] == sum(len(s.actionable) for s in scenarios)
    assert all(v is None for p in run.predictions.values() for v in p.predictions.values())


def test_a_refused_request_fails_its_step_only(dataset, fault_server, tmp_path, no_llm_env):
    scenarios = scenarios_of(dataset, ENV, targets=1)[:3]
    server = fault_server(reject_marker="Objects to decide now")  # HTTP 400 to every placement prompt
    _, _, run = asyncio.run(_run(fast_settings(server), tmp_path / "c.sqlite", scenarios))
    assert run.stats["failed"] == {RULES: 0, MERGE: 0, PLACE: len(scenarios)}
    assert run.stats["requests"][PLACE] == 0  # nothing answered, nothing to re-prompt
    assert all(v is None for p in run.predictions.values() for v in p.predictions.values())


def test_place_objects_asks_for_the_given_objects_only(dataset, fault_server, tmp_path, no_llm_env):
    scenario = max(scenarios_of(dataset, ENV, targets=1), key=lambda s: len(s.actionable))
    subset = [a.instance_id for a in scenario.actionable][::2]
    server = fault_server()
    settings = fast_settings(server)
    cache_path = tmp_path / "c.sqlite"

    async def go():
        async with LLMClient(settings, ResponseCache(cache_path), endpoint_for(settings)) as client:
            cslm = CSLM(client, settings)
            summary = Summary(("Kitchen things go on the counter.",), ("Toys stay unplaced.",))
            result = await cslm.place_objects(scenario, summary, subset)
            with pytest.raises(CSLMError):
                await cslm.place_objects(scenario, summary, ["not_an_object"])
            return result

    result = asyncio.run(go())
    assert server.stats.answered == 1
    request = sent_request(cache_path, result.record.request_hashes[0])
    assert request["schema"]["required"] == subset
    for key in subset:
        assert request["schema"]["properties"][key]["enum"] == [*[s for s in scenario.surfaces if s != UNPLACED], UNPLACED]
    prompt = request["messages"][0]["content"]
    others = [a.instance_id for a in scenario.actionable if a.instance_id not in subset]
    assert all(f"- {i}\n" in prompt + "\n" for i in subset)
    assert not any(f"- {i}\n" in prompt.split("Objects to decide now:")[1] + "\n" for i in others)
    assert "Kitchen things go on the counter." in prompt and "Toys stay unplaced." in prompt
    assert set(result.predictions) == set(subset)


def test_time_attribution_adds_up_to_the_llm_time(dataset, fault_server, tmp_path, no_llm_env):
    scenarios = scenarios_of(dataset, ENV, targets=3)
    server = fault_server(latency_s=0.005)
    cslm, _, run = asyncio.run(_run(fast_settings(server), tmp_path / "c.sqlite", scenarios))
    total = sum(r.latency_s for r in cslm.records.values())
    assert total > 0
    assert sum(run.t_amortised.values()) == pytest.approx(total)
    assert all(run.t_standalone[s] >= run.t_amortised[s] - 1e-12 for s in run.t_amortised)


def test_attribute_and_standalone_split_shared_steps():
    usage = {"a": ["r1", "r2", "m", "pa"], "b": ["r2", "m", "pb"], "c": ["r1", "m2", "pc"]}
    latency = {"r1": 2.0, "r2": 4.0, "m": 1.0, "m2": 3.0, "pa": 1.0, "pb": 2.0, "pc": 5.0}
    shares = attribute(usage, latency)
    assert shares == pytest.approx({"a": 1.0 + 2.0 + 0.5 + 1.0, "b": 2.0 + 0.5 + 2.0, "c": 1.0 + 3.0 + 5.0})
    assert sum(shares.values()) == pytest.approx(sum(latency.values()))
    assert standalone(usage, latency) == pytest.approx({"a": 8.0, "b": 7.0, "c": 10.0})


def test_parsers_refuse_wrong_structures_and_clip_sizes():
    assert parse_rules({"rules": ["x" * 50, "b", "c"]}, max_rules=2, rule_chars=10) == ("x" * 10, "b")
    for bad in ({"rule": []}, {"rules": "mugs"}, {"rules": [1]}, {"rules": ["  "]}, ["rules"]):
        with pytest.raises(ValueError):
            parse_rules(bad, 6, 120)
    assert parse_summary({"summary": {"placement_rules": [], "abstention_rules": ["Keep toys out."]}}, 5, 120) == Summary(
        (), ("Keep toys out.",))
    for bad in ({"summary": {"placement_rules": []}}, {"summary": "x"}, {"summary": {"placement_rules": [], "abstention_rules": []}}):
        with pytest.raises(ValueError):
            parse_summary(bad, 5, 120)
    surfaces = ["a.top", UNPLACED]
    with pytest.raises(ValueError, match="missing.*pen"):
        parse_placement({"mug": "a.top"}, ["mug", "pen"], surfaces)
    with pytest.raises(ValueError, match="unknown objects"):
        parse_placement({"mug": "a.top", "cup": "a.top"}, ["mug"], surfaces)
    with pytest.raises(ValueError, match="not a surface"):
        parse_placement({"mug": "b.shelf"}, ["mug"], surfaces)
    # Gemma under llama.cpp's grammar wrote a bare newline inside a rule string: accepted.
    assert read_json('{ "rules": ["Mugs go up.\n", "Pens\tin drawers"] }', 64, raw_controls=True) == {
        "rules": ["Mugs go up.\n", "Pens\tin drawers"]}
    assert read_json('```json\n{"rules": ["Mugs go up.\n"]}\n```', 64, raw_controls=True) == {"rules": ["Mugs go up.\n"]}
    for bad in ("Sure! {'rules': []}", '{"rules": ["cut'):
        with pytest.raises(AnswerError):
            read_json(bad, 64, raw_controls=True)


def test_the_worked_examples_in_the_docstrings_hold():
    result = doctest.testmod(cslm_module)
    assert result.attempted >= 4 and result.failed == 0


# ---------------------------------------------------------------- the real embedded model (slow)


def _ci() -> bool:
    return os.environ.get("CI", "").lower() in ("1", "true", "yes")


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_cslm_and_apollo_on_the_embedded_model(tmp_path, no_llm_env):
    """Gemma 3 270M on the embedded llama.cpp server: 2 rules calls, 1 merge, 1 placement, 1 routed placement."""
    try:
        check_engine()
    except EmbeddedServerError as exc:
        if _ci():
            pytest.fail(f"`make install` installs the engine, yet {exc}")
        pytest.skip(str(exc))
    surfaces = ["counter_a.top", "shelf_b.shelf_1"]
    history = [
        {"coffee_mug": "shelf_b.shelf_1", "spatula": "counter_a.top", "teddy_bear": UNPLACED},
        {"coffee_mug": "shelf_b.shelf_1", "cutting_board": "counter_a.top", "teddy_bear": UNPLACED},
    ]
    goal = {"coffee_mug": "shelf_b.shelf_1", "spatula": "counter_a.top", "teddy_bear": UNPLACED}
    scenario = make_scenario("room-1-kitchen-a2-empty", goal, list(goal), surfaces=surfaces, history=history)
    settings = LLMSettings(max_tokens=96, temperature=0.0)
    small = CSLMSettings(max_rules=2, rule_chars=60, summary_items=2, max_reprompts=1,
                         rules=Sampling(temperature=0.0, max_tokens=64), summary=Sampling(temperature=0.0, max_tokens=96),
                         placement=Sampling(temperature=0.0, max_tokens=48))

    async def go():
        async with LLMClient(settings, ResponseCache(tmp_path / "c.sqlite"), endpoint_for(settings)) as client:
            cslm = CSLM(client, settings, small)
            run = await run_cslm(cslm, [scenario])
            pem = {scenario.scenario_id: {"coffee_mug": PEMDecision("shelf_b.shelf_1", 0.9),
                                          "spatula": PEMDecision("shelf_b.shelf_1", 0.01),
                                          "teddy_bear": PEMDecision(UNPLACED, 0.02)}}
            apollo = await run_apollo(cslm, [scenario], pem, seed=42, tau=0.05)
            return cslm, run, apollo, client.stats

    cslm, run, apollo, client_stats = asyncio.run(go())
    requests = sum(r.requests for r in cslm.records.values())
    assert 5 <= requests <= 10  # 2 rules + merge + placement + routed placement, at most one re-prompt each
    assert client_stats.requests_sent >= requests - client_stats.cache_hits
    prediction = run.predictions[scenario.scenario_id]
    assert set(prediction.predictions) == set(goal)
    if prediction.placement.ok:  # grammar-constrained: the answer is valid whatever the model thinks
        assert all(v in scenario.surfaces for v in prediction.predictions.values())
    routed = apollo.scenarios[scenario.scenario_id]
    assert routed.routed == ("spatula", "teddy_bear")
    assert routed.predictions["coffee_mug"] == "shelf_b.shelf_1"  # PEM was sure: kept
    assert set(routed.placement.instance_ids) == {"spatula", "teddy_bear"}
    assert run.t_amortised[scenario.scenario_id] > 0


def test_each_step_samples_as_the_paper_by_default(dataset, fault_server, tmp_path, no_llm_env):
    """Rule extraction at temperature 0 / top-p 1, the summary and the placement at 1 / 1, 2048
    tokens each, whatever the generation settings say (paper, "LLM-Based Models")."""
    scenarios = scenarios_of(dataset, ENV, targets=1)[:1]
    server = fault_server()
    settings = fast_settings(server, temperature=0.7, top_p=0.95, max_tokens=400)
    cache_path = tmp_path / "cache.sqlite"
    cslm, _, _ = asyncio.run(_run(settings, cache_path, scenarios))
    sampled = {}
    for record in cslm.records.values():
        request = sent_request(cache_path, record.request_hashes[0])
        sampled[record.step] = (request["temperature"], request["top_p"], request["max_tokens"])
    assert sampled == {RULES: (0.0, 1.0, 2048), MERGE: (1.0, 1.0, 2048), PLACE: (1.0, 1.0, 2048)}

    custom = CSLMSettings(placement=Sampling(temperature=0.3, top_p=0.9, max_tokens=512))
    cslm, _, _ = asyncio.run(_run(settings, tmp_path / "other.sqlite", scenarios, custom))
    place = next(r for r in cslm.records.values() if r.step == PLACE)
    request = sent_request(tmp_path / "other.sqlite", place.request_hashes[0])
    assert (request["temperature"], request["top_p"], request["max_tokens"]) == (0.3, 0.9, 512)


def test_the_json_design_is_registered_as_ours_beside_parsecs_cslm():
    assert REGISTRY["cslm-json"] is CSLMModel and REGISTRY["cslm"] is ContextSortLMModel
    assert CSLMModel.description.startswith("ours:") and CSLMModel.label == "CSLM-JSON" != ContextSortLMModel.label
