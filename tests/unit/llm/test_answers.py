"""The one reader of answers (llm/answers.py) and the places that read answers with it: every way
a hostile answer fails to read is one AnswerError, a bad answer, never a crash; and only an
answer within the bound of its request's max_tokens is read at all (issue 26)."""

from __future__ import annotations

import json
import tracemalloc

import pytest
from hypothesis import given
from hypothesis import strategies as st
from support.hostile_server import BAD_ANSWERS
from unit.checks.test_arrangement import POOL, SCHEMA, SURFACES

from apor.checks.arrangement import check_answer
from apor.eval.codeform.parse import merged_summary, preference_of
from apor.llm import AnswerError, ResponseCache, StoredAnswer, read_json, read_literal
from apor.llm.answers import MAX_DEPTH, answer_limit
from apor.llm.dialects import ProbeAnswer, judge_probe_answer
from apor.llm.errors import UnstorableAnswer
from apor.llm.untrusted import Reply, escape_controls

#: Hostile answers within the bound of 2,048 tokens (65,536 characters), so each reaches the parser.
HOSTILE = {
    "open brackets": "[" * 5_000,  # RecursionError in json, "too many nested parentheses" in ast
    "closed nesting": "[" * 900 + "]" * 900,  # parses, nests past MAX_DEPTH
    "a 5,000-digit integer": "1" * 5_000,  # ValueError: past Python's 4,300-digit limit
    "a chain of minus signs": "-" * 5_000 + "1",  # MemoryError in Python's parser
    "a long sum": "1" + "+1" * 5_000,  # RecursionError while ast builds the tree
    "a lone surrogate": "'\ud800'",  # UnicodeEncodeError in ast.literal_eval
    "a call": "f(x)",  # ValueError: malformed node (its message holds a memory address)
    "an unhashable key": "{[1]: 2}",  # TypeError
}


@pytest.mark.parametrize("text", HOSTILE.values(), ids=HOSTILE)
@pytest.mark.parametrize("read", [read_json, read_literal], ids=["json", "literal"])
def test_every_way_an_answer_fails_to_read_is_one_short_answer_error(read, text):
    with pytest.raises(AnswerError) as info:
        read(text, 2048)
    message = str(info.value)
    assert message.startswith("the answer ") and len(message) < 120, message
    assert " at 0x" not in message and "\ud800" not in message  # no memory address, nothing unprintable


@given(st.text(alphabet=st.sampled_from(list("[]{}()\"'1-+:,. eE\\\n\ud800")), max_size=3_000))
def test_no_text_makes_a_reader_raise_anything_but_answer_error(text):
    for read in (read_json, read_literal):
        try:
            read(text, 2048)
        except AnswerError:
            pass


@pytest.mark.parametrize(
    "content, value",
    [('{"a": 1}', {"a": 1}), ('  {"a": 1}\n', {"a": 1}), ('```json\n{"a": 1}\n```', {"a": 1}), ("```\n[1]\n```", [1])],
)
def test_read_json_tolerates_whitespace_and_one_fence(content, value):
    assert read_json(content, 64) == value


@pytest.mark.parametrize("content", ["Sure! {'a': 1}", '{"a": 1', "", '```json\n{"a": 1}', '{"a": "bare\nnewline"}'])
def test_read_json_refuses_the_rest(content):
    with pytest.raises(AnswerError, match="not valid JSON"):
        read_json(content, 64)


def test_values_nest_up_to_the_depth_bound():
    assert read_json("[" * MAX_DEPTH + "]" * MAX_DEPTH, 64) is not None
    with pytest.raises(AnswerError, match=f"nests deeper than {MAX_DEPTH} levels"):
        read_literal("[" * (MAX_DEPTH + 1) + "]" * (MAX_DEPTH + 1), 64)


def test_the_bound_follows_max_tokens_and_reads_a_long_legitimate_answer():
    # A merge answer of 2,048 tokens is over 8 kB (about 4 characters a token): it is read.
    rules = {f"category {i}": [f"receptacle {i}", "the top shelf of the pantry"] for i in range(200)}
    answer = json.dumps({"summary": rules})
    assert 8_000 < len(answer) < answer_limit(2048)
    assert merged_summary(answer, 2048) == str(rules)
    with pytest.raises(AnswerError, match=f"too long to read: {len(answer):,} characters, more than 4,096"):
        merged_summary(answer, 128)


def test_an_answer_past_its_bound_is_unreadable_before_any_parsing():
    answer = BAD_ANSWERS["literal"]  # ast.literal_eval holds about 1.9 GB to read it
    tracemalloc.start()
    try:
        with pytest.raises(AnswerError, match="too long to read: 3,900,024 characters, more than 65,536"):
            merged_summary(answer, 2048)
        with pytest.raises(AnswerError, match="too long to read"):
            preference_of(answer, 2048)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 1_000_000


# ------------------------------------------------------------------ the places that read answers


def test_the_probe_takes_a_nested_answer_for_a_format_ignored():
    outcome = judge_probe_answer("json_schema", ProbeAnswer(200, content="[" * 1_500))  # within 48 tokens
    assert outcome.outcome == "ignored"
    assert outcome.detail.startswith("the answer is not valid JSON (nested too deeply): '[[[[")


@pytest.mark.parametrize(
    "content, says",
    [
        ("[" * 5_000, "the answer is not valid JSON (nested too deeply)"),
        ('{"mug": ' + "1" * 5_000 + "}", "the answer is not valid JSON (Exceeds the limit (4300 digits) for integer string conversion)"),
        ("[" * 40_000, "the answer is too long to read: 40,000 characters, more than 32,768 (32 per token of max_tokens 1,024)"),
    ],
    ids=["nested", "digits", "too long"],
)
def test_a_hostile_arrangement_answer_is_a_hard_problem(content, says):
    verdict = check_answer(content, False, POOL, SURFACES, SCHEMA, max_tokens=1024)
    assert verdict.hard == [says] and not verdict.placements


def test_a_hostile_merge_or_preference_answer_is_unreadable():
    with pytest.raises(AnswerError, match="neither a Python literal nor JSON: the answer is not valid JSON"):
        merged_summary('{"summary": ' + "[" * 3_000 + "}", 2048)
    with pytest.raises(AnswerError, match="the preference answer is not a literal"):  # repaired, read again
        preference_of("{'reasoning': 'r', 'preference': " + "1" * 5_000 + "}", 2048)
    with pytest.raises(AnswerError, match=r"not a Python literal \(nested too deeply\)"):  # no repair helps
        preference_of("-" * 5_000 + "1", 2048)


def test_an_answer_holding_a_lone_surrogate_is_refused_by_the_cache_and_nothing_is_stored(tmp_path):
    with ResponseCache(tmp_path / "c.sqlite") as cache:
        with pytest.raises(UnstorableAnswer, match=r"a lone surrogate \('\\ud800'\), which UTF-8 cannot encode"):
            cache.put("k", StoredAnswer('{"mug": "\ud800"}', "stop", 1, 1, "m", "json_schema", 0.1))
        assert cache.get("k") is None and cache.counts().answers == 0


def test_a_lone_surrogate_from_a_server_is_shown_escaped():
    assert escape_controls("model-\ud800-\udfff") == "model-\\ud800-\\udfff"


def test_a_body_nested_past_the_recursion_limit_is_not_json():
    with pytest.raises(ValueError, match="nests too deeply"):
        Reply(200, None, b'{"choices": ' + b"[" * 100_000).json()  # type: ignore[arg-type]
