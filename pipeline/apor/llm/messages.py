"""What a request *is*: Gemma-safe messages and the cache key derived from them.

Gemma's chat template has no system role, and servers answer HTTP 400 "Conversation roles must
alternate" unless turns strictly alternate user/assistant starting with the user
(llama-cpp-python's `gemma` format even drops a system message silently). Every request is
normalised that way before it is hashed and sent, so the cache key describes what the model
really saw.

>>> normalize_messages([{"role": "system", "content": "Be terse."},
...                     {"role": "user", "content": "Hi"}])
[{'role': 'user', 'content': 'Be terse.\\n\\nHi'}]
>>> [m["role"] for m in normalize_messages([
...     {"role": "user", "content": "a"}, {"role": "user", "content": "b"},
...     {"role": "assistant", "content": "c"}, {"role": "system", "content": "d"}])]
['user', 'assistant', 'user']
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Mapping

ROLES = ("system", "user", "assistant")
TURN_SEPARATOR = "\n\n"


SYSTEM_ROLES = ("merge", "keep")


def normalize_messages(messages: Iterable[Mapping[str, object]], system_role: str = "merge") -> list[dict[str, str]]:
    """Gemma-safe turns: no system role, strict user/assistant alternation, the user first.

    With `system_role="merge"` a system turn becomes user text (so a leading system prompt is
    merged into the first user turn) and consecutive turns of one role are merged, their texts
    joined by a blank line. With "keep" (models whose template has a system role) every turn is
    sent as given: system turns stay system turns, and consecutive user turns stay apart (as
    APRICOT-NI's one turn per demonstration). The text of every turn is kept, in order. Only
    `role` and `content` are kept.
    Raises ValueError for an empty conversation, an unknown role, a non-string content, or a
    conversation whose first non-system turn is the assistant's.
    """
    if system_role not in SYSTEM_ROLES:
        raise ValueError(f"system_role must be one of {SYSTEM_ROLES}, got {system_role!r}")
    merged: list[dict[str, str]] = []
    for i, message in enumerate(messages):
        role, content = message.get("role"), message.get("content")
        if role not in ROLES:
            raise ValueError(f"message {i}: unknown role {role!r} (expected one of {ROLES})")
        if not isinstance(content, str):
            raise ValueError(f"message {i}: content must be a string, got {type(content).__name__}")
        if role == "system" and system_role == "merge":
            role = "user"
        if system_role == "merge" and merged and merged[-1]["role"] == role:
            merged[-1]["content"] += TURN_SEPARATOR + content
        else:
            merged.append({"role": role, "content": content})
    if not merged:
        raise ValueError("a conversation needs at least one message")
    first = next((m["role"] for m in merged if m["role"] != "system"), None)
    if first != "user":
        raise ValueError(f"the first turn (after system text) must be the user's, not {first or 'missing'}")
    return merged


def canonical_json(value: object) -> str:
    """Sorted keys, no spaces, UTF-8 text kept as is: one text per value."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False)


def request_identity(
    *,
    model: str,
    messages: list[dict[str, str]],
    temperature: float,
    top_p: float,
    max_tokens: int,
    seed: int,
    schema: dict | None,
    system_role: str = "merge",
) -> dict[str, object]:
    """Everything that determines the answer, and nothing else (no URL, key or dialect).

    The schema is the logical one, not a dialect's wire format, so an answer is found again
    whichever server or dialect produced it. Numbers are normalised (0 and 0.0 hash alike).
    `system_role` is part of the identity only when it is not the default "merge", so the keys
    of every answer cached before the setting existed are unchanged.
    """
    identity: dict[str, object] = {
        "model": model,
        "messages": messages,
        "temperature": float(temperature),
        "top_p": float(top_p),
        "max_tokens": int(max_tokens),
        "seed": int(seed),
        "schema": schema,
    }
    if system_role != "merge":
        identity["system_role"] = system_role
    return identity


def request_key(identity: Mapping[str, object]) -> str:
    """sha256 hex digest of the canonical JSON of a request identity."""
    return hashlib.sha256(canonical_json(identity).encode("utf-8")).hexdigest()
