"""Template: grasp an object, carry it above a target, lower, release, retreat (runs as Stack).

Copy, then adapt the lines marked `# TUNE:`. As it stands it is a working Stack policy (OSC_POSE,
control_freq 20, horizon 500; the tuned reference, roboscribe://reference/stack, measured 50/50 seeds).
For PickPlace<Obj>: OBJ = "Can" (or Milk, Bread, Cereal), TARGET = "target_bin_pos" (a scene fact, so
EXTRA_OBS = [TARGET]), PLACE_DZ = 0.02 (floor) + the object's origin height above its bottom + 0.02
(drop gap), CARRY_DZ = 0.20-0.24 (the bin walls are 10 cm tall), CARRY_TOL = PLACE_TOL = 0.01; each
object's grasp height and yaw are in the constraints' PickPlace section ("Grasp heights", roboscribe://constraints),
the arm's reach over bin2 in the robot card's task points (inspect_env), and the tuned policies in
roboscribe://reference/pick_place_<object> (with its reach limit, TARGET_SHIFT).
Set up that way for the can (YAW_PERIOD None, GRASP_DZ 0.015, PLACE_DZ 0.08, CARRY_DZ 0.20, TARGET_SHIFT
[-0.045, -0.06, 0]) it placed the can on 5/5 seeds (0-4); as Stack it stacked 50/50 (seeds 0-49).

Phases: reach -> descend -> grasp -> lift -> carry -> lower -> release -> retreat
(-> reach again if the object slipped out of the gripper before it was placed).
The pattern, all recomputed every step from the current obs (closed loop):
- grasp as in reach_grasp_lift.py, and remember where the object sits in the closed gripper (obj - eef, in
  the hand's frame; it moved farther than SLIP_DIST from there = slipped);
- once lifted, steer the OBJECT, not the eef: the position action is KP_POS * (object target - obj_pos),
  which is the same as moving the eef by that error while the grip holds, and it absorbs where in the
  fingers the object ended up;
- carry at CARRY_DZ above the target until the object is within CARRY_TOL of it in xy, then lower it
  to PLACE_DZ above the target (bottom just clear of the surface), open for RELEASE_STEPS, go up; an arm
  that stalls short of the target carrying (at its reach it cannot point the hand down there) lets the hand
  tilt from then to the end, and one that stalls lowering opens there if within STALL_DROP of PLACE_DZ;
- with the object symmetric under quarter turns, of the yaws that close on a pair of faces take the one
  whose finger axis is most perpendicular to the direction of the target: a finger that opens toward a
  nearby target (Stack: cubeB next to cubeA) lands on it.
"""

import numpy as np

ENV = "Stack"  # TUNE: env
APPLIES_TO = ("Stack", "PickPlaceCan", "PickPlaceMilk", "PickPlaceBread", "PickPlaceCereal")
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
OBJ = "cubeA"  # TUNE: obs prefix of the object to move (<OBJ>_pos, <OBJ>_quat)
TARGET = "cubeB_pos"  # TUNE: obs key or scene fact of the place target
EXTRA_OBS = []  # TUNE: list TARGET here when it is a scene fact
TARGET_SHIFT = np.zeros(3)  # TUNE: aim this far from TARGET (PickPlaceCan: [-0.045, -0.06, 0]: its quadrant's
#   centre is ~0.87 m from the robot base at carry height, beyond a 7-joint arm's reach pointing down) (m)

KP_POS = 10.0  # TUNE: action per metre of position error (1.0 = 5 cm goal step)
KP_ORI = 2.0  # TUNE: action per radian of orientation error (1.0 = 0.5 rad goal step)
YAW_PERIOD = np.pi / 2  # TUNE: object symmetry about z: pi/2 cube, pi box, None = ignore yaw
HOVER = 0.08  # TUNE: reach this far above the object's origin (m)
GRASP_DZ = 0.0  # TUNE: eef above the object's origin when closing (m)
XY_TOL, Z_TOL, YAW_TOL = 0.01, 0.01, 0.1  # reach / descend thresholds (m, m, rad)
GRASP_MIN = 4  # close at least this many steps
STOP_FRACTION = 0.25  # the fingers have stopped when they move less than this share of their fastest step
# close at most this many steps, and before fingers that leave their range under a held close do so
GRASP_MAX = CLOSE_STEPS + 5 if CLOSE_LIMIT_STEPS is None else min(CLOSE_STEPS + 5, CLOSE_LIMIT_STEPS - 5)
EASE_STEPS = 1  # such fingers: this many GRIPPER_OPEN steps once closed, then 0 (hold the command where it is)
CARRY_DZ = 0.10  # TUNE: carry the object's origin this far above the target (m)
CARRY_TOL = 0.006  # TUNE: xy error over the target to start lowering (m)
PLACE_DZ = 0.05  # TUNE: open when the object's origin is this far above the target: Stack 0.045
#   (cube half sizes 0.02 + 0.025) + 5 mm gap (m)
PLACE_TOL = 0.003  # z error at which to open (m)
# TUNE: steps with the gripper opening before retreating: a slow gripper needs half its opening time
RELEASE_STEPS = 10 if OPEN_STEPS is None else max(10, min(OPEN_STEPS // 2, 80))
SLIP_DIST = 0.03  # object moved this far (hand frame) from where it sat in the closed gripper = lost it (m)
# an arm that cannot point the hand down over the target (near its reach the OSC stalls short of it) lets the hand
# tilt from then on: carrying, the object's xy error fell less than STALL_M over STALL_STEPS steps; one that stalls
# lowering opens there if the object is within STALL_DROP of where it opens (m)
STALL_STEPS, STALL_M, STALL_DROP = 10, 0.002, 0.03

PHASE = "reach"
_s = {}


def reset():
    global PHASE
    PHASE = "reach"
    _s.clear()
    _s.update(count=0, grasp_pos=None, rel=None, psi=0.0, still=0, q=None, peak=0.0, held=0, tilt=False, hist=[])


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


def action(obs, pos_err, psi, grip, free=False):
    """7-d OSC_POSE action: P-control on a position error, gripper pointing down at yaw psi (`free`: the hand let
    go where the position control takes it)."""
    R = quat_to_mat(obs["robot0_eef_quat"])
    c, s = np.cos(psi), np.sin(psi)
    R_goal = np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])
    ori_err = np.zeros(3) if free else 0.5 * sum(np.cross(R[:, i], R_goal[:, i]) for i in range(3))
    pos = np.clip(KP_POS * np.asarray(pos_err, dtype=float), -1, 1)
    rot = np.clip(KP_ORI * ori_err, -1, 1)
    return np.concatenate([pos, rot, [grip]])


