"""The code-form baselines as registered eval models (cslm, tidybot-random, apricot-ni) end to
end: real HTTP on 127.0.0.1 against the rule-following code-form user of tests/support/codeform_users.py,
whose answers are a fixed function of what the prompts show, so every prediction is known. The
prompts carry the fixture checkout's texts (tests/support/parsec_checkout.py)."""

from __future__ import annotations

import asyncio
import json
from collections import Counter
from pathlib import Path

import pytest
from support import codeform_users as user
from support import parsec_checkout as fixture
from support.codeform_users import CodeformUser, codeform_server
from support.eval_fixtures import demonstration_contents, fast_settings, fixture_dataset, scenarios_of, sent_request
from integration.test_eval_report import run_preset

from apor.dataset import DatasetLayout
from apor.eval.config import EvalConfig
from apor.eval.models import REGISTRY, EvalContext
from apor.eval.models.apricot_ni import PLAN, PREFERENCE
from apor.eval.models.contextsortlm import MERGE, PLACE, REPAIR, RULES
from apor.eval.models.tidybot_random import SUMMARY, drawn_demonstration
from apor.eval.models.tidybot_random import PLACE as TIDYBOT_PLACE
from apor.eval.run import run_eval, surface_descriptions
from apor.eval.score import answers_by_scenario, score_in_full
from apor.llm import LLMClient, ResponseCache, endpoint_for
from apor.models import UNPLACED

CODEFORM = ["tidybot-random", "apricot-ni", "cslm"]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return fixture_dataset(tmp_path_factory.mktemp("eval_codeform"))


@pytest.fixture(scope="module")
def scenarios(dataset):
    return [s for env in ("cluttercore-1-kitchen", "taxonomic-2-bedroom") for s in scenarios_of(dataset, env, targets=2)]


def _predict(dataset, server, cache: Path, scenarios, names=CODEFORM, config: EvalConfig | None = None):
    """The models' answers (seed 42) on `scenarios` and the run's model instances, the fixture's texts sent."""
    settings = fast_settings(server)
    texts = fixture.EXPECTED

    async def go():
        async with LLMClient(settings, ResponseCache(cache), endpoint_for(settings)) as client:
            context = EvalContext(config or EvalConfig(), REGISTRY, client=client, parsec=texts,
                                  surface_info=surface_descriptions(DatasetLayout.discover(dataset)))
            runs = {n: await context.answers(n, scenarios, 42) for n in names}
            return runs, {n: context.model(n) for n in names}

    return asyncio.run(go())


def _habit(demos, object_id: str, order: list[str]) -> str:
    """Where the rule-following user sends an object: its most frequent surface in `demos`
    (ties: S+ order, UNPLACED last), UNPLACED when it never appears."""
    seen = Counter(p.surface_id for demo in demos for p in demo if p.object_id == object_id)
    return min(seen, key=lambda s: (-seen[s], order.index(s))) if seen else UNPLACED


def _expected(scenario, demos) -> dict[str, str]:
    order = [*(s for s in scenario.surfaces if s != UNPLACED), UNPLACED]
    return {a.instance_id: _habit(demos, a.object_id, order) for a in scenario.actionable}


