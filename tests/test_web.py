"""`roboscribe-mcp serve` over real HTTP against the scripted model server, and once in a real browser (chromium)."""

from __future__ import annotations

import json
import shutil
import socket
import threading
import urllib.error
import urllib.request
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
import uvicorn

from roboscribe_mcp.server import ServerSettings
from roboscribe_mcp.web.app import create_app
from roboscribe_mcp.web.runs import Runs
from tests.conftest import policy_code
from tests.fake_model import Call, FakeModel, Step, reply

KEY = "sk-test-0123456789abcdefghij"
TOKEN = "page-token-123"
PLAN = {"task": "lift the cube", "env": "Lift", "phases": [
    {"name": "reach", "goal": "above the cube", "strategy": "servo eef to cube_pos + 8 cm", "exit_condition": "within 1 cm"},
    {"name": "lift", "goal": "cube up", "strategy": "close, servo up", "exit_condition": "cube 4 cm up"}], "notes": ""}


@pytest.fixture(autouse=True)
def _keys(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("OPENAI_API_KEY", KEY)


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@contextmanager
def _page(tmp_path: Path, **defaults) -> Iterator[tuple[str, Runs]]:
    """The page's server on a free loopback port, with small runs (two short episodes a test)."""
    settings = ServerSettings(workers=1, warm_start=False, submissions_dir=tmp_path / "policies", submit_episodes=2)
    runs = Runs(tmp_path / "runs", settings, {"test_episodes": 2, "horizon": 150, "report_video": False,
                                              "max_retries": 0, "request_timeout_s": 30, **defaults})
    port = _free_port()
    server = uvicorn.Server(uvicorn.Config(create_app(runs, TOKEN, "127.0.0.1", port), host="127.0.0.1", port=port,
                                           log_level="warning", lifespan="off"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    ready = threading.Event()
    # uvicorn sets `started` once the socket listens; wait on it without sleeping blindly.
    for _ in range(200):
        if server.started:
            ready.set()
            break
        threading.Event().wait(0.05)
    assert ready.is_set(), "the page's server did not start"
    try:
        yield f"http://127.0.0.1:{port}", runs
    finally:
        server.should_exit = True
        thread.join(10)


def _call(url: str, body: dict | None = None, token: str | None = TOKEN, headers: dict | None = None) -> tuple[int, dict]:
    if token is not None:
        url += ("&" if "?" in url else "?") + f"token={token}"
    data = None if body is None else json.dumps(body).encode()
    request = urllib.request.Request(url, data=data, headers={"content-type": "application/json", **(headers or {})})
    try:
        with urllib.request.urlopen(request, timeout=30) as response:
            return response.status, json.loads(response.read())
    except urllib.error.HTTPError as exc:
        raw = exc.read()
        try:
            return exc.code, json.loads(raw)
        except ValueError:
            return exc.code, {"text": raw.decode()}


def _until(base: str, name: str, done: Callable[[dict], bool], timeout: float = 120) -> dict:
    """Read the run's event stream until a state satisfies `done`."""
    with urllib.request.urlopen(f"{base}/api/runs/{name}/events?token={TOKEN}", timeout=timeout) as stream:
        for raw in stream:
            line = raw.decode().rstrip("\n")
            if line.startswith("data: "):
                state = json.loads(line[6:])
                if done(state):
                    return state
    raise AssertionError(f"the event stream of {name} ended before the state was reached")


def _ended(state: dict) -> bool:
    return state["status"] not in ("starting", "running")


def _start(base: str, fake: FakeModel, **form) -> str:
    status, body = _call(f"{base}/api/runs", {"task": "lift the cube", "model": "openai:gpt-4o",
                                               "base_url": fake.url + "/v1", "robot": "Panda", "threshold": 0.8, **form})
    assert status == 201, body
    return body["name"]


# --- bad input over HTTP (no simulation) ---

def test_a_wrong_or_missing_token_gets_403_and_starts_nothing(tmp_path: Path) -> None:
    with FakeModel([]) as fake, _page(tmp_path) as (base, runs):
        form = {"task": "lift the cube", "model": "openai:gpt-4o", "base_url": fake.url + "/v1"}
        for token in (None, "wrong-token"):
            status, body = _call(f"{base}/api/runs", form, token=token)
            assert status == 403 and "open the URL with ?token= that `roboscribe-mcp serve` printed" in body["error"]
            assert _call(f"{base}/", token=token)[0] == 403
        assert fake.requests == [] and not (tmp_path / "runs").exists()


def test_a_foreign_host_or_origin_is_refused_as_the_mcp_transport_refuses_it(tmp_path: Path) -> None:
    with _page(tmp_path) as (base, _):
        assert _call(f"{base}/api/runs", headers={"host": "evil.example:80"})[0] == 421
        status, body = _call(f"{base}/api/runs", headers={"origin": "http://evil.example"})
        assert status == 403 and body["text"] == "Invalid Origin header"
        assert _call(f"{base}/api/runs", headers={"origin": base})[0] == 200


def test_a_second_run_while_one_is_going_is_refused_with_the_reason(tmp_path: Path) -> None:
    release, reached = threading.Event(), threading.Event()

    def hold(body: dict) -> Step:
        reached.set()
        release.wait(60)
        return reply(text="done thinking")

    with FakeModel([hold]) as fake, _page(tmp_path, max_turns=1) as (base, runs):
        name = _start(base, fake)
        assert reached.wait(60)
        status, body = _call(f"{base}/api/runs", {"task": "open the door", "model": "openai:gpt-4o", "base_url": fake.url + "/v1"})
        assert status == 409
        assert body["error"] == (f"run {name} is still going (stage plan); one run at a time shares this machine's "
                                 f"simulation workers. Open {name} and wait for it to finish.")
        release.set()
        final = _until(base, name, _ended)
        assert final["status"] == "finished" and "turn limit" in final["finished"]
        assert [r["name"] for r in _call(f"{base}/api/runs")[1]["runs"]] == [name]


def test_a_malformed_plan_edit_says_which_field_and_feedback_reaches_the_next_turn(tmp_path: Path) -> None:
    script = [reply(Call("propose_plan", PLAN)), reply(Call("read_policy", {}))]
    with FakeModel(script) as fake, _page(tmp_path, max_turns=2) as (base, runs):
        name = _start(base, fake)
        drafted = _until(base, name, lambda s: s["reviewing"])
        assert drafted["plan"]["phases"][1]["name"] == "lift" and drafted["status"] == "running"
        bad = json.loads(json.dumps(PLAN))
        bad["phases"][0]["exit_condition"] = ""
        bad["phases"][1]["name"] = "x" * 41
        status, body = _call(f"{base}/api/runs/{name}/plan", {"action": "approve", "plan": bad})
        assert status == 422
        assert body["fields"] == [{"field": "phases.0.exit_condition", "message": "must not be empty"},
                                  {"field": "phases.1.name", "message": "String should have at most 40 characters"}]
        status, body = _call(f"{base}/api/runs/{name}/plan", {"action": "regenerate", "comment": " "})
        assert status == 422 and body["fields"] == [{"field": "comment", "message": "say what should change in the plan"}]
        # Nothing reached the run: it still waits for a verdict. Feedback sent now joins the model's next turn.
        assert _call(f"{base}/api/runs/{name}")[1]["reviewing"]
        assert _call(f"{base}/api/runs/{name}/feedback", {"text": "use the left gripper pad"})[0] == 200
        edited = json.loads(json.dumps(PLAN))
        edited["phases"][1]["name"] = "hoist"
        assert _call(f"{base}/api/runs/{name}/plan", {"action": "approve", "plan": edited})[0] == 200
        final = _until(base, name, _ended)
    assert final["plan_approved"] and [p["name"] for p in final["plan"]["phases"]] == ["reach", "hoist"]
    sent = json.dumps(fake.requests[1]["body"]["messages"])
    assert "The human says: use the left gripper pad" in sent and "hoist" in sent
    assert any(e["who"] == "human" and "use the left gripper pad" in e["text"] for e in final["log"])
    events = [json.loads(line) for line in (tmp_path / "runs" / name / "transcript.jsonl").read_text(encoding="utf-8").splitlines()]
    assert {"type": "feedback", "text": "use the left gripper pad"} in [{k: v for k, v in e.items() if k != "t"} for e in events]
    # A later server over the same folder shows the run from its transcript.
    again = Runs(tmp_path / "runs", ServerSettings()).snapshot(name)
    assert again["status"] == "finished" and again["plan"] == final["plan"] and again["log"] == final["log"]


def test_a_run_that_cannot_start_is_refused_with_the_field_or_the_reason(tmp_path: Path) -> None:
    with _page(tmp_path) as (base, _):
        status, body = _call(f"{base}/api/runs", {"task": "", "model": "openai:gpt-4o", "threshold": 2})
        assert status == 422 and {f["field"] for f in body["fields"]} == {"task", "threshold"}
        port = _free_port()
        status, body = _call(f"{base}/api/runs", {"task": "lift", "model": "openai-compatible:llama3",
                                                   "base_url": f"http://127.0.0.1:{port}/v1"})
        assert status == 400 and f"cannot connect to http://127.0.0.1:{port}/v1" in body["error"]
        assert not any((tmp_path / "runs").glob("*/run.json"))
