"""PARSEC's code-form prompts and parsers (apor/eval/codeform/): the assembly of PARSEC's texts,
character for character against the fixture checkout (tests/support/parsec_checkout.py: PARSEC's
names, our texts), with UNPLACED offered, readable labels that map back to ids, and the line
parser's rules on small examples. Pure functions: no server."""

from __future__ import annotations

import doctest

import pytest
from support import parsec_checkout as fixture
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
from apor.models import UNPLACED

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


def test_the_rules_prompt_is_tidybots_template_then_the_demonstration_with_unplaced_shown(parsec_texts):
    demo = Demonstration.of(_scenario().history[0], SURFACES + [UNPLACED], INFO, seed=0)
    (message,) = rules_messages(parsec_texts, demo)
    assert message == {"role": "user", "content": (
        'things = ["red cup", "blue plate"]\nspots = ["upper rack", "lower rack"]\n'
        'pick_and_place("red cup", "upper rack")\npick_and_place("blue plate", "lower rack")\n'
        "Gist: Cups go up, plates go down.\n"
        "\n"
        'things = ["spatula", "coffee mug", "teddy bear"]\n'
        f'spots = ["{TOP}", "{SHELF}", "UNPLACED"]\n'
        f'pick_and_place("spatula", "{TOP}")\n'
        f'pick_and_place("coffee mug", "{SHELF}")\n'
        'pick_and_place("teddy bear", "UNPLACED")\n'
        "Gist:"
    )}


def test_objects_are_shuffled_within_a_surface_by_content_and_seed():
    ids = [f"obj_{i}" for i in range(8)]
    assert shuffled(ids, 0, "summary", "s") == shuffled(ids, 0, "summary", "s")
    assert sorted(shuffled(ids, 0, "summary", "s")) == sorted(ids)
    assert len({tuple(shuffled(ids, seed, "summary", "s")) for seed in range(6)}) > 1


def test_the_merge_turns_are_parsecs_with_the_raw_rules_and_quoted_receptacles(parsec_texts):
    messages = merge_messages(parsec_texts, ["Put mugs on the shelf.", "Leave bears out."], [TOP, SHELF, UNPLACED])
    assert messages == [
        {"role": "system", "content": "Fold the rules into one short guide per kind of object, as JSON."},
        {"role": "user", "content": '{"rules": ["Cups up.", "Plates down."], "receptacles": ["upper rack", "lower rack"]}'},
        {"role": "assistant", "content": '{"summary": {"cups": ["upper rack"], "plates": ["lower rack"]}}'},
        {"role": "user", "content": f"{{'rules':[Put mugs on the shelf.,Leave bears out.],'receptacles':['{TOP}','{SHELF}','UNPLACED']}}"},
    ]
    repair = merge_repair_messages(parsec_texts, "not a literal")
    assert repair == [{"role": "system", "content": "Give that back as one JSON object."},
                      {"role": "user", "content": "not a literal"}]
    # As sent (Gemma-safe), the system text opens the first user turn.
    assert [m["role"] for m in normalize_messages(messages)] == ["user", "assistant", "user"]


def test_the_cslm_placement_shows_the_partial_scene_then_opens_the_first_object(parsec_texts):
    completion = placement_messages(parsec_texts, _scenario(), "{'mugs': ['shelf shelf 1']}", INFO, seed=0)
    assert completion.messages == [
        {"role": "user", "content": 'Gist: {"books": ["desk"]}\nthings = ["atlas", "gel pen"]\nspots = ["desk", "pen cup"]\n'
                                    'pick_and_place("atlas",'},
        {"role": "assistant", "content": '"desk")\npick_and_place("gel pen", "pen cup")'},  # its closing newline not sent
        {"role": "user", "content": (
            "Gist: {'mugs': ['shelf shelf 1']}\n"
            'things = ["coffee mug", "spatula", "teddy bear"]\n'
            f'spots = ["{TOP}", "{SHELF}", "UNPLACED"]\n'
            f'pick_and_place("coffee mug", "{SHELF}")\n'
            'pick_and_place("spatula",'
        )},
    ]
    assert completion.targets == ["spatula", "teddy_bear"] and completion.first_label == "spatula"
    # Nothing placed: PARSEC's layout leaves an empty line between the receptacles and the open call.
    empty = placement_messages(parsec_texts, _scenario(list(GOAL), "empty"), "s", INFO, seed=0)
    assert empty.messages[-1]["content"] == (
        'Gist: s\nthings = ["coffee mug", "spatula", "teddy bear"]\n'
        f'spots = ["{TOP}", "{SHELF}", "UNPLACED"]\n\npick_and_place("coffee mug",'
    )


def test_tidybot_placement_shows_only_the_objects_to_place(parsec_texts):
    completion = tidybot_placement_messages(parsec_texts, _scenario(), "Put mugs up.", INFO, seed=0)
    names = [object_label(i) for i in completion.targets]
    assert sorted(completion.targets) == ["spatula", "teddy_bear"]
    assert completion.messages == [{"role": "user", "content": (  # what is placed (the mug) is not shown
        'Gist: Books on the desk, pens in the cup.\nthings = ["atlas", "gel pen"]\nspots = ["desk", "pen cup"]\n'
        'pick_and_place("atlas", "desk")\npick_and_place("gel pen", "pen cup")\n'
        "\n"
        f'Gist: Put mugs up.\nthings = ["{names[0]}", "{names[1]}"]\n'
        f'spots = ["{TOP}", "{SHELF}", "UNPLACED"]\npick_and_place("{names[0]}",'
    )}]


def test_apricot_turns_list_the_locations_and_one_final_state_per_demonstration(parsec_texts):
    messages = preference_messages(parsec_texts, _scenario(), INFO)
    locations = f"\n  -'{TOP}'\n  -'{SHELF}'\n  -'UNPLACED'"
    assert messages == [
        {"role": "system", "content": (  # the locations in both placeholders; the closing newline not sent
            "Read how someone tidied up and say what they like.\n"
            f"The spots are: {locations}\nUse only these spots: {locations}\n"
            'Answer as {"reasoning": "...", "preference": "..."}.'
        )},
        {"role": "user", "content": f'After tidying: {{\n"{TOP}": ["spatula"],\n"{SHELF}": ["coffee mug"],\n"UNPLACED": ["teddy bear"]\n}}\n'},
        {"role": "user", "content": f'After tidying: {{\n"{TOP}": ["spatula"],\n"{SHELF}": ["coffee mug","spatula 2"],\n"UNPLACED": []\n}}\n'},
    ]
    plan = planning_messages(parsec_texts, _scenario(), "Mugs up.", INFO)
    assert plan.messages == [
        {"role": "system", "content": "Plan where each item goes, as the wish says.\nAnswer with one pick_and_place line per item."},
        {"role": "user", "content": (
            'Items: ["spatula", "teddy bear"]\n'
            f'Spots: ["{TOP}", "{SHELF}", "UNPLACED"]\n'
            f'Now: {{\n"{TOP}": [],\n"{SHELF}": ["coffee mug"],\n"UNPLACED": []\n}}\n'
            'Wish: Mugs up."'
        )},
    ]
    assert scene_labels(_scenario(), INFO).receptacles == [TOP, SHELF, UNPLACED]


def test_the_fixture_texts_are_read_as_written(parsec_texts):
    assert parsec_texts == fixture.EXPECTED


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