def test_each_model_places_as_the_rule_following_user_says(dataset, scenarios, tmp_path, no_llm_env):
    server = codeform_server().start()
    try:
        cache = tmp_path / "cache.sqlite"
        runs, models = _predict(dataset, server, cache, scenarios)
        targets = {s.target_arrangement_id for s in scenarios}
        drawn = runs["tidybot-random"].info["demonstrations"]
        assert set(drawn) == targets
        for s in scenarios:
            index = drawn_demonstration(s, EvalConfig().tidybot.seed)
            assert drawn[s.target_arrangement_id] == s.history_ids[index]  # one draw per (user, target)
            want = {"cslm": _expected(s, s.history), "apricot-ni": _expected(s, s.history),
                    "tidybot-random": _expected(s, [s.history[index]])}
            for name, run in runs.items():
                assert answers_by_scenario(run.predictions).get(s.scenario_id, {}) == want[name], (name, s.scenario_id)

        cslm = models["cslm"].steps
        made = Counter(r.step for r in cslm.records.values())
        assert made[RULES] == len(demonstration_contents(scenarios))  # a shared demonstration is summarised once
        assert made[MERGE] == len(scenarios) and made[REPAIR] == 0 and made[PLACE] <= len(scenarios)  # one sample each
        assert Counter(r.step for r in models["apricot-ni"].steps.records.values())[PREFERENCE] == len(scenarios)
        for name in CODEFORM:  # full time per case >= the amortised share
            run = runs[name]
            assert all(run.t_full[sid] >= run.t_s[sid] - 1e-12 for sid in run.t_s)
            assert run.info["unanswered_objects"] == 0

        sampled = {}  # the paper's CSLM sampling; PARSEC's code's for the other two
        for name in CODEFORM:
            for record in models[name].steps.records.values():
                request = sent_request(cache, record.request_hashes[0])
                sampled[record.step] = (request["temperature"], request["top_p"], request["max_tokens"], request["schema"])
        assert sampled == {
            RULES: (0.0, 1.0, 2048, None), MERGE: (1.0, 1.0, 2048, None), PLACE: (1.0, 1.0, 2048, None),
            "parsec_tidybot_summary": (0.0, 1.0, 1024, None), "parsec_tidybot_place": (0.0, 1.0, 1024, None),
            "parsec_apricot_preference": (1.0, 1.0, 2048, None), "parsec_apricot_plan": (1.0, 1.0, 2048, None),
        }

        server.reset_stats()
        again, _ = _predict(dataset, server, cache, scenarios)
        assert server.stats.completions == 0  # a rerun is answered from the cache, with the same draws
        for name in CODEFORM:
            assert answers_by_scenario(again[name].predictions) == answers_by_scenario(runs[name].predictions)
            assert again[name].t_full == runs[name].t_full
    finally:
        server.stop()


def _right_abstentions(scenarios) -> Counter:
    """Objects the faithful user leaves UNPLACED where the goal has them UNPLACED."""
    return Counter(a.object_id for s in scenarios for a in s.actionable
                   if dict((p.instance_id, p.surface_id) for p in s.goal)[a.instance_id] == UNPLACED
                   and _expected(s, s.history)[a.instance_id] == UNPLACED)


def test_an_object_left_out_or_sent_nowhere_counts_wrong_never_as_an_abstention(dataset, tmp_path, no_llm_env):
    every = scenarios_of(dataset)
    target = next(s.target_arrangement_id for s in every if _right_abstentions([s]))
    scenarios = [s for s in every if s.target_arrangement_id == target]
    with codeform_server() as server:
        faithful, _ = _predict(dataset, server, tmp_path / "a.sqlite", scenarios)
    nowhere = _right_abstentions(scenarios).most_common(1)[0][0]
    left_out = next(a.object_id for s in scenarios for a in s.actionable[1:] if a.object_id != nowhere)
    user = CodeformUser(leave_out={left_out.replace("_", " ")}, nowhere={nowhere.replace("_", " ")})
    with codeform_server(user) as server:
        sloppy, _ = _predict(dataset, server, tmp_path / "b.sqlite", scenarios)

    lost = 0
    for name in CODEFORM:
        given, kept = answers_by_scenario(sloppy[name].predictions), answers_by_scenario(faithful[name].predictions)
        for s in scenarios:
            mine, theirs = given.get(s.scenario_id, {}), kept.get(s.scenario_id, {})
            assert mine.items() <= theirs.items(), (name, s.scenario_id)  # only lines went missing
            assert {_object_of(i) for i in set(theirs) - set(mine)} <= {nowhere, left_out}
            assert nowhere not in map(_object_of, mine)
            if name == "apricot-ni":  # no open call: every line of a left-out object is gone
                assert left_out not in map(_object_of, mine)
            right_here = [a.instance_id for a in s.actionable if _object_of(a.instance_id) == nowhere
                          and theirs.get(a.instance_id) == UNPLACED == dict((p.instance_id, p.surface_id) for p in s.goal)[a.instance_id]]
            if right_here:  # a right abstention without its line scores wrong
                assert score_in_full(s, mine).pa_mix < score_in_full(s, theirs).pa_mix
                lost += 1
    assert lost > 0, "the fixture should have a right abstention to lose"
    assert all(sloppy[n].info["unanswered_objects"] > 0 for n in CODEFORM)


