"""Template: insert a hook frame into a stand, then hang a wrench on the hook by its hole (runs as ToolHang).

Copy, then adapt the lines marked `# TUNE:`. As it stands it is a working ToolHang policy (OSC_POSE, control_freq
20, horizon 1000; the reference, roboscribe://reference/tool_hang, is the same pattern).

Phases: frame reach -> frame descend -> frame grasp -> frame lift -> frame turn -> frame over -> frame insert
-> frame release -> frame back -> tool clear -> tool reach -> tool descend -> tool grasp -> tool lift -> tool over
-> tool lower -> tool tilt -> tool release -> done.
The geometry (scene facts through EXTRA_OBS; all recomputed every step, closed loop):
- servo a held object by its own pose (carry): with R the eef's orientation and R_obj the object's, the eef's
  goal orientation is R_obj_goal R_obj^T R (the object's orientation error applied to the hand, world frame) and
  its position goal is eef + (point_goal - point) for a point of the object (frame_tip_pos, tool_hole_pos), so
  where the object sits in the fingers, and any slip, does not matter. OSC_POSE rotation deltas are
  axis-angle in the base frame (world orientation here), applied on the left;
- the stand: stand_mount_pos is its centre top, not the cavity; the cavity (stand_cavity_pos) is 4.5 cm to +y of
  it, a square tube 1.0 cm across inside its walls (1.2 cm outside) and 15 cm deep, for the frame's 0.75 cm rod:
  bring the tip 1.5 cm over the opening within 2 mm and 0.02 rad upright, then go in slowly (1.5 cm a step
  at most) until the tip is TIP_DEPTH below the opening (assembled: tip within 5 cm of the base plate);
- the frame: frame_pos is its corner, not its centre; its grip box (2.54 cm) is on the rod 3.37 cm below the
  corner. Grasped from above with the fingers across the rod, the hand ends pointing across the frame's plane
  once the rod is vertical, so the arm's direction decides where the hand is: arm away from the robot
  (FRAME_UP below) puts the hand at the stand's +y side pointing -y;
- the hook: frame_hook_axis (u) runs along the arm from its free end (frame_hang_pos) to the corner; a 0.75 cm
  square nub 1.2 cm tall stands on the arm's top at the free end (frame_hook_nub_top_pos is its top face's
  centre), so the hole cannot slide along the arm: it goes down over the nub, flat, and is then tilted;
- the wrench: tool_hole_pos is the hole's centre, 9.35 cm from the grip (tool_pos, the tool's centre; tool x
  runs from the hole to the grip); the ring is 1.94 cm across the flats of its octagon (2.1 cm across its
  corners) and 0.7 cm thick, so it clears the nub by ~0.6 cm all round when centred on it. Carried flat with the
  handle across the arm (tool x along -(u x z)), the hole centred over the nub and the ring lowered to
  RING_CLEAR over the arm, the ring is tilted about w = u x z by TILT around a pivot on the arm's top PIVOT_IN in
  from the hole's centre (hole goal: pivot + R(w, a) (hole0 - pivot), orientation goal R(w, a) R_flat): the side
  over the arm rises, the outer side drops past the free end and under the arm; let go, the wrench swings down
  and hangs on the arm (the check: fingers off the tool, the hole's centre within 0.675 cm of the arm's line and
  5-100% of the way along it from the free end);
- joint limits decide which of these poses are reachable; on the robot this file was tuned on (the one its
  shipped robot-constants block names) it is joint 6's upper limit (3.75 rad; range [-0.0175, 3.7525]). With the arm pointing at the robot (free end at x ~ -0.17) the wrench is grasped so near the
  robot's base that the elbow is folded (joint 4 near -3.0), joint 6 is ~2.7 with the hand straight down and
  reaches 3.75 before the ring is tilted far enough; with the handle along the arm, beyond a free end away from
  the robot, the arm is near full stretch (joint 4 at -0.18, its limit -0.07) and the tilt stalls at ~40 deg.
  Arm away from the robot, handle across it: the tilt is a pitch of the hand back toward the robot that joint 6
  makes going down (~2.5 -> ~0.8 rad). Check robot0_joint_pos against the limits when a tilted pose stalls.
"""

import numpy as np

ENV = "ToolHang"   # TUNE: env
APPLIES_TO = ("ToolHang",)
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
HORIZON = 1000
EXTRA_OBS = ["stand_cavity_pos", "frame_tip_pos", "frame_hang_pos", "frame_hook_axis", "frame_hook_nub_top_pos", "tool_hole_pos"]

