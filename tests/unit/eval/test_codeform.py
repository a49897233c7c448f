"""PARSEC's code-form prompts and parsers (apor/eval/codeform/): the exact layouts PARSEC builds,
with UNPLACED offered, readable labels that map back to ids, and the line parser's rules on
small examples. Pure functions: no server."""

from __future__ import annotations

import doctest
from pathlib import Path

import pytest
from support.scenario_fixtures import make_scenario

from apor.eval.codeform import parse, prompts, scene
from apor.eval.codeform.parse import assign, completion_pairs, first_line, merged_summary, plan_pairs, preference_of
from apor.eval.codeform.prompts import (
    Demonstration,
    merge_messages,
    merge_repair_messages,
    placement_messages,
    planning_messages,
    preference_messages,
    rules_messages,
    scene_labels,
    tidybot_placement_messages,
)
from apor.eval.codeform.scene import Labels, object_label, shuffled, surface_label
from apor.llm.errors import AnswerError
from apor.llm.messages import normalize_messages
from apor.llm.prompts import PromptLibrary
from apor.models import UNPLACED

PROMPTS = PromptLibrary(Path(__file__).resolve().parents[3] / "prompts")
SURFACES = ["counter_a.top", "shelf_b.shelf_1"]
INFO = {"counter_a.top": "top, mid, open"}
TOP, SHELF = "counter top (top; mid; open)", "shelf shelf 1"
HISTORY = [
    {"coffee_mug": "shelf_b.shelf_1", "spatula": "counter_a.top", "teddy_bear": UNPLACED},
    {"coffee_mug": "shelf_b.shelf_1", "spatula": "counter_a.top", "spatula#2": "shelf_b.shelf_1"},
]
GOAL = {"coffee_mug": "shelf_b.shelf_1", "spatula": "counter_a.top", "teddy_bear": UNPLACED}


def _scenario(actionable=("spatula", "teddy_bear"), mode="missing1"):
    return make_scenario(f"room-1-kitchen-a2-{mode}", GOAL, list(actionable), surfaces=SURFACES, history=HISTORY, mode=mode)


def test_the_worked_examples_in_the_docstrings_hold():
    for module in (scene, parse, prompts):
        assert doctest.testmod(module).failed == 0, module.__name__


def test_labels_are_readable_unique_and_map_back_to_ids():
    labels = Labels.of([*SURFACES, UNPLACED], ["coffee_mug", "coffee_mug#2", "spatula"], INFO)
    assert labels.receptacles == [TOP, SHELF, UNPLACED]  # UNPLACED offered, last
    assert labels.objects == {"coffee_mug": "coffee mug", "coffee_mug#2": "coffee mug 2", "spatula": "spatula"}
    assert {labels.surface_of(label) for label in labels.receptacles} == {*SURFACES, UNPLACED}
    assert labels.surface_of("COUNTER TOP") == "counter_a.top"  # the name without its description, any case
    assert labels.surface_of("shelf") is None and labels.surface_of("") is None

    # Two ids that would read alike keep their ids, so every label still names one id.
    clash = Labels.of(["counter_a.top", "counter_b.top", UNPLACED], ["bowl_2", "bowl#2"])
    assert clash.surfaces == {"counter_a.top": "counter_a.top", "counter_b.top": "counter_b.top", UNPLACED: UNPLACED}
    assert clash.objects == {"bowl_2": "bowl_2", "bowl#2": "bowl#2"}
    # A label never holds what the line parser splits on.
    assert surface_label("desk_a.top", 'wide, "deep",\nlow') == "desk top (wide; 'deep'; low)"
    assert object_label("a_b#3") == "a b 3"
    # Two surfaces sharing a name (descriptions apart): the bare name chooses neither.
    two = Labels.of(["rack_a.top", "rack_b.top"], [], {"rack_a.top": "low", "rack_b.top": "high"})
    assert two.surface_of("rack top") is None and two.surface_of("rack top (high)") == "rack_b.top"


