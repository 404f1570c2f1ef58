"""Running the server: stdio for a local client, streamable HTTP behind a bearer token and Host/Origin checks."""

from __future__ import annotations

import hmac
import secrets
import sys

import anyio
import uvicorn
from mcp.server.transport_security import TransportSecuritySettings
from starlette.datastructures import Headers
from starlette.responses import JSONResponse
from starlette.types import ASGIApp, Receive, Scope, Send

from roboscribe_mcp.server.app import create_server
from roboscribe_mcp.server.settings import ServerSettings

LOOPBACK = ("127.0.0.1", "localhost", "::1")
MCP_PATH = "/mcp"


def run_stdio(settings: ServerSettings | None = None) -> None:
    """Serve MCP over stdin/stdout until the client closes stdin.

    While serving, the SDK points fd 1 at stderr and answers on a private duplicate, so anything this process or
    its children print cannot corrupt the protocol stream; the server process never imports robosuite itself.
    """
    settings = settings or ServerSettings()
    if settings.allow_paths is None:
        settings = settings.model_copy(update={"allow_paths": True})
    server = create_server(settings)
    anyio.run(server.run_stdio_async)


class BearerTokenMiddleware:
    """Refuse HTTP requests without `Authorization: Bearer <token>` before anything reads their body."""

    def __init__(self, app: ASGIApp, token: str) -> None:
        if not token:
            raise ValueError("the HTTP bearer token must not be empty")
        self.app = app
        self._token = token.encode("utf-8")

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http":
            scheme, _, value = Headers(scope=scope).get("authorization", "").partition(" ")
            # compare_digest: the comparison time must not reveal how much of the token matched.
            if scheme.lower() != "bearer" or not hmac.compare_digest(value.strip().encode("utf-8"), self._token):
                response = JSONResponse(
                    {"error": "unauthorized",
                     "message": "send 'Authorization: Bearer <token>'; the token was printed on the server's stderr at start"},
                    status_code=401,
                    headers={"WWW-Authenticate": 'Bearer realm="roboscribe-mcp"'},
                )
                await response(scope, receive, send)
                return
        await self.app(scope, receive, send)


def security_settings(settings: ServerSettings, host: str, port: int) -> TransportSecuritySettings:
    """Host and Origin allow-lists: loopback on this port, the bound host, and whatever the settings add."""
    names = ["127.0.0.1", "localhost", "[::1]"]
    if host not in LOOPBACK and host not in ("0.0.0.0", "::"):
        names.append(f"[{host}]" if ":" in host else host)
    hosts = [f"{name}:{port}" for name in names] + list(settings.http_allowed_hosts)
    origins = [f"http://{name}:{port}" for name in names] + list(settings.http_allowed_origins)
    return TransportSecuritySettings(enable_dns_rebinding_protection=True, allowed_hosts=hosts, allowed_origins=origins)


def create_http_app(settings: ServerSettings, host: str, port: int, token: str) -> ASGIApp:
    """The ASGI app for streamable HTTP at /mcp; `path` arguments are always refused over HTTP."""
    settings = settings.model_copy(update={"allow_paths": False})
    server = create_server(settings)
    app = server.streamable_http_app(
        streamable_http_path=MCP_PATH,
        transport_security=security_settings(settings, host, port),
        max_request_body_size=settings.max_request_bytes,
        host=host,
    )
    return BearerTokenMiddleware(app, token)


def run_http(settings: ServerSettings | None, host: str, port: int, token: str | None = None) -> None:
    """Serve streamable HTTP on host:port until interrupted; without a token, one is generated and printed to stderr.

    The defaults (loopback, port 8765) are the `roboscribe-mcp http` command's, so there is one of each.
    """
    settings = settings or ServerSettings()
    if settings.allow_paths:
        print("roboscribe-mcp: path arguments are refused over HTTP; pass policy code instead", file=sys.stderr)
    if token is None:
        token = secrets.token_urlsafe(32)
        print(f"roboscribe-mcp: bearer token for this server: {token}", file=sys.stderr)
    app = create_http_app(settings, host, port, token)
    url_host = f"[{host}]" if ":" in host else host
    print(f"roboscribe-mcp: streamable HTTP at http://{url_host}:{port}{MCP_PATH}", file=sys.stderr, flush=True)
    # uvicorn's startup lines ("Uvicorn running on ...", once the socket is bound) go to stderr; access_log is off
    # because that logger writes to stdout and request lines add nothing for a local server.
    uvicorn.run(app, host=host, port=port, log_level="info", access_log=False)