KP_POS = 10.0               # action per metre of position error (1.0 = 5 cm step)
KP_ROT = 3.0                # action per radian of orientation error (1.0 = 0.5 rad step)
SLOW = 0.3                  # largest position action for the insertions (1.5 cm a step)
FRAME_GRIP = (0.0, 0.0, -0.0337)   # grip box centre in the frame's corner frame (m): on the rod, below the corner
GRIP_HALF = 0.0127          # half thickness of the frame's grip box (m)
HOVER = 0.08                # TUNE: reach height above a grasp point (m)
LIFT_Z = 1.25               # TUNE: frame corner height while turning it upright (m, world)
TIP_ABOVE = 0.015           # TUNE: tip height above the cavity's opening before going in (m)
TIP_DEPTH = 0.13            # TUNE: tip depth below the opening to go in to (m); assembled: > ~0.105
HOLE_ABOVE_NUB = 0.012      # TUNE: hole centre over the nub's top before lowering the ring (m)
RING_HALF = 0.0035          # half thickness of the tool's ring (m)
ARM_HALF = 0.00375          # half thickness of the hook arm (m)
TOOL_GRASP_DZ = 0.004       # TUNE: grip site above the tool's centre (its grip box's) when closing (m)
RING_CLEAR = 0.002          # TUNE: ring underside over the arm's top before tilting (m)
PIVOT_IN = 0.010            # TUNE: tilt pivot: this far in along the arm from the hole's centre, on the arm's top (m)
TILT = 1.05                 # TUNE: tilt of the ring about the line across the arm before letting go (rad, 60 deg)
TILT_RATE = 0.02            # TUNE: tilt goal's rate (rad per step)
TILT_HOLD = 10              # steps at the full tilt before letting go
CLEAR_Z = 1.25              # TUNE: eef height while turning the hand back down after the frame (m, world)
POS_TOL, ROT_TOL = 0.004, 0.05
LOOSEN_STEPS = 60           # steps in a phase after which its tolerances (those through loosen()) have doubled
GRASP_STEPS = CLOSE_STEPS + 5
RELEASE_STEPS = 15 if OPEN_STEPS is None else max(15, min(OPEN_STEPS + 4, 80))

# the frame upright, as a rotation matrix whose columns are its axes in the world: rod tip-down (frame z up), the hook
# arm pointing away from the robot (frame x, from the arm's free end to the corner, along world -x)
FRAME_UP = np.diag([-1.0, -1.0, 1.0])   # TUNE: the frame upright (np.eye(3): arm toward the robot, see above)

PHASE = "frame reach"
_state = {}


def reset():
    global PHASE
    PHASE = "frame reach"
    _state.clear()
    _state.update(t=0, t0=0)


def quat_to_mat(q):
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def axis_angle(R):
    """Axis-angle vector of rotation matrix R."""
    angle = np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))
    if angle < 1e-6:
        return np.zeros(3)
    if angle > np.pi - 1e-3:
        w, v = np.linalg.eigh((R + R.T) / 2)
        return v[:, np.argmax(w)] * angle
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return v / (2 * np.sin(angle)) * angle


def rotation(axis, angle):
    """Rotation matrix of `angle` about the unit vector `axis` (Rodrigues)."""
    k = np.asarray(axis, dtype=float)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def down_hand(x_axis):
    """Hand orientation pointing straight down with its x axis along the horizontal part of `x_axis`."""
    x = np.array([x_axis[0], x_axis[1], 0.0])
    x /= np.linalg.norm(x)
    z = np.array([0.0, 0.0, -1.0])
    return np.column_stack([x, np.cross(z, x), z])


def action(obs, target_pos, R_goal, grip, limit=1.0, rot_limit=1.0):
    """Servo the eef to target_pos with orientation R_goal (world); limit, rot_limit: largest actions."""
    R = quat_to_mat(obs["robot0_eef_quat"])
    dpos = np.clip(KP_POS * (np.asarray(target_pos) - obs["robot0_eef_pos"]), -limit, limit)
    drot = np.clip(KP_ROT * axis_angle(R_goal @ R.T), -rot_limit, rot_limit)
    return np.concatenate([dpos, drot, [grip]])


