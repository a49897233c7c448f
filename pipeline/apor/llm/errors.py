"""Errors of the LLM layer.

Two of them matter to a caller:

- `TransportError`: one request could not be answered (every transport attempt failed, or the
  server rejected the request itself). The caller records the failure and goes on.
- `EndpointDown`: the endpoint as a whole is unusable (unreachable, wrong model name, wrong key,
  or too many requests in a row failed). The caller aborts the run; every answer obtained so far
  stays in the response cache, so a rerun resumes from there.

`AnswerError` is raised when an answer that did arrive cannot be read (llm/answers.py: not JSON,
nested too deeply, too long...), or cannot be stored (`UnstorableAnswer`: the client makes that a
failed attempt); `CacheUnreadable` when the response cache file is damaged (the message says to
move it away).
No message of any of them ever contains the API key.
"""

from __future__ import annotations

from apor.errors import AporError


class LLMError(AporError):
    """Base class of the LLM layer's errors."""


class TransportError(LLMError):
    """A request got no usable HTTP answer within its attempt budget."""

    def __init__(self, message: str, *, request_hash: str = "", attempts: int = 0):
        super().__init__(message)
        self.request_hash = request_hash
        self.attempts = attempts


class RequestRejected(TransportError):
    """The server refused this request as such (HTTP 400/413/422...): retrying cannot help."""

    def __init__(self, message: str, *, status: int, request_hash: str = "", attempts: int = 1):
        super().__init__(message, request_hash=request_hash, attempts=attempts)
        self.status = status


class EndpointDown(LLMError):
    """The endpoint cannot serve this run: stop and tell the user what to fix."""


class EndpointSettingError(EndpointDown):
    """A malformed endpoint URL (APOR_LLM_URL, OPENAI_BASE_URL, llm.base_urls): a usage error for
    the exit code, raised where the endpoint is set up so that it stops a run as EndpointDown does."""


class EmbeddedServerError(EndpointDown):
    """The embedded llama.cpp server could not be started (missing, another version, or it died)."""


class CacheUnreadable(LLMError):
    """The response cache file is not a readable SQLite database (truncated, overwritten)."""


class AnswerError(LLMError):
    """An answer arrived but cannot be read (for example it is not JSON): a bad answer."""


class NotALiteral(AnswerError):
    """The answer is not written as a Python literal at all (a SyntaxError): PARSEC repairs such
    an answer's text and reads it again."""


class UnstorableAnswer(AnswerError):
    """The answer holds text the response cache cannot store (a lone surrogate)."""
