"""`roboscribe-mcp serve`: the page over the standalone loop, with the MCP HTTP transport's Host and Origin checks.

Access needs the token printed at start (as Jupyter's): `/?token=T` sets it as a same-site cookie, which the page's
fetches, its event stream and its video then carry. Every other request without it gets 403 and does nothing.
"""

from __future__ import annotations

import hmac
import json
import secrets
import sys
from pathlib import Path

import uvicorn
from mcp.server.transport_security import TransportSecurityMiddleware
from pydantic import ValidationError
from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response, StreamingResponse
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles
from starlette.types import ASGIApp, Receive, Scope, Send

from roboscribe_mcp.errors import PlanEditError, RoboscribeError
from roboscribe_mcp.models.common import SUPPORTED_ROBOTS
from roboscribe_mcp.server import ServerSettings
from roboscribe_mcp.server.transport import security_settings
from roboscribe_mcp.web.runs import Runs, field_errors

STATIC = Path(__file__).resolve().parent / "static"
COOKIE = "roboscribe_token"
DEFAULT_PORT = 8780


class Guard:
    """Host and Origin as the MCP HTTP transport checks them (JSON bodies only), then the token, before any route."""

    def __init__(self, app: ASGIApp, token: str, host: str, port: int, settings: ServerSettings) -> None:
        if not token:
            raise ValueError("the page's token must not be empty")
        self.app = app
        self._token = token.encode("utf-8")
        self._security = TransportSecurityMiddleware(security_settings(settings, host, port))

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        request = Request(scope)
        refused = await self._security.validate_request(request, is_post=request.method == "POST")
        if refused is None:
            given = request.query_params.get("token") or request.cookies.get(COOKIE) or ""
            # compare_digest: the comparison time must not reveal how much of the token matched.
            if not hmac.compare_digest(given.encode("utf-8"), self._token):
                refused = JSONResponse({"error": "open the URL with ?token= that `roboscribe-mcp serve` printed"}, 403)
        if refused is not None:
            await refused(scope, receive, send)
            return
        await self.app(scope, receive, send)


def _refused(exc: RoboscribeError, status: int = 400) -> JSONResponse:
    return JSONResponse({"error": exc.describe("cli")}, status)


def create_app(runs: Runs, token: str, host: str = "127.0.0.1", port: int = DEFAULT_PORT) -> ASGIApp:
    async def index(request: Request) -> Response:
        response = FileResponse(STATIC / "index.html", headers={"cache-control": "no-store"})
        if "token" in request.query_params:
            response.set_cookie(COOKIE, request.query_params["token"], httponly=True, samesite="strict")
        return response

    async def listing(request: Request) -> Response:
        going = runs.busy()
        return JSONResponse({"runs": runs.listing(), "live": going.name if going else None, "robots": list(SUPPORTED_ROBOTS)})

    async def start(request: Request) -> Response:
        try:
            form = await request.json()
            if not isinstance(form, dict):
                raise ValueError("not an object")
            keep = ("task", "model", "base_url", "robot", "threshold")
            live = await runs.start({k: form.get(k) for k in keep})
        except ValidationError as exc:
            return JSONResponse({"error": "the run's settings do not fit", "fields": field_errors(exc)}, 422)
        except ValueError:
            return JSONResponse({"error": "send the run's settings as a JSON object"}, 400)
        except RoboscribeError as exc:
            return _refused(exc, 409 if runs.busy() else 400)
        return JSONResponse({"name": live.name}, 201)

    async def snapshot(request: Request) -> Response:
        try:
            return JSONResponse(runs.snapshot(request.path_params["name"]))
        except RoboscribeError as exc:
            return _refused(exc, 404)

    async def events(request: Request) -> Response:
        name = request.path_params["name"]
        try:
            first = runs.snapshot(name)
        except RoboscribeError as exc:
            return _refused(exc, 404)
        live = runs.live if runs.live is not None and runs.live.name == name else None

        async def stream():
            yield f"event: state\ndata: {json.dumps(first)}\n\n"
            if live is None:
                return
            seen = live.version
            while live.status in ("starting", "running") or seen < live.version:
                await live.changed(seen)
                seen = live.version
                yield f"event: state\ndata: {json.dumps(live.snapshot)}\n\n"

        return StreamingResponse(stream(), media_type="text/event-stream", headers={"cache-control": "no-store"})

    async def plan(request: Request) -> Response:
        try:
            runs.plan_verdict(request.path_params["name"], await request.json())
        except PlanEditError as exc:
            return JSONResponse({"error": exc.describe("cli"), "fields": exc.fields}, 422)
        except RoboscribeError as exc:
            return _refused(exc, 409)
        return JSONResponse({"ok": True})

    def text_to(deliver, reply: dict):
        """A handler that hands the posted {"text": ...} to `deliver(run_name, text)` and answers `reply`."""

        async def handler(request: Request) -> Response:
            try:
                body = await request.json()
                deliver(request.path_params["name"], str(body.get("text") or ""))
            except RoboscribeError as exc:
                return _refused(exc, 409)
            return JSONResponse(reply)

        return handler

    feedback = text_to(runs.feedback, {"ok": True, "note": "it reaches the model at its next turn"})
    answer = text_to(runs.answer, {"ok": True})

    async def media(request: Request) -> Response:
        p = request.path_params
        try:
            path = await runs.media(p["name"], p["run_id"], p["kind"], p["episode"])
        except RoboscribeError as exc:
            return _refused(exc, 404)
        return FileResponse(path, media_type="video/mp4" if p["kind"] == "video" else "image/png")

    routes = [
        Route("/", index),
        Route("/api/runs", listing),
        Route("/api/runs", start, methods=["POST"]),
        Route("/api/runs/{name}", snapshot),
        Route("/api/runs/{name}/events", events),
        Route("/api/runs/{name}/plan", plan, methods=["POST"]),
        Route("/api/runs/{name}/feedback", feedback, methods=["POST"]),
        Route("/api/runs/{name}/answer", answer, methods=["POST"]),
        Route("/api/runs/{name}/{kind:str}/{run_id:str}/{episode:int}", media),
        Mount("/static", StaticFiles(directory=STATIC)),
    ]
    return Guard(Starlette(routes=routes), token, host, port, runs.settings)


def serve(runs: Runs, host: str, port: int, token: str | None = None) -> None:
    """Serve the page until interrupted, printing the URL with its token (generated unless given)."""
    token = token or secrets.token_urlsafe(24)
    app = create_app(runs, token, host, port)
    url_host = f"[{host}]" if ":" in host else host
    print(f"roboscribe-mcp: open http://{url_host}:{port}/?token={token}", file=sys.stderr, flush=True)
    # A page's open event stream would otherwise hold Ctrl-C's graceful shutdown forever.
    uvicorn.run(app, host=host, port=port, log_level="warning", access_log=False, timeout_graceful_shutdown=2)
