"""The standalone loop: query the model, run its tool calls, record everything, until a stage ends or a limit does.

Stage 1 picks the env and gets a phase plan approved; stage 2 writes, tests, edits and submits the policy. Both
run `run_stage`, which resumes wherever the transcript stopped (an unanswered tool call is run first).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path
from string import Template

from mcp import Client

from roboscribe_mcp.agent.config import AgentConfig
from roboscribe_mcp.agent.plan import Human, choose_env, close_candidates
from roboscribe_mcp.agent.providers import Provider
from roboscribe_mcp.agent.tools import Toolbox
from roboscribe_mcp.agent.transcript import RunState, Transcript

PROMPTS = Path(__file__).resolve().parent / "prompts"


@functools.cache
def _template(name: str) -> Template:
    return Template((PROMPTS / f"{name}.md").read_text(encoding="utf-8"))


def render(name: str, **values: str) -> str:
    """Fill prompts/<name>.md; a placeholder without a value is an error, not a silent gap."""
    return _template(name).substitute(values).strip()


class LimitReached(Exception):
    """A turn, token or money limit ended the run; the best policy so far is what it submits."""


@dataclass
class Session:
    config: AgentConfig
    provider: Provider
    client: Client
    transcript: Transcript
    toolbox: Toolbox
    human: Human | None  # None: --yes, nobody is asked anything

    @property
    def state(self) -> RunState:
        return self.transcript.state

    def check_limits(self) -> None:
        st, cfg = self.state, self.config
        if st.turns >= cfg.max_turns:
            raise LimitReached(f"the turn limit ({cfg.max_turns} model replies) was reached")
        if cfg.budget_tokens is not None and st.tokens >= cfg.budget_tokens:
            raise LimitReached(f"the token budget ({cfg.budget_tokens}) was spent ({st.tokens} tokens)")
        if cfg.budget_usd is not None and st.cost_usd >= cfg.budget_usd:
            raise LimitReached(f"the money budget (${cfg.budget_usd:g}) was spent (${st.cost_usd:.4f})")

    def say(self, stage: str, text: str) -> None:
        self.transcript.record({"type": "message", "stage": stage,
                                "message": {"role": "user", "content": [{"type": "text", "text": text}]}})

    async def run_stage(self, stage: str) -> None:
        messages = self.state.messages[stage]
        system = render("system", server_instructions=self.client.instructions or "", threshold=f"{self.config.threshold:g}")
        self.toolbox.stage_done = False
        while True:
            last = messages[-1] if messages else None
            if last is not None and last["role"] == "assistant" and last["tool_calls"]:
                results = []
                for call in last["tool_calls"]:
                    out = await self.toolbox.execute(call, stage)
                    results.append({"id": call["id"], "name": call["name"], "content": out["content"], "is_error": out["is_error"]})
                self.transcript.record({"type": "message", "stage": stage, "message": {"role": "tool", "results": results}})
                if self.toolbox.stage_done:
                    return
                continue
            if last is not None and last["role"] == "assistant":
                self.say(stage, render("nudge", next="propose_plan when the plan is ready." if stage == "plan"
                                       else "write_policy, edit_policy, test_policy or submit_policy."))
            for said in self.human.pending_feedback() if self.human is not None else []:
                self.transcript.record({"type": "feedback", "text": said})
                self.say(stage, f"The human says: {said}")
            self.check_limits()
            reply = await self.provider.complete(system, messages, self.toolbox.specs(stage))
            self.transcript.record({"type": "message", "stage": stage, "message": reply.message, "usage": {
                "input_tokens": reply.input_tokens, "output_tokens": reply.output_tokens, "cost_usd": reply.cost_usd}})

    async def plan_stage(self) -> None:
        st, cfg = self.state, self.config
        if st.env is None:
            found = await self.client.call_tool("detect_env", {"description": cfg.task})
            candidates = close_candidates((found.structured_content or {}).get("candidates", []), cfg.tie_margin)
            env = choose_env(candidates, self.human) if candidates else None
            self.transcript.record({"type": "env", "env": env})
        if not st.messages["plan"]:
            args = {"task": cfg.task, "robot": cfg.robot, **({"env": st.env} if st.env else {})}
            self.say("plan", render("plan_stage", design_prompt=await self._prompt("design_phases", args)))
        while not st.plan_approved:
            if not st.plan_review_due:
                await self.run_stage("plan")
            verdict = self.human.review(st.plan) if self.human is not None else None
            if verdict is None or verdict.plan is not None:
                plan = verdict.plan if verdict is not None else st.plan
                self.transcript.record({"type": "plan", "plan": plan.model_dump(), "approved": True})
                self.transcript.record({"type": "env", "env": plan.env})
            else:
                self.say("plan", render("regenerate", feedback=verdict.feedback))

    async def code_stage(self) -> None:
        st, cfg = self.state, self.config
        if not st.messages["code"]:
            prompt = await self._prompt("write_policy", {"task": cfg.task, "env": st.env, "plan": st.plan.as_text(),
                                                         "robot": cfg.robot, "controller": cfg.controller})
            # write_policy already holds the robot card's summary for this env; the whole card (up to 45 KB) is not resent.
            self.say("code", render("code_stage", write_prompt=prompt))
        await self.run_stage("code")

    async def _prompt(self, name: str, args: dict) -> str:
        result = await self.client.get_prompt(name, args)
        return "\n\n".join(m.content.text for m in result.messages if m.content.type == "text")

