"""Reference policy: Door (OSC_POSE, control_freq 20, horizon 500), robot-generic.

Measured: success per robot over seeds 0-49 (Wilson 95% interval) is the README's "Reference policies across
robots" table, by bench/reference_policies.py --robots all; roboscribe://reference/door/<robot> is this
file with the robot-constants block below rendered from that robot's card.

Phases: approach -> insert -> grasp -> turn_latch -> pull -> done (a pushing hand: no grasp).
Strategy: the handle is a horizontal bar on a latch that turns about door_latch_axis (the door's normal,
pointing into the door) through door_latch_pos (a scene fact added for this policy). handle_qpos is the
latch angle (> 0: the bar's free end down), hinge_qpos the door's angle about door_hinge_axis (0..0.4,
opening toward the robot). The latch holds the door shut until |handle_qpos| > ~1.25 rad, either way
(measured: latch held at 1.2, the door stops at 0.1; at 1.3 it swings free); success is hinge_qpos > 0.3.
The gripper points into the door along the latch axis with its fingers closing vertically across the
bar (pointing down, the hand would hit the door), so turning the latch is a roll of the wrist: it turns
the way that leaves the wrist's last joint room. Pads that cannot close on the bar (closed gap above its 4 cm
height: PUSH) stand beside it instead, open, fingers along it, and push it round with the inner finger's side
(which the bar cannot spread), then pull the door by the friction of that push. Every step the goal frame is rebuilt
from the live latch axis and bar direction (so it follows the handle and the door), turned a little further
about the latch axis, the grasp point carried along the same arc; once the latch is open, the grasp point
and frame are carried along the door's arc about the hinge while the latch is held turned.
An arm without a redundant joint (6) points its hand PITCH down from the latch axis throughout, so its wrist
stays clear of the singular pose a level hand drove it into.
"""

import numpy as np

ENV = "Door"
# --- robot constants: from roboscribe://robots/Panda (another robot's file: roboscribe://reference/<name>/<robot>) ---
ROBOT = "Panda"                          # robosuite robot (the env is made with it)
GRIPPER = "PandaGripper"                 # its default gripper
GRIPPER_OPEN = -1.0                      # gripper action that opens the pads
GRIPPER_CLOSE = 1.0                      # gripper action that closes them
CLOSE_STEPS = 13                         # steps of GRIPPER_CLOSE from open to closed on nothing
OPEN_STEPS = 14                          # steps of GRIPPER_OPEN from closed back open (None: it does not reopen)
CLOSE_LIMIT_STEPS = None                 # steps of GRIPPER_CLOSE on nothing after which a finger joint leaves its range (None: never)
GAP_OPEN_M = 0.079                       # pad-to-pad gap when open (m)
GAP_CLOSED_M = 0.0                       # pad-to-pad gap closed on nothing (m)
PAD_CENTRE_BELOW_SITE_M = -0.004         # pad centre below robot0_eef_pos along the approach axis (m; negative = above)
PAD_SPAN_BELOW_SITE_M = (-0.012, 0.004)  # [top, bottom] of the pads below robot0_eef_pos (m)
FINGERTIP_BELOW_SITE_M = 0.009           # lowest point of the open fingers below robot0_eef_pos (m)
PALM_ABOVE_SITE_M = 0.031                # underside of the hand above robot0_eef_pos (m)
FINGER_AXIS_IN_HAND = (0.0, -1.0, 0.0)   # axis the pads close along, in the robot0_eef_quat frame
ARM_DOF = 7                              # arm joints (robot0_joint_pos has this many)
JAMMED_JOINTS = ()                       # arm joints that barely move when commanded (the arm reaches less than its limits suggest)
LAST_JOINT_RANGE_RAD = (-2.9, 2.9)       # limits of the wrist's last joint (rad; None: continuous)
LAST_JOINT_YAW_SIGN = -1                 # which way the wrist's last joint turns as the hand's yaw grows (pointing down; -1: against it)
PAD_SPAN_ACROSS_M = (-0.008, 0.008)      # [low, high] of the open pads across the finger and approach axes (the hand's +-x) from robot0_eef_pos (m)
# --- end robot constants ---
CONTROLLER = "OSC_POSE"
HORIZON = 500
EXTRA_OBS = ["door_hinge_pos", "door_hinge_axis", "door_latch_axis", "door_latch_pos"]

