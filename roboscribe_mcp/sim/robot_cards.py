"""Robot cards: per supported robot and its default gripper, facts measured from the live robosuite model.

`measure_robot_card(robot)` reads the MjModel (joint limits, armature, the gripper's actuator and joint ranges,
the pad geoms, the grip site), drives the gripper open and closed in the air, commands full-scale actions under
OSC_POSE and JOINT_POSITION, and sweeps eef targets over each env family's work surface. Everything starts from
`reset_with_seed(env, 0)`, so a card is the same on every run and a drift test can regenerate and compare it.

    python -m roboscribe_mcp.sim.robot_cards [--robot R ...] [--check] [--workers N] [--keep-workspace]

writes resources/robots/<robot>.json, or with --check fails listing the fields that drifted. robosuite and
mujoco are imported only inside the measuring functions, so the server can read cards without them.
"""

from __future__ import annotations

import argparse
import difflib
import functools
import json
import math
import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from roboscribe_mcp.errors import NoRobotConstants, RobotCardError, UnknownRobot
from roboscribe_mcp.models.common import SUPPORTED_ROBOTS, EnvConfig
from roboscribe_mcp.models.robot import (
    EnvFamilyCard,
    GripperCard,
    JointCard,
    ReachFailure,
    ReachLevel,
    RobotCard,
    SpeedCard,
    TaskPointReach,
)
from roboscribe_mcp.paths import resources_dir
from roboscribe_mcp.sim.worker.envs import make_env, reset_with_seed
from roboscribe_mcp.sim.worker.robot_signals import build_tables

SEED = 0
GRIP_HOLD_STEPS = 150  # the slowest gripper (Jaco) needs up to ~100 steps to close
GAP_TRAVEL = 0.95  # a close or open counts as done when 95% of the way: the last mm creeps for many steps
REOPEN_TOL_M = 0.005
RESET_HOLD_STEPS = 30  # gripper action 0 from reset: where robosuite's mid-range starting command takes the fingers
JOINT_RANGE_SLACK = 0.05  # fraction of a finger joint's range it may overshoot before it counts as out of range
SPEED_STEPS = 12  # -z at full speed must stop above the table: ~1.2 cm a step for 12 steps
SPEED_WINDOW_START = 4  # the first steps accelerate; speeds are averaged from here to SPEED_STEPS
REACH_STEPS = 80
REACH_TOL_M = 0.01
REACH_DONE_M = 0.005
STALL_STEPS = 20  # OSC overshoots and creeps back over ~20 steps, so a shorter window calls that a stall
STALL_MOVE_M = 0.003
KP_POS = 10.0  # action per metre, as the reference policies use
KP_ORI = 2.0  # action per radian
GRID_POINTS = 4  # per axis: 4 x 4 targets at 3 heights keeps a card to a few minutes on a loaded machine
GRID_INSET_M = 0.05
LEVELS_ABOVE_LOW_M = (0.15, 0.30)
LIMIT_MARGIN_RAD = 0.05  # an arm joint this close to a limit where a reach stopped is named as at its limit
# How to read a card's reach figures, for a reader of the JSON who does not have the schema's field descriptions.
CARD_CONVENTIONS = (f"error_m: the target minus where the eef stopped, world axes, so +x means it stopped short of a "
                    f"target farther along +x; joints_at_limit: arm joints within {LIMIT_MARGIN_RAD} rad of a limit "
                    f"where the reach stopped")
BIN_PLACE_HEIGHTS_M = ((0.10, "place"), (0.25, "carry"))  # eef above bin2's floor: a held object's lower and carry
BIN_GRASP_HEIGHT_M = 0.05  # eef above bin1's floor at a grasp low on an object
BIN_HOVER_HEIGHT_M = 0.25  # eef above bin1's floor before it descends to a grasp, as a policy comes from above
SPAWN_MARGIN_M = 0.08  # robosuite's 5 cm from the bin's edge, plus a small object's radius (its boundary stays inside)
PEG_HEIGHTS_M = (0.03, 0.10)  # above the peg top: a nut just over it, and the carry
JAMMED_RATIO = 0.05  # a joint that moves less than this share of its commanded delta is held by something


@dataclass(frozen=True)
class Family:
    """Envs that place the robot alike and share a work area; `env` is the one measured.

    `area` says what the target grid covers: "table" (the table top), "bins" (both bins, above their floor) or
    "door" (a box on the handle's side of the door, from the handle toward the robot).
    """

    name: str
    env: str
    envs: tuple[str, ...]
    area: str


FAMILIES = (
    Family("Lift/Stack", "Lift", ("Lift", "Stack"), "table"),
    Family("PickPlace", "PickPlace", ("PickPlace", "PickPlaceBread", "PickPlaceCan", "PickPlaceCereal", "PickPlaceMilk"), "bins"),
    Family("Door", "Door", ("Door",), "door"),
    Family("NutAssembly", "NutAssembly", ("NutAssembly", "NutAssemblyRound", "NutAssemblySquare"), "table"),
    Family("ToolHang", "ToolHang", ("ToolHang",), "table"),
)
DOOR_BOX_M = (0.3, 0.3)  # x width centred on the handle, depth from the handle out in front of the door
DOOR_LEVELS_M = (-0.1, 0.0, 0.1)  # target heights relative to the handle


# --- reading cards ------------------------------------------------------------------------------------------------

def cards_dir() -> Path:
    return resources_dir() / "robots"


def resolve_robot(name: str) -> str:
    """The supported spelling of `name` (any case), or UnknownRobot naming the valid ones."""
    by_lower = {r.lower(): r for r in SUPPORTED_ROBOTS}
    found = by_lower.get(name.strip().lower())
    if found is not None:
        return found
    close = difflib.get_close_matches(name.strip().lower(), list(by_lower), n=1, cutoff=0.6)
    hint = f"did you mean {by_lower[close[0]]!r}? " if close else ""
    raise UnknownRobot(f"unknown robot {name!r}; {hint}supported robots: {', '.join(SUPPORTED_ROBOTS)}.")