def _object_of(instance_id: str) -> str:
    return instance_id.split("#", 1)[0]


def test_parsecs_repair_call_rescues_a_merge_answer_that_is_not_a_literal(dataset, scenarios, tmp_path, no_llm_env):
    with codeform_server() as server:
        plain, _ = _predict(dataset, server, tmp_path / "a.sqlite", scenarios, ["cslm"])
    with codeform_server(CodeformUser(merge_as_prose=True)) as server:
        repaired, models = _predict(dataset, server, tmp_path / "b.sqlite", scenarios, ["cslm"])
    made = Counter(r.step for r in models["cslm"].steps.records.values())
    assert made[REPAIR] == made[MERGE] > 0
    assert answers_by_scenario(repaired["cslm"].predictions) == answers_by_scenario(plain["cslm"].predictions)
    assert repaired["cslm"].info["summary_fallbacks"] == 0


def test_a_refused_placement_leaves_its_objects_without_an_answer(dataset, scenarios, tmp_path, no_llm_env):
    scenarios = scenarios[:3]  # fewer refusals in a row than the client's early stop
    summary_line = fixture.PLACEMENT_LAYOUT.split("{summary}")[0] + "{"  # CSLM's summary, a literal
    with codeform_server(reject_marker=summary_line) as server:  # HTTP 400 to every CSLM placement
        runs, models = _predict(dataset, server, tmp_path / "c.sqlite", scenarios, ["cslm"])
    run = runs["cslm"]
    assert run.predictions.empty
    assert run.info["unanswered_objects"] == sum(len(s.actionable) for s in scenarios)
    assert run.info["steps"][PLACE]["failed"] == run.info["steps"][PLACE]["steps"] > 0
    assert "counted wrong" in models["cslm"].notes({42: run})[0]


def test_apor_eval_runs_them_as_registered_models(dataset, tmp_path, no_llm_env, fixture_parsec):
    with codeform_server() as server:
        config = EvalConfig(models=[*CODEFORM, "cslm-json"], seeds=[42, 43], limit=2,
                            generation_config=run_preset(tmp_path, server))
        result = run_eval(dataset, config, tmp_path / "out", progress=False, pem_workers=1)
    assert result.inputs.models == ["tidybot-random", "apricot-ni", "cslm", "cslm-json"]  # the registry's order
    for name in CODEFORM:
        assert result.layout.predictions(name, None).is_file()  # one answer serves every seed
    report = result.layout.report.read_text()
    for label in ("| TidyBot-Random |", "| APRICOT-NI |", "| CSLM |", "| CSLM-JSON |", "CSLM (amortised)"):
        assert label in report
    runtime = result.summary["runtime"]
    assert {"cslm_s", "cslm_amortised_s", "tidybot_random_s", "apricot_ni_s", "cslm_json_s"} <= set(runtime)
    manifest = json.loads(result.layout.manifest.read_text())
    assert manifest["config"]["tidybot"]["summary"] == {"temperature": 0.0, "top_p": 1.0, "max_tokens": 1024}
    assert result.reports["cslm"][42].overall.pa_mix > 0


def _keys(models) -> dict[str, set[str]]:
    """step -> the request keys (response cache keys) its requests had."""
    keys: dict[str, set[str]] = {}
    for model in models.values():
        for record in model.steps.records.values():
            keys.setdefault(record.step, set()).update(record.request_hashes)
    return keys


