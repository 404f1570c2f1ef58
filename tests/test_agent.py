"""The standalone agent against a scripted model server, through the real openai and anthropic SDKs."""

from __future__ import annotations

import io
import json
import os
import re
import socket
import subprocess
import sys
import threading
from pathlib import Path

import anyio
import pytest
from typer.testing import CliRunner

from roboscribe_mcp.agent.config import AgentConfig, parse_budget
from roboscribe_mcp.agent.edits import apply_edits
from roboscribe_mcp.agent.plan import Human, choose_env, close_candidates, parse_plan, plan_to_yaml, review_plan
from roboscribe_mcp.agent.providers import AnthropicProvider, OpenAIProvider, parse_model
from roboscribe_mcp.agent.run import execute, load_run, prepare
from roboscribe_mcp.agent.transcript import Transcript
from roboscribe_mcp.cli import app
from roboscribe_mcp.errors import (BadAgentSetting, BadPlanFile, EditDoesNotApply, MissingApiKey, ProviderFailed,
                                   ProviderUnreachable, UnknownModel)
from roboscribe_mcp.models.plan import PhasePlan
from roboscribe_mcp.server import ServerSettings
from tests.conftest import policy_code
from tests.fake_model import Call, FakeModel, Step, error, reply

REPO = Path(__file__).resolve().parents[1]
KEY = "sk-test-0123456789abcdefghij"
LIFT_BASIC = policy_code("lift_basic.py")
IDLE = policy_code("idle.py")
PLAN = PhasePlan(task="lift the cube", env="Lift", phases=[
    {"name": "reach", "goal": "above the cube", "strategy": "servo eef to cube_pos + 8 cm", "exit_condition": "within 1 cm"},
    {"name": "lift", "goal": "cube up", "strategy": "close, servo up", "exit_condition": "cube 4 cm up"}])