@functools.cache
def load_robot_card(robot: str) -> RobotCard:
    """The shipped card of `robot` (any case); cards are read-only package files, so one read per process."""
    name = resolve_robot(robot)
    path = cards_dir() / f"{name}.json"
    try:
        return RobotCard.model_validate_json(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise RobotCardError(f"robot card {path} is missing; regenerate it with python -m roboscribe_mcp.sim.robot_cards") from exc
    except ValidationError as exc:
        raise RobotCardError(f"robot card {path} is invalid: {exc}") from exc


def _cm(metres: float) -> str:
    return f"{metres * 100:.1f} cm"


def _below(metres: float) -> str:
    return f"{_cm(metres)} below" if metres >= 0 else f"{_cm(-metres)} above"


def _axis_name(vec: list[float], signed: bool = True) -> str:
    """'+z' for a vector within ~25 deg of an axis ('z' when the sign does not matter), else the vector."""
    i = int(np.argmax(np.abs(vec)))
    if abs(vec[i]) <= 0.9:
        return "[" + ", ".join(f"{v:g}" for v in vec) + "]"
    return ("+" if vec[i] > 0 else "-") * signed + "xyz"[i]


def summary(card: RobotCard, env: str | None = None) -> str:
    """A few lines for inspect_env and the prompts: gripper sign and gap, hand geometry, speeds, reach in `env`."""
    g, s = card.gripper, card.speeds
    open_, close = f"{g.open_command:+g}", f"{g.close_command:+g}"
    lines = [
        f"{card.robot} with {g.model} ({card.arm_dof} arm joints; robot card: roboscribe://robots/{card.robot}).",
        f"Gripper: {open_} opens (pads {_cm(g.gap_open_m)} apart; {_cm(g.gap_at_reset_m)} at reset), {close} closes "
        f"(to {_cm(g.gap_closed_m)} on nothing) in {g.steps_to_close} steps"
        + (f", reopens in {g.steps_to_open}" if g.steps_to_open is not None else "") + "; "
        f"robot0_gripper_qpos has {g.qpos_dim} values ({'m' if g.joint_kind == 'slide' else 'rad'}).",
    ]
    lines.append(f"Gripper action: only its sign counts; each step moves robosuite's finger command {g.command_step:g} "
                 f"toward it ({round(2 / g.command_step)} steps end to end), and 0 holds the command where it stands.")
    if g.gap_open_m < g.gap_at_reset_m - 0.002:
        lines.append(f"Note: holding {open_} narrows the pads from {_cm(g.gap_at_reset_m)} (reset) to {_cm(g.gap_open_m)}.")
    if abs(g.gap_holding_zero_from_reset_m - g.gap_at_reset_m) > 0.005:
        closing = g.gap_holding_zero_from_reset_m < g.gap_at_reset_m
        lines.append(f"Note: the finger command is 0 at reset, so with action 0 the pads go from {_cm(g.gap_at_reset_m)} "
                     f"to {_cm(g.gap_holding_zero_from_reset_m)} by themselves; send {open_} from the first step "
                     + ("to keep the hand open." if closing else f"to open it fully ({_cm(g.gap_open_m)})."))
    swing = reset_swing(g)
    if swing:
        lines.append(f"Note: {swing}.")
    if g.leaves_joint_range_after_steps is not None:
        lines.append(f"Note: holding {close} on nothing, the finger joints leave their range after "
                     f"{g.leaves_joint_range_after_steps} steps (gap {_cm(g.gap_after_close_hold_m)} after "
                     f"{g.close_held_steps})" + ("." if g.reopens_after_close else
                                                 f", and {open_} does not open the gripper again."))
    elif not g.reopens_after_close:
        lines.append(f"Note: after holding {close} for {g.close_held_steps} steps, {open_} does not open the gripper again.")
    lines.append(
        f"Hand: fingers close along the eef's local {_axis_name(g.finger_axis_in_hand, False)} axis (world "
        f"{_axis_name(g.finger_axis_world_at_reset, False)} at reset), it points along local "
        f"{_axis_name(g.approach_axis_in_hand)} (world {_axis_name(g.approach_axis_world_at_reset)} at reset); pads span from {_below(g.pad_span_below_grip_site_m[0])} "
        f"to {_below(g.pad_span_below_grip_site_m[1])} the grip site, fingertips {_below(g.fingertip_below_grip_site_m)}, "
        f"the palm {_below(-g.hand_underside_above_grip_site_m)}; hand {_cm(g.hand_length_m)} along the finger "
        f"axis, {_cm(g.hand_width_m)} across.")
    jammed = [card.joints[i].name for i, ratio in enumerate(s.joint_position_step_ratio) if ratio < JAMMED_RATIO]
    if jammed:
        cause = f" (in contact at reset: {'; '.join(card.self_contacts_at_reset)})" if card.self_contacts_at_reset else ""
        lines.append(f"Note: {', '.join(jammed)} barely moves when commanded{cause}, so the arm reaches much less "
                     "than its joint limits suggest.")
    eef = s.osc_pose_eef_m_per_s
    ratios = s.joint_position_step_ratio
    lines.append(
        f"Speed at a full action: OSC_POSE {min(eef.values()):.2f}-{max(eef.values()):.2f} m/s, yaw "
        f"{s.osc_pose_yaw_rad_per_s:.2f} rad/s (the wrist's last joint turns "
        f"{'with' if s.osc_pose_last_joint_per_yaw > 0 else 'against'} it, {s.osc_pose_last_joint_per_yaw:+.2f} rad per rad); JOINT_POSITION moves {min(ratios):.2f}-{max(ratios):.2f} of the "
        f"commanded {s.joint_position_output_max_rad:g} rad per step.")
    for fam in card.workspace:
        if env is not None and env not in fam.envs:
            continue
        def box(lv) -> str:
            return (f"x {lv.reached_x_m[0]:.2f}..{lv.reached_x_m[1]:.2f}, y {lv.reached_y_m[0]:.2f}..{lv.reached_y_m[1]:.2f}"
                    if lv.reached_x_m and lv.reached_y_m else "")
        boxes = {box(lv) for lv in fam.levels}
        one_box = len(boxes) == 1
        reach = "; ".join(
            f"z{lv.height_above_surface_m:+.2f} m: {lv.reached}/{lv.tried}"
            + (f" ({box(lv)})" if box(lv) and not one_box else "")
            + (f", {lv.reached_tilted} tilted" if lv.reached_tilted > lv.reached else "")
            for lv in fam.levels)
        within = f"; those reached lie within {boxes.pop()}" if one_box and "" not in boxes else ""
        lines.append(f"{fam.family}: base at {fam.base_pos_m}; targets reached over the {fam.surface} with the hand held "
                     f"as at reset (and with it free to tilt): {reach}{within} (x, y: boxes around the reached, not "
                     f"all reached; the card lists the misses).")
        points = _task_points_text(fam, env)
        if points:
            lines.append(f"{fam.family} task points, reached from the reset pose with the hand held as at reset, else "
                         f"with the orientation action 0 so it may tilt: {points}.")
    return "\n".join(lines)


def _task_points_text(fam: EnvFamilyCard, env: str | None) -> str:
    """The family's task points, grouped by point; a PickPlace<Object> env keeps its own object's quadrant."""
    suffix = env[len("PickPlace"):] if env and env.startswith("PickPlace") else ""
    groups: dict[str, list[str]] = {}
    for p in fam.task_points:
        what, _, height = p.name.partition(", ")
        owner = what.split("'s ", 1)[0]
        if suffix and owner not in (suffix, "bin1"):
            continue
        label = height.split("(")[-1].rstrip(")") if "(" in height else height
        if p.reached:
            outcome = "reached"
        elif p.reached_tilted:
            outcome = f"reached only tilted {p.tilt_deg:.0f} deg ({_cm(float(np.linalg.norm(p.error_m)))} short held down)"
        else:
            limits = f", {' and '.join(p.joints_at_limit)} at a limit" if p.joints_at_limit else ""
            outcome = f"not reached ({_cm(float(np.linalg.norm(p.tilted_error_m)))} short even tilted{limits})"
        groups.setdefault(f"{what} ({p.target_m[0]:.3f}, {p.target_m[1]:.3f})", []).append(
            f"{label} z {p.target_m[2]:.2f} {outcome}")
    return "; ".join(f"{what}: {', '.join(parts)}" for what, parts in groups.items())


ROBOT_BLOCK_START = "# --- robot constants"
ROBOT_BLOCK_END = "# --- end robot constants ---"


def _py(value: Any) -> str:
    if isinstance(value, (list, tuple)):
        return "(" + ", ".join(_py(v) for v in value) + ("," if len(value) == 1 else "") + ")"
    return json.dumps(value) if isinstance(value, str) else repr(value)


def policy_constants_block(card: RobotCard) -> str:
    """The robot-constants block of a reference policy or template, from `card` (pure: no simulation).

    A robot-generic policy reads every gripper and hand fact from these names and names no robot elsewhere, so
    the file for another robot is the same file with this block rendered from that robot's card.
    """
    g = card.gripper
    rows = [
        ("ROBOT", card.robot, "robosuite robot (the env is made with it)"),
        ("GRIPPER", g.model, "its default gripper"),
        ("GRIPPER_OPEN", g.open_command, "gripper action that opens the pads"),
        ("GRIPPER_CLOSE", g.close_command, "gripper action that closes them"),
        ("CLOSE_STEPS", g.steps_to_close, "steps of GRIPPER_CLOSE from open to closed on nothing"),
        ("OPEN_STEPS", g.steps_to_open, "steps of GRIPPER_OPEN from closed back open (None: it does not reopen)"),
        ("CLOSE_LIMIT_STEPS", g.leaves_joint_range_after_steps,
         "steps of GRIPPER_CLOSE on nothing after which a finger joint leaves its range (None: never)"),
        ("GAP_OPEN_M", g.gap_open_m, "pad-to-pad gap when open (m)"),
        ("GAP_CLOSED_M", g.gap_closed_m, "pad-to-pad gap closed on nothing (m)"),
        ("PAD_CENTRE_BELOW_SITE_M", g.pad_centre_below_grip_site_m,
         "pad centre below robot0_eef_pos along the approach axis (m; negative = above)"),
        ("PAD_SPAN_BELOW_SITE_M", tuple(g.pad_span_below_grip_site_m), "[top, bottom] of the pads below robot0_eef_pos (m)"),
        ("FINGERTIP_BELOW_SITE_M", g.fingertip_below_grip_site_m, "lowest point of the open fingers below robot0_eef_pos (m)"),
        ("PALM_ABOVE_SITE_M", g.hand_underside_above_grip_site_m, "underside of the hand above robot0_eef_pos (m)"),
        ("FINGER_AXIS_IN_HAND", tuple(g.finger_axis_in_hand), "axis the pads close along, in the robot0_eef_quat frame"),
        ("ARM_DOF", card.arm_dof, "arm joints (robot0_joint_pos has this many)"),
        ("JAMMED_JOINTS", tuple(i for i, ratio in enumerate(card.speeds.joint_position_step_ratio) if ratio < JAMMED_RATIO),
         "arm joints that barely move when commanded (the arm reaches less than its limits suggest)"),
        ("LAST_JOINT_RANGE_RAD", tuple(card.joints[-1].range_rad) if card.joints[-1].range_rad else None,
         "limits of the wrist's last joint (rad; None: continuous)"),
        ("LAST_JOINT_YAW_SIGN", 1 if card.speeds.osc_pose_last_joint_per_yaw > 0 else -1,
         "which way the wrist's last joint turns as the hand's yaw grows (pointing down; -1: against it)"),
        ("PAD_SPAN_ACROSS_M", tuple(g.pad_span_across_grip_site_m),
         "[low, high] of the open pads across the finger and approach axes (the hand's +-x) from robot0_eef_pos (m)"),
    ]
    width = max(len(f"{name} = {_py(value)}") for name, value, _ in rows)
    lines = [f"{ROBOT_BLOCK_START}: from roboscribe://robots/{card.robot} (another robot's file: "
             "roboscribe://reference/<name>/<robot>) ---"]
    lines += [f"{f'{name} = {_py(value)}':<{width}}  # {why}" for name, value, why in rows]
    lines.append(ROBOT_BLOCK_END)
    return "\n".join(lines) + "\n"


def with_robot_constants(source: str, card: RobotCard) -> str:
    """`source` with its robot-constants block rendered from `card`; NoRobotConstants when the file has none."""
    start = source.find(ROBOT_BLOCK_START)
    end = source.find(ROBOT_BLOCK_END, start)
    if start < 0 or end < 0:
        raise NoRobotConstants("this file has no robot-constants block, so it cannot be rendered for another robot; "
                             "it is written for the robot named in its ROBOT constant: adapt its gripper and hand figures (command signs, "
                             "close timing, grasp heights from the pad and palm offsets) from that robot's card, roboscribe://robots/<robot>")
    end = source.index("\n", end) + 1 if "\n" in source[end:] else len(source)
    return source[:start] + policy_constants_block(card) + source[end:]


def rendered_for_robot(code: str, robot: str) -> tuple[str, str | None]:
    """`code` to run on `robot`, and a note when it was changed: a robot-generic file written for another robot
    (its ROBOT constant) gets its robot-constants block rendered from `robot`'s card."""
    written_for = _literal_robot(code)
    if written_for is None or written_for == resolve_robot(robot) or ROBOT_BLOCK_START not in code:
        return code, None
    name = resolve_robot(robot)
    return (with_robot_constants(code, load_robot_card(name)),
            f"the file's robot constants are for the {written_for}; testing it with them rendered from the {name}'s card")


def _literal_robot(code: str) -> str | None:
    for line in code.splitlines():
        if line.startswith("ROBOT = "):
            return line.split("=", 1)[1].split("#", 1)[0].strip().strip("\"'")
    return None


# --- measuring ----------------------------------------------------------------------------------------------------

def _r(x: float, nd: int = 3) -> float:
    return float(round(float(x), nd)) + 0.0  # + 0.0 turns -0.0 into 0.0, so JSON does not drift on sign


def _rv(v, nd: int = 3) -> list[float]:
    return [_r(x, nd) for x in v]


class _Hand:
    """Ids of the eef body, grip site, pad geoms and the gripper's collision geoms (fingers vs the rest)."""

    def __init__(self, env) -> None:
        import mujoco

        robot = env.robots[0]
        self.model = m = env.sim.model._model
        self.data = env.sim.data._data
        gripper = robot.gripper["right"]
        self.gripper = gripper
        ident = functools.partial(mujoco.mj_name2id, m)
        self.hand_body = ident(mujoco.mjtObj.mjOBJ_BODY, robot.robot_model.eef_name["right"])
        self.root_body = ident(mujoco.mjtObj.mjOBJ_BODY, gripper.root_body)
        self.site = robot.eef_site_id["right"]
        self.arm = build_tables(env)  # the arm's joint names, qpos indexes and ranges, as the trace records them
        self.joints = [ident(mujoco.mjtObj.mjOBJ_JOINT, j) for j in gripper.joints]
        self.actuators = [ident(mujoco.mjtObj.mjOBJ_ACTUATOR, a) for a in gripper.actuators]
        self.left_pads = [ident(mujoco.mjtObj.mjOBJ_GEOM, n) for n in gripper.important_geoms["left_fingerpad"]]
        self.right_pads = [ident(mujoco.mjtObj.mjOBJ_GEOM, n) for n in gripper.important_geoms["right_fingerpad"]]
        jointed = {int(m.jnt_bodyid[j]) for j in self.joints}
        self.finger_geoms, self.hand_geoms = [], []
        for gid in range(m.ngeom):
            if not (m.geom_contype[gid] or m.geom_conaffinity[gid]):
                continue
            chain = self._ancestors(int(m.geom_bodyid[gid]))
            if self.root_body not in chain:
                continue
            (self.finger_geoms if jointed & set(chain) else self.hand_geoms).append(gid)

    def _ancestors(self, body: int) -> list[int]:
        chain = [body]
        while body > 0:
            body = int(self.model.body_parentid[body])
            chain.append(body)
        return chain

    def points(self, gid: int) -> np.ndarray:
        """World points bounding a geom: a mesh's vertices, otherwise the corners of its box in its own frame."""
        import mujoco

        m = self.model
        rot = self.data.geom_xmat[gid].reshape(3, 3)
        if m.geom_type[gid] == mujoco.mjtGeom.mjGEOM_MESH:
            mesh = m.geom_dataid[gid]
            start, count = m.mesh_vertadr[mesh], m.mesh_vertnum[mesh]
            local = m.mesh_vert[start:start + count]
        else:
            centre, half = m.geom_aabb[gid][:3], m.geom_aabb[gid][3:]
            signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
            local = centre + signs * half
        return self.data.geom_xpos[gid] + local @ rot.T

    def extent(self, geoms: list[int], axis: np.ndarray, origin: np.ndarray) -> tuple[float, float]:
        """[low, high] of some geoms along a unit axis, measured from `origin`."""
        along = np.concatenate([(self.points(g) - origin) @ axis for g in geoms])
        return float(along.min()), float(along.max())

    def centre(self, geoms: list[int]) -> np.ndarray:
        return np.mean([self.points(g).mean(axis=0) for g in geoms], axis=0)

    def pad_axis(self) -> np.ndarray:
        between = self.centre(self.right_pads) - self.centre(self.left_pads)
        return between / np.linalg.norm(between)

    def gap(self) -> float:
        """Distance between the pad surfaces along the line between the pads."""
        axis = self.pad_axis()
        origin = self.data.site_xpos[self.site]
        return self.extent(self.right_pads, axis, origin)[0] - self.extent(self.left_pads, axis, origin)[1]

    def approach_axis(self) -> np.ndarray:
        """The direction the hand points: from the gripper's root body toward the grip site, across the pad axis."""
        finger = self.pad_axis()
        toward_site = self.data.site_xpos[self.site] - self.data.xpos[self.root_body]
        approach = toward_site - (toward_site @ finger) * finger
        return approach / np.linalg.norm(approach)

    def hand_rot(self) -> np.ndarray:
        return self.data.xmat[self.hand_body].reshape(3, 3).copy()

    def eef_pos(self) -> np.ndarray:
        return self.data.site_xpos[self.site].copy()

    def out_of_range(self) -> bool:
        m = self.model
        for j in self.joints:
            low, high = m.jnt_range[j]
            slack = JOINT_RANGE_SLACK * (high - low)
            q = self.data.qpos[m.jnt_qposadr[j]]
            if q < low - slack or q > high + slack:
                return True
        return False


def _hold(env, hand: _Hand, grip: float, steps: int) -> tuple[list[float], list[bool]]:
    action = np.zeros(env.action_dim)
    action[-1] = grip
    gaps, broken = [], []
    for _ in range(steps):
        env.step(action)
        gaps.append(hand.gap())
        broken.append(hand.out_of_range())
    return gaps, broken


def _reset_swing(env, hand: _Hand, opens: float) -> tuple[float, int]:
    """The open command from reset: the narrowest gap on the way (the fingers swing toward robosuite's mid-range
    starting command first), and the step, after it, from which the gap is within REOPEN_TOL_M of where it ends."""
    reset_with_seed(env, SEED)
    gaps = _hold(env, hand, opens, RESET_HOLD_STEPS)[0]
    low = int(np.argmin(gaps))
    back = next(k for k in range(low, len(gaps)) if abs(gaps[k] - gaps[-1]) <= REOPEN_TOL_M)
    return gaps[low], back + 1


def reset_swing(g: GripperCard) -> str:
    """'even with -1 from the first step the pads swing from 12.6 cm to 6.5 cm in the first steps, ...' when the
    open command from reset narrows the pads on its way ('' otherwise)."""
    if g.gap_min_opening_from_reset_m >= min(g.gap_at_reset_m, g.gap_open_m) - REOPEN_TOL_M:
        return ""
    knock = (g.gap_at_reset_m - g.gap_min_opening_from_reset_m) / 2
    return (f"even with {g.open_command:+g} from the first step the pads swing from {_cm(g.gap_at_reset_m)} to "
            f"{_cm(g.gap_min_opening_from_reset_m)} in the first steps, as robosuite's finger command starts mid-range, "
            f"and come within 5 mm of open ({_cm(g.gap_open_m)}) by step {g.steps_to_open_from_reset}: an object "
            f"standing within about {_cm(knock)} of a pad at reset can be knocked, whatever the policy sends")


def _steps_to_cover(trace: list[float], start: float) -> int:
    """Steps until the gap has gone GAP_TRAVEL of its way from `start` to where it ended, and stays there.

    A closing gap ends at zero at the least: some fingers (the Jaco's) pass through each other on nothing.
    """
    final = max(trace[-1], 0.0)
    direction = 1.0 if final >= start else -1.0
    band = (1 - GAP_TRAVEL) * abs(final - start)
    for k in range(len(trace)):
        if all(direction * (v - final) >= -band for v in trace[k:]):
            return k + 1
    return len(trace)


def _gripper_card(env) -> GripperCard:
    import mujoco

    m = env.sim.model._model
    reset_with_seed(env, SEED)
    hand = _Hand(env)
    gap_reset = hand.gap()
    # Four holds of GRIP_HOLD_STEPS: -1, +1, -1, +1. Whichever sign opens, one hold closes from open and the
    # next reopens from closed.
    phases = [_hold(env, hand, sign, GRIP_HOLD_STEPS) for sign in (-1.0, 1.0, -1.0, 1.0)]
    opens = -1.0 if phases[0][0][-1] > phases[1][0][-1] else 1.0
    first_open, close, reopen = (0, 1, 2) if opens < 0 else (1, 2, 3)
    gap_open = phases[first_open][0][-1]
    close_gaps, close_broken = phases[close]
    # Open fingers may rest outside their joint range (the Robotiq85's do), so what counts is a joint leaving
    # its range after every joint was inside it during the close.
    inside = [not b for b in close_broken]
    first_inside = inside.index(True) if any(inside) else None
    broken_at = None
    if first_inside is not None:
        broken_at = next((k + 1 for k in range(first_inside, len(inside)) if not inside[k]), None)
    closed = close_gaps[: broken_at - 1] if broken_at else close_gaps
    reopen_gaps = phases[reopen][0]
    reopens = abs(reopen_gaps[-1] - gap_open) <= REOPEN_TOL_M

    # Gripper action 0 from reset: robosuite's integrated command starts at 0 and stays there.
    reset_with_seed(env, SEED)
    held_zero = _hold(env, hand, 0.0, RESET_HOLD_STEPS)[0][-1]
    swing_min, swing_open = _reset_swing(env, hand, opens)

    # Geometry with the gripper open (the end of an open hold), from a fresh reset.
    reset_with_seed(env, SEED)
    _hold(env, hand, opens, GRIP_HOLD_STEPS)
    site = hand.eef_pos()
    rot = hand.hand_rot()
    finger = hand.pad_axis()
    approach = hand.approach_axis()
    across = np.cross(approach, finger)

    pads = hand.left_pads + hand.right_pads
    pad_n = hand.extent(pads, approach, site)
    pad_centre = hand.centre(pads)
    one_pad = hand.left_pads[:1]
    pad_size = [high - low for low, high in (hand.extent(one_pad, axis, site) for axis in (finger, across, approach))]
    every = hand.hand_geoms + hand.finger_geoms
    along, wide = hand.extent(every, finger, site), hand.extent(every, across, site)

    joint_ranges = [_rv(m.jnt_range[j], 4) for j in hand.joints]
    reversed_range = False
    for a in hand.actuators:
        joint = int(m.actuator_trnid[a][0])
        ctrl, rng = m.actuator_ctrlrange[a], m.jnt_range[joint]
        reversed_range |= bool(np.allclose(ctrl, -rng[::-1]) and not np.allclose(ctrl, rng))
    kinds = {int(m.jnt_type[j]) for j in hand.joints}
    return GripperCard(
        model=type(hand.gripper).__name__,
        joint_kind="slide" if kinds == {int(mujoco.mjtJoint.mjJNT_SLIDE)} else "hinge",
        qpos_dim=len(env.robots[0]._ref_gripper_joint_pos_indexes["right"]),
        joint_ranges=joint_ranges,
        actuator_range_reversed=reversed_range,
        open_command=opens,
        command_step=_r(float(hand.gripper.speed), 3),
        gap_holding_zero_from_reset_m=_r(held_zero),
        gap_min_opening_from_reset_m=_r(swing_min),
        steps_to_open_from_reset=swing_open,
        close_command=-opens,
        gap_at_reset_m=_r(gap_reset),
        gap_open_m=_r(gap_open),
        gap_closed_m=_r(closed[-1]),
        steps_to_close=_steps_to_cover(closed, gap_open),
        steps_to_open=_steps_to_cover(reopen_gaps, close_gaps[-1]) if reopens else None,
        close_held_steps=GRIP_HOLD_STEPS,
        leaves_joint_range_after_steps=broken_at,
        gap_after_close_hold_m=_r(close_gaps[-1]),
        reopens_after_close=reopens,
        finger_axis_in_hand=_rv(rot.T @ finger, 2),
        approach_axis_in_hand=_rv(rot.T @ approach, 2),
        finger_axis_world_at_reset=_rv(finger, 2),
        approach_axis_world_at_reset=_rv(approach, 2),
        pad_size_m=_rv(pad_size),
        pad_centre_below_grip_site_m=_r((pad_centre - site) @ approach),
        pad_span_below_grip_site_m=_rv(pad_n),
        pad_span_across_grip_site_m=_rv(hand.extent(pads, across, site)),
        fingertip_below_grip_site_m=_r(hand.extent(hand.finger_geoms, approach, site)[1]),
        hand_underside_above_grip_site_m=_r(-hand.extent(hand.hand_geoms, approach, site)[1]),
        hand_length_m=_r(along[1] - along[0]),
        hand_width_m=_r(wide[1] - wide[0]),
    )


def _rotvec(rot: np.ndarray) -> np.ndarray:
    """Axis times angle of a rotation matrix."""
    angle = math.acos(max(-1.0, min(1.0, (np.trace(rot) - 1) / 2)))
    if angle < 1e-9:
        return np.zeros(3)
    axis = np.array([rot[2, 1] - rot[1, 2], rot[0, 2] - rot[2, 0], rot[1, 0] - rot[0, 1]]) / (2 * math.sin(angle))
    return axis * angle


def _osc_speeds(env, control_freq: int) -> tuple[dict[str, float], float, float]:
    hand = _Hand(env)
    window = SPEED_STEPS - SPEED_WINDOW_START
    speeds: dict[str, float] = {}
    for index, axis in enumerate("xyz"):
        for sign in (1.0, -1.0):
            reset_with_seed(env, SEED)
            action = np.zeros(env.action_dim)
            action[index] = sign
            track = []
            for _ in range(SPEED_STEPS):
                env.step(action)
                track.append(hand.eef_pos())
            moved = (track[-1] - track[SPEED_WINDOW_START - 1])[index] * sign
            speeds[f"{'+' if sign > 0 else '-'}{axis}"] = _r(moved / window * control_freq, 2)
    reset_with_seed(env, SEED)
    action = np.zeros(env.action_dim)
    action[5] = 1.0
    last = env.robots[0]._ref_joint_pos_indexes[-1]
    rots, lasts = [], []
    for _ in range(SPEED_STEPS):
        env.step(action)
        rots.append(hand.hand_rot())
        lasts.append(float(env.sim.data.qpos[last]))
    turned = _rotvec(rots[-1] @ rots[SPEED_WINDOW_START - 1].T)[2]
    last_turned = lasts[-1] - lasts[SPEED_WINDOW_START - 1]
    return speeds, _r(turned / window * control_freq, 2), _r(last_turned / turned, 2)


def _make(cfg: EnvConfig):
    """An env to measure in, stepped with the worker's fast step: bit for bit robosuite's (tests/test_fast_step.py),
    so the card is the same, in less CPU time (the Panda's Door sweep: 40 s against 48 s)."""
    from roboscribe_mcp.sim.worker.fast_step import accelerate  # imports mujoco: not at the module's top

    env = make_env(cfg)
    accelerate(env)
    return env


def _joint_speeds(robot: str, control_freq: int) -> tuple[list[float], list[float], float]:
    env = _make(EnvConfig(env="Lift", robot=robot, controller="JOINT_POSITION", control_freq=control_freq))
    try:
        arm = env.robots[0]
        controller = arm.part_controllers["right"]
        output_max = float(np.max(controller.output_max))
        m = env.sim.model._model
        qpos_index = arm._ref_joint_pos_indexes
        window = SPEED_STEPS - SPEED_WINDOW_START
        speeds, ratios = [], []
        for k, joint in enumerate(arm.robot_joints):
            reset_with_seed(env, SEED)
            jid = m.joint(joint).id
            q0 = float(env.sim.data.qpos[qpos_index[k]])
            low, high = m.jnt_range[jid]
            # Move away from the nearer limit (unlimited joints have range [0, 0]: either way is fine).
            sign = -1.0 if m.jnt_limited[jid] and high - q0 < q0 - low else 1.0
            action = np.zeros(env.action_dim)
            action[k] = sign
            track = []
            for _ in range(SPEED_STEPS):
                env.step(action)
                track.append(float(env.sim.data.qpos[qpos_index[k]]))
            per_step = (track[-1] - track[SPEED_WINDOW_START - 1]) * sign / window
            speeds.append(_r(per_step * control_freq, 2))
            ratios.append(_r(per_step / output_max, 3))
        return speeds, ratios, output_max
    finally:
        env.close()


def _floor_z(env, x: float, y: float) -> float:
    """Height of the first geom straight below (x, y) that things collide with (visual markers are skipped)."""
    import mujoco

    m, d = env.sim.model._model, env.sim.data._data
    hit = np.array([-1], dtype=np.int32)
    z = 3.0
    while True:
        dist = mujoco.mj_ray(m, d, np.array([x, y, z]), np.array([0.0, 0.0, -1.0]), None, 1, -1, hit)
        if dist < 0:
            raise RuntimeError(f"nothing below ({x}, {y}) in {type(env).__name__}")
        z -= dist
        if m.geom_contype[hit[0]] or m.geom_conaffinity[hit[0]]:
            return float(z)
        z -= 1e-6


def _area(env, family: Family, low_height: float):
    """What to sweep: a description, the reference z, the x and y grids, and the target heights above z."""
    inset = GRID_INSET_M
    levels = (low_height, *(low_height + d for d in LEVELS_ABOVE_LOW_M))
    if family.area == "bins":
        half = np.asarray(env.bin_size[:2]) / 2
        b1, b2 = np.asarray(env.bin1_pos), np.asarray(env.bin2_pos)
        low, high = np.minimum(b1[:2], b2[:2]) - half + inset, np.maximum(b1[:2], b2[:2]) + half - inset
        # The bin floor, measured where nothing lies on it at reset: the objects start in bin1, and bin2's
        # dividers cross at its centre, so in the middle of one of bin2's quarters.
        z = _floor_z(env, b2[0] + half[0] / 2, b2[1] + half[1] / 2)
        return "two bins (z = bin floor)", z, np.linspace(low[0], high[0], GRID_POINTS), np.linspace(low[1], high[1], GRID_POINTS), levels
    if family.area == "door":
        obs = env._get_observations(force_update=True)
        handle, door = obs["handle_pos"], obs["door_pos"]
        side = 1.0 if handle[1] >= door[1] else -1.0
        xs = np.linspace(handle[0] - DOOR_BOX_M[0] / 2, handle[0] + DOOR_BOX_M[0] / 2, GRID_POINTS)
        ys = np.linspace(handle[1], handle[1] + side * DOOR_BOX_M[1], GRID_POINTS)
        return "front of the door (z = handle height)", float(handle[2]), xs, ys, DOOR_LEVELS_M
    offset = np.asarray(env.table_offset, dtype=float)
    half = np.asarray(env.table_full_size[:2]) / 2 - inset
    xs = np.linspace(offset[0] - half[0], offset[0] + half[0], GRID_POINTS)
    ys = np.linspace(offset[1] - half[1], offset[1] + half[1], GRID_POINTS)
    return "table top (z = table top)", float(offset[2]), xs, ys, levels


def _reach(env, hand: _Hand, target: np.ndarray, goal_rot: np.ndarray | None) -> np.ndarray:
    """Drive the eef toward `target` as a policy would, holding the orientation `goal_rot`, or with the hand free
    to tilt when it is None (the orientation action 0); the remaining error."""
    action = np.zeros(env.action_dim)
    history = [hand.eef_pos()]
    for step in range(REACH_STEPS):
        err = target - history[-1]
        if np.linalg.norm(err) < REACH_DONE_M:
            break
        if step >= STALL_STEPS and np.linalg.norm(history[-1] - history[-1 - STALL_STEPS]) < STALL_MOVE_M:
            break
        action[:3] = np.clip(KP_POS * err, -1, 1)
        if goal_rot is not None:
            rot = hand.hand_rot()
            ori_err = 0.5 * sum(np.cross(rot[:, i], goal_rot[:, i]) for i in range(3))
            action[3:6] = np.clip(KP_ORI * ori_err, -1, 1)
        env.step(action)
        history.append(hand.eef_pos())
    return target - history[-1]


@dataclass
class _Attempt:
    """Where one reach toward a target ended."""

    error: np.ndarray
    tilt_deg: float
    at_limit: list[str]

    @property
    def reached(self) -> bool:
        return bool(np.linalg.norm(self.error) < REACH_TOL_M)


def _joints_at_limit(env, hand: _Hand) -> list[str]:
    q = env.sim.data.qpos[hand.arm.qpos_idx]
    low, high = hand.arm.joint_range[:, 0], hand.arm.joint_range[:, 1]
    near = (q < low + LIMIT_MARGIN_RAD) | (q > high - LIMIT_MARGIN_RAD)  # an unlimited joint's NaN range never is
    return [name for name, hit in zip(hand.arm.joint_names, near) if hit]


def _column(env, hand: _Hand, x: float, y: float, zs: list[float], tilt: bool = False) -> list[_Attempt]:
    """From the reset pose, reach (x, y) at each height of `zs` in turn, highest first; the attempts in zs order.
    With `tilt` the hand is free to tilt, otherwise it holds its reset orientation.

    Approaching from above is what a policy does, so a low target counts as reachable when the arm can get
    down to it, not when a straight path from the reset pose happens to clear the bin walls.
    """
    reset_with_seed(env, SEED)
    goal_rot = None if tilt else hand.hand_rot()
    start_axis = hand.approach_axis()
    attempts = {}
    for z in sorted(zs, reverse=True):
        error = _reach(env, hand, np.array([x, y, z]), goal_rot)
        turned = math.degrees(math.acos(float(np.clip(hand.approach_axis() @ start_axis, -1.0, 1.0))))
        attempts[z] = _Attempt(error, _r(turned, 0), _joints_at_limit(env, hand))
    return [attempts[z] for z in zs]


def _held_then_tilted(env, hand: _Hand, x: float, y: float, zs: list[float]) -> tuple[list[_Attempt], list[_Attempt]]:
    """The column reached with the hand held as at reset, and again free to tilt where that missed a height (the
    held attempts themselves when it missed none)."""
    down = _column(env, hand, x, y, zs)
    return down, down if all(a.reached for a in down) else _column(env, hand, x, y, zs, tilt=True)


def _task_points(env, hand: _Hand, family: Family, floor_z: float) -> list[tuple[str, float, float, list[tuple[float, str]]]]:
    """The points `family`'s tasks must reach: (what, x, y, [(z, height label), ...])."""
    if family.area == "bins":
        b1, half = np.asarray(env.bin1_pos), np.asarray(env.bin_size[:2]) / 2
        points = []
        for name, place in zip(env.obj_names, env.target_bin_placements):
            points.append((f"{name}'s bin2 quadrant centre", float(place[0]), float(place[1]),
                           [(floor_z + h, f"{h:.2f} m above the floor ({what})") for h, what in BIN_PLACE_HEIGHTS_M]))
        # Objects spawn within bin1's half-size less robosuite's 5 cm margin, their boundary inside it.
        corner = half - SPAWN_MARGIN_M
        for sx, sy, label in ((1, 1, "far left"), (1, -1, "far right"), (-1, 1, "near left"), (-1, -1, "near right")):
            points.append((f"bin1's {label} spawn corner", float(b1[0] + sx * corner[0]), float(b1[1] + sy * corner[1]),
                           [(floor_z + h, f"{h:.2f} m above the floor ({what})")
                            for h, what in ((BIN_HOVER_HEIGHT_M, "hover"), (BIN_GRASP_HEIGHT_M, "grasp"))]))
        return points
    if family.env == "NutAssembly":
        m = env.sim.model._model
        points = []
        for body, shape in (("peg1", "square"), ("peg2", "round")):
            b = m.body(body).id
            geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == b]
            top = max(float(hand.points(g)[:, 2].max()) for g in geoms)
            pos = env.sim.data.xpos[b]
            points.append((f"{shape} peg's axis (the nut's centre; a hand on the handle is 4-8 cm out from it)",
                           float(pos[0]), float(pos[1]),
                           [(top + h, f"{h:.2f} m above the peg top") for h in PEG_HEIGHTS_M]))
        return points
    return []


