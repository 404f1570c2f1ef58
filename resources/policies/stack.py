"""Reference policy: Stack (OSC_POSE, control_freq 20, horizon 500), robot-generic.

Measured: success per robot over seeds 0-49 (Wilson 95% interval) is the README's "Reference policies across
robots" table, by bench/reference_policies.py --robots all; roboscribe://reference/stack/<robot> is this
file with the robot-constants block below rendered from that robot's card.

Phases: reach -> descend -> grasp -> lift -> carry -> lower -> release -> retreat
(-> reach again if cubeA slipped out of the gripper before it was over cubeB).
Strategy: grasp the red cubeA (4 cm) like Lift, gripper yaw turned to the pair of cubeA faces whose finger
axis points away from cubeB (a finger would land on cubeB when the cubes are close), or across a diagonal when
the gripper closed on nothing stays wider than the cube; close until the fingers stop (fingers that leave their
range under a held close: a fixed count of steps, on two faces past their whole close, so that force-limited
servos press); then steer cubeA itself (not the eef) to a point CARRY_DZ above the green cubeB (5 cm), lower it
until its bottom is PLACE_GAP above cubeB's top (centres 0.045 m apart), open, and back off upward.
Success = cubeA off the table, touching cubeB, not grasped.
"""

import numpy as np

ENV = "Stack"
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
EXTRA_OBS = []
PHASE = "reach"

KP_POS = 10.0  # action per metre of position error
KP_ORI = 2.0  # action per radian of orientation error
HOVER = 0.08  # reach this far above cubeA's centre (m)
XY_TOL = 0.01  # xy error to leave reach (m)
Z_TOL = 0.01  # z error to close the gripper (m)
GRASP_TOL = 0.004  # position error to close the gripper: an arm that lags while descending settles first (m)
SETTLE_MAX = 40  # descend steps after which the gripper closes whatever the xy error
BLOCKED_Z_TOL = 0.02  # after SETTLE_MAX steps, close within this z error: a finger of a tilted hand is on the table (m)
YAW_TOL = 0.1  # yaw error to start descending (rad)
CUBE_HALF = 0.02  # cubeA's half size (m)
TABLE_CLEAR = 0.004  # fingertips at least this far above the table when closing (m)
# eef height relative to cubeA's centre when closing: pads at its centre, fingertips off the table
GRASP_DZ = max(PAD_CENTRE_BELOW_SITE_M, FINGERTIP_BELOW_SITE_M + TABLE_CLEAR - CUBE_HALF)
# a gripper that cannot close narrower than the cube grasps it across two opposite edges
DIAGONAL = GAP_CLOSED_M > 2 * CUBE_HALF - 0.005
GRASP_MIN = 4  # close at least this many steps
STOP_FRACTION = 0.25  # the fingers have stopped when they move less than this share of their fastest step
# close at most this many steps. Fingers that leave their range under a held close (CLOSE_LIMIT_STEPS, measured
# on nothing) stop DIAGONAL_SPARE_STEPS before it on a diagonal (a linkage squeezed to within a few steps of that
# limit pops off the corners when eased, and one step more than 45 of a 66-step limit flung seeds 3 and 27's cube
# in a 50-seed run); on two faces they stop on the cube far inside their range, and close
# SQUEEZE_STEPS beyond CLOSE_STEPS: a force-limited position servo presses only as hard as its command has run
# past where the finger stopped (closed CLOSE_STEPS + 1 steps, slow fingers curling round the cube had caught up
# with their command; eased, they pressed at a tenth of their limit and the cube slipped out in the lift)
SQUEEZE_STEPS = 25
DIAGONAL_SPARE_STEPS = 21
if CLOSE_LIMIT_STEPS is None:
    GRASP_MAX = CLOSE_STEPS + 5
elif DIAGONAL:
    GRASP_MAX = min(CLOSE_STEPS + 5, CLOSE_LIMIT_STEPS - DIAGONAL_SPARE_STEPS)
else:
    GRASP_MAX = CLOSE_STEPS + SQUEEZE_STEPS
