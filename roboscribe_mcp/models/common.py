"""Contracts used across sim, server and agent."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

DEFAULT_ROBOT = "Panda"
DEFAULT_CONTROLLER = "OSC_POSE"
SUPPORTED_ROBOTS = ("Panda", "Sawyer", "IIWA", "UR5e", "Kinova3", "Jaco")
# JOINT_VELOCITY is left out: robosuite 1.5.2 fails to build it (torque_compensation has no setter).
ARM_CONTROLLERS = ("OSC_POSE", "OSC_POSITION", "IK_POSE", "JOINT_POSITION", "JOINT_TORQUE")

RobotName = Literal[SUPPORTED_ROBOTS]  # type: ignore[valid-type]
ControllerName = Literal[ARM_CONTROLLERS]  # type: ignore[valid-type]
MAX_SEED = 2**31 - 1


class EnvConfig(BaseModel):
    """Everything that determines which simulator an episode runs in; the key of a warm environment."""

    model_config = ConfigDict(frozen=True)

    env: str = Field(description="robosuite environment name, e.g. 'Lift'")
    robot: RobotName = Field(DEFAULT_ROBOT, description="robot model")
    controller: ControllerName = Field(
        DEFAULT_CONTROLLER, description="arm controller inside robosuite's BASIC composite controller"
    )
    horizon: int = Field(500, ge=1, le=10_000, description="maximum control steps per episode")
    control_freq: int = Field(20, ge=1, le=500, description="control steps per simulated second")
