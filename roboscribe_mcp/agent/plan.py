"""Stage 1's human side: choosing between env candidates that score alike, and reviewing the phase plan.

The human is a `Human`: lines in, text out, and an editor command, so tests drive it with scripted input.
"""

from __future__ import annotations

import os
import shlex
import subprocess
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

import yaml
from pydantic import ValidationError

from roboscribe_mcp.errors import BadPlanFile, NextStep, NoHumanAnswer
from roboscribe_mcp.models.plan import PhasePlan


@dataclass
class Human:
    """The person at the terminal."""

    stdin: TextIO = field(default_factory=lambda: sys.stdin)
    say: Callable[[str], None] = field(default=lambda text: print(text, file=sys.stderr))
    editor: str | None = field(default_factory=lambda: os.environ.get("VISUAL") or os.environ.get("EDITOR"))

    def ask(self, question: str) -> str:
        self.say(question)
        line = self.stdin.readline()
        if not line:
            raise NoHumanAnswer("the input closed while the run waited for an answer",
                                NextStep("run again with --yes to decide without asking, or --resume the run"))
        return line.strip()

    def edit(self, text: str, suffix: str) -> str:
        """Open the editor on `text` and return what was saved."""
        if not self.editor:
            raise BadPlanFile("no editor to open: set EDITOR (or VISUAL)")
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / f"plan{suffix}"
            path.write_text(text, encoding="utf-8")
            subprocess.run([*shlex.split(self.editor), str(path)], check=False)
            return path.read_text(encoding="utf-8")

    def review(self, plan: PhasePlan) -> Verdict:
        """The verdict on a drafted plan (the web page's Human answers from its own controls)."""
        return review_plan(plan, self)

    def pending_feedback(self) -> list[str]:
        """Text the human sent unasked since the model's last turn; at the terminal feedback is asked for instead."""
        return []


def plan_to_yaml(plan: PhasePlan) -> str:
    return yaml.safe_dump(plan.model_dump(), sort_keys=False, allow_unicode=True, width=110)


def parse_plan(text: str, source: str) -> PhasePlan:
    """A plan from YAML (JSON is YAML too); anything else is a BadPlanFile that says what is wrong."""
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise BadPlanFile(f"{source} is not valid YAML: {exc}".replace("\n", " ")) from exc
    if not isinstance(data, dict):
        raise BadPlanFile(f"{source} must be a mapping with task, env, phases (and notes), not {type(data).__name__}")
    try:
        return PhasePlan.model_validate(data)
    except ValidationError as exc:
        problems = "; ".join(f"{'.'.join(map(str, e['loc'])) or 'plan'}: {e['msg']}" for e in exc.errors()[:5])
        raise BadPlanFile(f"{source} is not a phase plan: {problems}",
                          NextStep("give each phase name, goal, strategy and exit_condition")) from exc


def load_plan_file(path: Path) -> PhasePlan:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise BadPlanFile(f"cannot read the plan file {path}: {exc}") from exc
    return parse_plan(text, str(path))


def close_candidates(candidates: list[dict], margin: float) -> list[dict]:
    """The candidates scoring within `margin` (a fraction) of the best: more than one means ask the human."""
    if not candidates:
        return []
    top = candidates[0]["score"]
    return [c for c in candidates if c["score"] >= top * (1 - margin)]


def choose_env(candidates: list[dict], human: Human | None) -> str:
    """The first candidate, or the human's pick among those that score alike (None: no one to ask)."""
    if human is None or len(candidates) == 1:
        return candidates[0]["name"]
    listing = "\n".join(f"  {i}. {c['name']} (score {c['score']:g}: {'; '.join(c['reasons'])})" for i, c in enumerate(candidates, 1))
    while True:
        answer = human.ask(f"These envs match the task about equally well:\n{listing}\nWhich one? [1-{len(candidates)}, Enter: 1]")
        if not answer:
            return candidates[0]["name"]
        names = {c["name"].lower(): c["name"] for c in candidates}
        if answer.isdigit() and 1 <= int(answer) <= len(candidates):
            return candidates[int(answer) - 1]["name"]
        if answer.lower() in names:
            return names[answer.lower()]
        human.say(f"{answer!r} is not one of the choices")


@dataclass
class Verdict:
    """The human's decision on a plan: the plan to use (approved), or feedback to regenerate it with."""

    plan: PhasePlan | None = None
    feedback: str | None = None


def review_plan(plan: PhasePlan, human: Human) -> Verdict:
    """Show the plan; approve it, edit it in $EDITOR (as YAML), or ask for a new one with feedback."""
    while True:
        human.say(plan.as_text())
        answer = human.ask("Plan: [a]pprove, [e]dit, [r]egenerate with feedback?").lower()
        if answer in ("a", "approve", "y", "yes"):
            return Verdict(plan=plan)
        if answer in ("e", "edit"):
            try:
                plan = parse_plan(human.edit(plan_to_yaml(plan), ".yaml"), "the edited plan")
            except BadPlanFile as exc:
                human.say(f"{exc.describe('cli')} The plan is unchanged.")
            continue
        if answer in ("r", "regenerate"):
            feedback = human.ask("What should change?")
            if feedback:
                return Verdict(feedback=feedback)
        human.say("Answer a, e or r.")