KP_POS = 10.0        # action per metre of position error (1.0 = 5 cm step)
KP_ROT = 3.0         # action per radian of orientation error (1.0 = 0.5 rad step)
GRASP_R = 0.125      # grasp the bar this far from the latch pivot: at the handle site, 2.5 cm from the free end
                     # (the spring needs 20% less force there than at 0.10 m, where force-limited fingers slipped)
FINGERTIP_CLEAR = 0.01  # fingertips at least this far off the door (m)
# the bar's section: across it in the door's plane, along the latch axis (m; robosuite's door_lock.xml)
BAR_HEIGHT, BAR_DEPTH = 0.04, 0.03
# pads that stay apart by more than the bar's height cannot squeeze it: such a hand, open, its fingers along
# the bar and beside it, turns the latch by pushing the bar's face with the side of its inner finger (which the
# bar cannot spread) and pulls the door by the friction of that push; it skips the grasp (closing such a
# linkage on nothing strained it until it came apart under the push: 34/50 closed, 49/50 open)
PUSH = GAP_CLOSED_M > BAR_HEIGHT - 0.003
PUSH_R = 0.10         # pushing: the inner finger presses the bar this far from the pivot (the site GAP_OPEN_M / 2 out)
PUSH_CLEAR = 0.015    # pushing: the grip site this far from the bar's face before the turn presses it (m)
# the site trails the bar's centre by this angle about the latch axis: a pushing turn leads by it as well
PUSH_LEAD = np.arctan2(BAR_HEIGHT / 2 + PUSH_CLEAR, PUSH_R + GAP_OPEN_M / 2) if PUSH else 0.0
BACKOFF = 0.08       # pre-grasp distance out from the bar along the latch axis (m)
POS_TOL, ROT_TOL = 0.008, 0.05
GRASP_MIN = 4  # close at least this many steps
STOP_FRACTION = 0.25  # the fingers have stopped when they move less than this share of their fastest step
# close at most this many steps, and before fingers that leave their range under a held close do so
GRASP_MAX = CLOSE_STEPS + 5 if CLOSE_LIMIT_STEPS is None else min(CLOSE_STEPS + 5, CLOSE_LIMIT_STEPS - 5)
EASE_STEPS = 1  # such fingers: this many GRIPPER_OPEN steps once closed, then 0 (hold the command where it is)
LATCH_STEP = 0.25    # turn the latch target this far ahead of handle_qpos each step (rad)
LATCH_OPEN = 1.35    # |handle_qpos| at which the latch has cleared the frame (it catches below ~1.25)
LATCH_HOLD = 1.55    # drive |handle_qpos| toward this while pulling (joint limit 1.57; with 1.45 a weak grip
                     # let it sag below ~1.25 and the latch caught the frame at hinge 0.13)
HINGE_STEP = 0.12    # carry the grasp point this far ahead along the door's arc each step (rad)
# an arm without a redundant joint (6) whose shoulder, elbow and first wrist axes are all horizontal, pointing
# its hand level along the latch axis, drove its middle wrist joint to -pi (first and last wrist axes parallel:
# the smallest singular value of d(eef pose)/d(joints) 0.000 from step 30) and stalled 2.7 cm short of the bar
# (14/50); its hand points this far down from the latch axis (rad, about the horizontal across the door) in every
# phase, so the last wrist axis cannot line up with a horizontal one: 50/50 (pointing up 36/50). A 7-joint arm
# keeps it level (a 7-joint pushing hand pitched down: 7/50, its fingertips on the bar's top turned the latch
# during the insert)
PITCH = -0.3 if ARM_DOF < 7 else 0.0

