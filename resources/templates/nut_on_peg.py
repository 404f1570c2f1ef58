"""Template: grasp an object by a handle, put it over and onto a target (runs as NutAssemblySquare).

Copy, then adapt the lines marked `# TUNE:`. As it stands it is a working NutAssemblySquare policy
(OSC_POSE, control_freq 20, horizon 500; the tuned reference,
roboscribe://reference/nut_assembly_square, measured 50/50 seeds). For the round nut use "RoundNut", "peg2_pos",
"RoundNut_handle_pos" and GRASP_OUT = 0.012.

Phases: reach -> descend -> grasp -> lift -> carry -> lower -> release -> done.
The geometry, all recomputed every step from the current obs (closed loop):
- object yaw from robosuite's (x, y, z, w) quaternion: yaw = atan2(2(wz + xy), 1 - 2(y^2 + z^2));
- the fingers close along the eef's local y, the eef yaw is the heading of its local x axis; to
  close across a handle that sticks out along the object's local +x, eef yaw = object yaw, modulo pi
  (the gripper is symmetric under a half turn): take the smallest turn that keeps the wrist's last joint in range;
- the grasped offset, expressed in the object's frame, offset = Rz(yaw)^T (eef - obj_pos), is rotated by
  the object's yaw at placing, so eef target = target_pos + Rz(place_yaw) @ offset puts the object's
  centre (not the handle) over the target.
"""

import numpy as np

ENV = "NutAssemblySquare"   # TUNE: env
# The tasks this pattern serves (set OBJ, TARGET and HANDLE for the round nut: RoundNut, peg2_pos).
APPLIES_TO = ("NutAssemblySquare", "NutAssemblyRound", "NutAssembly")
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
OBJ = "SquareNut"                     # TUNE: obs prefix of the object (<OBJ>_pos, <OBJ>_quat)
TARGET = "peg1_pos"                   # TUNE: scene fact: where the object's centre goes (base of the peg)
HANDLE = "SquareNut_handle_pos"       # TUNE: scene fact: the handle to grasp
EXTRA_OBS = [TARGET, HANDLE]

PLACE_YAW = np.pi      # TUNE: object yaw over the target: the handle toward the robot keeps the eef short
                       # of the target (at +x or +-y a 7-joint arm is near full stretch there and gets stuck)
GRASP_OUT = 0.008      # TUNE: grasp this far beyond the handle site, along the handle, clear of the body (m)
GRASP_DZ = 0.003       # TUNE: grip site height above the handle centre when closing (m)
TARGET_TOP = 0.10      # TUNE: height of the target's top above TARGET (peg half height) (m)
CARRY_Z = 0.08         # TUNE: object-centre clearance above the target's top while carrying (m)
RELEASE_DZ = 0.02      # TUNE: open once the object's centre is this far below the target's top (m)
LOWER_XY_TOL = 0.005   # TUNE: lower only while the object's centre is this close to the target's axis (m; under the hole's clearance)
HOVER = 0.08           # reach height above the grasp point (m)
KP_POS, KP_ROT = 10.0, 4.0   # action per metre / per radian of error (1.0 = 5 cm / 0.5 rad goal step)
# the wrist's last joint turns with the eef yaw (LAST_JOINT_YAW_SIGN: against it on most arms, with it on some);
# keep it this far inside its range (rad)
LAST_JOINT_LIMIT = (max(abs(v) for v in LAST_JOINT_RANGE_RAD) - 0.1) if LAST_JOINT_RANGE_RAD else np.inf
MAX_TURN = 1.0         # largest yaw step asked of the wrist at once (rad)
POS_TOL, YAW_TOL = 0.006, 0.05
STALL_STEPS, STALL_GAIN = 10, 0.001  # descent stalled: no 1 mm closer to the grasp point in 10 steps
GRASP_MIN = 4  # close at least this many steps
STOP_FRACTION = 0.25  # the fingers have stopped when they move less than this share of their fastest step
# close at most this many steps, and before fingers that leave their range under a held close do so
GRASP_MAX = CLOSE_STEPS + 5 if CLOSE_LIMIT_STEPS is None else min(CLOSE_STEPS + 5, CLOSE_LIMIT_STEPS - 5)
EASE_STEPS = 1  # such fingers: this many GRIPPER_OPEN steps once closed, then 0 (hold the command where it is)
# steps with the gripper opening before retreating: a slow gripper needs half its full opening time
RELEASE_STEPS = 15 if OPEN_STEPS is None else max(15, min(OPEN_STEPS // 2, 80))

PHASE = "reach"
_state = {}


def reset():
    global PHASE
    PHASE = "reach"
    _state.clear()
    _state.update(t=0, count=0, still=0, q=None, peak=0.0, held=0, best=np.inf, since=0)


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


def yaw_of(q):
    """Yaw (rotation about world z) of an (x, y, z, w) quaternion."""
    x, y, z, w = q
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def wrap(a, period=2 * np.pi):
    """a wrapped into [-period/2, period/2)."""
    return (a + period / 2) % period - period / 2


def rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def axis_angle(R):
    """Axis-angle vector of rotation matrix R (angles below pi)."""
    angle = np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))
    if angle < 1e-6:
        return np.zeros(3)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return v / (2 * np.sin(angle)) * angle