def test_every_scenario_of_a_target_gets_its_own_sample_unless_samples_are_shared(dataset, tmp_path, no_llm_env):
    every = scenarios_of(dataset, "cluttercore-1-kitchen")
    target = every[0].target_arrangement_id
    scenarios = [s for s in every if s.target_arrangement_id == target]
    placing = [s for s in scenarios if s.actionable]
    assert len(scenarios) >= 2 and len({tuple(s.history_ids) for s in scenarios}) == 1  # one history
    with codeform_server(CodeformUser(merge_as_prose=True)) as server:  # every merge needs its repair
        _, own = _predict(dataset, server, tmp_path / "own.sqlite", scenarios)
    keys = _keys(own)
    # temperature 1: one request, with its own key and its own seed, per scenario
    for step in (MERGE, REPAIR, PREFERENCE):
        assert len(keys[step]) == len(scenarios), step
    for step in (PLACE, PLAN):
        assert len(keys[step]) == len(placing), step
    seeds = {sent_request(tmp_path / "own.sqlite", k)["seed"] for k in keys[MERGE]}
    assert len(seeds) == len(scenarios)
    with codeform_server(CodeformUser(merge_as_prose=True)) as server:
        _, shared = _predict(dataset, server, tmp_path / "shared.sqlite", scenarios, config=EvalConfig(samples="shared"))
    shared_keys = _keys(shared)
    # temperature 0: shared by content (one demonstration drawn for the target, rules per demonstration)
    assert len(keys[SUMMARY]) == 1 and keys[SUMMARY] == shared_keys[SUMMARY]
    assert len(keys[RULES]) == len(demonstration_contents(scenarios)) and keys[RULES] == shared_keys[RULES]
    assert keys[TIDYBOT_PLACE] == shared_keys[TIDYBOT_PLACE]
    # samples: shared -> one merge, one repair and one preference serve the whole target
    assert len(shared_keys[MERGE]) == len(shared_keys[REPAIR]) == len(shared_keys[PREFERENCE]) == 1
    assert shared_keys[MERGE].isdisjoint(keys[MERGE])
    assert own["cslm"].notes({})[1].endswith("one sample per scenario of each temperature-1 step.")
    assert shared["cslm"].notes({})[1].endswith("temperature-1 samples shared by the scenarios with the same prompt "
                                                "(samples: shared).")


def _kind(turns: list[tuple[str, str]]) -> str:
    """Which code-form step a conversation the server received is (told apart by structure)."""
    kind = user.kind_of([{"role": r, "content": t} for r, t in turns])
    if kind == user.PLACEMENT:
        return PLACE if len(turns) > 1 else TIDYBOT_PLACE  # CSLM's completion follows an example
    return {user.MERGE: MERGE, user.REPAIR: REPAIR, user.PREFERENCE: PREFERENCE, user.PLAN: PLAN}.get(kind, kind)


def test_system_turns_reach_the_server_where_parsec_sends_them(dataset, tmp_path, no_llm_env, fixture_parsec):
    with codeform_server(CodeformUser(merge_as_prose=True)) as server:
        config = EvalConfig(models=CODEFORM, seeds=[42], limit=2, generation_config=run_preset(tmp_path, server))
        result = run_eval(dataset, config, tmp_path / "out", progress=False, pem_workers=1)
        received = server.received
    scenarios = result.inputs.all_scenarios
    roles: dict[str, set[tuple[str, ...]]] = {}
    counts: Counter = Counter()
    for turns in received:
        kind = _kind(turns)
        roles.setdefault(kind, set()).add(tuple(r for r, _ in turns))
        counts[kind] += 1
    demonstrations = {len(s.history) for s in scenarios}
    assert roles == {
        MERGE: {("system", "user", "assistant", "user")},
        REPAIR: {("system", "user")},
        PREFERENCE: {("system", *["user"] * n) for n in demonstrations},  # one user turn per demonstration
        PLAN: {("system", "user")},
        "summary": {("user",)},
        PLACE: {("user", "assistant", "user")},
        TIDYBOT_PLACE: {("user",)},
    }
    with_history = [s for s in scenarios if s.history]
    assert counts[MERGE] == counts[REPAIR] == counts[PREFERENCE] == len(with_history)  # one per scenario
    assert counts[PLACE] == counts[PLAN] == sum(1 for s in with_history if s.actionable)
    assert all(result.summary["per_model"][name]["42"]["unanswered_objects"] == 0 for name in CODEFORM)  # read in full
    assert "system turns sent as system turns (llm.system_role: keep)" in result.layout.report.read_text()
