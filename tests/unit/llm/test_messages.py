"""Gemma-safe message normalisation and the cache key."""

from __future__ import annotations

import hashlib
import json

import pytest
from hypothesis import given
from hypothesis import strategies as st

from apor.llm.messages import TURN_SEPARATOR, normalize_messages, request_identity, request_key

roles = st.sampled_from(["system", "user", "assistant"])
texts = st.text(max_size=20)
message = st.fixed_dictionaries({"role": roles, "content": texts})
# Conversations a caller can send: the first non-system turn is the user's.
conversations = st.lists(message, min_size=1, max_size=12).filter(
    lambda ms: next((m["role"] for m in ms if m["role"] != "system"), "user") == "user"
)


@given(conversations)
def test_normalised_turns_alternate_from_the_user_without_system(messages):
    out = normalize_messages(messages)
    assert out[0]["role"] == "user"
    assert all(m["role"] in ("user", "assistant") for m in out)
    assert all(a["role"] != b["role"] for a, b in zip(out, out[1:]))
    assert all(set(m) == {"role", "content"} for m in out)


@given(conversations)
def test_normalisation_keeps_every_text_in_order(messages):
    out = normalize_messages(messages)
    assert TURN_SEPARATOR.join(m["content"] for m in out) == TURN_SEPARATOR.join(m["content"] for m in messages)


@given(conversations.filter(lambda ms: any(m["role"] != "system" for m in ms)))
def test_keep_changes_no_turn(messages):
    assert normalize_messages(messages, "keep") == [{"role": m["role"], "content": m["content"]} for m in messages]


@given(conversations)
def test_normalisation_is_idempotent_and_does_not_mutate_its_input(messages):
    before = [dict(m) for m in messages]
    once = normalize_messages(messages)
    assert messages == before
    assert normalize_messages(once) == once


def test_system_text_goes_first_into_the_first_user_turn():
    out = normalize_messages(
        [
            {"role": "system", "content": "You are tidy."},
            {"role": "user", "content": "Place the mug."},
            {"role": "assistant", "content": "{}"},
            {"role": "user", "content": "Wrong: mug missing."},
            {"role": "user", "content": "Try again."},
        ]
    )
    assert out == [
        {"role": "user", "content": "You are tidy.\n\nPlace the mug."},
        {"role": "assistant", "content": "{}"},
        {"role": "user", "content": "Wrong: mug missing.\n\nTry again."},
    ]


@pytest.mark.parametrize(
    "messages, problem",
    [
        ([], "at least one message"),
        ([{"role": "assistant", "content": "hi"}], "first turn"),
        ([{"role": "system", "content": "s"}, {"role": "assistant", "content": "a"}], None),
        ([{"role": "tool", "content": "x"}], "unknown role"),
        ([{"role": "user", "content": None}], "content must be a string"),
    ],
)
def test_bad_conversations_are_refused_or_repaired(messages, problem):
    if problem is None:  # system text becomes the user's first turn, so the assistant follows it
        assert [m["role"] for m in normalize_messages(messages)] == ["user", "assistant"]
        return
    with pytest.raises(ValueError, match=problem):
        normalize_messages(messages)


BASE = dict(
    model="m",
    messages=[{"role": "user", "content": "hi"}],
    temperature=0.7,
    top_p=0.95,
    max_tokens=100,
    seed=1,
    schema={"type": "object"},
)


def key(**changes):
    return request_key(request_identity(**(BASE | changes)))


@pytest.mark.parametrize(
    "change",
    [
        {"model": "other"},
        {"messages": [{"role": "user", "content": "hi!"}]},
        {"temperature": 0.0},
        {"top_p": 0.9},
        {"max_tokens": 101},
        {"seed": 2},
        {"schema": None},
        {"schema": {"type": "object", "required": ["a"]}},
        {"system_role": "keep"},
    ],
)
def test_the_key_depends_on_everything_that_determines_the_answer(change):
    assert key(**change) != key()


def test_the_key_is_canonical():
    assert key(temperature=1, top_p=1) == key(temperature=1.0, top_p=1.0)
    reordered = {"required": ["a"], "type": "object"}
    assert key(schema={"type": "object", "required": ["a"]}) == key(schema=reordered)
    assert len(key()) == 64 and int(key(), 16) >= 0


def test_the_default_system_role_keeps_the_keys_of_earlier_caches():
    # the identity as it was before `system_role` existed: seven fields, hashed canonically
    before = hashlib.sha256(json.dumps(BASE, sort_keys=True, separators=(",", ":"), ensure_ascii=False).encode()).hexdigest()
    assert key() == key(system_role="merge") == before


def test_keep_sends_every_turn_as_given_and_merge_joins_them_as_before():
    messages = [
        {"role": "system", "content": "Be terse."},
        {"role": "user", "content": "a"},
        {"role": "user", "content": "b"},
        {"role": "assistant", "content": "c"},
    ]
    # keep: the system turn stays, and consecutive user turns (APRICOT-NI's one per
    # demonstration) stay apart
    assert normalize_messages(messages, "keep") == messages
    assert normalize_messages(messages, "merge") == [
        {"role": "user", "content": f"Be terse.{TURN_SEPARATOR}a{TURN_SEPARATOR}b"},
        {"role": "assistant", "content": "c"},
    ]
    with pytest.raises(ValueError, match="must be the user's"):
        normalize_messages([{"role": "system", "content": "s"}], "keep")
    with pytest.raises(ValueError, match="system_role"):
        normalize_messages(messages, "drop")