def carry(obs, point, point_goal, R_obj, R_obj_goal, grip, limit=1.0, rot_limit=1.0):
    """Move a held object: its `point` to point_goal and its orientation R_obj to R_obj_goal."""
    R = quat_to_mat(obs["robot0_eef_quat"])
    R_goal = R_obj_goal @ R_obj.T @ R
    return action(obs, obs["robot0_eef_pos"] + np.asarray(point_goal) - point, R_goal, grip, limit, rot_limit)


def rot_err(Ra, Rb):
    return np.linalg.norm(axis_angle(Ra @ Rb.T))


def timer():
    return _state["t"] - _state["t0"]


def loosen(tol):
    """A tolerance that doubles every LOOSEN_STEPS steps spent in the phase."""
    return tol * 2 ** (timer() / LOOSEN_STEPS)


def goto(phase):
    global PHASE
    PHASE, _state["t0"] = phase, _state["t"]


def get_action(obs):
    _state["t"] += 1
    eef = obs["robot0_eef_pos"]
    R_eef = quat_to_mat(obs["robot0_eef_quat"])
    R_frame = quat_to_mat(obs["frame_quat"])
    tip, cavity = obs["frame_tip_pos"], obs["stand_cavity_pos"]
    grip_point = obs["frame_pos"] + R_frame @ FRAME_GRIP

    # the frame's grasp: from above, fingers across the rod, hand x along the rod from corner to tip
    if PHASE in ("frame reach", "frame descend", "frame grasp"):
        R_grasp = down_hand(-R_frame[:, 2])
        target = grip_point + [0, 0, GRIP_HALF * 0.3]
        if PHASE == "frame reach":
            above = target + [0, 0, HOVER]
            if np.linalg.norm(above - eef) < 2 * POS_TOL and rot_err(R_grasp, R_eef) < ROT_TOL:
                goto("frame descend")
            return action(obs, above, R_grasp, GRIPPER_OPEN)
        if PHASE == "frame descend":
            if np.linalg.norm(target - eef) < POS_TOL:
                goto("frame grasp")
            return action(obs, target, R_grasp, GRIPPER_OPEN)
        if timer() >= GRASP_STEPS:
            goto("frame lift")
        return action(obs, target, R_grasp, GRIPPER_CLOSE)

    if PHASE == "frame lift":
        corner = obs["frame_pos"]
        goal = np.array([corner[0], corner[1], LIFT_Z])
        if corner[2] > LIFT_Z - 0.1:
            goto("frame turn")
        return carry(obs, corner, goal, R_frame, R_frame, GRIPPER_CLOSE)

    if PHASE == "frame turn":
        # upright, tip over the cavity but high
        goal = cavity + [0, 0, 0.06]
        if rot_err(FRAME_UP, R_frame) < 0.1 and np.linalg.norm((goal - tip)[:2]) < 0.02:
            goto("frame over")
        return carry(obs, tip, goal, R_frame, FRAME_UP, GRIPPER_CLOSE)

    if PHASE == "frame over":
        goal = cavity + [0, 0, TIP_ABOVE]
        if np.linalg.norm(goal - tip) < 0.002 and rot_err(FRAME_UP, R_frame) < 0.02:
            goto("frame insert")
        return carry(obs, tip, goal, R_frame, FRAME_UP, GRIPPER_CLOSE, limit=SLOW)

    if PHASE == "frame insert":
        goal = cavity - [0, 0, TIP_DEPTH + 0.01]
        if cavity[2] - tip[2] > TIP_DEPTH or float(obs["frame_is_assembled"]) > 0.5 and timer() > 60:
            goto("frame release")
        # keep the corner straight over the tip, so the rod stays vertical in the tube
        return carry(obs, tip, goal, R_frame, FRAME_UP, GRIPPER_CLOSE, limit=SLOW)

    if PHASE == "frame release":
        if timer() >= RELEASE_STEPS:
            goto("frame back")
        return action(obs, eef, R_eef, GRIPPER_OPEN)

    if PHASE == "frame back":
        # back away along the approach axis, then up
        back = grip_point - 0.10 * R_eef[:, 2] + [0, 0, 0.05]
        if np.linalg.norm(back - eef) < 0.02:
            goto("tool clear")
        return action(obs, back, R_eef, GRIPPER_OPEN)

    R_tool = quat_to_mat(obs["tool_quat"])
    tool, hole = obs["tool_pos"], obs["tool_hole_pos"]
    hang, nub = obs["frame_hang_pos"], obs["frame_hook_nub_top_pos"]
    u = np.asarray(obs["frame_hook_axis"], dtype=float)      # along the arm, free end -> corner
    u = np.array([u[0], u[1], 0.0]) / np.linalg.norm(u[:2])
    w = np.cross(u, [0.0, 0.0, 1.0])                         # tilt axis: turning about it lifts the arm's side
    # flat, tool x (hole -> grip) across the arm, to -w: the hand stays beside the arm's free end
    R_flat = np.column_stack([-w, np.cross([0.0, 0.0, 1.0], -w), [0.0, 0.0, 1.0]])   # TUNE: handle direction (-w)
    # TUNE: hand x from the grip toward the hole: the wrench spawns at yaw -110 deg, so carrying it to -w turns the
    # wrist's last joint ~20 deg (the other sign, hand x toward the grip, starts that joint near its limit)
    R_grasp = down_hand(-R_tool[:, 0])
    grasp = tool + [0, 0, TOOL_GRASP_DZ]
    if PHASE == "tool clear":
        # rise clear of the frame and turn the hand back to pointing down before going to the tool: turning it on
        # the way, from pointing sideways, stretches the arm out to its elbow's limit short of the tool
        if rot_err(R_grasp, R_eef) < 0.3:
            goto("tool reach")
        return action(obs, [eef[0], eef[1], CLEAR_Z], R_grasp, GRIPPER_OPEN, limit=0.5, rot_limit=0.5)

    if PHASE in ("tool reach", "tool descend", "tool grasp"):
        if PHASE == "tool reach":
            above = grasp + [0, 0, HOVER]
            if np.linalg.norm(above - eef) < 2 * POS_TOL and rot_err(R_grasp, R_eef) < ROT_TOL:
                goto("tool descend")
            return action(obs, above, R_grasp, GRIPPER_OPEN)
        if PHASE == "tool descend":
            if np.linalg.norm(grasp - eef) < POS_TOL:
                goto("tool grasp")
            return action(obs, grasp, R_grasp, GRIPPER_OPEN)
        if timer() >= GRASP_STEPS:
            goto("tool lift")
        return action(obs, grasp, R_grasp, GRIPPER_CLOSE)

    if PHASE == "tool lift":
        goal = np.array([hole[0], hole[1], nub[2] + 0.06])
        if hole[2] > nub[2] + 0.03:
            goto("tool over")
        return carry(obs, hole, goal, R_tool, R_tool, GRIPPER_CLOSE)

    if PHASE == "tool over":
        goal = nub + [0, 0, HOLE_ABOVE_NUB + RING_HALF]
        # the servo (proportional only) can settle a few mm off under the wrench's weight: the tolerances grow with
        # the time spent here; "tool lower" centres the hole over the nub again on the way down
        if (np.linalg.norm((goal - hole)[:2]) < loosen(0.003) and abs(goal[2] - hole[2]) < loosen(0.006)
                and rot_err(R_flat, R_tool) < loosen(0.03)):
            goto("tool lower")
        return carry(obs, hole, goal, R_tool, R_flat, GRIPPER_CLOSE)

    if PHASE == "tool lower":
        goal = np.array([nub[0], nub[1], hang[2] + ARM_HALF + RING_HALF + RING_CLEAR])
        if np.linalg.norm(goal - hole) < loosen(0.002):
            goto("tool tilt")
            _state["hole0"] = hole.copy()
            _state["pivot"] = hole + PIVOT_IN * u - (RING_HALF + RING_CLEAR) * np.array([0, 0, 1.0])
        return carry(obs, hole, goal, R_tool, R_flat, GRIPPER_CLOSE, limit=SLOW)

    if PHASE == "tool tilt":
        # turn the ring about the line across the arm through the pivot under its inner edge on the arm: the side
        # over the arm rises, the outer side drops past the free end and under the arm
        a = min(TILT, TILT_RATE * timer())
        Rw = rotation(w, a)
        pivot = _state["pivot"]
        goal = pivot + Rw @ (_state["hole0"] - pivot)
        if timer() > TILT / TILT_RATE + TILT_HOLD:
            goto("tool release")
        return carry(obs, hole, goal, R_tool, Rw @ R_flat, GRIPPER_CLOSE, limit=SLOW, rot_limit=0.3)

    if PHASE == "tool release":
        if timer() >= RELEASE_STEPS:
            goto("done")
        return action(obs, eef, R_eef, GRIPPER_OPEN)

    # done: back away along the approach axis
    return action(obs, eef - 0.08 * R_eef[:, 2], R_eef, GRIPPER_OPEN, limit=0.3)