PHASE = "approach"
_state = {}


def reset():
    global PHASE
    PHASE = "approach"
    _state.clear()
    _state.update(t=0, count=0, still=0, q=None, peak=0.0, held=0)


def _closing(obs):
    """One step of the close; True once the fingers have stopped on the object (or GRASP_MAX ran out)."""
    q = np.array(obs["robot0_gripper_qpos"])
    dq = np.abs(q - _state["q"]).max()
    _state["q"], _state["count"], _state["peak"] = q, _state["count"] + 1, max(_state["peak"], dq)
    _state["still"] = _state["still"] + 1 if dq < STOP_FRACTION * _state["peak"] else 0
    # fingers that leave their range under a held close (linkages) creep as they tighten: give them their time
    stopped = CLOSE_LIMIT_STEPS is None and _state["count"] >= GRASP_MIN and _state["still"] >= 2
    return _state["count"] >= GRASP_MAX or stopped


def _holding():
    """The gripper command while holding: fingers that leave their range under a held close are eased off."""
    if CLOSE_LIMIT_STEPS is None:
        return GRIPPER_CLOSE
    _state["held"] += 1
    return GRIPPER_OPEN if _state["held"] <= EASE_STEPS else 0.0


def quat_to_mat(q):
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def rot(axis, angle):
    """Rotation matrix of `angle` about unit vector `axis` (Rodrigues)."""
    k = np.asarray(axis) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def axis_angle(R):
    """Axis-angle vector of rotation matrix R (angles below pi)."""
    angle = np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))
    if angle < 1e-6:
        return np.zeros(3)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return v / (2 * np.sin(angle)) * angle


def pitched(R_goal, n):
    """R_goal with the hand's axis pitched PITCH about the horizontal across the door (negative: down)."""
    if PITCH == 0.0:
        return R_goal
    return rot(np.cross(n, [0.0, 0.0, 1.0]), PITCH) @ R_goal


def action(obs, target_pos, R_goal, grip):
    R_goal = pitched(R_goal, obs["door_latch_axis"])
    R = quat_to_mat(obs["robot0_eef_quat"])
    dpos = KP_POS * (np.asarray(target_pos) - obs["robot0_eef_pos"])
    drot = KP_ROT * axis_angle(R_goal @ R.T)   # world-frame rotation taking current to goal
    return np.concatenate([np.clip(dpos, -1, 1), np.clip(drot, -1, 1), [grip]])


def handle_frame(obs):
    """Grasp point and gripper frame on the bar as it is now: z into the door, fingers across the bar."""
    n, pivot = obs["door_latch_axis"], obs["door_latch_pos"]
    d = obs["handle_pos"] - pivot
    d_n = (d @ n) * n                   # the bar stands out from the door along -n
    b = (d - d_n) / np.linalg.norm(d - d_n)   # bar direction, pivot -> free end
    # the grip site goes this far into the door past the bar, so the pads' centre closes on it, the fingertips
    # kept FINGERTIP_CLEAR off the door
    depth = min(-PAD_CENTRE_BELOW_SITE_M, abs(d @ n) - FINGERTIP_BELOW_SITE_M - FINGERTIP_CLEAR)
    c = np.cross(n, b)                  # across the bar; turning by +a about n moves it toward +c
    grasp = pivot + d_n + GRASP_R * b + depth * n
    R_bar = np.column_stack([b, c, n])
    if PUSH:
        # beside the bar on the side it turns away from, fingers along it, the site level with its centre
        # and deep enough that the fingers' side covers the bar's whole depth
        grasp = (pivot + d_n + (PUSH_R + GAP_OPEN_M / 2) * b - _state["dir"] * (BAR_HEIGHT / 2 + PUSH_CLEAR) * c
                 + min(BAR_DEPTH, abs(d @ n) - FINGERTIP_BELOW_SITE_M - FINGERTIP_CLEAR) * n)
        R_bar = np.column_stack([-c, b, n])
    # the gripper is symmetric under a half turn about its axis: take the nearer of the two frames
    R = quat_to_mat(obs["robot0_eef_quat"])
    flipped = R_bar @ np.diag([-1.0, -1.0, 1.0])
    if np.trace(flipped @ R.T) > np.trace(R_bar @ R.T):
        R_bar = flipped
    return grasp, R_bar, n, pivot


