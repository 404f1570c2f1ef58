"""Robot-aware text: the placeholders in env cards, the constraints and the prompts, filled from a robot card.

Shipped texts (resources/envs/*.json, resources/constraints/*.md) speak of "the robot" through placeholders, so
what a user reads names their own robot's gripper and its measured figures, never another robot's:

- `{{name}}` is replaced by a figure or phrase of `facts(card)` (an unknown name is an error, not a gap);
- `{{?Panda,Sawyer}}text{{/}}` keeps `text` only for those robots (measured on them, not on the others);
- `{{!Panda}}text{{/}}` keeps `text` for every robot but those.

Blocks do not nest. Every figure comes from the robot card (resources/robots/<robot>.json), which
roboscribe_mcp.sim.robot_cards measures from the live model.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable

from roboscribe_mcp.errors import EnvCardError
from roboscribe_mcp.models.env import EnvCard
from roboscribe_mcp.models.robot import RobotCard
from roboscribe_mcp.sim.robot_cards import _axis_name, _below, load_robot_card, reset_swing
from roboscribe_mcp.sim.robot_cards import _cm as cm  # one wording of centimetres for the cards and the texts

_BLOCK = re.compile(r"\{\{([?!])([A-Za-z0-9_,]+)\}\}(.*?)\{\{/\}\}", re.DOTALL)
_FIELD = re.compile(r"\{\{([a-z_]+)\}\}")
# The reference policies hold still this long after a close before they lift (Panda, 50/50 seeds): the grip
# firms up after the pads touch. A slower gripper needs its whole close on top of the margin.
GRASP_SETTLE_STEPS = 15
GRASP_SETTLE_MARGIN = 2
RESET_DRIFT_M = 0.005  # a gap change from reset under action 0 worth a warning
CUBE_MAX_WIDTH_M = 0.044  # Lift's cube at its largest; Stack's cubeA is 4 cm
SQUEEZE_SPARE_M = 0.005  # a side the pads can grasp: this much over their closed gap and under their open one


def _ranges(ranges: list[list[float]]) -> str:
    return ", ".join(f"[{low:g}, {high:g}]" for low, high in ranges)


def grasp_settle_steps(card: RobotCard) -> int:
    """Steps to keep closing and hold still before lifting an object."""
    return max(GRASP_SETTLE_STEPS, card.gripper.steps_to_close + GRASP_SETTLE_MARGIN)


def gripper_qpos_meaning(card: RobotCard) -> str:
    """What robot0_gripper_qpos holds for this robot's gripper, in its own units."""
    g = card.gripper
    unit = "m" if g.joint_kind == "slide" else "rad"
    kind = "slide joints, metres" if g.joint_kind == "slide" else "hinge joints, radians"
    return (f"finger joint positions of the {card.robot}'s {g.model}: {g.qpos_dim} values ({kind}), each within "
            f"{_ranges(g.joint_ranges)} {unit}; the pads are {cm(g.gap_at_reset_m)} apart at reset and "
            f"{cm(g.gap_open_m)} when held open. The trace's finger_gap gives the gap in m directly")


def close_timing(card: RobotCard) -> str:
    """How long a close takes and how long to hold it, with the gripper's known failure after a long close."""
    g = card.gripper
    slow_command = g.steps_to_close > 2 * GRASP_SETTLE_STEPS and 2 / g.command_step >= 0.5 * g.steps_to_close
    limit = g.leaves_joint_range_after_steps
    text = (f"A close on nothing takes {g.steps_to_close} steps from fully open; keep sending {g.close_command:+g} "
            f"and hold still {grasp_settle_steps(card)} steps before lifting"
            + ("" if slow_command or limit is not None else ", and keep sending it while carrying"))
    if slow_command:
        # The command's own travel (2 / command_step steps end to end) sets the pace, not the fingers' physics.
        text += (f"; a hand opened only part way closes in fewer: the finger command moves {g.command_step:g} a step, "
                 f"so one stopped half way needs about half the {g.steps_to_close}; the release undoes the same travel: "
                 f"a command sent {g.close_command:+g} through the carry runs to its end, and then "
                 f"{g.open_command:+g} must bring it back past where the fingers stopped before they part (up to "
                 f"{round(2 / g.command_step)} steps), so carry with 0 once the command has run some 25 steps past "
                 "where the fingers stopped on the object: they keep pressing, and the command winds no further")
    if limit is not None:
        text += (f"; holding it on nothing, the finger joints leave their range after {limit} steps"
                 + ("" if g.reopens_after_close else f" and {g.open_command:+g} no longer reopens it"))
        if not slow_command:
            # What the reference policies do: the integrated command, held, keeps the fingers pressing.
            text += (f", so do not keep sending {g.close_command:+g} while carrying: send it for at most {limit - 5} "
                     f"steps, then one {g.open_command:+g} step and 0 from then on, which holds robosuite's integrated "
                     "finger command where it is, so the fingers keep pressing without winding on")
    return text