def _task_point_cards(env, hand: _Hand, family: Family, floor_z: float) -> list[TaskPointReach]:
    out = []
    for what, x, y, heights in _task_points(env, hand, family, floor_z):
        down, tilted = _held_then_tilted(env, hand, x, y, [z for z, _ in heights])
        for (z, label), d, t in zip(heights, down, tilted, strict=True):
            last = d if d.reached else t
            out.append(TaskPointReach(
                name=f"{what}, {label}",
                target_m=_rv([x, y, z]),
                reached=d.reached,
                error_m=None if d.reached else _rv(d.error),
                reached_tilted=d.reached or t.reached,
                tilted_error_m=None if d.reached or t.reached else _rv(t.error),
                tilt_deg=None if d.reached else t.tilt_deg,
                joints_at_limit=[] if last.reached else last.at_limit,
            ))
    return out


def _family_card(robot: str, family: Family, low_height: float, control_freq: int) -> EnvFamilyCard:
    env = _make(EnvConfig(env=family.env, robot=robot, control_freq=control_freq))
    try:
        reset_with_seed(env, SEED)
        hand = _Hand(env)
        arm = env.robots[0]
        base = env.sim.model._model.body(arm.robot_model.root_body).id
        base_rot = env.sim.data.xmat[base].reshape(3, 3)
        surface, z, grid_x, grid_y, heights = _area(env, family, low_height)
        reset_eef = hand.eef_pos()
        zs = [z + h for h in heights]
        columns = {(x, y): _held_then_tilted(env, hand, x, y, zs) for x in grid_x for y in grid_y}
        attempts = {xy: held for xy, (held, _) in columns.items()}
        tilted = {xy: free for xy, (_, free) in columns.items()}
        levels = []
        for i, height in enumerate(heights):
            reached, failures, reached_tilted = [], [], 0
            for (x, y), col in attempts.items():
                target = np.array([x, y, zs[i]])
                if col[i].reached:
                    reached.append(target)
                    reached_tilted += 1
                else:
                    t = tilted[(x, y)][i]
                    reached_tilted += t.reached
                    failures.append(ReachFailure(target_m=_rv(target), error_m=_rv(col[i].error), reached_tilted=t.reached,
                                                 tilted_error_m=None if t.reached else _rv(t.error), tilt_deg=t.tilt_deg))
            pts = np.array(reached)
            levels.append(ReachLevel(
                height_above_surface_m=_r(height),
                reached=len(reached),
                tried=len(grid_x) * len(grid_y),
                reached_x_m=_rv([pts[:, 0].min(), pts[:, 0].max()]) if reached else None,
                reached_y_m=_rv([pts[:, 1].min(), pts[:, 1].max()]) if reached else None,
                reached_tilted=reached_tilted,
                failures=failures,
            ))
        task_points = _task_point_cards(env, hand, family, z)
        return EnvFamilyCard(
            family=family.name,
            env=family.env,
            envs=list(family.envs),
            base_pos_m=_rv(env.sim.data.xpos[base]),
            base_yaw_rad=_r(math.atan2(base_rot[1, 0], base_rot[0, 0]), 2),
            reset_eef_pos_m=_rv(reset_eef),
            surface=surface,
            surface_z_m=_r(z),
            grid_x_m=_rv(grid_x),
            grid_y_m=_rv(grid_y),
            levels=levels,
            task_points=task_points,
        )
    finally:
        env.close()


