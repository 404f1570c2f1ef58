"""Reference policy: Lift (OSC_POSE, control_freq 20, horizon 300), robot-generic.

Measured: success per robot over seeds 0-49 (Wilson 95% interval) is the README's "Reference policies across
robots" table, by bench/reference_policies.py --robots all; roboscribe://reference/lift/<robot> is this
file with the robot-constants block below rendered from that robot's card.

Phases: reach -> descend -> grasp -> lift (-> reach again if the cube slipped).
Strategy: proportional control of the eef position toward a point above the cube, gripper pointing straight
down with its yaw turned to the nearest cube face (cube yaw mod 90 deg), or across the cube's diagonal when the
gripper closed on nothing stays wider than the cube (it could never squeeze two faces), descend until the finger
pads are at the cube centre (fingertips kept off the table), close until the fingers stop, then lift the cube
LIFT_HEIGHT above where it was grasped. Success is the cube centre 4 cm above the table top.
"""

import numpy as np

ENV = "Lift"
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
HORIZON = 300
EXTRA_OBS = []
PHASE = "reach"

KP_POS = 10.0  # action per metre of position error (1.0 = 5 cm goal step)
KP_ORI = 2.0  # action per radian of orientation error (1.0 = 0.5 rad goal step)
HOVER = 0.08  # reach this far above the cube centre before descending (m)
CUBE_HALF = 0.02  # smallest half size of the cube (m)
TABLE_CLEAR = 0.004  # fingertips at least this far above the table when closing (m)
# eef height relative to the cube centre when closing: pads at the cube centre, fingertips off the table
GRASP_DZ = max(PAD_CENTRE_BELOW_SITE_M, FINGERTIP_BELOW_SITE_M + TABLE_CLEAR - CUBE_HALF)
# a gripper that cannot close narrower than the cube grasps it across two opposite edges
DIAGONAL = GAP_CLOSED_M > 2 * CUBE_HALF - 0.005
XY_TOL = 0.01  # xy error to leave reach (m)
Z_TOL = 0.01  # z error to close the gripper (m)
GRASP_TOL = 0.004  # position error to close the gripper: an arm that lags while descending settles first (m)
SETTLE_MAX = 40  # descend steps after which the gripper closes whatever the xy error
BLOCKED_Z_TOL = 0.02  # after SETTLE_MAX steps, close within this z error: a finger of a tilted hand is on the table (m)
YAW_TOL = 0.1  # yaw error to start descending (rad)
GRASP_MIN = 4  # close at least this many steps
STOP_FRACTION = 0.25  # the fingers have stopped when they move less than this share of their fastest step
# close at most this many steps, and well before fingers that leave their range under a held close do so
# (a diagonal grasp squeezed by a linkage to within a few steps of that limit pops off the corners when eased)
LIMIT_MARGIN = 20 if DIAGONAL else 5
GRASP_MAX = CLOSE_STEPS + 5 if CLOSE_LIMIT_STEPS is None else min(CLOSE_STEPS + 5, CLOSE_LIMIT_STEPS - LIMIT_MARGIN)
EASE_STEPS = 1  # such fingers: this many GRIPPER_OPEN steps once closed, then 0 (hold the command where it is)
LIFT_HEIGHT = 0.15  # lift target above the grasp point (m)
SLIP_DIST = 0.04  # cube farther than this from the eef while lifting = lost it (m)

_s = {}


def reset():
    global PHASE
    PHASE = "reach"
    _s.clear()
    _s.update(count=0, grasp_pos=None, psi=0.0, still=0, q=None, peak=0.0, held=0)


def _closing(obs):
    """One step of the close; True once the fingers have stopped on the object (or GRASP_MAX ran out)."""
    q = np.array(obs["robot0_gripper_qpos"])
    dq = np.abs(q - _s["q"]).max()
    _s["q"], _s["count"], _s["peak"] = q, _s["count"] + 1, max(_s["peak"], dq)
    _s["still"] = _s["still"] + 1 if dq < STOP_FRACTION * _s["peak"] else 0
    # fingers that leave their range under a held close (linkages) creep as they tighten: give them their time
    stopped = CLOSE_LIMIT_STEPS is None and _s["count"] >= GRASP_MIN and _s["still"] >= 2
    return _s["count"] >= GRASP_MAX or stopped


def _holding():
    """The gripper command while holding: fingers that leave their range under a held close are eased off."""
    if CLOSE_LIMIT_STEPS is None:
        return GRIPPER_CLOSE
    _s["held"] += 1
    return GRIPPER_OPEN if _s["held"] <= EASE_STEPS else 0.0


def _quat2mat(q):
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def _yaw(q):
    x, y, z, w = q
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def _down(psi):
    """Gripper pointing down, eef x axis at yaw psi; the fingers close along the eef y axis."""
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])


def _action(obs, target, psi, grip):
    """P-control toward target position and the down-pointing orientation at yaw psi."""
    R = _quat2mat(obs["robot0_eef_quat"])
    Rd = _down(psi)
    ori_err = 0.5 * sum(np.cross(R[:, i], Rd[:, i]) for i in range(3))
    if JAMMED_JOINTS:
        # an arm short of a joint cannot point straight down everywhere: steer only the yaw, let the hand tilt
        ori_err = (ori_err @ R[:, 2]) * R[:, 2]
    pos = np.clip(KP_POS * (target - obs["robot0_eef_pos"]), -1, 1)
    rot = np.clip(KP_ORI * ori_err, -1, 1)
    return np.concatenate([pos, rot, [grip]])


def get_action(obs):
    global PHASE
    eef, cube = obs["robot0_eef_pos"], obs["cube_pos"]
    # nearest cube face: cube yaw folded into [-45, 45) deg
    psi = (_yaw(obs["cube_quat"]) + DIAGONAL * np.pi / 4 + np.pi / 4) % (np.pi / 2) - np.pi / 4
    gripper_yaw = _yaw(obs["robot0_eef_quat"])

    # reach
    if PHASE == "reach":
        target = cube + [0, 0, HOVER]
        yaw_err = abs((psi - gripper_yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4)
        if np.linalg.norm((target - eef)[:2]) < XY_TOL and abs(target[2] - eef[2]) < 0.02 and yaw_err < YAW_TOL:
            PHASE, _s["count"] = "descend", 0
        return _action(obs, target, psi, GRIPPER_OPEN)

    # descend
    if PHASE == "descend":
        target = cube + [0, 0, GRASP_DZ]
        _s["count"] += 1
        settled = np.linalg.norm((target - eef)) < GRASP_TOL or _s["count"] > SETTLE_MAX
        if abs(target[2] - eef[2]) < Z_TOL and settled or _s["count"] > SETTLE_MAX and abs(target[2] - eef[2]) < BLOCKED_Z_TOL:
            PHASE, _s["count"], _s["grasp_pos"], _s["psi"] = "grasp", 0, eef.copy(), psi
            _s.update(still=0, peak=0.0, held=0, q=np.array(obs["robot0_gripper_qpos"]))
        return _action(obs, target, psi, GRIPPER_OPEN)

    # grasp: close until the fingers stop on the cube
    if PHASE == "grasp":
        if _closing(obs):
            PHASE = "lift"
        return _action(obs, _s["grasp_pos"], _s["psi"], GRIPPER_CLOSE)

    # lift
    if np.linalg.norm(cube - eef) > SLIP_DIST:
        PHASE = "reach"
        return _action(obs, eef + [0, 0, 0.05], psi, GRIPPER_OPEN)
    return _action(obs, _s["grasp_pos"] + [0, 0, LIFT_HEIGHT], _s["psi"], _holding())