def gripper_command(card: RobotCard, with_reset: bool = True) -> str:
    """The gripper's command signs, with a warning when its open command does not open it further and (with_reset)
    where action 0 takes the fingers from reset."""
    g = card.gripper
    text = f"The gripper action is {g.open_command:+g} open, {g.close_command:+g} close for the {g.model}"
    if g.gap_open_m < g.gap_at_reset_m - 0.002:
        cause = ", as its actuator range runs opposite to its joint range" if g.actuator_range_reversed else ""
        text += (f" (holding {g.open_command:+g} narrows the pads from {cm(g.gap_at_reset_m)} at reset to "
                 f"{cm(g.gap_open_m)}{cause}: they are widest right after reset)")
    drift = reset_drift(card) if with_reset else ""
    if drift:
        text += f"; {drift}"
    swing = reset_swing(card.gripper) if with_reset else ""
    if swing:
        text += f", though {swing}" if drift else f"; {swing}"
    return text


def reset_drift(card: RobotCard) -> str:
    """Where gripper action 0 takes the fingers from reset, when that is not where they start ('' otherwise)."""
    g = card.gripper
    if abs(g.gap_holding_zero_from_reset_m - g.gap_at_reset_m) <= RESET_DRIFT_M:
        return ""
    closing = g.gap_holding_zero_from_reset_m < g.gap_at_reset_m
    advice = "to keep the hand open" if closing else f"to open it fully ({cm(g.gap_open_m)})"
    return (f"robosuite's finger command starts at 0 at reset, so with action 0 the pads {'close' if closing else 'open'} "
            f"from {cm(g.gap_at_reset_m)} to {cm(g.gap_holding_zero_from_reset_m)} by themselves: send "
            f"{g.open_command:+g} from the first step {advice}")


def yaw_fit(card: RobotCard, width_m: float = CUBE_MAX_WIDTH_M) -> str:
    """Whether a cube of `width_m` fits between the open pads at any yaw (its diagonal is what must fit)."""
    diagonal = width_m * math.sqrt(2)
    if card.gripper.gap_open_m > diagonal:
        return f", more than the {cm(diagonal)} diagonal of a {cm(width_m)} cube, so it fits between the open pads at any yaw"
    return (f", less than the {cm(diagonal)} diagonal of a {cm(width_m)} cube: turn the hand so that the pads close on two opposite "
            "faces")


def _base_positions(card: RobotCard) -> str:
    by_pos: dict[tuple[float, ...], list[str]] = {}
    for fam in card.workspace:
        by_pos.setdefault(tuple(fam.base_pos_m), []).append(fam.family)
    return ", ".join(f"{'/'.join(fams)} ({', '.join(f'{v:g}' for v in pos)})" for pos, fams in by_pos.items())


