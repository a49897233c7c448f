"""The LLM layer: one async client (cache first, then any OpenAI-compatible server), the
SQLite response cache, the endpoints (remote servers, the embedded llama.cpp server),
prompt templates, and the one bounded reader of answers (JSON or a Python literal)."""

from apor.llm.answers import answer_limit, read_json, read_literal
from apor.llm.cache import CacheCounts, FailedAttempt, ResponseCache, StoredAnswer
from apor.llm.client import ChatRequest, ChatResult, ClientStats, LLMClient, probe
from apor.llm.dialects import DIALECTS, ProbeReport, schema_errors
from apor.llm.embedded import EMBEDDED_MODELS, EmbeddedServer, serve_forever
from apor.llm.endpoint import Endpoint, RemoteEndpoint, endpoint_for
from apor.llm.errors import (
    AnswerError,
    CacheUnreadable,
    EmbeddedServerError,
    EndpointDown,
    EndpointSettingError,
    LLMError,
    RequestRejected,
    TransportError,
)
from apor.llm.messages import normalize_messages, request_key
from apor.llm.prompts import PromptLibrary

__all__ = [
    "DIALECTS",
    "EMBEDDED_MODELS",
    "AnswerError",
    "CacheCounts",
    "CacheUnreadable",
    "ChatRequest",
    "ChatResult",
    "ClientStats",
    "EmbeddedServer",
    "EmbeddedServerError",
    "Endpoint",
    "EndpointDown",
    "EndpointSettingError",
    "FailedAttempt",
    "LLMClient",
    "LLMError",
    "ProbeReport",
    "PromptLibrary",
    "RemoteEndpoint",
    "RequestRejected",
    "ResponseCache",
    "StoredAnswer",
    "TransportError",
    "answer_limit",
    "endpoint_for",
    "normalize_messages",
    "probe",
    "read_json",
    "read_literal",
    "request_key",
    "schema_errors",
    "serve_forever",
]
