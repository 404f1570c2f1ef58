"""Template: reach above an object, descend, close, wait, lift (runs as Lift).

Copy, then adapt the lines marked `# TUNE:`. As it stands it is a working Lift policy (OSC_POSE,
control_freq 20, horizon 300): 50/50 seeds 0-49, mean 51 steps, like the tuned reference
roboscribe://reference/lift.
The same reach/descend/grasp/lift blocks start every pick task (Stack, PickPlace*): see
place_on_target.py for the carry/place half.

Phases: reach -> descend -> grasp -> lift (-> reach again if the object slipped).
The math, all recomputed every step from the current obs (closed loop):
- position: action[0:3] = clip(KP_POS * (target - eef_pos), -1, 1); 1.0 asks for a 5 cm step, so a
  gain of 10 saturates beyond 10 cm of error and slows down smoothly near the target;
- orientation: the goal frame for a gripper pointing straight down with yaw psi is
  R_goal = [[cos psi, sin psi, 0], [sin psi, -cos psi, 0], [0, 0, -1]] (psi = 0 is the reset pose);
  with R from robot0_eef_quat (x, y, z, w), the error 0.5 * sum_i cross(R[:, i], R_goal[:, i]) is an
  axis-angle-like vector in the base (= world) frame; action[3:6] = clip(KP_ORI * error, -1, 1);
- yaw: object yaw = atan2(2(w z + x y), 1 - 2(y^2 + z^2)) from its (x, y, z, w) quaternion; the
  fingers close along the eef's local y axis (FINGER_AXIS_IN_HAND), so psi = object yaw puts them on the object's
  +-y faces; fold psi by the object's symmetry (a cube: pi/2, a box: pi) to the turn nearest zero;
- gripper: action[6] = GRIPPER_OPEN / GRIPPER_CLOSE (robot-constants block); close until the fingers
  stop (at most GRASP_MAX steps), then lift; fingers that leave their range under a held close are eased.
"""

import numpy as np

ENV = "Lift"  # TUNE: env
APPLIES_TO = ("Lift", "Stack", "PickPlaceCan", "PickPlaceMilk", "PickPlaceBread", "PickPlaceCereal")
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
OBJ = "cube"  # TUNE: obs prefix of the object to pick (<OBJ>_pos, <OBJ>_quat)

KP_POS = 10.0  # TUNE: action per metre of position error (5-15 works)
KP_ORI = 2.0  # TUNE: action per radian of orientation error
YAW_PERIOD = np.pi / 2  # TUNE: object symmetry about z: pi/2 cube, pi box, None = ignore yaw (a can)
HOVER = 0.08  # TUNE: reach this far above the object's origin before descending (m)
GRASP_DZ = 0.0  # TUNE: eef height above the object's origin when closing; keep the object's top below
#   PALM_ABOVE_SITE_M above the eef, or the hand lands on it (m)
XY_TOL = 0.01  # TUNE: xy error to leave reach (m)
Z_TOL = 0.01  # TUNE: z error to close (m)
YAW_TOL = 0.1  # yaw error to start descending (rad)
GRASP_MIN = 4  # close at least this many steps
STOP_FRACTION = 0.25  # the fingers have stopped when they move less than this share of their fastest step
# close at most this many steps, and before fingers that leave their range under a held close do so
GRASP_MAX = CLOSE_STEPS + 5 if CLOSE_LIMIT_STEPS is None else min(CLOSE_STEPS + 5, CLOSE_LIMIT_STEPS - 5)
EASE_STEPS = 1  # such fingers: this many GRIPPER_OPEN steps once closed, then 0 (hold the command where it is)
LIFT_HEIGHT = 0.15  # TUNE: lift target above the grasp point (m)
SLIP_DIST = 0.03  # object moved this far from where it sat in the gripper = lost it, reach again (m)

PHASE = "reach"
_s = {}


def reset():
    global PHASE
    PHASE = "reach"
    _s.clear()
    _s.update(count=0, grasp_pos=None, rel=None, psi=0.0, still=0, q=None, peak=0.0, held=0)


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


def quat_to_mat(q):
    """Rotation matrix of a robosuite (x, y, z, w) quaternion."""
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def yaw_of(q):
    """Yaw (rotation about world z) of an (x, y, z, w) quaternion."""
    x, y, z, w = q
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def wrap(a, period):
    """a folded into [-period/2, period/2)."""
    return (a + period / 2) % period - period / 2


def action(obs, target, psi, grip):
    """7-d OSC_POSE action: P-control toward target, gripper pointing down at yaw psi."""
    R = quat_to_mat(obs["robot0_eef_quat"])
    c, s = np.cos(psi), np.sin(psi)
    R_goal = np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])
    ori_err = 0.5 * sum(np.cross(R[:, i], R_goal[:, i]) for i in range(3))
    pos = np.clip(KP_POS * (np.asarray(target) - obs["robot0_eef_pos"]), -1, 1)
    rot = np.clip(KP_ORI * ori_err, -1, 1)
    return np.concatenate([pos, rot, [grip]])


def get_action(obs):
    global PHASE
    eef, obj = obs["robot0_eef_pos"], obs[OBJ + "_pos"]
    psi = 0.0 if YAW_PERIOD is None else wrap(yaw_of(obs[OBJ + "_quat"]), YAW_PERIOD)

    if PHASE == "lift" and np.linalg.norm(obj - eef - _s["rel"]) > SLIP_DIST:
        PHASE = "reach"

    # reach: above the object, turned to its faces
    if PHASE == "reach":
        target = obj + [0, 0, HOVER]
        yaw_err = 0.0 if YAW_PERIOD is None else abs(wrap(psi - yaw_of(obs["robot0_eef_quat"]), YAW_PERIOD))
        if np.linalg.norm((target - eef)[:2]) < XY_TOL and abs(target[2] - eef[2]) < 0.02 and yaw_err < YAW_TOL:
            PHASE = "descend"
        return action(obs, target, psi, GRIPPER_OPEN)

    # descend: straight down onto the grasp height, gripper open
    if PHASE == "descend":
        target = obj + [0, 0, GRASP_DZ]
        if abs(target[2] - eef[2]) < Z_TOL:
            PHASE, _s["count"] = "grasp", 0
            _s["grasp_pos"], _s["rel"], _s["psi"] = eef.copy(), obj - eef, psi
            _s.update(still=0, peak=0.0, held=0, q=np.array(obs["robot0_gripper_qpos"]))
        return action(obs, target, psi, GRIPPER_OPEN)

    # grasp: hold still and close until the fingers stop
    if PHASE == "grasp":
        if _closing(obs):
            PHASE = "lift"
        return action(obs, _s["grasp_pos"], _s["psi"], GRIPPER_CLOSE)

    # lift: straight up, still closing
    return action(obs, _s["grasp_pos"] + [0, 0, LIFT_HEIGHT], _s["psi"], _holding())
