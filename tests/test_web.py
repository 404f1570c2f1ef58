"""`roboscribe-mcp serve` over real HTTP against the scripted model server, and once in a real browser (chromium)."""

from __future__ import annotations

import json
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
    # The socket listens before the server thread starts: the first request waits in its backlog, no polling.
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    sock.listen(16)
    port = sock.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(create_app(runs, TOKEN, "127.0.0.1", port), log_level="warning", lifespan="off"))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{port}", runs
    finally:
        server.should_exit = True
        thread.join(10)
        sock.close()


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
        listed = _call(f"{base}/api/runs")[1]["runs"]
        assert [(r["name"], r["outcome"]) for r in listed] == [(name, "the turn limit (1 model replies) was reached")]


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


def test_the_page_answers_the_env_question_and_regenerates_the_plan_with_a_comment(tmp_path: Path) -> None:
    second = {**PLAN, "env": "PickPlace", "notes": "lift 10 cm"}
    script = [reply(Call("propose_plan", {**PLAN, "env": "PickPlace"})), reply(Call("propose_plan", second))]
    with FakeModel(script) as fake, _page(tmp_path, max_turns=2, tie_margin=0.3) as (base, runs):
        name = _start(base, fake, task="pick the object and place it")
        asked = _until(base, name, lambda s: s["question"] is not None)
        assert asked["question"].startswith("These envs match the task about equally well:\n  1. Lift")
        assert _call(f"{base}/api/runs/{name}/answer", {"text": "2"})[0] == 200
        _until(base, name, lambda s: s["reviewing"])
        assert _call(f"{base}/api/runs/{name}/plan", {"action": "regenerate", "comment": "lift higher"})[0] == 200
        redrafted = _until(base, name, lambda s: s["reviewing"] and s["plan"]["notes"] == "lift 10 cm")
        assert _call(f"{base}/api/runs/{name}/plan", {"action": "approve", "plan": redrafted["plan"]})[0] == 200
        final = _until(base, name, _ended)
        status, body = _call(f"{base}/api/runs/{name}/answer", {"text": "1"})
    assert status == 409 and body["error"] == f"run {name} is asking nothing now"
    assert final["env"] == "PickPlace" and final["plan_approved"] and final["plan"]["notes"] == "lift 10 cm"
    assert "Env card (roboscribe://envs/PickPlace/Panda)" in json.dumps(fake.requests[0]["body"]["messages"])
    assert "lift higher" in json.dumps(fake.requests[1]["body"]["messages"][-1])


def test_a_run_that_cannot_start_is_refused_with_the_field_or_the_reason(tmp_path: Path) -> None:
    with _page(tmp_path) as (base, _):
        status, body = _call(f"{base}/api/runs", {"task": "", "model": "openai:gpt-4o", "threshold": 2})
        assert status == 422 and {f["field"] for f in body["fields"]} == {"task", "threshold"}
        port = _free_port()
        status, body = _call(f"{base}/api/runs", {"task": "lift", "model": "openai-compatible:llama3",
                                                   "base_url": f"http://127.0.0.1:{port}/v1"})
        assert status == 400 and f"cannot connect to http://127.0.0.1:{port}/v1" in body["error"]
        assert not any((tmp_path / "runs").glob("*/run.json"))


# --- the page in a real browser (Debian's chromium driven by Playwright), with real simulation ---

CHROMIUM = "/usr/bin/chromium"


def _in_view(page, selector: str) -> dict:
    """The element is drawn inside the screenshot's viewport, with a size; its box, for comparing sizes."""
    box = page.locator(selector).bounding_box()
    size = page.viewport_size
    assert box is not None and box["width"] > 0 and box["height"] > 0, f"{selector} is not drawn"
    assert box["x"] >= 0 and box["x"] + box["width"] <= size["width"] + 1, f"{selector} is outside the screenshot"
    return box


def _screenshot(page, path: Path, selectors: list[str]) -> dict[str, dict]:
    page.screenshot(path=str(path))
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    return {s: _in_view(page, s) for s in selectors}


