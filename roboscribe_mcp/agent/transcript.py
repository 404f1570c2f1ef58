"""The run's transcript: every event as one JSON line, written and flushed as it happens, keys redacted.

The transcript is also the run's state: `RunState.apply` folds events into it, live and on `--resume` alike, so a
resumed run is exactly the run that was interrupted.
"""

from __future__ import annotations

import json
import os
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from roboscribe_mcp.errors import CannotResume, NextStep
from roboscribe_mcp.models.plan import PhasePlan

TRANSCRIPT = "transcript.jsonl"
# Shapes of API keys, redacted even when they reached a message some other way than the key variable.
_KEY_RE = re.compile(r"\b(sk-(?:ant-|proj-)?[A-Za-z0-9_-]{16,})\b")
REDACTED = "[redacted]"


@dataclass
class Iteration:
    """One test of the policy on the run's test seeds."""

    number: int
    run_id: str
    success_rate: float
    seeds: list[int]
    diagnosis: str
    code: str
    seconds: float = 0.0


@dataclass
class RunState:
    """Everything a run knows, rebuilt from its events."""

    env: str | None = None
    plan: PhasePlan | None = None
    plan_approved: bool = False
    plan_review_due: bool = False
    stage: str = "plan"
    messages: dict[str, list[dict]] = field(default_factory=lambda: {"plan": [], "code": []})
    code: str | None = None
    iterations: list[Iteration] = field(default_factory=list)
    best: Iteration | None = None
    tokens_in: int = 0
    tokens_out: int = 0
    cost_usd: float = 0.0
    cost_known: bool = True
    turns: int = 0
    submission: dict | None = None
    submitted_code: str | None = None
    finished: str | None = None
    active_s: float = 0.0
    _session_t: float | None = None
    _last_t: float | None = None

    @property
    def tokens(self) -> int:
        return self.tokens_in + self.tokens_out

    def apply(self, event: dict[str, Any]) -> None:
        kind, t = event["type"], event.get("t")
        if kind == "session":
            self._session_t = t
        elif t is not None and self._last_t is not None and self._session_t is not None:
            self.active_s += t - max(self._last_t, self._session_t)
        self._last_t = t
        if kind == "message":
            self.messages[event["stage"]].append(event["message"])
            if event["stage"] == "plan" and event["message"]["role"] == "user":
                self.plan_review_due = False
            usage = event.get("usage")
            if usage:
                self.turns += 1
                self.tokens_in += usage["input_tokens"]
                self.tokens_out += usage["output_tokens"]
                if usage.get("cost_usd") is None:
                    self.cost_known = False
                else:
                    self.cost_usd += usage["cost_usd"]
        elif kind == "env":
            self.env = event["env"]
        elif kind == "plan":
            self.plan = PhasePlan.model_validate(event["plan"])
            self.plan_approved = event["approved"]
            self.plan_review_due = not self.plan_approved
            if self.plan_approved:
                self.stage = "code"
        elif kind == "policy":
            self.code = event["code"]
        elif kind == "iteration":
            it = Iteration(**{k: v for k, v in event.items() if k not in ("type", "t")})
            self.iterations.append(it)
            if self.best is None or it.success_rate > self.best.success_rate:
                self.best = it
        elif kind == "submission":
            self.submission, self.submitted_code = event["submission"], event["code"]
        elif kind == "finished":
            self.finished = event["reason"]


class Transcript:
    """Appends events to RUN_DIR/transcript.jsonl and applies them to `state`."""

    def __init__(self, run_dir: Path, secrets: list[str], on_event: Callable[[RunState], None] | None = None) -> None:
        self.path = run_dir / TRANSCRIPT
        self.secrets = [s for s in secrets if len(s) >= 8]
        self.state = RunState()
        self.on_event = on_event

    def redact(self, text: str) -> str:
        for secret in self.secrets:
            text = text.replace(secret, REDACTED)
        return _KEY_RE.sub(REDACTED, text)

    def record(self, event: dict[str, Any]) -> None:
        event = {**event, "t": round(time.time(), 3)}
        line = self.redact(json.dumps(event, ensure_ascii=False))
        with self.path.open("a", encoding="utf-8") as handle:
            handle.write(line + "\n")
            handle.flush()
            os.fsync(handle.fileno())
        self.state.apply(json.loads(line))
        if self.on_event is not None:
            self.on_event(self.state)

    def load(self) -> None:
        """Replay an earlier run's events; a last line cut short by a crash is dropped."""
        if not self.path.is_file():
            raise CannotResume(f"{self.path.parent} holds no {TRANSCRIPT}", NextStep("give the folder an earlier run printed"))
        lines = self.path.read_text(encoding="utf-8").splitlines()
        good: list[str] = []
        for n, line in enumerate(lines):
            try:
                self.state.apply(json.loads(line))
                good.append(line)
            except json.JSONDecodeError:
                if n != len(lines) - 1:
                    raise CannotResume(f"{self.path} line {n + 1} is not JSON; the transcript is damaged") from None
        if len(good) != len(lines):
            self.path.write_text("".join(g + "\n" for g in good), encoding="utf-8")
