"""Reading an answer as a value: as JSON (generation, the dialect probe, our JSON CSLM), or as a
Python literal (the code-form baselines read some answers as PARSEC does, with `ast.literal_eval`).

An answer is a server's text, so reading it fails in more ways than a malformed value: nesting
past the recursion limit (RecursionError, or MemoryError from Python's parser), an integer past
Python's 4,300-digit limit (ValueError), a lone surrogate (UnicodeEncodeError). Every failure is
one AnswerError, a bad answer: generation re-prompts, eval counts it wrong; none is a crash.

Two bounds make what is read cheap and what comes out safe to use:
- length: at most `answer_limit(max_tokens)` characters, CHARS_PER_TOKEN per token the request
  allowed, are read; a longer answer is unreadable. A token is about 4 characters on average (a
  legitimate 2,048-token answer is over 8 kB), so the bound leaves room eight times over, and it
  is what keeps reading cheap: `ast.literal_eval` holds about 500 bytes per character it reads
  (a 3.9 MB literal of small numbers: 1.9 GB and 6 s).
- depth: a value nested deeper than MAX_DEPTH levels is unreadable (an answer of APOR or PARSEC
  nests 3), so what uses the value (its repr in a message, a schema check) never meets the
  recursion limit.
"""

from __future__ import annotations

import ast
import json

from apor.llm.errors import AnswerError, NotALiteral

CHARS_PER_TOKEN = 32
MAX_DEPTH = 32
# What reading a server's text may raise besides a plain syntax error (see the module docstring).
_UNREADABLE = (ValueError, TypeError, MemoryError, RecursionError)


def answer_limit(max_tokens: int) -> int:
    """The most characters of an answer read for a request of `max_tokens` tokens."""
    return CHARS_PER_TOKEN * max_tokens


def read_json(content: str, max_tokens: int, *, raw_controls: bool = False) -> object:
    """The answer as JSON: surrounding whitespace and one Markdown code fence tolerated; with
    `raw_controls` also control characters inside strings (llama.cpp's JSON grammar lets a model
    write a bare newline in a string, which strict JSON refuses). AnswerError otherwise.

    >>> read_json('```json\\n{"mug": "shelf_a.top"}\\n```', 16)
    {'mug': 'shelf_a.top'}
    >>> read_json("[" * 600, 16)
    Traceback (most recent call last):
    apor.llm.errors.AnswerError: the answer is too long to read: 600 characters, more than 512 (32 per token of max_tokens 16)
    """
    text = within_limit(content, max_tokens).strip()
    if text.startswith("```"):
        first_newline = text.find("\n")
        inner = text[first_newline + 1 :] if first_newline >= 0 else ""
        if inner.rstrip().endswith("```"):
            text = inner.rstrip()[:-3].strip()
    try:
        value = json.loads(text, strict=not raw_controls)
    except _UNREADABLE as exc:
        raise AnswerError(f"the answer is not valid JSON ({_reason(exc)})") from None
    return _shallow(value)


def read_literal(content: str, max_tokens: int) -> object:
    """The answer as a Python literal (`ast.literal_eval` of `content` as it is): NotALiteral when
    it is not written as one (Python's SyntaxError), AnswerError for any other failure.

    >>> read_literal("{'summary': {'mugs': ['top shelf'],}}", 16)
    {'summary': {'mugs': ['top shelf']}}
    """
    text = within_limit(content, max_tokens)
    try:
        value = ast.literal_eval(text)
    except SyntaxError as exc:
        raise NotALiteral(f"the answer is not a Python literal ({_reason(exc)})") from None
    except _UNREADABLE as exc:
        raise AnswerError(f"the answer is not a Python literal ({_reason(exc)})") from None
    return _shallow(value)


def within_limit(content: str, max_tokens: int) -> str:
    """`content` when it is at most `answer_limit(max_tokens)` characters long, else AnswerError."""
    limit = answer_limit(max_tokens)
    if len(content) > limit:
        raise AnswerError(
            f"the answer is too long to read: {len(content):,} characters, more than {limit:,} "
            f"({CHARS_PER_TOKEN} per token of max_tokens {max_tokens:,})"
        )
    return content


def _shallow(value: object) -> object:
    """`value` if it nests at most MAX_DEPTH levels (walked without recursion), else AnswerError."""
    pending = [(value, 1)]
    while pending:
        item, depth = pending.pop()
        if isinstance(item, dict):
            children: list = [*item.keys(), *item.values()]
        elif isinstance(item, (list, tuple, set, frozenset)):
            children = list(item)
        else:
            continue
        if depth > MAX_DEPTH:
            raise AnswerError(f"the answer nests deeper than {MAX_DEPTH} levels")
        pending.extend((child, depth + 1) for child in children)
    return value


def _reason(exc: BaseException) -> str:
    """What went wrong, in one short clause that never quotes the answer."""
    if isinstance(exc, json.JSONDecodeError):
        return f"{exc.msg} at char {exc.pos}"
    if isinstance(exc, (RecursionError, MemoryError)):
        return "nested too deeply"
    if isinstance(exc, UnicodeError):
        return "it holds a lone surrogate, which no UTF-8 text can"
    text = exc.msg if isinstance(exc, SyntaxError) else str(exc)
    # The first clause: "Exceeds the limit (4300 digits) for integer string conversion", or
    # "malformed node or string on line 1" without the node's repr (a memory address).
    return text.split(":")[0].strip() or type(exc).__name__


__all__ = ["CHARS_PER_TOKEN", "MAX_DEPTH", "answer_limit", "read_json", "read_literal", "within_limit"]