def eef_yaw(obs):
    R = quat_to_mat(obs["robot0_eef_quat"])
    return np.arctan2(R[1, 0], R[0, 0])


def wrist_turn(obs, dyaw, period):
    """The turn equivalent to dyaw modulo `period` (pi: gripper symmetry; pi/2: a square object's) that
    is smallest while keeping the wrist's last joint in range."""
    q_last = obs["robot0_joint_pos"][ARM_DOF - 1]
    turns = [wrap(dyaw, period) + k * period for k in range(-3, 4)]
    return min(turns, key=lambda a: (max(0.0, abs(q_last + LAST_JOINT_YAW_SIGN * a) - LAST_JOINT_LIMIT), abs(a)))


def action(obs, target_pos, target_yaw, grip):
    """Servo the eef to target_pos, gripper straight down, its x axis at target_yaw (OSC_POSE deltas are
    in the base frame, which here has the world's orientation; the rotation is applied on the left)."""
    R = quat_to_mat(obs["robot0_eef_quat"])
    psi = eef_yaw(obs)
    target_yaw = psi + np.clip(target_yaw - psi, -MAX_TURN, MAX_TURN)
    R_goal = rot_z(target_yaw) @ np.diag([1.0, -1.0, -1.0])   # x along target_yaw, z pointing down
    dpos = KP_POS * (np.asarray(target_pos) - obs["robot0_eef_pos"])
    drot = KP_ROT * axis_angle(R_goal @ R.T)
    return np.concatenate([np.clip(dpos, -1, 1), np.clip(drot, -1, 1), [grip]])


