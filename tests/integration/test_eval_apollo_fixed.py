"""`apollo` as the paper ran it (eval/models/apollo.py, eval/apollo.py route_fixed): PEM's answer
where its margin >= tau, else CSLM's answer from its fixed full-scene run; no LLM request of its
own; the same figures as the offline sweep at that tau; Table IV's estimate with CSLM's full
time per case. And `apollo-live` (ours), the routed objects asked of the JSON CSLM, still runs.

End to end through run_eval on the exported fixture dataset against the fault server."""

from __future__ import annotations

import asyncio

import pytest
from support.codeform_users import codeform_server
from support.eval_fixtures import fixture_dataset
from integration.test_eval_report import eval_config

from apor.eval.apollo import combine, pem_decisions
from apor.eval.models import REGISTRY, EvalContext
from apor.eval.models.apollo_live import ApolloLiveModel
from apor.eval.models.base import per_case
from apor.eval.models.cslm import CSLMModel
from apor.eval.run import check_inputs, run_eval
from apor.eval.score import answers_by_scenario
from apor.llm import LLMClient
from apor.llm.prompts import PromptLibrary

#: cslm and apollo send the fixture checkout's texts (tests/support/parsec_checkout.py).
pytestmark = pytest.mark.usefixtures("fixture_parsec")

SEEDS = [42, 43]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return fixture_dataset(tmp_path_factory.mktemp("eval_apollo_fixed"))


def _eval(dataset, server, tmp_path, out, models):
    config = eval_config(tmp_path, server, models=models, seeds=SEEDS)
    return run_eval(dataset, config, tmp_path / out, progress=False, pem_workers=1)


@pytest.fixture
def codeform_user():
    """The code-form CSLM (PARSEC's) needs a user that answers its code-form prompts."""
    with codeform_server() as server:
        yield server


def test_apollo_takes_cslms_fixed_answers_and_asks_nothing(dataset, codeform_user, tmp_path, no_llm_env):
    server = codeform_user
    base = _eval(dataset, server, tmp_path, "base", ["pem", "cslm"])
    assert server.stats.answered > 0
    server.reset_stats()
    result = _eval(dataset, server, tmp_path, "with_apollo", ["pem", "cslm", "apollo"])
    assert server.stats.completions == 0, "CSLM's answers come from the cache; APOLLO asks nothing of its own"

    tau = result.config.tau
    cslm = answers_by_scenario(result.runs["cslm"][SEEDS[0]].predictions)
    assert cslm == answers_by_scenario(base.runs["cslm"][SEEDS[0]].predictions)
    assert sum(map(len, cslm.values())) > 0, "CSLM answered: the routed objects take real answers"
    scenarios = result.inputs.all_scenarios
    routed_somewhere = kept_somewhere = False
    for seed in SEEDS:
        pem = pem_decisions(result.runs["pem"][seed].predictions, seed)
        apollo = result.runs["apollo"][seed].predictions
        got = answers_by_scenario(apollo)
        for s in scenarios:
            expected = {i: v for i, v in combine(s, pem[s.scenario_id], cslm.get(s.scenario_id, {}), tau).items()
                        if v is not None}
            assert got.get(s.scenario_id, {}) == expected, (seed, s.scenario_id)
        info = result.summary["per_model"]["apollo"][str(seed)]
        routed_somewhere |= info["routed_objects"] > 0
        kept_somewhere |= info["routed_objects"] < info["objects"]
        assert not apollo.loc[apollo["routed"], "surface_id"].isna().any()
        assert info["rho_obj"] == pytest.approx(info["routed_objects"] / info["objects"])
        # The offline sweep at tau is the same mechanism: the same scores.
        at = result.sweep[(result.sweep["seed"] == seed) & (result.sweep["tau"] == tau)].iloc[0]
        overall = result.reports["apollo"][seed].overall
        for metric in ("pa_mix", "pa_place", "pa_abs"):
            assert at[metric] == pytest.approx(getattr(overall, metric)), (seed, metric)
        assert at["rho_obj"] == pytest.approx(info["rho_obj"])
    assert routed_somewhere and kept_somewhere, "the fixture exercises both branches"

    # Table IV: t_PEM + rho_obj * t_CSLM with CSLM's full time per case; the amortised one beside it.
    runtime = result.summary["runtime"]
    rho = [result.summary["per_model"]["apollo"][str(s)]["rho_obj"] for s in SEEDS]
    t_pem = runtime["pem_forward_s"][0]
    cslm_run = result.runs["cslm"][SEEDS[0]]
    assert cslm_run.t_full is not None, "CSLM gives its full time per case (ModelRun.t_full)"
    full, amortised = per_case(cslm_run.t_full), per_case(cslm_run.t_s)
    assert full > amortised > 0, "shared summaries make the full time the larger"
    assert runtime["apollo_estimated_s"][0] == pytest.approx(sum(t_pem + r * full for r in rho) / len(rho))
    assert runtime["apollo_estimated_amortised_s"][0] == pytest.approx(sum(t_pem + r * amortised for r in rho) / len(rho))
    assert "APOLLO (estimated)" in result.layout.report.read_text()


def test_apollo_live_asks_the_json_cslm_for_the_routed_objects(dataset, fault_server, tmp_path, no_llm_env):
    server = fault_server()
    config = eval_config(tmp_path, server, models=["pem"], seeds=[42])
    inputs = check_inputs(dataset, config)
    registry = {**REGISTRY, ApolloLiveModel.name: ApolloLiveModel}
    run_config = config.run_config()

    async def go():
        async with LLMClient.open(config.llm_settings(run_config.llm), run_config.path("cache")) as client:
            context = EvalContext(config, registry, client=client, prompts=PromptLibrary(run_config.path("prompts")),
                                  pem_workers=1)
            run = await context.answers(ApolloLiveModel.name, inputs.all_scenarios, 42)
            await context.answers(CSLMModel.name, inputs.all_scenarios, 42)  # its t_CSLM for the estimate
            return context, run

    context, run = asyncio.run(go())
    live = context.model(ApolloLiveModel.name)
    assert server.stats.answered > 0 and live.runs[42].n_routed > 0
    pem = pem_decisions(context.model("pem").trained(inputs.all_scenarios).frame, 42)
    for sid, s in live.runs[42].scenarios.items():
        for iid, surface in s.predictions.items():
            if iid not in s.routed:
                assert surface == pem[sid][iid].surface_id
            elif s.placement is not None and s.placement.ok:
                assert surface == s.placement.predictions[iid]  # the routed-only call's answer
    assert {row.key for row in live.runtime({42: run})} == {"apollo_live_estimated_s", "apollo_live_measured_s"}
    assert per_case(run.t_s) is not None
