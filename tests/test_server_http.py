"""The streamable HTTP server in a subprocess: bearer token, Host and Origin checks, body limit, a working client."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import httpx2 as httpx
import pytest
from mcp import Client
from mcp.client.streamable_http import streamable_http_client

pytestmark = pytest.mark.slow  # one server subprocess for the module
REPO = Path(__file__).resolve().parents[1]
TOKEN = "test-token-0123456789abcdef"
INITIALIZE = {
    "jsonrpc": "2.0", "id": 1, "method": "initialize",
    "params": {"protocolVersion": "2025-06-18", "capabilities": {}, "clientInfo": {"name": "httpx", "version": "0"}},
}
MCP_HEADERS = {"Accept": "application/json, text/event-stream", "Content-Type": "application/json"}


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.fixture(scope="module")
def base_url(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    port = free_port()
    folder = tmp_path_factory.mktemp("http")
    process = subprocess.Popen(
        [sys.executable, "-m", "roboscribe_mcp.server", "http", "--port", str(port), "--token", TOKEN,
         "--workers", "1", "--no-warm", "--runs-dir", str(folder / "runs")],
        cwd=REPO, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )
    lines: list[str] = []
    ready = threading.Event()

    def drain() -> None:
        # Keep reading stderr so the server never blocks on a full pipe; uvicorn logs this line once it is bound.
        for line in process.stderr:
            lines.append(line)
            if "Uvicorn running on" in line:
                ready.set()
        ready.set()

    threading.Thread(target=drain, daemon=True).start()
    try:
        assert ready.wait(60) and process.poll() is None, "".join(lines)[-3000:]
        yield f"http://127.0.0.1:{port}"
    finally:
        process.terminate()
        try:
            process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            process.kill()


def post(base_url: str, body: object = INITIALIZE, **headers: str) -> httpx.Response:
    merged = {**MCP_HEADERS, "Authorization": f"Bearer {TOKEN}", **headers}
    merged = {k: v for k, v in merged.items() if v}
    content = body if isinstance(body, bytes) else json.dumps(body).encode()
    return httpx.post(f"{base_url}/mcp", content=content, headers=merged, timeout=30)


def test_right_token_and_host_initialize_the_session(base_url: str) -> None:
    response = post(base_url)
    assert response.status_code == 200, response.text
    assert "mcp-session-id" in response.headers
    assert "roboscribe-mcp" in response.text


def test_missing_token_is_refused_with_401(base_url: str) -> None:
    response = post(base_url, Authorization="")
    assert response.status_code == 401
    assert response.headers["www-authenticate"].startswith("Bearer")


def test_wrong_token_is_refused_with_401(base_url: str) -> None:
    assert post(base_url, Authorization=f"Bearer {TOKEN}x").status_code == 401
    assert post(base_url, Authorization=f"Basic {TOKEN}").status_code == 401


def test_wrong_host_header_is_refused(base_url: str) -> None:
    response = post(base_url, Host="evil.example:80")
    assert response.status_code == 421


def test_foreign_origin_is_refused(base_url: str) -> None:
    response = post(base_url, Origin="http://evil.example")
    assert response.status_code == 403


def test_loopback_origin_is_accepted(base_url: str) -> None:
    port = base_url.rsplit(":", 1)[1]
    assert post(base_url, Origin=f"http://localhost:{port}").status_code == 200


def test_oversize_body_is_refused_with_413(base_url: str) -> None:
    big = json.dumps({**INITIALIZE, "params": {**INITIALIZE["params"], "pad": "x" * (3 * 1024 * 1024)}}).encode()
    assert post(base_url, big).status_code == 413


def test_unauthenticated_oversize_body_gets_401_without_being_read(base_url: str) -> None:
    assert post(base_url, b"x" * (3 * 1024 * 1024), Authorization="").status_code == 401


@pytest.fixture
def anyio_backend() -> str:
    return "asyncio"


@pytest.mark.anyio
async def test_sdk_client_works_over_http_and_path_arguments_are_refused(base_url: str) -> None:
    async with httpx.AsyncClient(headers={"Authorization": f"Bearer {TOKEN}"}, timeout=30) as http:
        async with Client(streamable_http_client(f"{base_url}/mcp", http_client=http)) as client:
            names = {tool.name for tool in (await client.list_tools()).tools}
            assert "test_policy" in names
            detected = await client.call_tool("detect_env", {"description": "open the door"})
            assert detected.structured_content["candidates"][0]["name"] == "Door"
            refused = await client.call_tool("test_policy", {"path": "tests/policies/idle.py", "env": "Lift"})
            assert refused.is_error
            assert "pass the file's contents as code" in refused.content[0].text