def grasp_yaw(obs, obj, target):
    """Yaw closing on a pair of faces, finger axis (sin psi, -cos psi) turned away from the target."""
    if YAW_PERIOD is None:
        return 0.0
    psi0 = wrap(yaw_of(obs[OBJ + "_quat"]), YAW_PERIOD)
    if YAW_PERIOD < np.pi - 1e-6:
        d = (target - obj)[:2] / (np.linalg.norm((target - obj)[:2]) + 1e-9)
        psi1 = wrap(psi0 + np.pi / 2, np.pi)
        return min((psi0, psi1), key=lambda p: abs(np.sin(p) * d[0] - np.cos(p) * d[1]))
    return psi0


def get_action(obs):
    global PHASE
    eef, obj, target = obs["robot0_eef_pos"], obs[OBJ + "_pos"], obs[TARGET] + TARGET_SHIFT
    psi = grasp_yaw(obs, obj, target)

    rel = quat_to_mat(obs["robot0_eef_quat"]).T @ (obj - eef)  # the object's offset in the hand's frame
    if PHASE in ("lift", "carry", "lower") and np.linalg.norm(rel - _s["rel"]) > SLIP_DIST:
        PHASE = "reach"

    # reach
    if PHASE == "reach":
        err = obj + [0, 0, HOVER] - eef
        yaw_err = 0.0 if YAW_PERIOD is None else abs(wrap(psi - yaw_of(obs["robot0_eef_quat"]), np.pi))
        if np.linalg.norm(err[:2]) < XY_TOL and abs(err[2]) < 0.02 and yaw_err < YAW_TOL:
            PHASE = "descend"
        return action(obs, err, psi, GRIPPER_OPEN)

    # descend
    if PHASE == "descend":
        err = obj + [0, 0, GRASP_DZ] - eef
        if abs(err[2]) < Z_TOL:
            PHASE, _s["count"] = "grasp", 0
            _s["grasp_pos"], _s["psi"] = eef.copy(), psi
            _s.update(still=0, peak=0.0, held=0, q=np.array(obs["robot0_gripper_qpos"]))
        return action(obs, err, psi, GRIPPER_OPEN)

    # grasp
    if PHASE == "grasp":
        if _closing(obs):
            PHASE, _s["rel"] = "lift", rel  # where the closed fingers hold it (a close can shove it)
        return action(obs, _s["grasp_pos"] - eef, _s["psi"], GRIPPER_CLOSE)

    # lift: straight up to the carry height
    if PHASE == "lift":
        err = np.array([0.0, 0.0, target[2] + CARRY_DZ - obj[2]])
        if err[2] < 0.02:
            PHASE, _s["hist"] = "carry", []
        return action(obs, err, _s["psi"], _holding())

    # carry: steer the object over the target
    if PHASE == "carry":
        err = target + [0, 0, CARRY_DZ] - obj
        _s["hist"].append(np.linalg.norm(err[:2]))
        if len(_s["hist"]) > STALL_STEPS and _s["hist"][-STALL_STEPS - 1] - _s["hist"][-1] < STALL_M:
            _s["tilt"] = True
        if np.linalg.norm(err[:2]) < CARRY_TOL and abs(err[2]) < 0.02:
            PHASE, _s["hist"] = "lower", []
        return action(obs, err, _s["psi"], _holding(), _s["tilt"])

    # lower
    if PHASE == "lower":
        err = target + [0, 0, PLACE_DZ] - obj
        _s["hist"].append(obj[2])
        stalled = len(_s["hist"]) > STALL_STEPS and _s["hist"][-STALL_STEPS - 1] - _s["hist"][-1] < STALL_M
        if abs(err[2]) < PLACE_TOL or (stalled and -err[2] < STALL_DROP):
            PHASE, _s["count"] = "release", 0
        return action(obs, err, _s["psi"], _holding(), _s["tilt"])

    # release
    if PHASE == "release":
        _s["count"] += 1
        if _s["count"] >= RELEASE_STEPS:
            PHASE = "retreat"
        return action(obs, [0, 0, 0], _s["psi"], GRIPPER_OPEN, _s["tilt"])

    # retreat (a tilted hand stays tilted: turning it back down while the fingers open drags the object out)
    return action(obs, [0, 0, 0.5], _s["psi"], GRIPPER_OPEN, _s["tilt"])