def turned(point, R_goal, pivot, n, angle):
    """Carry a target point and frame `angle` further about the latch axis."""
    Rn = rot(n, angle)
    return pivot + Rn @ (point - pivot), Rn @ R_goal


def get_action(obs):
    global PHASE
    _state["t"] += 1
    eef = obs["robot0_eef_pos"]
    q_latch, q_hinge = float(obs["handle_qpos"]), float(obs["hinge_qpos"])
    if "dir" not in _state:
        # the latch opens turned either way; turning by +a about the latch axis (the eef's own z) turns
        # the last joint by about +a, so turn away from the end of its range it is nearer to
        _state["dir"] = -1.0 if obs["robot0_joint_pos"][ARM_DOF - 1] > 0 else 1.0
    grasp, R_bar, n, pivot = handle_frame(obs)
    R = quat_to_mat(obs["robot0_eef_quat"])
    rot_err = np.linalg.norm(axis_angle(pitched(R_bar, n) @ R.T))

    # approach: in front of the bar, gripper aligned
    if PHASE == "approach":
        target = grasp - BACKOFF * n
        if np.linalg.norm(target - eef) < 2 * POS_TOL and rot_err < ROT_TOL:
            PHASE = "insert"
        return action(obs, target, R_bar, GRIPPER_OPEN)

    # insert: move in along the latch axis until the bar is between the fingers
    if PHASE == "insert":
        if np.linalg.norm(grasp - eef) < POS_TOL and PUSH:
            PHASE = "turn_latch"
        elif np.linalg.norm(grasp - eef) < POS_TOL:
            PHASE, _state["t0"] = "grasp", _state["t"]
            _state.update(count=0, still=0, peak=0.0, held=0, q=np.array(obs["robot0_gripper_qpos"]))
        return action(obs, grasp, R_bar, GRIPPER_OPEN)

    # grasp: close in place
    if PHASE == "grasp":
        if _closing(obs):
            PHASE = "turn_latch"
            if not PUSH:  # (a pushing hand chose its side before the approach)
                _state["dir"] = -1.0 if obs["robot0_joint_pos"][ARM_DOF - 1] > 0 else 1.0
        return action(obs, grasp, R_bar, GRIPPER_CLOSE)

    # turn_latch: roll the wrist about the latch axis, the grasp point riding the bar's arc
    if PHASE == "turn_latch":
        if _state["dir"] * q_latch > LATCH_OPEN:
            PHASE = "pull"
        target, R_goal = turned(grasp, R_bar, pivot, n, _state["dir"] * (LATCH_STEP + PUSH_LEAD))
        return action(obs, target, R_goal, GRIPPER_OPEN if PUSH else _holding())

    # pull: keep the latch turned, carry the grasp point along the door's arc about the hinge
    hold = np.clip(_state["dir"] * LATCH_HOLD - q_latch, -LATCH_STEP, LATCH_STEP)
    target, R_goal = turned(grasp, R_bar, pivot, n, hold + _state["dir"] * PUSH_LEAD)
    # a pushing hand pulls by friction, briskly (closed-hand push, seeds 0-13: 0.5x 4/14, 1.5x 11/14, 2x 9/14)
    Rh = rot(obs["door_hinge_axis"], 1.5 * HINGE_STEP if PUSH else HINGE_STEP)
    hinge = obs["door_hinge_pos"]
    target, R_goal = hinge + Rh @ (target - hinge), Rh @ R_goal
    if q_hinge > 0.3:
        PHASE = "done"
    return action(obs, target, R_goal, GRIPPER_OPEN if PUSH else _holding())