@pytest.mark.slow
def test_the_page_runs_a_task_from_plan_review_to_live_iterations_feedback_and_video(tmp_path: Path) -> None:
    if not Path(CHROMIUM).is_file():
        pytest.fail("Debian's chromium is not installed (apt-get install -y chromium; .ci/run installs it): "
                    "the page's browser test needs it")
    from playwright.sync_api import expect, sync_playwright

    held, release = threading.Event(), threading.Event()

    def hold(body: dict) -> Step:
        held.set()
        release.wait(500)
        return reply(Call("read_policy", {}))

    script = [reply(Call("propose_plan", PLAN), text="Here is the plan."),
              reply(Call("write_policy", {"code": policy_code("idle.py")})),
              reply(Call("test_policy", {})),
              reply(Call("write_policy", {"code": policy_code("lift_basic.py"), "reason": "the idle policy never moves"})),
              reply(Call("test_policy", {})),
              hold,
              reply(Call("read_policy", {}))]
    shots = tmp_path / "shots"
    shots.mkdir()
    with FakeModel(script) as fake, _page(tmp_path, max_turns=7, request_timeout_s=600) as (base, runs), sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        try:
            context = browser.new_context(viewport={"width": 1440, "height": 900})
            page = context.new_page()
            page.goto(f"{base}/?token={TOKEN}")
            page.fill("#task", "lift the cube")
            page.fill("#model", "openai:gpt-4o")
            page.fill("#base-url", fake.url + "/v1")
            page.select_option("#robot", "Panda")
            page.click("#start")
            # Plan review: the drafted plan as an editable table; a cleared field says what is wrong.
            expect(page.locator("#approve")).to_be_enabled(timeout=60_000)
            expect(page.locator("#plan-table tbody tr")).to_have_count(2)
            _screenshot(page, shots / "plan.png", ["#plan-table", "#approve", "#regenerate"])
            cell = page.locator('[data-field="phases.0.exit_condition"]')
            assert cell.input_value() == "within 1 cm"
            cell.fill("")
            page.click("#approve")
            expect(page.locator(".field-error")).to_have_text("must not be empty")
            assert "invalid" in cell.get_attribute("class")
            cell.fill("within 1 cm of the hover point")
            page.click("#approve")
            expect(page.locator("#plan-state")).to_contain_text("(approved): reach → lift", timeout=30_000)
            # The first iteration arrives live; then the browser goes away mid-run.
            expect(page.locator("#chart circle.chart-point")).to_have_count(1, timeout=180_000)
            name = page.locator("#run-name").text_content()
            context.close()
            assert _until(base, name, lambda s: len(s["iterations"]) == 2, timeout=240)["status"] == "running"
            # Reopening the page (no run named in the URL) shows the run that went on meanwhile.
            context = browser.new_context(viewport={"width": 1440, "height": 900})
            page = context.new_page()
            page.goto(f"{base}/?token={TOKEN}")
            expect(page.locator("#chart circle.chart-point")).to_have_count(2, timeout=30_000)
            rates = [float(r) for r in page.locator("#chart circle.chart-point").evaluate_all("els => els.map(e => e.dataset.rate)")]
            assert rates[0] == 0.0 and len(rates) == 2
            expect(page.locator("#iteration")).to_have_text("2")
            expect(page.locator("#diag-iteration")).to_contain_text("iteration 2")
            assert page.locator("#diagnosis").text_content().strip()
            expect(page.locator("#code")).to_contain_text("def get_action")
            expect(page.locator("#tokens")).to_have_text("500 in / 250 out")
            expect(page.locator("#sheet")).to_have_js_property("complete", True, timeout=120_000)
            assert page.locator("#sheet").evaluate("img => img.naturalWidth") > 0
            # The video of a chosen episode plays in the page.
            page.select_option("#episode", index=1)
            page.click("#play")
            page.wait_for_function("() => document.getElementById('video').readyState >= 2", timeout=180_000)
            assert page.locator("#video").evaluate("v => v.videoWidth") > 0
            page.click("#show-diff")
            expect(page.locator("#diff")).to_contain_text("--- iteration 1")
            boxes = _screenshot(page, shots / "live.png", ["#chart", "#video", "#diagnosis", "#sheet", "#diff", "header"])
            area = {s: b["width"] * b["height"] for s, b in boxes.items()}
            assert min(area["#chart"], area["#video"]) > max(area["#diagnosis"], area["#diff"], area["#sheet"])
            # Feedback sent from the page reaches the model at its next turn and shows in the transcript.
            assert held.wait(60)
            page.fill("#feedback-text", "lift the cube higher before the end")
            page.click("#send-feedback")
            expect(page.locator("#feedback-note")).to_contain_text("lift the cube higher before the end")
            release.set()
            expect(page.locator("#log li.human")).to_contain_text("lift the cube higher before the end", timeout=60_000)
            expect(page.locator("#stage")).to_have_text("finished", timeout=240_000)
            _screenshot(page, shots / "finished.png", ["#chart", "#log"])
            expect(page.locator("#runs-list li")).to_have_count(1)
            expect(page.locator("#runs-list li small")).to_have_text(f"{name}: the turn limit (7 model replies) was reached, verified 1.00",
                                                                timeout=30_000)
            # A later server over the same folder lists the run; opening it shows the same page from its transcript.
            with _page(tmp_path) as (later, _):
                page.goto(f"{later}/?token={TOKEN}")
                page.click(f'#runs-list li[data-name="{name}"]')
                expect(page.locator("#chart circle.chart-point")).to_have_count(2)
                expect(page.locator("#status")).to_have_text("finished")
                expect(page.locator("#run-message")).to_contain_text("(verified success 1.00)")
                expect(page.locator("#log li.human")).to_contain_text("lift the cube higher before the end")
                expect(page.locator("#plan-state")).to_contain_text("(approved): reach → lift")
                _screenshot(page, shots / "past.png", ["#chart", "#video", "#diagnosis"])
        finally:
            release.set()
            browser.close()
    last = json.dumps(fake.requests[6]["body"]["messages"])
    assert "The human says: lift the cube higher before the end" in last
    assert "lift the cube higher" not in json.dumps(fake.requests[5]["body"]["messages"])
    assert not runs.busy()


@pytest.mark.slow
def test_the_serve_command_prints_its_tokened_url_and_refuses_requests_without_the_token(tmp_path: Path) -> None:
    import os
    import subprocess
    import sys
    import time

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    cmd = [sys.executable, "-m", "roboscribe_mcp.cli", "serve", "--port", str(port), "--token", "cli-test-token",
           "--runs-root", str(tmp_path / "runs")]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path,
                            env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])})
    try:
        url = f"http://127.0.0.1:{port}/?token=cli-test-token"
        deadline = time.monotonic() + 60
        while True:
            try:
                with urllib.request.urlopen(url, timeout=5) as page:
                    assert page.status == 200 and b"roboscribe" in page.read()
                break
            except (urllib.error.URLError, ConnectionError):
                assert proc.poll() is None and time.monotonic() < deadline, "serve did not come up"
                time.sleep(0.2)
        with pytest.raises(urllib.error.HTTPError) as refused:
            urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=5)
        assert refused.value.code == 403
    finally:
        proc.terminate()
        output, _ = proc.communicate(timeout=20)
    assert url in output
