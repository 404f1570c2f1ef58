"""Contracts for the environment registry: env cards, detection candidates and introspection results."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

# A measured number or vector; ranges are [low, high] lists.
GeometryValue = float | list[float]


class ObjectSpec(BaseModel):
    """A task object as the scene shows it: the names a user might call it by and its colour."""

    model_config = ConfigDict(extra="forbid")

    name: str = Field(description="robosuite's name for the object (the prefix of its obs keys where it has any)")
    description: str = Field(description="what the object is and what the task does with it")
    colour: str | None = Field(None, description="colour as rendered, where robosuite gives it one")
    aliases: list[str] = Field(default_factory=list, description="words a user would call this object by, for detect_env")


class ObsKeySpec(BaseModel):
    """One observation key: its shape in the obs dict, unit and meaning."""

    model_config = ConfigDict(extra="forbid")

    key: str = Field(description="key in the observation dict returned by reset() and step()")
    shape: list[int] = Field(description="numpy shape; [] means a 0-d scalar array")
    scalar: bool = Field(description="True for 0-d values: index them with float(obs[key]), never obs[key][0]")
    unit: str = Field(description="physical unit, e.g. 'm', 'rad', 'xyzw quaternion', 'bool'")
    meaning: str = Field(description="what the value is and in which frame")


class GeometryFact(BaseModel):
    """A number about the scene that is not in the observations, read from the built MuJoCo model."""

    model_config = ConfigDict(extra="forbid")

    name: str
    value: GeometryValue
    unit: str
    description: str


class TraceObject(BaseModel):
    """An object whose pose the diagnostics trace records each step, named by its obs keys."""

    model_config = ConfigDict(extra="forbid")

    name: str
    pos_key: str
    quat_key: str | None = None
    graspable: bool = Field(True, description="False for what the robot never picks up (a fixed stand, the cube to stack on, a door)")
    grasp_z: list[float] | None = Field(
        None, description="[low, high]: heights of the eef site above pos_key's point at which the fingers hold the object, "
                          "measured; the diagnosis measures the approach to this span, not to pos_key's point",
    )
    grasp_radius: float = Field(
        0.0, ge=0, description="horizontal distance from pos_key's point to where the fingers close, for objects held off "
                               "centre at any yaw (a nut's handle); 0 for objects held over their centre",
    )
    grasped_probe: str | None = Field(None, description="probe that reads 1 while the fingers hold this object")
    done_probe: str | None = Field(None, description="probe that reads 1 once this object's part of the task is done")
    goal: Literal["place", "lift", "move"] = Field("place", description=(
        "what the task does with the object: 'place' it somewhere (a moved object that fails is 'placed_off_target'), "
        "'lift' it (Lift's cube, TwoArmLift's pot: there is no target), or 'move' it some other way (turn a door's "
        "handle, hand a hammer over)"))
    probes: list[str] = Field(default_factory=list, description="probes that measure this object's progress toward its goal")


class EnvCard(BaseModel):
    """What a policy writer needs to know about one robosuite environment (resources/envs/<name>.json)."""

    model_config = ConfigDict(extra="forbid")

    name: str = Field(description="robosuite environment name, as passed to robosuite.make")
    description: str = Field(description="the task in one line")
    worded_for: str | None = Field(None, description=(
        "the robot whose gripper and arm this card's wording and figures are for (filled in when the card is served; "
        "roboscribe://envs/{env}/{robot} words it for another robot)"))
    two_arm: bool = Field(False, description="True for tasks that need two arms (two robots or one bimanual robot)")
    objects: list[ObjectSpec]
    keywords: list[str] = Field(description="words and short phrases that point to this task, for detect_env")
    synonyms: list[str] = Field(default_factory=list, description="whole task phrasings that name this task")
    success: str = Field(description="the success criterion in words, from the env's _check_success")
    obs_keys: list[ObsKeySpec] = Field(description="the observation keys that matter for a scripted policy")
    geometry: list[GeometryFact] = Field(default_factory=list, description="fixed scene geometry not in the observations")
    default_horizon: int = Field(ge=1, le=10_000, description="a sensible episode length for a scripted policy at control_freq 20")
    pitfalls: list[str] = Field(default_factory=list, description="mistakes policy writers make in this env")
    trace_objects: list[TraceObject] = Field(default_factory=list)
    scene_facts: list[str] = Field(default_factory=list, description="names of the extra observations a policy may request")
    probes: list[str] = Field(default_factory=list, description="names of the diagnostic scalars recorded each step")


class EnvSummary(BaseModel):
    """One line of list_envs."""

    name: str
    description: str
    two_arm: bool


class EnvCandidate(BaseModel):
    """An env that detect_env thinks matches a plain-language task, with the evidence."""

    name: str
    score: float = Field(description="relative match strength; compare between candidates, not across queries")
    reasons: list[str] = Field(description="the words of the description that matched, and what they matched")


class ObservationInfo(BaseModel):
    """One observation key as the live env returned it after a seeded reset."""

    key: str
    shape: list[int]
    dtype: str
    scalar: bool = Field(description="True for 0-d values: use float(obs[key])")
    sample: float | list[float] = Field(description="value after reset with seed 0, rounded; long arrays are cut short")
    truncated: bool = Field(False, description="True when sample shows only the first elements")
    sample_at_rest: float | list[float] | None = Field(None, description=(
        "the value once the objects have dropped to rest (0.5 s of physics from reset with the robot held where reset put it: robosuite places some objects above their support); None where it is the reset value to within 0.001"))
    unit: str | None = Field(None, description="from the env card, when the card describes this key")
    meaning: str | None = None


class ActionComponent(BaseModel):
    """One entry of the action vector."""

    index: int
    name: str = Field(description="short name, e.g. 'dx' or 'gripper'")
    part: str = Field(description="robot part it drives, e.g. 'right' (arm) or 'right_gripper'")
    low: float
    high: float
    meaning: str = Field(description="what the value does, in which frame, and how it is scaled")


class ActionInfo(BaseModel):
    """The action space of the env for the chosen robot and controller."""

    dim: int
    low: list[float]
    high: list[float]
    components: list[ActionComponent]


class RobotInfo(BaseModel):
    """A robot in the scene, with the grippers on its arms."""

    name: str
    arms: list[str]
    grippers: dict[str, str] = Field(description="arm -> gripper model class name")


class ArmInfo(BaseModel):
    """One arm of the scene: where its entries sit in the action and which observation keys are its own."""

    name: str = Field(description="'robot0', 'robot1', or 'robot0 right arm' / 'robot0 left arm' for a bimanual robot")
    robot: str
    obs_prefix: str = Field(description="prefix of its observation keys: robot0_, robot1_, robot0_right_, robot0_left_")
    action_indices: list[int] = Field(description="every index of its entries in the action, in order")
    action_layout: str = Field(description="its entries as spans, e.g. '0-5 arm, 6 gripper' (Baxter: '0-5 arm, 12 gripper')")
    base_pos: list[float] = Field(description="world position of its robot's base")
    base_yaw_deg: float = Field(description=(
        "rotation of its arm's base frame about world z: its OSC position and rotation deltas are in that frame, so "
        "a world-frame delta d is sent as Rz(-yaw) @ d"))


class SourceSnippet(BaseModel):
    """The source of one env method, where the env defines it."""

    name: str
    defined_in: str = Field(description="module and class that define it (it may be inherited)")
    source: str


class SceneValue(BaseModel):
    """A scene fact or probe with its value after reset with seed 0."""

    name: str
    unit: str
    description: str
    value: float | list[float]
    at_rest: float | list[float] | None = Field(None, description=(
        "its value once the objects have dropped to rest (0.5 s of physics from reset with the robot held where reset put it: robosuite places some objects above their support); None where it is the reset value to within 0.001"))


class Introspection(BaseModel):
    """What the live environment says about itself, for one (env, robot, controller, horizon)."""

    env: str
    robot: str
    controller: str
    configuration: str | None = Field(None, description="env_configuration of a two-arm task; None for single-arm")
    horizon: int
    control_freq: int
    robosuite_version: str
    mujoco_version: str
    robots: list[RobotInfo]
    arms: list[ArmInfo] = Field(default_factory=list, description="two-arm scenes: each arm's action entries and obs prefix")
    observations: list[ObservationInfo]
    action: ActionInfo
    source: list[SourceSnippet] = Field(description="reward, _check_success and staged_rewards, where the env defines them")
    geometry: list[GeometryFact] = Field(description="fixed scene geometry from the env card")
    scene_facts: list[SceneValue] = Field(description="extra observations a policy may request via EXTRA_OBS")
    probes: list[SceneValue] = Field(description="diagnostic scalars recorded each step")
