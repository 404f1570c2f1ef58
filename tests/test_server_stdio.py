"""The server as a stdio subprocess: the SDK's stdio client, and a raw check that stdout carries only protocol."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcp import Client, StdioServerParameters

pytestmark = [pytest.mark.anyio, pytest.mark.slow]  # a server subprocess each

REPO = Path(__file__).resolve().parents[1]
LIFT_BASIC = (Path(__file__).resolve().parent / "policies" / "lift_basic.py").read_text(encoding="utf-8")

# Prints at import, in reset and every step, through print, sys.stdout and the raw file descriptor.
FLOOD = '''
import os, sys
import numpy as np
print("import-time noise " * 50)
PHASE = "flood"
def reset():
    print("reset noise")
def get_action(obs):
    print("step noise " * 100)
    sys.stdout.write("more noise\\n")
    sys.stderr.write("stderr noise\\n")
    os.write(1, b"raw fd noise\\n")
    return np.zeros(7)
'''


@pytest.fixture
def anyio_backend() -> str:
    return "asyncio"


def server_args(tmp_path: Path) -> list[str]:
    return ["-m", "roboscribe_mcp.server", "stdio", "--workers", "1", "--runs-dir", str(tmp_path / "runs"),
            "--submissions-dir", str(tmp_path / "submissions")]


async def test_stdio_server_lists_tools_and_survives_a_policy_that_floods_stdout(tmp_path: Path) -> None:
    params = StdioServerParameters(command=sys.executable, args=server_args(tmp_path), cwd=REPO)
    async with Client(params) as client:
        names = {tool.name for tool in (await client.list_tools()).tools}
        assert {"test_policy", "show_episode", "submit_policy"} <= names

        flooded = await client.call_tool("test_policy", {"code": FLOOD, "env": "Lift", "episodes": 2, "horizon": 40})
        assert not flooded.is_error, flooded.content
        report = flooded.structured_content["report"]
        assert report["requested"] == 2 and report["outcomes"] == {"horizon": 2}
        assert "printed" in report["diagnosis"]

        started = time.perf_counter()
        result = await client.call_tool(
            "test_policy", {"path": "tests/policies/lift_basic.py", "env": "Lift", "episodes": 4, "horizon": 150}
        )
        elapsed = time.perf_counter() - started
        assert not result.is_error, result.content
        assert result.structured_content["report"]["succeeded"] == 4
        print(f"test_policy lift_basic x4 over stdio: {elapsed:.2f} s")


def test_stdio_stdout_carries_only_json_rpc_even_when_the_policy_prints(tmp_path: Path) -> None:
    messages = [
        {"jsonrpc": "2.0", "id": 1, "method": "initialize",
         "params": {"protocolVersion": "2025-06-18", "capabilities": {}, "clientInfo": {"name": "raw", "version": "0"}}},
        {"jsonrpc": "2.0", "method": "notifications/initialized"},
        {"jsonrpc": "2.0", "id": 2, "method": "tools/call",
         "params": {"name": "test_policy", "arguments": {"code": FLOOD, "env": "Lift", "episodes": 1, "horizon": 20}}},
        {"jsonrpc": "2.0", "id": 3, "method": "tools/call",
         "params": {"name": "detect_env", "arguments": {"description": "lift the cube"}}},
    ]
    errlog = (tmp_path / "stderr.log").open("w", encoding="utf-8")
    process = subprocess.Popen([sys.executable, *server_args(tmp_path)], cwd=REPO, stdin=subprocess.PIPE,
                               stdout=subprocess.PIPE, stderr=errlog, text=True)
    replies: dict[int, dict] = {}
    try:
        for message in messages:
            process.stdin.write(json.dumps(message) + "\n")
            process.stdin.flush()
            if "id" in message:
                # Requests are answered in order here, so wait for each reply before sending the next.
                while message["id"] not in replies:
                    line = process.stdout.readline()
                    assert line, "the server closed stdout early; see " + errlog.name
                    parsed = json.loads(line)  # any stray print would fail here
                    assert parsed["jsonrpc"] == "2.0"
                    if "id" in parsed:
                        replies[parsed["id"]] = parsed
        process.stdin.close()
        rest = process.stdout.read()
        assert process.wait(timeout=60) == 0
    finally:
        if process.poll() is None:
            process.kill()
        errlog.close()
    for line in rest.splitlines():
        assert json.loads(line)["jsonrpc"] == "2.0"
    status = replies[2]["result"]["structuredContent"]
    assert status["status"] == "done" and status["report"]["requested"] == 1
    assert replies[3]["result"]["structuredContent"]["candidates"][0]["name"] == "Lift"
    assert "noise" not in rest
