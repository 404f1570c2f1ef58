"""Contracts of what an agent can look at for itself: a stored episode's per-step series, and a probe of a live env."""

from __future__ import annotations

from pydantic import BaseModel, Field

Number = float | None


class TraceColumn(BaseModel):
    """One recorded series over the steps shown: one value (or one row of components) per step."""

    name: str
    unit: str = Field(description="unit of every value; '' when it has none")
    components: list[str] = Field(default_factory=list, description="what each entry of a row is; empty for one value per step")
    values: list[Number] | list[list[Number]] | list[str]


class ContactChange(BaseModel):
    """The robot-scene contacts from `step` on, until the next change: (robot geom, scene geom) pairs, the first few."""

    step: int
    pairs: list[tuple[str, str]]


class JointLimit(BaseModel):
    """One arm joint's range in rad; None where the joint is unlimited."""

    name: str
    low: Number
    high: Number


class EpisodeTrace(BaseModel):
    """A page of a stored episode's per-step record: row i is step `steps_shown[i]`, the state the policy acted on."""

    run_id: str
    episode: int
    steps: int = Field(description="steps the episode ran")
    fields: list[str] = Field(description="the series in this page")
    available: list[str] = Field(description="every series this episode stores")
    steps_shown: list[int]
    columns: list[TraceColumn]
    joints: list[JointLimit] = Field(default_factory=list, description="the arm joints and their limits, in column order")
    contacts: list[ContactChange] | None = Field(None, description="robot-scene contact changes in the page (field 'contacts')")
    next_start: int | None = Field(None, description="start of the next page when this one was cut at the size bound")
    note: str = ""


class ProbeStep(BaseModel):
    """The state after `step` actions: the chosen observations, finger gap, joints and robot-scene contacts."""

    step: int
    obs: dict[str, list[float]]
    finger_gap: float
    joint_pos: list[float]
    contacts: list[tuple[str, str]] = Field(description="(robot geom, scene geom) pairs in contact, the first few")
    jacobian: list[list[float]] | None = Field(None, description="6×n eef Jacobian over the arm joints (rows vx vy vz wx wy wz), world frame")
    action: list[float] | None = Field(None, description="the action applied next (after clipping); None at the last step")
    phase: str | None = None


class ProbeResult(BaseModel):
    """What a short run from a seed showed, step by step."""

    env: str
    robot: str
    controller: str
    seed: int
    gripper_unit: str = Field(description="unit of finger_gap: 'm' between the finger pads, or 'fraction open' (0 closed, 1 open)")
    joints: list[JointLimit] = Field(default_factory=list, description="arm joints and limits (when joint_limits was asked)")
    steps: list[ProbeStep]
    ended: str = Field(description="why the probe stopped: 'done' after every step, or the episode outcome and its error")
    success: bool = Field(description="whether the env's success check held at the end")
