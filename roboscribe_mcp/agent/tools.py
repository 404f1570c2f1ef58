"""What the model can call: the server's MCP tools, as listed, plus the agent's own policy-file tools.

The agent's tools keep the policy file on this side: test_policy and submit_policy get the current file as their
code, every test runs on the run's test seeds, a test below the best so far reverts the file to the best, and a
submission is never of a policy worse than the best.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from mcp import Client, MCPError
from pydantic import ValidationError

from roboscribe_mcp.agent.config import AgentConfig
from roboscribe_mcp.agent.edits import apply_edits, unified_diff
from roboscribe_mcp.agent.plan import Human
from roboscribe_mcp.agent.transcript import Transcript
from roboscribe_mcp.errors import EditDoesNotApply
from roboscribe_mcp.models.plan import PhasePlan

# Tools that need a policy file: offered only once stage 2 has one to work on.
CODE_ONLY = {"test_policy", "get_test_result", "cancel_test", "show_episode", "submit_policy"}
# The run ends at a submitted policy; recording datasets from it is the user's next step, not the model's.
NOT_FOR_AGENT = {"record_demos"}
FINISHED = ("done", "cancelled", "failed")

def inlined(schema: dict) -> dict:
    """A JSON schema with its $defs references written out: some OpenAI-compatible servers cannot follow $ref."""
    defs = schema.get("$defs", {})

    def walk(node: Any) -> Any:
        if isinstance(node, dict):
            if "$ref" in node:
                return walk(defs[node["$ref"].rsplit("/", 1)[-1]])
            return {k: walk(v) for k, v in node.items() if k != "$defs"}
        return [walk(v) for v in node] if isinstance(node, list) else node

    return walk(schema)


AGENT_TOOLS: dict[str, dict] = {
    "propose_plan": {
        "description": "Propose the phase plan for the human to review. Call it once you know the env's observations "
                       "and actions; the run waits for the human's verdict.",
        "input_schema": inlined(PhasePlan.model_json_schema()),
        "stage": "plan",
    },
    "write_policy": {
        "description": "Write the whole policy file: the first version, or a full rewrite when edits cannot fix the "
                       "structure (a rewrite needs reason). Use edit_policy for every other change.",
        "input_schema": {"type": "object", "required": ["code"], "properties": {
            "code": {"type": "string", "description": "the full Python source of the policy module"},
            "reason": {"type": "string", "description": "required for a rewrite: why edits will not do"}}},
        "stage": "code",
    },
    "edit_policy": {
        "description": "Change the current policy file with search/replace blocks, applied in order, all or none. "
                       "Each search text must occur exactly once in the file; quote whole lines exactly.",
        "input_schema": {"type": "object", "required": ["edits"], "properties": {"edits": {
            "type": "array", "minItems": 1, "items": {"type": "object", "required": ["search", "replace"], "properties": {
                "search": {"type": "string", "description": "exact lines of the current file"},
                "replace": {"type": "string", "description": "the lines to put in their place"}}}}}},
        "stage": "code",
    },
    "read_policy": {
        "description": "Show the current policy file with line numbers.",
        "input_schema": {"type": "object", "properties": {}},
        "stage": "code",
    },
}


def text(content: str, is_error: bool = False) -> dict:
    return {"content": [{"type": "text", "text": content}], "is_error": is_error}


def numbered(code: str) -> str:
    return "\n".join(f"{n:4d}| {line}" for n, line in enumerate(code.splitlines(), 1))


def _blocks(result: Any) -> list[dict]:
    out = []
    for c in result.content:
        if c.type == "text":
            out.append({"type": "text", "text": c.text})
        elif c.type == "image":
            out.append({"type": "image", "mime": c.mime_type, "data": c.data})
    return out


@dataclass
class Toolbox:
    """Runs one tool call against the MCP client or the policy file, and says when a stage is over."""

    client: Client
    config: AgentConfig
    transcript: Transcript
    human: Human | None
    submit_name: str
    server_tools: list[dict] = field(default_factory=list)
    stage_done: bool = False
    revise_shown: bool = False

    async def load(self) -> None:
        self.server_tools = [{"name": t.name, "description": t.description or "", "input_schema": t.input_schema}
                             for t in (await self.client.list_tools()).tools]

    def specs(self, stage: str) -> list[dict]:
        server = [t for t in self.server_tools if t["name"] not in NOT_FOR_AGENT
                  and (stage == "code" or t["name"] not in CODE_ONLY)]
        mine = [{"name": n, **{k: v for k, v in s.items() if k != "stage"}} for n, s in AGENT_TOOLS.items() if s["stage"] == stage]
        return server + mine

    async def execute(self, call: dict, stage: str) -> dict:
        names = {t["name"] for t in self.specs(stage)}
        if call.get("error"):
            return text(f"tool call {call['name']!r} was not run: {call['error']}. Call it again with a JSON object "
                        "of arguments that fits its schema.", True)
        if call["name"] not in names:
            return text(f"there is no tool {call['name']!r} at this stage; tools: {', '.join(sorted(names))}", True)
        args = call["arguments"]
        spec = AGENT_TOOLS.get(call["name"])
        missing = [k for k in (spec or {}).get("input_schema", {}).get("required", []) if k not in args]
        if missing:
            return text(f"{call['name']} needs {', '.join(missing)}; call it again with them", True)
        handler = {"propose_plan": self._propose_plan, "write_policy": self._write_policy, "edit_policy": self._edit_policy,
                   "read_policy": self._read_policy, "test_policy": self._test_policy,
                   "submit_policy": self._submit_policy}.get(call["name"])
        try:
            return await handler(args) if handler else await self._mcp(call["name"], args)
        except EditDoesNotApply as exc:
            return text(exc.describe("mcp"), True)

    async def _mcp(self, name: str, args: dict) -> dict:
        try:
            result = await self.client.call_tool(name, args)
        except MCPError as exc:
            return text(f"{name} failed: {exc}", True)
        return {"content": _blocks(result), "is_error": bool(result.is_error), "structured": result.structured_content}

    async def _wait(self, result: dict) -> dict:
        """Poll a job until it has finished, so the model spends no turns on it."""
        while not result["is_error"] and (result.get("structured") or {}).get("status") not in (*FINISHED, None):
            result = await self._mcp("get_test_result", {"job_id": result["structured"]["job_id"]})
        return result

    def _record_policy(self, code: str, how: str) -> None:
        self.transcript.record({"type": "policy", "code": code, "how": how})

    async def _propose_plan(self, args: dict) -> dict:
        try:
            plan = PhasePlan.model_validate(args)
        except ValidationError as exc:
            return text(f"the plan does not fit the schema: {exc.errors()[0]['loc']}: {exc.errors()[0]['msg']}", True)
        self.transcript.record({"type": "plan", "plan": plan.model_dump(), "approved": False})
        self.stage_done = True
        return text("Plan received; the human reviews it now.")

    async def _write_policy(self, args: dict) -> dict:
        before = self.transcript.state.code
        if not isinstance(args["code"], str) or not args["code"].strip():
            return text("write_policy needs the policy's full source as code, a non-empty string", True)
        if before is not None and not str(args.get("reason") or "").strip():
            return text("the policy file exists: change it with edit_policy, or give reason to ask for a full rewrite "
                        "(the file was not changed)", True)
        self._record_policy(args["code"], "rewrite" if before else "write")
        return text("The policy file is written" + (" (a full rewrite)" if before else "") + ". Call test_policy next.")

    async def _edit_policy(self, args: dict) -> dict:
        before = self.transcript.state.code
        if before is None:
            return text("there is no policy file yet: call write_policy with the first version", True)
        after = apply_edits(before, args.get("edits") or [])
        self._record_policy(after, "edit")
        return text(f"Edited. The change:\n{unified_diff(before, after)}\nCall test_policy to measure it.")

    async def _read_policy(self, args: dict) -> dict:
        code = self.transcript.state.code
        return text(numbered(code) if code else "there is no policy file yet: call write_policy", code is None)

    def _eval_args(self, args: dict) -> dict:
        cfg, st = self.config, self.transcript.state
        fixed = {"code": st.code, "env": st.env, "robot": cfg.robot, "controller": cfg.controller}
        if cfg.horizon is not None:
            fixed["horizon"] = cfg.horizon
        keep = {k: v for k, v in args.items() if k not in ("code", "path", "seeds", "seed_start", "episodes", "env")}
        return {**keep, **fixed}

    async def _test_policy(self, args: dict) -> dict:
        st = self.transcript.state
        if st.code is None:
            return text("there is no policy file yet: call write_policy first", True)
        cfg = self.config
        args = {**self._eval_args(args), "episodes": cfg.test_episodes, "seed_start": cfg.test_seed_start}
        result = await self._wait(await self._mcp("test_policy", args))
        report = (result.get("structured") or {}).get("report")
        if result["is_error"] or report is None:
            return result
        previous_best = st.best
        self.transcript.record({"type": "iteration", "number": len(st.iterations) + 1, "run_id": report["run_id"],
                                "success_rate": report["success_rate"], "seeds": report["seeds"],
                                "diagnosis": report["diagnosis"], "code": st.code, "seconds": report["wall_seconds"]})
        note = f"Iteration {len(st.iterations)}: success {report['success_rate']:.2f} on the test seeds."
        if previous_best is not None and report["success_rate"] < previous_best.success_rate:
            self._record_policy(previous_best.code, "revert")
            note += (f" That is below the best so far ({previous_best.success_rate:.2f}, iteration {previous_best.number}): "
                     "the policy file is back to that version. Edit it from there (read_policy shows it).")
        elif report["success_rate"] < self.config.threshold and not self.revise_shown:
            # The server's revise_policy prompt once: how to revise (small edits that keep what works), with the
            # env card and constraints; later tests add only their diagnosis.
            self.revise_shown = True
            revise = await self.client.get_prompt("revise_policy", {"report": report["run_id"]})
            result["content"] += [{"type": "text", "text": m.content.text} for m in revise.messages if m.content.type == "text"]
        if self.config.feedback and self.human is not None:
            said = self.human.ask(f"{note}\nFeedback for the model (Enter for none):")
            if said:
                self.transcript.record({"type": "feedback", "text": said})
                note += f"\nThe human says: {said}"
        result["content"].append({"type": "text", "text": note})
        return result

    async def _submit_policy(self, args: dict) -> dict:
        st = self.transcript.state
        tested = {it.code: it for it in st.iterations}
        if st.code not in tested:
            return text("the current policy file has not been tested: call test_policy on it before submitting", True)
        if st.best is not None and tested[st.code].success_rate < st.best.success_rate:
            self._record_policy(st.best.code, "revert")
        return await self.submit({**self._eval_args(args), "task": self.config.task[:500]})

    async def submit(self, args: dict) -> dict:
        """Verify and save the current policy file; the run is done once verified success reaches the threshold."""
        st = self.transcript.state
        args = {k: v for k, v in args.items() if k not in ("name", "overwrite", "seed_start")}
        args.update(code=st.code, env=st.env, name=self.submit_name, overwrite=True)
        result = await self._wait(await self._mcp("submit_policy", args))
        submission = (result.get("structured") or {}).get("submission")
        if result["is_error"] or submission is None:
            return result
        self.transcript.record({"type": "submission", "submission": submission, "code": st.code})
        rate = submission["success_rate"]
        if rate >= self.config.threshold:
            self.stage_done = True
            note = f"Verified success {rate:.2f} reaches the threshold {self.config.threshold:.2f}: the run is done."
        else:
            note = (f"Verified success {rate:.2f} is below the threshold {self.config.threshold:.2f}: keep improving "
                    "the policy, test it, and submit again.")
        result["content"].append({"type": "text", "text": note})
        return result
