"""Contracts for robot cards (resources/robots/<robot>.json): what a policy writer needs to know about one arm.

Every figure is measured from the live robosuite model by roboscribe_mcp.sim.robot_cards, never typed by hand.
Units: metres (m), radians (rad), control steps at 20 Hz (steps), metres or radians per second (m/s, rad/s).
"Below the grip site" means farther along the approach axis (toward the fingertips), which is down when the
gripper points down; "above" is the opposite way.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

Vec3 = list[float]
Range = list[float]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class JointCard(_Strict):
    """One arm joint."""

    name: str = Field(description="MuJoCo joint name")
    range_rad: Range | None = Field(description="[low, high] joint limits in rad; null for a continuous joint with no limit")
    armature: float = Field(description="rotor inertia MuJoCo adds to the joint (kg m^2); more is slower to accelerate")
    reset_rad: float = Field(description="nominal position at reset in rad (the env adds noise of reset_noise_rad)")


class GripperCard(_Strict):
    """The default gripper of the robot, measured in the air at the reset pose of Lift, nothing in the hand."""

    model: str = Field(description="robosuite gripper class")
    joint_kind: str = Field(description="'slide' (finger joints in m) or 'hinge' (finger joints in rad)")
    qpos_dim: int = Field(description="length of robot0_gripper_qpos")
    joint_ranges: list[Range] = Field(description="[low, high] of each finger joint, in robot0_gripper_qpos order (m or rad)")
    actuator_range_reversed: bool = Field(description=(
        "True when an actuator's ctrlrange runs opposite to the range of the joint it drives (low and high swapped "
        "in sign), so the command that robosuite documents as 'open' does not reach the joint's open end"))
    open_command: float = Field(description="gripper action (-1 or +1) that leaves the pads farther apart when held")
    command_step: float = Field(description=(
        "how far one step moves robosuite's integrated gripper command (-1 to +1 end to end) toward the sign of the "
        "gripper action: only the sign counts (0.3 acts as 1), and 0 holds the command where it stands, so a hand "
        "stopped part way closes or opens the rest in proportionally fewer steps"))
    gap_holding_zero_from_reset_m: float = Field(description=(
        "distance between the pad surfaces after 30 steps of gripper action 0 from reset: the integrated "
        "command starts at 0 at reset, so fingers whose reset pose is elsewhere move to where that command puts "
        "them unless the first actions drive them"))
    gap_min_opening_from_reset_m: float = Field(description=(
        "the narrowest distance between the pad surfaces in the first 30 steps of the open command from reset: "
        "robosuite's integrated command starts at 0, mid-range, so fingers that start open swing toward the middle "
        "in the first steps before the command opens them"))
    steps_to_open_from_reset: int = Field(description=(
        "steps of the open command from reset until the pads are within 5 mm of where 30 such steps leave them, "
        "counted from after the narrowest point"))
    close_command: float = Field(description="gripper action that brings the pads together")
    gap_at_reset_m: float = Field(description="distance between the pad surfaces right after reset")
    gap_open_m: float = Field(description="distance between the pad surfaces after holding open_command")
    gap_closed_m: float = Field(description=(
        "distance between the pad surfaces once closed on nothing (before any finger joint left its range); "
        "negative when the fingers pass each other"))
    steps_to_close: int = Field(description="steps of close_command from open until the gap has gone 95% of the way to closed")
    steps_to_open: int | None = Field(description=(
        "steps of open_command from closed until the gap has gone 95% of the way back open; null when it does not reopen"))
    close_held_steps: int = Field(description="how long close_command was held to check the finger joints stay in range")
    leaves_joint_range_after_steps: int | None = Field(description=(
        "steps of holding close_command after which a finger joint left its range (by more than 5% of it) after "
        "all were inside; null when none left its range within close_held_steps"))
    gap_after_close_hold_m: float = Field(description="distance between the pad surfaces after close_held_steps of close_command")
    reopens_after_close: bool = Field(description=(
        "whether open_command after the close hold brought the gap back within 5 mm of gap_open_m"))
    finger_axis_in_hand: Vec3 = Field(description=(
        "unit vector along which the pads close (from the left pad to the right), in the frame of robot0_eef_quat"))
    approach_axis_in_hand: Vec3 = Field(description=(
        "unit vector from the hand toward the fingertips, in the frame of robot0_eef_quat"))
    finger_axis_world_at_reset: Vec3 = Field(description="finger_axis_in_hand in world axes at the reset pose")
    approach_axis_world_at_reset: Vec3 = Field(description="approach_axis_in_hand in world axes at the reset pose")
    pad_size_m: Vec3 = Field(description="one pad's extent: [along the finger axis, across it, along the approach axis]")
    pad_centre_below_grip_site_m: float = Field(description="pad centre below the grip site (robot0_eef_pos); negative = above")
    pad_span_below_grip_site_m: Range = Field(description="[top, bottom] of the pads below the grip site; negative = above")
    pad_span_across_grip_site_m: Range = Field(description=(
        "[low, high] of the pads, open, along the hand's axis across the finger and approach axes (the "
        "robot0_eef_quat frame's x for the grippers here), from the grip site: how far apart a hand's pads stand on "
        "one side (the Jaco's index and pinky) along what the pads close across"))
    fingertip_below_grip_site_m: float = Field(description="lowest point of the open fingers below the grip site")
    hand_underside_above_grip_site_m: float = Field(description=(
        "lowest point of the hand (the gripper without its fingers) above the grip site: anything taller than this "
        "above the grip site, under the hand, is hit by the palm"))
    hand_length_m: float = Field(description="extent of the gripper (hand and open fingers) along the finger axis")
    hand_width_m: float = Field(description="extent of the gripper across the finger axis and the approach axis")


class SpeedCard(_Strict):
    """What a full-scale action achieves from the reset pose of Lift, in the air."""

    osc_pose_eef_m_per_s: dict[str, float] = Field(description=(
        "steady eef speed under OSC_POSE for an action of 1.0 along one base axis ('+x', '-x', ... '-z'), m/s"))
    osc_pose_yaw_rad_per_s: float = Field(description="steady turn rate about base z for az = 1.0 under OSC_POSE, rad/s")
    osc_pose_last_joint_per_yaw: float = Field(description=(
        "how far the arm's last joint turns per radian the hand turns about base z under OSC_POSE (az = 1.0 from "
        "the reset pose, the hand pointing down): negative when the joint turns against the yaw, positive with it"))
    joint_position_rad_per_s: list[float] = Field(description=(
        "steady speed of each arm joint for an action of 1.0 on that joint alone under JOINT_POSITION, rad/s"))
    joint_position_step_ratio: list[float] = Field(description=(
        "per joint, the motion achieved in one step divided by the commanded delta (1.0 = output_max rad)"))
    joint_position_output_max_rad: float = Field(description="the JOINT_POSITION delta that an action of 1.0 commands, rad")


class ReachFailure(_Strict):
    """A target the eef did not get within tolerance of."""

    target_m: Vec3 = Field(description="the eef target in world coordinates")
    error_m: Vec3 = Field(description="target minus where the eef stopped, world axes (where an arm stalls against its "
                                      "limits or an object differs between machines; which targets fail does not)")
    reached_tilted: bool = Field(description=(
        "whether the eef got within reach_tolerance_m of the target when the hand was free to tilt (the "
        "orientation part of the OSC_POSE action held at 0, from the same start)"))
    tilted_error_m: Vec3 | None = Field(description="with the hand free to tilt: target minus where the eef stopped; "
                                                    "null when reached")
    tilt_deg: float = Field(description="with the hand free to tilt: how far its approach axis turned from its start "
                                        "direction where it stopped, degrees")


class ReachLevel(_Strict):
    """One height of the target grid."""

    height_above_surface_m: float = Field(description="target height above surface_z_m (for Door: relative to the handle)")
    reached: int = Field(description="targets reached within reach_tolerance_m")
    tried: int = Field(description="targets tried at this height")
    reached_x_m: Range | None = Field(description="[min, max] world x of the reached targets; null when none")
    reached_y_m: Range | None = Field(description="[min, max] world y of the reached targets; null when none")
    reached_tilted: int = Field(description=(
        "targets reached with the start orientation held or, failing that, with the hand free to tilt; the gap to "
        "`reached` is what a policy gains by letting the hand tilt near the edge of its reach"))
    failures: list[ReachFailure] = Field(description="the targets not reached, with the remaining error")


class TaskPointReach(_Strict):
    """A point a task's policy must reach (a place target, a far spawn corner, a peg), tried as the grid is."""

    name: str = Field(description="what the point is, and its height, e.g. \"Can's bin2 quadrant centre, 0.10 m above the floor\"")
    target_m: Vec3 = Field(description="the eef target in world coordinates")
    reached: bool = Field(description="reached within reach_tolerance_m with the start orientation held (pointing down)")
    error_m: Vec3 | None = Field(description="with the orientation held: target minus where the eef stopped; null when reached")
    reached_tilted: bool = Field(description="reached with the hand free to tilt (orientation action 0); true when `reached`")
    tilted_error_m: Vec3 | None = Field(description="with the hand free to tilt: target minus where the eef stopped; null "
                                                    "when reached (or when `reached`, as it was not tried)")
    tilt_deg: float | None = Field(description="with the hand free to tilt: how far its approach axis turned from its "
                                               "start direction where it stopped, degrees; null when `reached`")
    joints_at_limit: list[str] = Field(description=(
        "arm joints within 0.05 rad of a limit where the last attempt stopped, when it fell short"))