def get_action(obs):
    global PHASE
    _state["t"] += 1
    eef, handle, target_pos = obs["robot0_eef_pos"], obs[HANDLE], obs[TARGET]
    obj_pos, obj_yaw = obs[f"{OBJ}_pos"], yaw_of(obs[f"{OBJ}_quat"])
    psi = eef_yaw(obs)
    grasp_yaw = psi + wrist_turn(obs, obj_yaw - psi, np.pi)   # TUNE: + pi/2 if the handle runs along local y
    grip_point = handle + rot_z(obj_yaw) @ [GRASP_OUT, 0, GRASP_DZ]

    # reach: above the grasp point, yaw aligned
    if PHASE == "reach":
        goal = grip_point + [0, 0, HOVER]
        if np.linalg.norm(goal - eef) < 2 * POS_TOL and abs(grasp_yaw - psi) < YAW_TOL:
            PHASE = "descend"
        return action(obs, goal, grasp_yaw, GRIPPER_OPEN)

    # descend: straight down, tracking the handle
    if PHASE == "descend":
        dist = np.linalg.norm(grip_point - eef)
        if dist < _state["best"] - STALL_GAIN:
            _state["best"], _state["since"] = dist, 0
        _state["since"] += 1
        # close where it stands if the descent stalls short of the grasp point (fingers of a tilted hand on the table)
        if dist < POS_TOL or _state["since"] > STALL_STEPS:
            PHASE, _state["t0"] = "grasp", _state["t"]
            _state.update(count=0, still=0, peak=0.0, held=0, q=np.array(obs["robot0_gripper_qpos"]))
        return action(obs, grip_point, grasp_yaw, GRIPPER_OPEN)

    # grasp: close in place
    if PHASE == "grasp":
        if _closing(obs):
            PHASE = "lift"
        return action(obs, grip_point, grasp_yaw, GRIPPER_CLOSE)

    # place geometry: grasped offset in the object's frame, rotated by the yaw it will have at placing
    turn = wrist_turn(obs, PLACE_YAW - obj_yaw, 2 * np.pi)   # TUNE: period pi/2 if any square yaw will do
    if _state.get("turn") is not None and PHASE in ("carry", "lower"):
        # keep the way round chosen when the carry began (the equivalent turn nearest the last one): re-chosen as
        # the wrist's last joint nears its limit, a small turn still to go became a full turn the other way
        kept = _state["turn"] + wrap(turn - _state["turn"])
        q_last = obs["robot0_joint_pos"][ARM_DOF - 1]
        if not (abs(q_last) > LAST_JOINT_LIMIT + 0.05 and abs(q_last + LAST_JOINT_YAW_SIGN * kept) > abs(q_last)):
            turn = kept
    _state["turn"] = turn
    offset = rot_z(obj_yaw).T @ (eef - obj_pos)
    over_target = target_pos + rot_z(obj_yaw + turn) @ offset
    top = target_pos[2] + TARGET_TOP

    # lift: straight up until the object clears the target's top
    if PHASE == "lift":
        goal = np.array([eef[0], eef[1], top + CARRY_Z + offset[2]])
        if obj_pos[2] > top + CARRY_Z - 0.02:
            PHASE, _state["turn"] = "carry", None
        # start slowly (z action 0.15, 0.2, ... up to 1): a weak grip lets the object fall back at full speed
        _state["lifted"] = _state.get("lifted", 0) + 1
        a = action(obs, goal, psi, _holding())
        a[2] = min(a[2], 0.1 + 0.05 * _state["lifted"])
        return a

    # carry: object centre over the target, turning to PLACE_YAW
    if PHASE == "carry":
        goal = over_target + [0, 0, top + CARRY_Z + offset[2] - over_target[2]]
        if np.linalg.norm((target_pos - obj_pos)[:2]) < 0.004 and abs(turn) < YAW_TOL:
            PHASE = "lower"
        return action(obs, goal, psi + turn, _holding())

    # lower: down over the target
    if PHASE == "lower":
        goal = over_target + [0, 0, top - 2 * RELEASE_DZ + offset[2] - over_target[2]]
        # down only while the object's centre is within LOWER_XY_TOL of the target's axis, else hold the height
        # and re-centre (the carry's last motion can carry it on past the axis onto the target's top)
        if np.linalg.norm((target_pos - obj_pos)[:2]) >= LOWER_XY_TOL:
            goal[2] = eef[2]
        if obj_pos[2] < top - RELEASE_DZ:
            PHASE, _state["t0"] = "release", _state["t"]
        return action(obs, goal, psi + turn, _holding())

    # release: open in place
    if PHASE == "release":
        if _state["t"] - _state["t0"] >= RELEASE_STEPS:
            PHASE = "done"
        return action(obs, eef, psi, GRIPPER_OPEN)

    # done: back off upwards
    return action(obs, eef + [0, 0, 0.05], psi, GRIPPER_OPEN)