@pytest.fixture(autouse=True)
def _keys(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("OPENAI_API_KEY", KEY)
    monkeypatch.setenv("ANTHROPIC_API_KEY", KEY)


def _config(provider: str, url: str, **kw) -> AgentConfig:
    base = url + "/v1" if provider == "openai" else url
    values = {"task": "lift the cube", "model": f"{provider}:gpt-4o" if provider == "openai" else f"{provider}:claude-sonnet-4-5",
              "base_url": base, "max_retries": 2, "request_timeout_s": 10, "test_episodes": 2, "horizon": 150,
              "report_video": False, **kw}
    return AgentConfig(**values)


def _run(tmp_path: Path, script: list, provider: str = "openai", plan: PhasePlan | None = PLAN, human: Human | None = None,
         resume: bool = False, **kw):
    settings = ServerSettings(workers=1, warm_start=False, submissions_dir=tmp_path / "policies", submit_episodes=2)
    with FakeModel(script) as fake:
        prep = prepare(_config(provider, fake.url, **kw), settings, tmp_path / "run", plan, resume=resume)
        try:
            state = anyio.run(execute, prep, human, None, resume)
        finally:
            requests = fake.requests
    return state, requests


def _events(tmp_path: Path) -> list[dict]:
    return [json.loads(line) for line in (tmp_path / "run" / "transcript.jsonl").read_text(encoding="utf-8").splitlines()]


def _tool_results(tmp_path: Path) -> list[dict]:
    return [r for e in _events(tmp_path) if e["type"] == "message" and e["message"]["role"] == "tool"
            for r in e["message"]["results"]]


def _texts(result: dict) -> str:
    return "\n".join(b["text"] for b in result["content"] if b["type"] == "text")


# --- whole runs (real simulation, kept short) ---

@pytest.mark.slow
def test_a_whole_run_goes_from_a_sentence_to_a_submitted_verified_policy(tmp_path: Path) -> None:
    def show_first_episode(body: dict) -> Step:
        last = json.dumps(body["messages"][-1])
        run_id = re.search(r"\d{8}-\d{6}-[0-9a-f]{6}", last).group(0)
        return reply(Call("show_episode", {"run_id": run_id, "episode": 0, "steps": [0], "size": 64}))

    script = [reply(Call("propose_plan", PLAN.model_dump())),
              reply(Call("write_policy", {"code": LIFT_BASIC}), text="First version."),
              reply(Call("test_policy", {"env": "Lift"})),
              show_first_episode,
              reply(Call("submit_policy", {"env": "Lift", "name": "ignored"}))]
    state, requests = _run(tmp_path, script, provider="anthropic", plan=None, task="lift the red cube off the table",
                           report_video=True)
    assert state.finished == "verified"
    submitted = Path(state.submission["path"])
    assert submitted.parent == tmp_path / "policies" and LIFT_BASIC in submitted.read_text(encoding="utf-8")
    summary = json.loads((tmp_path / "run" / "summary.json").read_text(encoding="utf-8"))
    assert summary["iterations"] == 1 and summary["success_per_iteration"] == [1.0]
    assert summary["tokens_in"] == 5 * 100 and summary["verified_success"] == 1.0
    # The contact sheet reached the model as an image inside the tool result, and the report embeds it.
    shown = [r for m in requests[4]["body"]["messages"] if m["role"] == "user" for r in m["content"]
             if r.get("type") == "tool_result" and any(b["type"] == "image" for b in r["content"])]
    assert shown and shown[0]["content"][0]["source"]["media_type"] == "image/png"
    page = (tmp_path / "run" / "report.html").read_text(encoding="utf-8")
    assert "Iteration 1: success 1.00" in page and 'src="data:image/png;base64,' in page
    assert f'href="runs/{state.best.run_id}/{state.best.run_id}_episode_0.mp4"' in page
    # The model saw the server's own tools (and the plan's schema with nothing to dereference), and the key never
    # reached the transcript.
    tools = {t["name"] for t in requests[-1]["body"]["tools"]}
    assert {"test_policy", "submit_policy", "show_episode", "edit_policy"} <= tools
    propose = next(t for t in requests[0]["body"]["tools"] if t["name"] == "propose_plan")
    assert "$ref" not in json.dumps(propose) and "exit_condition" in propose["input_schema"]["properties"]["phases"]["items"]["required"]
    assert KEY not in (tmp_path / "run" / "transcript.jsonl").read_text(encoding="utf-8")


@pytest.mark.slow
def test_a_regression_reverts_to_the_best_policy_and_the_best_is_what_is_submitted(tmp_path: Path) -> None:
    script = [reply(Call("write_policy", {"code": IDLE})),
              reply(Call("test_policy", {})),
              reply(Call("write_policy", {"code": LIFT_BASIC, "reason": "the idle policy never moves"})),
              reply(Call("test_policy", {})),
              reply(Call("write_policy", {"code": IDLE, "reason": "try another approach"})),
              reply(Call("test_policy", {})),
              reply(Call("submit_policy", {}))]
    human, said = _human("move at all\n\n\n")
    state, _ = _run(tmp_path, script, human=human, feedback=True)
    assert [it.success_rate for it in state.iterations] == [0.0, 1.0, 0.0]
    results = _tool_results(tmp_path)
    # The first failure brings the server's revise_policy prompt; the regression instead reverts the file.
    assert "Revise a scripted robosuite policy using its evaluation report." in _texts(results[1])
    assert "The human says: move at all" in _texts(results[1])
    assert "below the best so far (1.00, iteration 2)" in _texts(results[5])
    assert "Revise a scripted" not in _texts(results[5])
    assert "Feedback for the model" in said[-1]
    page = (tmp_path / "run" / "report.html").read_text(encoding="utf-8")
    assert "Change from iteration 1</h3><pre>--- iteration 1\n+++ iteration 2" in page
    # The model never called show_episode here: the report still shows a contact sheet for every iteration.
    assert page.count('<img alt="contact sheet" src="data:image/png;base64,') == 3
    assert state.submitted_code == LIFT_BASIC and state.finished == "verified"


# --- the loop without simulation ---

def test_an_edit_that_does_not_apply_shows_the_closest_lines_and_changes_nothing(tmp_path: Path) -> None:
    script = [reply(Call("write_policy", {"code": LIFT_BASIC})),
              reply(Call("edit_policy", {"edits": [{"search": "    if PHASE == 'grasp':", "replace": "x"}]})),
              reply(Call("edit_policy", {"edits": [{"search": "if _t > 15:", "replace": "if _t > 20:"}]})),
              reply(Call("write_policy", {"code": IDLE}))]
    state, _ = _run(tmp_path, script, max_turns=4)
    failed, applied, rewrite = _tool_results(tmp_path)[1:4]
    assert rewrite["is_error"] and "change it with edit_policy, or give reason" in _texts(rewrite)
    assert failed["is_error"] and "edit 1 does not apply" in _texts(failed)
    assert '  18|     if PHASE == "grasp":' in _texts(failed)
    assert "+        if _t > 20:" in _texts(applied)
    assert state.code == LIFT_BASIC.replace("if _t > 15:", "if _t > 20:")
    assert state.finished == "the turn limit (4 model replies) was reached" and state.submission is None


def test_a_rate_limit_is_retried_and_the_run_goes_on(tmp_path: Path) -> None:
    script = [error(429), reply(Call("read_policy", {}))]
    state, requests = _run(tmp_path, script, max_turns=1)
    assert len(requests) == 2 and state.turns == 1
    assert "there is no policy file yet" in _texts(_tool_results(tmp_path)[0])


def test_a_server_error_on_every_try_stops_with_a_clear_error_and_an_intact_transcript(tmp_path: Path) -> None:
    with pytest.raises(ProviderFailed) as caught:
        _run(tmp_path, [error(500)] * 3, provider="anthropic")
    assert "answered HTTP 500 for model 'claude-sonnet-4-5' on every one of 3 tries" in caught.value.describe("cli")
    events = _events(tmp_path)
    assert events[-1]["type"] == "error" and "HTTP 500" in events[-1]["message"]
    assert (tmp_path / "run" / "summary.json").is_file()


def test_a_server_that_goes_away_or_hangs_is_reported_as_unreachable(tmp_path: Path) -> None:
    settings = ServerSettings(workers=1, warm_start=False, submissions_dir=tmp_path / "policies")
    with FakeModel([]) as fake:
        prep = prepare(_config("openai", fake.url, max_retries=1), settings, tmp_path / "gone", PLAN)
    with pytest.raises(ProviderUnreachable, match=r"lost the connection to http://127.0.0.1:\d+/v1 \(on every one of 2 tries\)"):
        anyio.run(execute, prep, None, None, False)
    release = threading.Event()
    with FakeModel([lambda body: release.wait(30) and reply()] * 2) as fake:
        prep = prepare(_config("anthropic", fake.url, max_retries=1, request_timeout_s=0.5), settings, tmp_path / "hung", PLAN)
        try:
            with pytest.raises(ProviderUnreachable, match="did not answer within the request timeout .on every one of 2 tries"):
                anyio.run(execute, prep, None, None, False)
        finally:
            release.set()


def test_the_token_budget_ends_the_run(tmp_path: Path) -> None:
    script = [reply(Call("read_policy", {})), reply(Call("read_policy", {}))]
    state, requests = _run(tmp_path, script, budget_tokens=150)
    assert len(requests) == 1 and state.finished == "the token budget (150) was spent (150 tokens)"


def test_the_money_budget_ends_the_run_at_the_models_list_price(tmp_path: Path) -> None:
    # gpt-4o at $2.50 / $10 per million tokens: 100 in and 50 out cost $0.00075 a reply.
    script = [reply(Call("read_policy", {}))] * 3
    state, requests = _run(tmp_path, script, budget_usd=0.001)
    assert len(requests) == 2 and state.finished == "the money budget ($0.001) was spent ($0.0015)"
    summary = json.loads((tmp_path / "run" / "summary.json").read_text(encoding="utf-8"))
    assert summary["cost_usd"] == 0.0015 and summary["turns"] == 2
    per_call = [e["usage"] for e in _events(tmp_path) if e["type"] == "message" and "usage" in e]
    assert per_call == [{"input_tokens": 100, "output_tokens": 50, "cost_usd": pytest.approx(0.00075)}] * 2


def test_a_money_budget_for_a_model_without_a_known_price_is_refused(tmp_path: Path) -> None:
    config = AgentConfig(task="lift", model="openai-compatible:llama3", base_url="http://127.0.0.1:9/v1", budget_usd=1)
    with pytest.raises(BadAgentSetting, match="no list price is known for 'llama3'"):
        prepare(config, ServerSettings(), tmp_path / "run")


def test_a_malformed_tool_call_gets_an_error_the_model_can_act_on(tmp_path: Path) -> None:
    script = [reply(Call("write_policy", raw='{"code": "import numpy'), Call("fly", {})),
              reply(Call("write_policy", {"code": IDLE}))]
    state, requests = _run(tmp_path, script, max_turns=2)
    bad, unknown = _tool_results(tmp_path)[:2]
    assert bad["is_error"] and "the arguments are not valid JSON" in _texts(bad)
    assert unknown["is_error"] and _texts(unknown).startswith("there is no tool 'fly' at this stage; tools: cancel_test,")
    # The run ends at a submitted policy: the model is never offered the dataset recorder.
    offered = {t["function"]["name"] for t in requests[0]["body"]["tools"]}
    assert "record_demos" not in offered and "submit_policy" in offered
    # The model got the error back as the tool's result, in OpenAI's format.
    tool_msgs = [m for m in requests[1]["body"]["messages"] if m["role"] == "tool"]
    assert "not valid JSON" in tool_msgs[0]["content"]
    assert state.code == IDLE


def test_a_reply_without_a_tool_call_is_answered_with_a_nudge(tmp_path: Path) -> None:
    state, requests = _run(tmp_path, [reply(text="Let me think."), reply(Call("read_policy", {}))], max_turns=2)
    last = requests[1]["body"]["messages"][-1]
    assert last["role"] == "user" and last["content"][0]["text"].startswith("Your reply called no tool. Continue with a "
                                                                           "tool call: write_policy, edit_policy")
    assert state.turns == 2


def test_a_run_resumes_from_its_transcript_after_a_kill(tmp_path: Path) -> None:
    with pytest.raises(ProviderFailed):
        _run(tmp_path, [reply(Call("write_policy", {"code": IDLE}))])
    # Cut the transcript back to the model's tool call, as if the kill came while the tool ran, mid-line.
    path = tmp_path / "run" / "transcript.jsonl"
    lines = path.read_text(encoding="utf-8").splitlines()
    asked = max(i for i, line in enumerate(lines) if '"tool_calls": [{' in line)
    path.write_text("\n".join(lines[: asked + 1]) + '\n{"type": "message", "stage": "co', encoding="utf-8")
    config, _ = load_run(tmp_path / "run")
    assert config.task == "lift the cube"
    state, requests = _run(tmp_path, [reply(Call("read_policy", {}))], plan=None, resume=True, max_turns=2)
    assert state.code == IDLE and state.turns == 2 and "turn limit" in state.finished
    sent = requests[0]["body"]["messages"]
    assert any(m["role"] == "tool" and "The policy file is written" in m["content"] for m in sent)


def test_the_run_command_runs_a_plan_file_to_its_limit_and_prints_where_the_outputs_are(tmp_path: Path) -> None:
    plan_file = tmp_path / "plan.yaml"
    plan_file.write_text(plan_to_yaml(PLAN), encoding="utf-8")
    with FakeModel([reply(Call("write_policy", {"code": IDLE}))]) as fake:
        result = CliRunner().invoke(app, [
            "run", "lift the cube", "--model", "anthropic:claude-sonnet-4-5", "--base-url", fake.url, "--plan",
            str(plan_file), "--max-turns", "1", "--run-dir", str(tmp_path / "run"), "--no-warm", "--submissions-dir",
            str(tmp_path / "policies")])
    assert result.exit_code == 1, result.output
    assert "the turn limit (1 model replies) was reached; submitted nothing" in result.stdout
    assert load_run(tmp_path / "run")[0].model == "anthropic:claude-sonnet-4-5"


def test_images_go_to_each_provider_as_it_takes_them() -> None:
    image = {"type": "image", "mime": "image/png", "data": "iVBORw0KGgo="}
    messages = [{"role": "user", "content": [{"type": "text", "text": "go"}]},
                {"role": "assistant", "text": "", "tool_calls": [{"id": "c1", "name": "show_episode", "arguments": {}}]},
                {"role": "tool", "results": [{"id": "c1", "name": "show_episode", "is_error": False,
                                              "content": [image, {"type": "text", "text": "caption"}]}]}]
    openai_wire = OpenAIProvider(parse_model("openai:gpt-4o"), 10, 0, 1000)._wire("system", messages)
    assert openai_wire[3] == {"role": "tool", "tool_call_id": "c1", "content": "caption"}
    assert openai_wire[4]["content"][1] == {"type": "image_url", "image_url": {"url": "data:image/png;base64,iVBORw0KGgo="}}
    anthropic_wire = AnthropicProvider(parse_model("anthropic:claude-sonnet-4-5"), 10, 0, 1000)._wire(messages)
    assert anthropic_wire[2]["content"][0]["content"][0]["source"]["data"] == "iVBORw0KGgo="
    text_only = OpenAIProvider(parse_model("openai-compatible:llama3", "http://127.0.0.1:9/v1"), 10, 0, 1000)
    assert len(text_only._wire("system", messages)) == 4


@pytest.mark.slow
def test_the_run_command_resumes_a_run_killed_while_it_waited_for_the_model(tmp_path: Path) -> None:
    reached, release = threading.Event(), threading.Event()

    def hang(body: dict) -> Step:
        reached.set()
        release.wait(60)
        return reply(Call("read_policy", {}))

    plan_file = tmp_path / "plan.yaml"
    plan_file.write_text(plan_to_yaml(PLAN), encoding="utf-8")
    run_dir = tmp_path / "run"
    script = [reply(Call("write_policy", {"code": IDLE})), hang, reply(Call("read_policy", {}))]
    with FakeModel(script) as fake:
        child = subprocess.Popen(
            [sys.executable, "-m", "roboscribe_mcp.cli", "run", "lift the cube", "--model", "openai:gpt-4o",
             "--base-url", fake.url + "/v1", "--plan", str(plan_file), "--max-turns", "2", "--run-dir", str(run_dir),
             "--no-warm", "--submissions-dir", str(tmp_path / "policies")],
            env={**os.environ, "PYTHONPATH": str(REPO)}, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            assert reached.wait(60), "the run never asked for its second reply"
        finally:
            child.kill()
            child.wait()
            release.set()
        result = CliRunner().invoke(app, ["run", "--resume", str(run_dir)])
    assert result.exit_code == 1, result.output
    transcript = Transcript(run_dir, [])
    transcript.load()
    st = transcript.state
    assert st.code == IDLE and st.turns == 2 and st.finished.startswith("the turn limit (2 model replies)")
    assert [m["role"] for m in st.messages["code"]] == ["user", "assistant", "tool", "assistant", "tool"]


# --- plan review and env choice through scripted terminal input ---

def _human(lines: str, editor: str | None = None) -> tuple[Human, list[str]]:
    said: list[str] = []
    return Human(stdin=io.StringIO(lines), say=said.append, editor=editor), said


def test_plan_review_approves_on_a(tmp_path: Path) -> None:
    human, said = _human("a\n")
    assert review_plan(PLAN, human).plan == PLAN
    assert "1. reach" in said[0]


def test_plan_review_regenerates_with_the_humans_feedback() -> None:
    human, _ = _human("r\nlift higher, 10 cm\n")
    verdict = review_plan(PLAN, human)
    assert verdict.plan is None and verdict.feedback == "lift higher, 10 cm"


def test_plan_review_edits_the_plan_as_yaml_in_the_editor(tmp_path: Path) -> None:
    script = tmp_path / "editor.py"
    script.write_text("import sys, pathlib\np = pathlib.Path(sys.argv[1])\n"
                      "p.write_text(p.read_text().replace('name: lift', 'name: hoist'))\n", encoding="utf-8")
    human, _ = _human("e\na\n", editor=f"{sys.executable} {script}")
    assert [p.name for p in review_plan(PLAN, human).plan.phases] == ["reach", "hoist"]


def test_an_edited_plan_that_does_not_parse_leaves_the_plan_unchanged(tmp_path: Path) -> None:
    script = tmp_path / "editor.py"
    script.write_text("import sys, pathlib\npathlib.Path(sys.argv[1]).write_text('phases: [')\n", encoding="utf-8")
    human, said = _human("e\na\n", editor=f"{sys.executable} {script}")
    assert review_plan(PLAN, human).plan == PLAN
    assert any("the edited plan is not valid YAML" in s and "The plan is unchanged." in s for s in said)


def test_the_plan_stage_asks_for_a_new_plan_with_feedback_then_takes_the_approved_one(tmp_path: Path) -> None:
    second = PLAN.model_copy(update={"notes": "lift 10 cm"})
    script = [reply(Call("propose_plan", PLAN.model_dump())), reply(Call("propose_plan", second.model_dump()))]
    human, said = _human("2\nr\nlift higher\na\n")
    state, requests = _run(tmp_path, script, provider="anthropic", plan=None, human=human, max_turns=2,
                           task="pick the object and place it", tie_margin=0.3)
    assert said[0].startswith("These envs match the task about equally well:\n  1. Lift") and "2. PickPlace" in said[0]
    assert "Env card (roboscribe://envs/PickPlace/Panda)" in requests[0]["body"]["messages"][0]["content"][0]["text"]
    assert state.plan == second and state.plan_approved
    sent = requests[1]["body"]["messages"]
    # The feedback joins the turn that carries the tool result, so user and assistant turns alternate.
    assert [m["role"] for m in sent] == ["user", "assistant", "user"]
    assert [b["type"] for b in sent[2]["content"]] == ["tool_result", "text"] and "lift higher" in sent[2]["content"][1]["text"]


def test_two_candidates_that_score_alike_are_asked_about() -> None:
    candidates = close_candidates([{"name": "Stack", "score": 2.0, "reasons": ["stack"]},
                                   {"name": "Lift", "score": 1.9, "reasons": ["cube"]},
                                   {"name": "Door", "score": 0.5, "reasons": []}], margin=0.1)
    human, said = _human("lift\n")
    assert choose_env(candidates, human) == "Lift"
    assert "1. Stack" in said[0] and "Door" not in said[0]


# --- edits ---

def test_an_edit_whose_search_text_occurs_twice_is_refused() -> None:
    with pytest.raises(EditDoesNotApply, match="occurs 2 times"):
        apply_edits("a = 1\na = 1\n", [{"search": "a = 1", "replace": "a = 2"}])


# --- bad input: refused before any work starts ---

def test_an_unknown_provider_is_refused_with_the_known_ones() -> None:
    with pytest.raises(UnknownModel, match="unknown provider 'mistral' in --model 'mistral:large'; providers: openai, anthropic"):
        parse_model("mistral:large")
    with pytest.raises(UnknownModel, match="is not provider:name"):
        parse_model("gpt-4o")


def test_a_missing_key_names_its_variable(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("DEEPSEEK_API_KEY", raising=False)
    with pytest.raises(MissingApiKey) as caught:
        parse_model("deepseek:deepseek-chat").api_key()
    assert caught.value.describe("cli") == ("deepseek needs an API key in the environment variable DEEPSEEK_API_KEY, "
                                            "which is unset. Export DEEPSEEK_API_KEY=... and run again.")


def test_the_cli_names_the_missing_key_variable_before_any_work(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("ANTHROPIC_API_KEY")
    result = CliRunner().invoke(app, ["run", "lift the cube", "--model", "anthropic:claude-sonnet-4-5",
                                      "--run-dir", str(tmp_path / "run")])
    assert result.exit_code == 2 and "environment variable ANTHROPIC_API_KEY, which is unset" in result.stderr
    assert not (tmp_path / "run").exists()


def test_keys_are_redacted_from_the_transcript_wherever_they_appear(tmp_path: Path) -> None:
    transcript = Transcript(tmp_path, ["my-local-secret-value"])
    transcript.record({"type": "note", "message": "key my-local-secret-value and sk-proj-abcdefghijklmnopqrstu"})
    line = (tmp_path / "transcript.jsonl").read_text(encoding="utf-8")
    assert "secret" not in line and "sk-proj" not in line and line.count("[redacted]") == 2


def test_budgets_parse_as_tokens_or_money() -> None:
    assert parse_budget("200k") == (200_000, None) and parse_budget("$2.5") == (None, 2.5)
    with pytest.raises(BadAgentSetting, match="neither a token count"):
        parse_budget("lots")


def test_the_cli_refuses_an_unreachable_base_url_and_a_plan_that_does_not_parse(tmp_path: Path) -> None:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    runner = CliRunner()
    result = runner.invoke(app, ["run", "lift the cube", "--model", "openai-compatible:llama3", "--base-url",
                                 f"http://127.0.0.1:{port}/v1", "--run-dir", str(tmp_path / "r1")])
    assert result.exit_code == 2 and f"cannot connect to http://127.0.0.1:{port}/v1" in result.stderr
    assert not (tmp_path / "r1").exists()
    bad = tmp_path / "plan.yaml"
    bad.write_text(plan_to_yaml(PLAN).replace("exit_condition: within 1 cm", ""), encoding="utf-8")
    result = runner.invoke(app, ["run", "lift the cube", "--model", "openai:gpt-4o", "--plan", str(bad)])
    assert result.exit_code == 2 and "is not a phase plan: phases.0.exit_condition: Field required" in result.stderr
    with pytest.raises(BadPlanFile, match="not valid YAML"):
        parse_plan("task: [", "plan.yaml")