def _self_contacts(env) -> list[str]:
    """Contacts between two geoms of the robot (arm, mount or gripper) right after reset."""
    m, d = env.sim.model._model, env.sim.data._data
    root = m.body(env.robots[0].robot_model.root_body).id

    def on_robot(geom: int) -> bool:
        body = int(m.geom_bodyid[geom])
        while body > 0 and body != root:
            body = int(m.body_parentid[body])
        return body == root

    pairs = set()
    for contact in d.contact[: d.ncon]:
        if on_robot(contact.geom1) and on_robot(contact.geom2):
            pairs.add(" / ".join(sorted((m.geom(contact.geom1).name, m.geom(contact.geom2).name))))
    return sorted(pairs)


def measure_workspace(robot: str, gripper: GripperCard, control_freq: int = 20, workers: int = 1,
                      alongside: Any = None) -> tuple[list[EnvFamilyCard], Any]:
    """Sweep every env family's work area for `robot` (most of a card's time); with workers > 1 in that many spawned
    processes while this one runs `alongside()` (whose result is returned with the sweeps)."""
    # The lowest target height puts the open fingertips 1 cm above the surface (2 cm at least).
    low = max(0.02, math.ceil((gripper.fingertip_below_grip_site_m + 0.01) * 100) / 100)
    if workers > 1:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(min(workers, len(FAMILIES)), mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = [pool.submit(_family_card, robot, family, low, control_freq) for family in FAMILIES]
            extra = alongside() if alongside else None
            return [f.result() for f in futures], extra
    extra = alongside() if alongside else None
    return [_family_card(robot, family, low, control_freq) for family in FAMILIES], extra


def measure_robot_card(robot: str, control_freq: int = 20, workers: int = 1,
                       workspace: list[EnvFamilyCard] | None = None) -> RobotCard:
    """Measure the card of `robot` from the live model (about a minute or two of simulation per robot).

    With workers > 1 the env families' workspace sweeps, each its own env and most of the time, run in that many
    spawned processes while this one measures the joint speeds; the card is the same either way. Given a
    `workspace` (a shipped card's), the sweeps are not run and the card carries it: the rest in under a minute.
    """
    import mujoco
    import robosuite

    robot = resolve_robot(robot)
    env = _make(EnvConfig(env="Lift", robot=robot, control_freq=control_freq))
    try:
        reset_with_seed(env, SEED)
        arm = env.robots[0]
        m = env.sim.model._model
        joints = []
        for name, q in zip(arm.robot_joints, arm.init_qpos, strict=True):
            j = m.joint(name).id
            joints.append(JointCard(
                name=name,
                range_rad=_rv(m.jnt_range[j], 2) if m.jnt_limited[j] else None,
                armature=_r(m.dof_armature[m.jnt_dofadr[j]], 3),
                reset_rad=_r(q, 2),
            ))
        contacts = _self_contacts(env)
        gripper = _gripper_card(env)
        eef_speeds, yaw_speed, last_per_yaw = _osc_speeds(env, control_freq)
        noise = float(arm.initialization_noise["magnitude"])
    finally:
        env.close()
    if workspace is None:
        workspace, (joint_speeds, ratios, output_max) = measure_workspace(
            robot, gripper, control_freq, workers, alongside=functools.partial(_joint_speeds, robot, control_freq))
    else:
        joint_speeds, ratios, output_max = _joint_speeds(robot, control_freq)
    return RobotCard(
        robot=robot,
        robosuite_version=robosuite.__version__,
        mujoco_version=mujoco.__version__,
        arm_dof=len(joints),
        joints=joints,
        self_contacts_at_reset=contacts,
        reset_noise_rad=_r(noise, 3),
        gripper=gripper,
        speeds=SpeedCard(
            osc_pose_eef_m_per_s=eef_speeds,
            osc_pose_yaw_rad_per_s=yaw_speed,
            osc_pose_last_joint_per_yaw=last_per_yaw,
            joint_position_rad_per_s=joint_speeds,
            joint_position_step_ratio=ratios,
            joint_position_output_max_rad=_r(output_max, 3),
        ),
        reach_tolerance_m=REACH_TOL_M,
        reach_steps=REACH_STEPS,
        workspace=workspace,
    )


# --- writing and checking -----------------------------------------------------------------------------------------

def card_json(card: RobotCard) -> str:
    return card.model_dump_json(indent=1) + "\n"


def drifted_fields(old: Any, new: Any, path: str = "") -> list[str]:
    """Dotted paths where two JSON values differ, e.g. 'gripper.gap_open_m: 0.078 -> 0.079'."""
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for key in sorted(set(old) | set(new), key=str):
            out += drifted_fields(old.get(key), new.get(key), f"{path}.{key}" if path else str(key))
        return out
    if isinstance(old, list) and isinstance(new, list) and len(old) == len(new):
        out = []
        for i, (a, b) in enumerate(zip(old, new)):
            out += drifted_fields(a, b, f"{path}[{i}]")
        return out
    return [] if old == new else [f"{path}: {json.dumps(old)} -> {json.dumps(new)}"]


# Where an unreachable target leaves the eef (an arm pressed against its limits or an object) differs between CPUs
# (seen between two x86_64 VMs: the same failed targets, the stall points up to 0.7 m apart); which targets fail
# does not, so the drift check compares those and not where the eef stopped: its error, how far the hand had
# tilted, which joints were at a limit.
_MACHINE_DEPENDENT = re.compile(r"\.(failures|task_points)\[\d+\]\.(error_m|tilted_error_m|tilt_deg|joints_at_limit)\b")


def check_card(robot: str, workers: int = 1, workspace: bool = True) -> list[str]:
    """Regenerate `robot`'s card and list how it differs from the shipped file (empty when it does not), leaving
    out the machine-dependent stall points of unreachable targets. Without `workspace`, all but the workspace
    sweeps (the shipped sweeps are kept): the gripper, the joints and the speeds."""
    path = cards_dir() / f"{resolve_robot(robot)}.json"
    shipped = json.loads(path.read_text(encoding="utf-8")) if path.is_file() else {}
    kept = None if workspace else RobotCard.model_validate(shipped).workspace
    fresh = json.loads(card_json(measure_robot_card(robot, workers=workers, workspace=kept)))
    return counted_drift(drifted_fields(shipped, fresh))


def counted_drift(drift: list[str]) -> list[str]:
    """The lines of `drift` (drifted_fields' output) that are drift: all but the stall points of unreachable targets."""
    return [line for line in drift if not _MACHINE_DEPENDENT.search(line)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m roboscribe_mcp.sim.robot_cards", description=__doc__.split("\n\n")[0])
    parser.add_argument("--robot", action="append", help="robot to measure (repeatable); default: every supported robot")
    parser.add_argument("--check", action="store_true", help="compare with the shipped cards instead of writing them")
    parser.add_argument("--workers", type=int, default=2, help="processes for the workspace sweeps (default 2)")
    parser.add_argument("--workspace-only", action="store_true",
                        help="re-measure only the workspace sweeps and write them into the shipped card, leaving its "
                             "other fields as shipped (the drift test still regenerates the whole card)")
    parser.add_argument("--keep-workspace", action="store_true",
                        help="measure everything but the workspace sweeps, keeping the shipped card's (with --check: "
                             "compare all but the sweeps, in under a minute per robot)")
    args = parser.parse_args(argv)
    if args.workspace_only and args.keep_workspace:
        parser.error("--workspace-only and --keep-workspace exclude each other")
    robots = [resolve_robot(r) for r in args.robot] if args.robot else list(SUPPORTED_ROBOTS)
    drift = []
    for robot in robots:
        start = time.perf_counter()
        if args.check:
            fields = check_card(robot, workers=args.workers, workspace=not args.keep_workspace)
            drift += [f"{robot}: {f}" for f in fields]
            status = f"{len(fields)} drifted fields" if fields else "up to date"
        else:
            path = cards_dir() / f"{robot}.json"
            path.parent.mkdir(parents=True, exist_ok=True)
            if args.workspace_only:
                # Read as JSON: a card written before a workspace field was added does not validate until rewritten.
                shipped = json.loads(path.read_text(encoding="utf-8"))
                sweeps = measure_workspace(robot, GripperCard.model_validate(shipped["gripper"]), workers=args.workers)[0]
                card = RobotCard.model_validate({**shipped, "workspace": [w.model_dump() for w in sweeps]})
            elif args.keep_workspace:
                card = measure_robot_card(robot, workers=args.workers, workspace=load_robot_card(robot).workspace)
            else:
                card = measure_robot_card(robot, workers=args.workers)
            path.write_text(card_json(card), encoding="utf-8")
            status = f"wrote {path}"
        print(f"{robot}: {status} ({time.perf_counter() - start:.0f} s)", flush=True)
    if drift:
        print("\n".join(drift), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