def facts(card: RobotCard) -> dict[str, str]:
    """Every `{{name}}` a shipped text may use, worded from `card`."""
    g, s = card.gripper, card.speeds
    eef = max(s.osc_pose_eef_m_per_s.values())
    wrist = card.joints[-1]
    wrist_range = (f"range {wrist.range_rad[0]:g} to {wrist.range_rad[1]:g} rad" if wrist.range_rad is not None
                   else "no joint limit")
    rotated = any(abs(fam.base_yaw_rad) > 0.01 for fam in card.workspace)
    return {
        "robot": card.robot,
        "gripper": g.model,
        "arm_dof": str(card.arm_dof),
        "open": f"{g.open_command:+g}",
        "close": f"{g.close_command:+g}",
        "gap_open": cm(g.gap_open_m),
        "gap_reset": cm(g.gap_at_reset_m),
        "gap_closed": cm(g.gap_closed_m),
        "squeeze_range": f"{cm(g.gap_closed_m + SQUEEZE_SPARE_M)} to {cm(g.gap_open_m - SQUEEZE_SPARE_M)}",
        "steps_to_close": str(g.steps_to_close),
        "settle_steps": str(grasp_settle_steps(card)),
        "open_timing": (f"a full open from closed takes {g.steps_to_open} steps on nothing" if g.steps_to_open is not None
                        else "on nothing it did not reopen after a long close"),
        "close_timing": close_timing(card),
        "gripper_command": gripper_command(card),
        "yaw_fit": yaw_fit(card),
        "gripper_qpos": gripper_qpos_meaning(card),
        "gripper_unit": "m" if g.joint_kind == "slide" else "rad",
        "finger_axis": _axis_name(g.finger_axis_in_hand, False),
        "palm": cm(g.hand_underside_above_grip_site_m),
        "pad_span": f"from {_below(g.pad_span_below_grip_site_m[0])} to {_below(g.pad_span_below_grip_site_m[1])}",
        "fingertip": _below(g.fingertip_below_grip_site_m),
        "hand_length": cm(g.hand_length_m),
        "hand_width": cm(g.hand_width_m),
        "base_positions": _base_positions(card),
        "base_rotation": "rotated about z in some envs (see the robot card)" if rotated else "not rotated",
        "eef_speed": f"{eef:.2f} m/s",
        "eef_step": f"{eef / 20 * 1000:.0f} mm",
        "yaw_step": f"{s.osc_pose_yaw_rad_per_s / 20:.2f} rad",
        "joint_output_max": f"{s.joint_position_output_max_rad:g} rad",
        "joint_step_ratio": f"{min(s.joint_position_step_ratio):.2f}-{max(s.joint_position_step_ratio):.2f}",
        "wrist_joint": wrist.name,
        "wrist_range": wrist_range,
    }


def fill(text: str, robot: str, escape: Callable[[str], str] = str) -> str:
    """`text` with its blocks kept or dropped for `robot` and every `{{name}}` replaced from its robot card."""
    card = load_robot_card(robot)
    values = facts(card)

    def block(match: re.Match[str]) -> str:
        keep = (card.robot in match.group(2).split(",")) == (match.group(1) == "?")
        return match.group(3) if keep else ""

    def field(match: re.Match[str]) -> str:
        name = match.group(1)
        if name not in values:
            raise EnvCardError(f"unknown placeholder {{{{{name}}}}} in a shipped text; known: {', '.join(sorted(values))}")
        return escape(values[name])

    return _FIELD.sub(field, _BLOCK.sub(block, text))


def fill_json(text: str, robot: str) -> str:
    """`fill` for a JSON document: each replacement is escaped so that it stays inside its string."""
    return fill(text, robot, lambda value: json.dumps(value)[1:-1])


def with_robot_shapes(card: EnvCard, robot: str) -> EnvCard:
    """`card` with the shapes of the robot's own keys (arm joints, gripper joints) taken from the robot card.

    A key the card declares empty (Wipe's gripper keys: its tool has no finger joints) stays empty.
    """
    rcard = load_robot_card(robot)
    keys = []
    for spec in card.obs_keys:
        if spec.key.startswith("robot0_joint_"):
            spec = spec.model_copy(update={"shape": [rcard.arm_dof]})
        elif spec.key.startswith("robot0_gripper_q") and spec.shape != [0]:
            spec = spec.model_copy(update={"shape": [rcard.gripper.qpos_dim]})
        keys.append(spec)
    return card.model_copy(update={"obs_keys": keys})