class EnvFamilyCard(_Strict):
    """The robot in one family of envs that share a scene layout: where its base is and what it reaches."""

    family: str = Field(description="name of the family, e.g. 'Lift/Stack'")
    env: str = Field(description="the env measured")
    envs: list[str] = Field(description="envs that share this robot placement and work surface")
    base_pos_m: Vec3 = Field(description="robot base position, world")
    base_yaw_rad: float = Field(description="robot base rotation about world z; 0 = base axes are world axes")
    reset_eef_pos_m: Vec3 = Field(description="robot0_eef_pos after reset with seed 0, world")
    surface: str = Field(description="what the grid covers (table top, the two bins, the front of the door) and what z is")
    surface_z_m: float = Field(description="reference height of the grid: table top, bin floor or door handle, world")
    grid_x_m: list[float] = Field(description="target x values of the sweep, world")
    grid_y_m: list[float] = Field(description="target y values of the sweep, world")
    levels: list[ReachLevel]
    task_points: list[TaskPointReach] = Field(description=(
        "points this family's tasks must reach, which the coarse grid may step over: for the bins each bin2 "
        "quadrant centre at place and carry height and bin1's four spawn corners at hover and then grasp height "
        "(reached from above, as a policy comes down on an object), for the pegs each peg's axis above its top"))


class RobotCard(_Strict):
    """One supported robot with its default gripper (resources/robots/<robot>.json)."""

    robot: str = Field(description="robosuite robot name, as passed to robosuite.make(robots=...)")
    robosuite_version: str
    mujoco_version: str
    arm_dof: int = Field(description="number of arm joints (the JOINT_POSITION action has this many arm entries)")
    joints: list[JointCard]
    self_contacts_at_reset: list[str] = Field(description=(
        "pairs of the robot's own geoms ('a / b') in contact after reset in Lift; such a contact can jam a joint "
        "(see speeds.joint_position_step_ratio)"))
    reset_noise_rad: float = Field(description="std of the Gaussian noise the envs add to every arm joint at reset, rad")
    gripper: GripperCard
    speeds: SpeedCard
    reach_tolerance_m: float = Field(description="a target counts as reached when the eef stops this close to it")
    reach_steps: int = Field(description=(
        "most steps allowed per target; from the reset pose the eef visits each (x, y) of the grid from its highest "
        "target down, under P-control with the reset orientation held, and a column it falls short in is tried "
        "again from the reset pose with the hand free to tilt (the orientation action 0)"))
    workspace: list[EnvFamilyCard]