EASE_STEPS = 1  # such fingers: this many GRIPPER_OPEN steps once closed, then 0 (hold the command where it is)
STACK_DZ = 0.045  # cubeA centre above cubeB centre when stacked: 0.02 + 0.025 (m)
CARRY_DZ = 0.10  # carry cubeA's centre this far above cubeB's centre (m)
CARRY_TOL = 0.006  # xy error of cubeA over cubeB to start lowering (m)
PLACE_GAP = 0.005  # lower cubeA's bottom to this gap above cubeB's top before opening (m)
# steps with the gripper opening before retreating: a slow gripper needs half its full opening time
RELEASE_STEPS = 10 if OPEN_STEPS is None else max(10, min(OPEN_STEPS // 2, 80))
SLIP_DIST = 0.04  # cubeA farther than this from the eef while carrying = lost it (m)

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


def _action(obs, pos_err, psi, grip):
    """P-control on a position error and toward the down-pointing orientation at yaw psi."""
    R = _quat2mat(obs["robot0_eef_quat"])
    Rd = _down(psi)
    ori_err = 0.5 * sum(np.cross(R[:, i], Rd[:, i]) for i in range(3))
    if JAMMED_JOINTS:
        # an arm short of a joint cannot point straight down everywhere: steer only the yaw, let the hand tilt
        ori_err = (ori_err @ R[:, 2]) * R[:, 2]
    pos = np.clip(KP_POS * np.asarray(pos_err), -1, 1)
    rot = np.clip(KP_ORI * ori_err, -1, 1)
    return np.concatenate([pos, rot, [grip]])


def get_action(obs):
    global PHASE
    eef, a, b = obs["robot0_eef_pos"], obs["cubeA_pos"], obs["cubeB_pos"]
    # grasp yaw: one of cubeA's two face-aligned yaws, the one whose finger axis points away from cubeB
    psi0 = (_yaw(obs["cubeA_quat"]) + DIAGONAL * np.pi / 4 + np.pi / 4) % (np.pi / 2) - np.pi / 4
    psi1 = psi0 - np.sign(psi0 + 1e-9) * np.pi / 2
    d = (b - a)[:2] / (np.linalg.norm((b - a)[:2]) + 1e-9)
    psi = min((psi0, psi1), key=lambda p: abs(np.sin(p) * d[0] - np.cos(p) * d[1]))
    gripper_yaw = _yaw(obs["robot0_eef_quat"])

    if PHASE in ("lift", "carry", "lower") and np.linalg.norm(a - eef) > SLIP_DIST:
        PHASE = "reach"

    # reach
    if PHASE == "reach":
        err = a + [0, 0, HOVER] - eef
        yaw_err = abs((psi - gripper_yaw + np.pi / 2) % np.pi - np.pi / 2)
        if np.linalg.norm(err[:2]) < XY_TOL and abs(err[2]) < 0.02 and yaw_err < YAW_TOL:
            PHASE, _s["count"] = "descend", 0
        return _action(obs, err, psi, GRIPPER_OPEN)

    # descend
    if PHASE == "descend":
        err = a + [0, 0, GRASP_DZ] - eef
        _s["count"] += 1
        settled = np.linalg.norm(err) < GRASP_TOL or _s["count"] > SETTLE_MAX
        if abs(err[2]) < Z_TOL and settled or _s["count"] > SETTLE_MAX and abs(err[2]) < BLOCKED_Z_TOL:
            PHASE, _s["count"], _s["grasp_pos"], _s["psi"] = "grasp", 0, eef.copy(), psi
            _s.update(still=0, peak=0.0, held=0, q=np.array(obs["robot0_gripper_qpos"]))
        return _action(obs, err, psi, GRIPPER_OPEN)

    # grasp: close until the fingers stop on cubeA
    if PHASE == "grasp":
        if _closing(obs):
            PHASE = "lift"
        return _action(obs, _s["grasp_pos"] - eef, _s["psi"], GRIPPER_CLOSE)

    # lift: straight up until cubeA clears cubeB
    if PHASE == "lift":
        err = [0, 0, b[2] + CARRY_DZ - a[2]]
        if err[2] < 0.02:
            PHASE = "carry"
        return _action(obs, err, _s["psi"], _holding())

    # carry: steer cubeA (not the eef) above cubeB
    if PHASE == "carry":
        err = b + [0, 0, CARRY_DZ] - a
        if np.linalg.norm(err[:2]) < CARRY_TOL and abs(err[2]) < 0.02:
            PHASE = "lower"
        return _action(obs, err, _s["psi"], _holding())

    # lower
    if PHASE == "lower":
        err = b + [0, 0, STACK_DZ + PLACE_GAP] - a
        if abs(err[2]) < 0.003:
            PHASE, _s["count"] = "release", 0
        return _action(obs, err, _s["psi"], _holding())

    # release
    if PHASE == "release":
        _s["count"] += 1
        if _s["count"] >= RELEASE_STEPS:
            PHASE = "retreat"
        return _action(obs, [0, 0, 0], _s["psi"], GRIPPER_OPEN)

    # retreat
    return _action(obs, [0, 0, 0.5], _s["psi"], GRIPPER_OPEN)
