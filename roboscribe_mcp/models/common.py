"""Contracts used across sim, server and agent."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

DEFAULT_ROBOT = "Panda"
DEFAULT_CONTROLLER = "OSC_POSE"
SUPPORTED_ROBOTS = ("Panda", "Sawyer", "IIWA", "UR5e", "Kinova3", "Jaco")
# JOINT_VELOCITY is left out: robosuite 1.5.2 fails to build it (torque_compensation has no setter).
ARM_CONTROLLERS = ("OSC_POSE", "OSC_POSITION", "IK_POSE", "JOINT_POSITION", "JOINT_TORQUE")

# Robots with two arms of their own, for the two-arm tasks only (env_configuration "single-robot"). robosuite 1.5.2
# also makes GR1* and Tiago here, but their actions carry a torso, base or dexterous hands: left out.
BIMANUAL_ROBOTS = ("Baxter",)
# How robosuite places the robots of a two-arm task: two single-arm robots facing each other across the table
# ("opposed", robosuite's default) or side by side ("parallel"), or one bimanual robot ("single-robot").
TWO_ARM_CONFIGURATIONS = ("opposed", "parallel", "single-robot")

RobotName = Literal[SUPPORTED_ROBOTS]  # type: ignore[valid-type]
AnyRobotName = Literal[SUPPORTED_ROBOTS + BIMANUAL_ROBOTS]  # type: ignore[valid-type]
ConfigurationName = Literal[TWO_ARM_CONFIGURATIONS]  # type: ignore[valid-type]
ControllerName = Literal[ARM_CONTROLLERS]  # type: ignore[valid-type]
MAX_SEED = 2**31 - 1


class EnvConfig(BaseModel):
    """Everything that determines which simulator an episode runs in; the key of a warm environment."""

    model_config = ConfigDict(frozen=True)

    env: str = Field(description="robosuite environment name, e.g. 'Lift'")
    robot: AnyRobotName = Field(DEFAULT_ROBOT, description=(
        "robot model; in a two-arm task with two single-arm robots, both are this model"))
    controller: ControllerName = Field(
        DEFAULT_CONTROLLER, description="arm controller inside robosuite's BASIC composite controller"
    )
    horizon: int = Field(500, ge=1, le=10_000, description="maximum control steps per episode")
    control_freq: int = Field(20, ge=1, le=500, description="control steps per simulated second")
    configuration: ConfigurationName | None = Field(None, description=(
        "robosuite's env_configuration of a two-arm task ('opposed', 'parallel' or 'single-robot'); None for a "
        "single-arm task"))

    @property
    def robots(self) -> str | list[str]:
        """What robosuite.make takes as `robots`: one name, or the pair of a two-robot configuration."""
        return [self.robot, self.robot] if self.configuration in ("opposed", "parallel") else self.robot
