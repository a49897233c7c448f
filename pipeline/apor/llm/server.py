"""The old home of the endpoints, kept so its importers keep working (cli.py's `apor llm serve`):
the `Endpoint` protocol, remote servers and URLs are llm/endpoint.py, the embedded server is
llm/embedded.py. New code imports from those."""

from apor.llm.embedded import EMBEDDED_MODELS, EmbeddedModel, EmbeddedServer, serve_forever
from apor.llm.endpoint import Endpoint, RemoteEndpoint, display_url, endpoint_for, normalize_base_url

__all__ = [
    "EMBEDDED_MODELS",
    "EmbeddedModel",
    "EmbeddedServer",
    "Endpoint",
    "RemoteEndpoint",
    "display_url",
    "endpoint_for",
    "normalize_base_url",
    "serve_forever",
]
