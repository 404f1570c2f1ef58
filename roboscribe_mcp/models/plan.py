"""The phase plan: the strategy a human approves before any policy code is written."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class Phase(BaseModel):
    """One phase of a scripted policy; its name is what the policy stores in PHASE."""

    model_config = ConfigDict(extra="forbid")

    name: str = Field(min_length=1, max_length=40, description="short lowercase word: reach, descend, grasp, lift, ...")
    goal: str = Field(min_length=1, description="what the robot achieves in this phase, in one sentence")
    strategy: str = Field(min_length=1, description="observation keys read, the target servoed to, gripper command")
    exit_condition: str = Field(min_length=1, description="a test on the observations, with a number, that ends the phase")


class PhasePlan(BaseModel):
    """The phases of a policy for one task and env, in order, with the constants and assumptions they rest on."""

    model_config = ConfigDict(extra="forbid")

    task: str = Field(min_length=1, description="the task in plain language")
    env: str = Field(min_length=1, description="the robosuite env the plan is for, e.g. 'Lift'")
    phases: list[Phase] = Field(min_length=1, description="the phases in the order the policy runs them")
    notes: str = Field("", description="constants with starting values and units, and assumptions to confirm")

    def as_text(self) -> str:
        """The plan as a numbered list, the form the write_policy prompt takes."""
        lines = [f"Task: {self.task}", f"Env: {self.env}"]
        for i, p in enumerate(self.phases, 1):
            lines += [f"{i}. {p.name}", f"   goal: {p.goal}", f"   strategy: {p.strategy}", f"   exit: {p.exit_condition}"]
        if self.notes.strip():
            lines += ["Notes:", self.notes.strip()]
        return "\n".join(lines)