def test_the_rules_prompt_is_tidybots_template_then_the_demonstration_with_unplaced_shown():
    demo = Demonstration.of(_scenario().history[0], SURFACES + [UNPLACED], INFO, seed=0)
    (message,) = rules_messages(PROMPTS, demo)
    text = message["content"]
    assert text.startswith('objects = ["dried figs", "protein bar", "cornmeal"')
    assert "# Summary: Put workout clothes in the backpack, other clothes in the closet, books and homeworks on the desk, " \
           "and electronics on the nightstand.\n\nobjects = " in text
    assert text.endswith(
        '\nobjects = ["spatula", "coffee mug", "teddy bear"]\n'
        f'receptacles = ["{TOP}", "{SHELF}", "UNPLACED"]\n'
        f'pick_and_place("spatula", "{TOP}")\n'
        f'pick_and_place("coffee mug", "{SHELF}")\n'
        'pick_and_place("teddy bear", "UNPLACED")\n'
        "# Summary:"
    )
    assert message["role"] == "user"


def test_objects_are_shuffled_within_a_surface_by_content_and_seed():
    ids = [f"obj_{i}" for i in range(8)]
    assert shuffled(ids, 0, "summary", "s") == shuffled(ids, 0, "summary", "s")
    assert sorted(shuffled(ids, 0, "summary", "s")) == sorted(ids)
    assert len({tuple(shuffled(ids, seed, "summary", "s")) for seed in range(6)}) > 1


def test_the_merge_turns_are_parsecs_with_the_raw_rules_and_quoted_receptacles():
    messages = merge_messages(PROMPTS, ["Put mugs on the shelf.", "Leave bears out."], [TOP, SHELF, UNPLACED])
    assert [m["role"] for m in messages] == ["system", "user", "assistant", "user"]
    assert messages[0]["content"].startswith("Construct a general instruction for how to arrange objects in a user's\n")
    assert messages[2]["content"].startswith('{"summary":\n{\n"dry ingredients":["top rack","middle rack"],')
    assert messages[3]["content"] == ("{'rules':[Put mugs on the shelf.,Leave bears out.],"
                                      f"'receptacles':['{TOP}','{SHELF}','UNPLACED']}}")
    repair = merge_repair_messages(PROMPTS, "not a literal")
    assert repair == [{"role": "system", "content": "Return this string in a JSON format and remove duplicate fields."},
                      {"role": "user", "content": "not a literal"}]
    # As sent (Gemma-safe), the system text opens the first user turn.
    assert [m["role"] for m in normalize_messages(messages)] == ["user", "assistant", "user"]


def test_the_cslm_placement_shows_the_partial_scene_then_opens_the_first_object():
    completion = placement_messages(PROMPTS, _scenario(), "{'mugs': ['shelf shelf 1']}", INFO, seed=0)
    example, answer, text = (m["content"] for m in completion.messages)
    assert example.endswith('pick_and_place("socks", laundry basket")\npick_and_place("toy car",')  # PARSEC's typo kept
    assert answer.startswith('"storage box")\n')
    assert text == (
        "# Summary: {'mugs': ['shelf shelf 1']}\n"
        'objects = ["coffee mug", "spatula", "teddy bear"]\n'
        f'receptacles = ["{TOP}", "{SHELF}", "UNPLACED"]\n'
        f'pick_and_place("coffee mug", "{SHELF}")\n'
        'pick_and_place("spatula",'
    )
    assert completion.targets == ["spatula", "teddy_bear"] and completion.first_label == "spatula"
    # Nothing placed: PARSEC's empty line between the receptacles and the open call.
    empty = placement_messages(PROMPTS, _scenario(list(GOAL), "empty"), "s", INFO, seed=0)
    assert f'receptacles = ["{TOP}", "{SHELF}", "UNPLACED"]\n\npick_and_place("coffee mug",' in empty.messages[-1]["content"]


def test_tidybot_placement_shows_only_the_objects_to_place():
    completion = tidybot_placement_messages(PROMPTS, _scenario(), "Put mugs up.", INFO, seed=0)
    (message,) = completion.messages
    text = message["content"]
    assert text.startswith("# Summary: Put clothes in the laundry basket and toys in the storage box.\n")
    scenario_part = text.split("\n\n", 1)[1]
    names = [object_label(i) for i in completion.targets]
    assert sorted(completion.targets) == ["spatula", "teddy_bear"]
    assert scenario_part == (f'# Summary: Put mugs up.\nobjects = ["{names[0]}", "{names[1]}"]\n'
                             f'receptacles = ["{TOP}", "{SHELF}", "UNPLACED"]\npick_and_place("{names[0]}",')
    assert "coffee mug" not in scenario_part  # what is placed is not shown


