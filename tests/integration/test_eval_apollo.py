"""APOLLO (eval/apollo.py): routing by PEM margin, only the routed objects go to the LLM, and
the offline tau sweep makes no request and meets PEM and CSLM at its ends."""

from __future__ import annotations

import asyncio
import doctest
from pathlib import Path

import pytest
from support.eval_fixtures import fast_settings, fixture_dataset, scenarios_of, sent_request

from apor.eval import apollo as apollo_module
from apor.eval.apollo import PEMDecision, combine, pem_decisions, routed_objects, run_apollo, sweep
from apor.eval.cslm import CSLM, run_cslm
from apor.eval.metrics import aggregate, score_scenario
from apor.eval.pem import PEMConfig, build_problems, predict_seeds
from apor.llm import LLMClient, ResponseCache, endpoint_for
from apor.models import UNPLACED

#: cslm and apollo send the fixture checkout's texts (tests/support/parsec_checkout.py).
pytestmark = pytest.mark.usefixtures("fixture_parsec")

ENV = "lowreach-1-kitchen"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return fixture_dataset(tmp_path_factory.mktemp("eval_apollo"))


def crafted_pem(scenarios) -> dict[str, dict[str, PEMDecision]]:
    """PEM-like decisions with known margins, argmax = the scenario's first real surface. Every
    third scenario is sure of everything (margins 0.6 and exactly 0.05, which tau = 0.05 keeps);
    in the others the pattern also has unsure objects (0.01, 0.04)."""
    sure, mixed = (0.6, 0.05), (0.01, 0.6, 0.05, 0.04, 0.6, 0.6)
    out = {}
    for k, s in enumerate(scenarios):
        first = next(x for x in s.surfaces if x != UNPLACED)
        margins = sure if k % 3 == 0 else mixed
        out[s.scenario_id] = {a.instance_id: PEMDecision(first, margins[(i + k) % len(margins)])
                              for i, a in enumerate(s.actionable)}
    return out


def test_confident_objects_keep_pem_and_only_routed_ones_are_asked(dataset, fault_server, tmp_path, no_llm_env):
    scenarios = scenarios_of(dataset, ENV, targets=2)
    pem = crafted_pem(scenarios)
    tau = 0.05
    server = fault_server()
    settings = fast_settings(server)
    cache_path = tmp_path / "c.sqlite"

    async def go():
        async with LLMClient(settings, ResponseCache(cache_path), endpoint_for(settings)) as client:
            cslm = CSLM(client, settings)
            return cslm, await run_apollo(cslm, scenarios, pem, seed=42, tau=tau)

    cslm, run = asyncio.run(go())
    n_routed = n_objects = 0
    asked = set()
    for s in scenarios:
        result = run.scenarios[s.scenario_id]
        expected = [a.instance_id for a in s.actionable if pem[s.scenario_id][a.instance_id].margin < tau]
        assert list(result.routed) == expected
        n_routed += len(expected)
        n_objects += len(s.actionable)
        for a in s.actionable:
            decision = pem[s.scenario_id][a.instance_id]
            if decision.margin >= tau:
                assert result.predictions[a.instance_id] == decision.surface_id
            else:
                assert result.predictions[a.instance_id] == result.placement.predictions[a.instance_id]
                assert result.predictions[a.instance_id] in s.surfaces
        if not expected:
            assert result.placement is None and run.t_llm[s.scenario_id] == 0.0
            continue
        request = sent_request(cache_path, result.placement.record.request_hashes[0])
        assert request["schema"]["required"] == expected  # the LLM sees the routed objects only
        asked.add(result.placement.record.key)
    assert any(not r.routed for r in run.scenarios.values()) and any(r.routed for r in run.scenarios.values())
    assert run.rho_obj == pytest.approx(n_routed / n_objects)
    assert run.rho_scen == pytest.approx(sum(bool(r.routed) for r in run.scenarios.values()) / len(scenarios))
    # Requests: the summaries the routed scenarios need (rules per demonstration, a merge per
    # history) and one placement per distinct routed prompt; nothing for the others.
    routed_scenarios = [s for s in scenarios if run.scenarios[s.scenario_id].routed]
    demos = {k for s in routed_scenarios for k in cslm.rules_keys(s)}
    merges = {cslm.merge_key(cslm.rules_keys(s)) for s in routed_scenarios}
    assert server.stats.answered == len(demos) + len(merges) + len(asked)
    assert sum(run.t_llm.values()) == pytest.approx(sum(r.latency_s for r in cslm.records.values()))