def test_apricot_turns_list_the_locations_and_one_final_state_per_demonstration():
    messages = preference_messages(PROMPTS, _scenario(), INFO)
    assert [m["role"] for m in messages] == ["system", "user", "user"]
    assert f"The environment has the following locations: \n  -'{TOP}'\n  -'{SHELF}'\n  -'UNPLACED'\n" in messages[0]["content"]
    assert "You are given 2 demonstrations" in messages[0]["content"]  # PARSEC's wording, whatever the number
    assert messages[2]["content"] == ("Final state of the environment: {\n"
                                      f'"{TOP}": ["spatula"],\n"{SHELF}": ["coffee mug","spatula 2"],\n"UNPLACED": []\n}}\n')
    plan = planning_messages(PROMPTS, _scenario(), "Mugs up.", INFO)
    assert plan.messages[0]["content"].startswith("--------- System Message --------\nYou are an assistant that comes up with a plan")
    assert plan.messages[1]["content"] == (
        'Objects: ["spatula", "teddy bear"]\n'
        f'Locations: ["{TOP}", "{SHELF}", "UNPLACED"]\n'
        f'Initial State: {{\n"{TOP}": [],\n"{SHELF}": ["coffee mug"],\n"UNPLACED": []\n}}\n'
        'Preference: Mugs up."'
    )
    assert scene_labels(_scenario(), INFO).receptacles == [TOP, SHELF, UNPLACED]


def test_the_completion_parser_follows_parsec():
    answer = ('"shelf shelf 1")\n'
              'pick_and_place("teddy bear", "UNPLACED")\n'
              "pick_and_place(\"a\", \"b\", \"c\")\n"  # not one comma: skipped
              'pick_and_place("mug", "box" )\n'  # quoted: the text between the quotes
              "\n"
              'pick_and_place("after", "the empty line")')
    assert completion_pairs(answer, "spatula") == [("spatula", "shelf shelf 1"), ("teddy bear", "UNPLACED"), ("mug", "box")]
    assert completion_pairs("shelf)", "x") == [("x", "shelf")]  # unquoted: PARSEC's last ")" removed
    assert completion_pairs("", "x") == [("x", "")]
    assert plan_pairs("# Reflect: none\n# Reasoning: fruit up.\npick_and_place(apple, 'top shelf')\nok") == [("apple", "top shelf")]
    assert first_line("\n\n  # Summary: Put mugs up.\nmore") == "# Summary: Put mugs up."  # PARSEC keeps an echoed prefix


def test_an_object_left_out_or_sent_nowhere_has_no_answer_and_unplaced_is_explicit():
    labels = Labels.of([*SURFACES, UNPLACED], ["mug", "mug#2", "pen", "cup"], INFO)
    pairs = [("mug", "the floor"), ("mug 2", "shelf shelf 1"), ("Pen", "UNPLACED"), ("ghost", "shelf shelf 1")]
    # The first pair naming a mug decides the first mug: no surface, so no answer, and it stays
    # for the twin (PARSEC does not consume it), which then gets no answer either.
    assert assign(pairs, ["mug", "mug#2", "pen", "cup"], labels) == {"pen": UNPLACED}
    assert assign([("mug 2", TOP), ("mug", SHELF)], ["mug", "mug#2"], labels) == {"mug": "counter_a.top", "mug#2": "shelf_b.shelf_1"}


def test_the_summary_and_the_preference_are_read_as_parsec_reads_them():
    assert merged_summary('{"summary":\n{\n"mugs":["shelf"],\n}\n}', 2048) == "{'mugs': ['shelf']}"  # Python literal
    assert merged_summary('```json\n{"summary": {"mugs": ["shelf"]}, "ok": true}\n```', 2048) == "{'mugs': ['shelf']}"  # JSON
    for bad in ("Here you go: {'summary': {}}", '{"rules": []}', "[1, 2]", '{"summary": ""}'):
        with pytest.raises(AnswerError):
            merged_summary(bad, 2048)
    assert preference_of("{'reasoning': 'r', 'preference': ' Mugs up. '}", 2048) == "Mugs up."
    assert preference_of("{\n'reasoning': 'r',\n'preference': 'Mugs up.'\n}", 2048) == "Mugs up."
    for bad in ("{'reasoning': 'the user's mugs', 'preference': 'x'}", "{'reasoning': 'r'}", "prose", "{'preference': 3}"):
        with pytest.raises(AnswerError):
            preference_of(bad, 2048)