def test_tau_zero_routes_nothing_and_makes_no_request(dataset, fault_server, tmp_path, no_llm_env):
    scenarios = scenarios_of(dataset, ENV, targets=1)
    pem = crafted_pem(scenarios)
    server = fault_server()
    settings = fast_settings(server)

    async def go():
        async with LLMClient(settings, ResponseCache(tmp_path / "c.sqlite"), endpoint_for(settings)) as client:
            return await run_apollo(CSLM(client, settings), scenarios, pem, seed=42, tau=0.0)

    run = asyncio.run(go())
    assert server.stats.completions == 0
    assert run.rho_obj == 0.0 and run.rho_scen == 0.0
    for s in scenarios:
        assert run.scenarios[s.scenario_id].predictions == {i: d.surface_id for i, d in pem[s.scenario_id].items()}


def test_combine_and_routing_rules():
    from support.scenario_fixtures import make_scenario

    goal = {"mug": "a.top", "pen": UNPLACED, "cup": "a.top"}
    s = make_scenario("room-1-kitchen-a0-empty", goal, list(goal), surfaces=["a.top"])
    pem = {"mug": PEMDecision("a.top", 0.2), "pen": PEMDecision("a.top", 0.01)}  # cup: no PEM row
    assert routed_objects(s, pem, 0.05) == ["pen", "cup"]
    assert combine(s, pem, {"pen": UNPLACED}, 0.05) == {"mug": "a.top", "pen": UNPLACED, "cup": None}
    assert combine(s, pem, {}, 0.0) == {"mug": "a.top", "pen": "a.top", "cup": None}


def test_sweep_needs_no_llm_and_meets_pem_and_cslm_at_its_ends(dataset, fault_server, tmp_path, no_llm_env):
    rows = scenarios_of(dataset, ENV, targets=2)
    split = {"clean": [s for s in rows if s.n_errors == 0], "errors": [s for s in rows if s.n_errors > 0]}
    frame = predict_seeds(build_problems(rows), PEMConfig(seeds=(42, 43), workers=1))
    server = fault_server()
    settings = fast_settings(server)

    async def go():
        async with LLMClient(settings, ResponseCache(tmp_path / "c.sqlite"), endpoint_for(settings)) as client:
            return await run_cslm(CSLM(client, settings), rows)

    cslm_run = asyncio.run(go())
    cslm = {sid: p.predictions for sid, p in cslm_run.predictions.items()}
    before = server.stats.completions
    swept = sweep(split, frame, cslm, taus=[0.0, 0.05, 0.3, 2.0])
    assert server.stats.completions == before  # fixed predictions only
    assert len(swept) == 2 * 4 and set(swept["seed"]) == {42, 43}

    def overall(predicted: dict) -> float:
        return aggregate([score_scenario(s, predicted.get(s.scenario_id, {}), "clean") for s in split["clean"]]).pa_mix

    for seed in (42, 43):
        pem = {sid: {i: d.surface_id for i, d in ds.items()} for sid, ds in pem_decisions(frame, seed).items()}
        at = swept[swept["seed"] == seed].set_index("tau")
        assert at.loc[0.0, "pa_mix"] == pytest.approx(overall(pem))
        assert at.loc[0.0, "rho_obj"] == 0.0
        assert at.loc[2.0, "pa_mix"] == pytest.approx(overall(cslm))
        assert at.loc[2.0, "rho_obj"] == 1.0 and at.loc[2.0, "rho_scen"] == 1.0
        assert at["rho_obj"].is_monotonic_increasing
        # In between: each object is PEM's or CSLM's answer, by its margin.
        mid = {}
        for s in split["clean"]:
            d = pem_decisions(frame, seed)[s.scenario_id]
            mid[s.scenario_id] = combine(s, d, cslm[s.scenario_id], 0.3)
        assert at.loc[0.3, "pa_mix"] == pytest.approx(overall(mid))


def test_the_worked_examples_in_the_docstrings_hold():
    result = doctest.testmod(apollo_module)
    assert result.attempted >= 1 and result.failed == 0
