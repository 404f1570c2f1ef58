"""Reference policy: NutAssemblySquare (OSC_POSE, control_freq 20, horizon 500), robot-generic.

Measured: success per robot over seeds 0-49 (Wilson 95% interval) is the README's "Reference policies across
robots" table, by bench/reference_policies.py --robots all; roboscribe://reference/nut_assembly_square/<robot> is this
file with the robot-constants block below rendered from that robot's card.

Phases: reach -> descend -> grasp -> lift -> carry -> lower -> release -> done.
Strategy: the handle sticks out along the nut's local +x and the fingers close along the eef's local y,
so the gripper's yaw must equal the nut's yaw (from the (x, y, z, w) quaternion: atan2(2(wz + xy),
1 - 2(y^2 + z^2))) modulo pi, the gripper being symmetric under a half turn. Every yaw goal is the
smallest equivalent turn that keeps the wrist's last joint inside its range (it turns against the yaw on most
arms, with it on some: LAST_JOINT_YAW_SIGN), servoed from the current eef quaternion with the gripper pointing
straight down; the carry keeps the way round it chose (it re-chooses only with the joint at its limit). The grasp is 8 mm beyond the handle site, clear of the ring; a hand whose pads on one side stand
wider than the handle's free part (PAD_SPAN_ACROSS_M) grasps inboard, its outer pad's edge at the handle's tip,
and closes CLOSE_STEPS + 25 steps.
To place, the grasped offset (eef - nut centre, in the nut's frame) is rotated by the nut's yaw at
placing: eef target = peg + Rz(yaw + turn still to go) @ offset puts the nut's centre over the peg.
Placing yaw is pi (handle toward the robot): any multiple of pi/2 fits the square peg (4-fold symmetry),
but with the handle at 0 or +-pi/2 the eef sits at or beyond the peg, where the arm is near full
stretch. An arm with a jammed joint (JAMMED_JOINTS) reaches with the hand tilted, and a nut held
tilted 30 deg wedges on the peg: it places at a quarter turn from pi (the eef beside the peg, where it holds the
hand more level than short of it), whichever is the smaller turn, steers the yaw about world z, and levels the
hand while carrying beyond a tilt that it relaxes each time the carry stalls; any other arm whose carry stalls with
the yaw reached (at full stretch short of the peg) pitches its hand a little more toward the peg each time, up to
12 deg (a nut pitched more wedges on the peg top). The carry lowers once the nut's centre is within 4 mm of the
peg's axis; a hand grasping inboard also once it has stayed within NEAR_TOL (inside the hole's 6.75 mm
margin) for STALL_STEPS, and in the lower turns about the handle's axis by the nut's roll about it (its weak grip
let the nut roll 20 deg in the carry and 35 deg as it wedged in the peg's top). The lift starts slowly (a weak grip lets the
nut fall back at full speed). Any arm closes where its descent stalls (a tilted hand's fingers on the table).
A gripper that cannot close on the handle (GAP_CLOSED_M wider than its 3.2 cm) but opens wider than the ring
(8.75 cm across its outer faces) grasps the ring's two walls parallel to the handle over the nut's centre of mass
(1.1 cm toward the handle), lowers it 3 cm onto the peg once aligned within 3 mm above it, and opens there
slowly, the eef following the fingertips down.
Success needs the nut's centre within 3 cm of the peg in x and y, below table + 5 cm, and the
eef more than ~4.2 cm from the nut's centre (holding the handle 6 cm out already is).
"""

import numpy as np

ENV = "NutAssemblySquare"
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
EXTRA_OBS = ["peg1_pos", "SquareNut_handle_pos"]

NUT, PEG, HANDLE = "SquareNut", "peg1_pos", "SquareNut_handle_pos"
# nut yaw over the peg: any multiple of pi/2 fits the square peg (4-fold symmetry), pi points the handle
# at the robot so the eef stays 6 cm short of the peg; at pi/2 or 0 the arm is near full stretch there
# and OSC cannot pull a straight arm back
PLACE_YAW = np.pi
# the wrist's last joint turns with the eef yaw (LAST_JOINT_YAW_SIGN: against it on most arms, with it on some);
# keep it this far inside its range (rad)
LAST_JOINT_LIMIT = (max(abs(v) for v in LAST_JOINT_RANGE_RAD) - 0.1) if LAST_JOINT_RANGE_RAD else np.inf
MAX_TURN = 1.0             # largest yaw step asked of the wrist at once (rad)
KP_POS = 10.0              # action per metre of position error (1.0 = 5 cm step)
KP_ROT = 4.0               # action per radian of orientation error (1.0 = 0.5 rad step)
# an arm with a jammed joint reaches with the hand tilted; a nut held tilted 30 deg or more wedges on the peg:
# while carrying, level the hand beyond TILT_MAX, and let it tilt TILT_STEP more each time the carry stalls
# (the nut's centre no TILT_STALL_GAIN closer to the peg in STALL_STEPS)
KP_LEVEL = 4.0             # action per radian of tilt beyond the allowed tilt
TILT_MAX, TILT_STEP, TILT_STALL_GAIN = np.radians(20.0), np.radians(2.0), 0.0005
# an arm pointing straight down at full stretch short of the peg (its wrist bend near its limit): each time the
# carry stalls with the yaw reached, pitch the hand TILT_STEP more toward the peg, up to PITCH_MAX (the wrist stays
# back, the fingers reach on; the nut tilts with them, and held 8-10 cm out by a three-finger hand's weak grip and
# pitched 20 deg it wedged on the peg top, centre 2-3 cm down)
PITCH_MAX = np.radians(12.0)
HOVER = 0.08               # reach height above the handle (m)
# grasp this far beyond the handle site, away from the nut's ring (m). The handle (square-nut.xml) runs
# HANDLE_HALF either side of its site, its free part from the ring's outer face (4.375 cm from the nut's centre)
# to its tip (7.925 cm): a hand whose pads stand wider along its x than that (PAD_SPAN_ACROSS_M: a three-finger
# hand's pair, 7.1 cm, the thumb opposite) cannot put them both on it, and at 8 mm out the inner one lands on the
# ring; it grasps inboard instead, its outer pad's outer edge at the tip and the inner one beside the ring
HANDLE_HALF, HANDLE_FREE = 0.02525, 0.0355
PAD_REACH = max(abs(v) for v in PAD_SPAN_ACROSS_M)
GRASP_OUT = 0.008 if PAD_SPAN_ACROSS_M[1] - PAD_SPAN_ACROSS_M[0] < HANDLE_FREE else HANDLE_HALF - PAD_REACH
# grip site height above the handle centre when closing: the pads' centre 4 mm above the handle's, the
# fingertips no lower than 8 mm below it (the handle is 2 cm tall, resting on the table)
GRASP_DZ = max(0.004 + PAD_CENTRE_BELOW_SITE_M + 0.003, FINGERTIP_BELOW_SITE_M - 0.008)
CARRY_Z = 0.08             # nut-centre height above the peg top while carrying (m)
PEG_TOP = 0.10             # peg body position is its centre; its half height is 0.1 m
RELEASE_DZ = 0.02          # open when the nut's centre is this far below the peg top (m)
LOWER_XY_TOL = 0.01        # lower only while the nut's centre is this close to the peg's axis (m; the hole leaves 6.75 mm, a stalled arm 6.7)
# a hand grasping inboard whose carry has held the nut this close to the peg's axis for STALL_STEPS lowers too
# (the hole leaves 6.75 mm)
NEAR_TOL = 0.0065
POS_TOL, YAW_TOL = 0.006, 0.05
STALL_STEPS, STALL_GAIN = 10, 0.001  # descent stalled: no 1 mm closer to the grasp point in 10 steps
GRASP_MIN = 4  # close at least this many steps
STOP_FRACTION = 0.25  # the fingers have stopped when they move less than this share of their fastest step
# close at most this many steps, and before fingers that leave their range under a held close do so
GRASP_MAX = CLOSE_STEPS + 5 if CLOSE_LIMIT_STEPS is None else min(CLOSE_STEPS + 5, CLOSE_LIMIT_STEPS - 5)
# a hand grasping the handle inboard (pads wider than it) holds it by one pad against the other side's: it closes
# CLOSE_STEPS + 25, as Stack's face grasp does, since force-limited finger servos press only as hard as the
# integrated command has run past where the fingers stopped (the nut slipped out in the lift or the carry)
INBOARD = PAD_SPAN_ACROSS_M[1] - PAD_SPAN_ACROSS_M[0] >= HANDLE_FREE
if INBOARD:
    GRASP_MAX = CLOSE_STEPS + 25
# a gripper that closes wider than the handle (GAP_CLOSED_M; the handle is HANDLE_WIDTH across) but opens wider
# than the ring (RING_WIDTH across its outer faces, square-nut.xml) grasps the ring instead: the fingers across
# the ring's two walls parallel to the handle, the grip site over the nut's centre, the pads' centre at the
# walls' centre height but the fingertips RING_TIP_CLEAR off the table (the nut is 2 cm thick, its centre 1 cm up)
HANDLE_WIDTH, RING_WIDTH, NUT_HALF_HEIGHT, RING_TIP_CLEAR = 0.03175, 0.0875, 0.01, 0.006
RING = GAP_CLOSED_M > HANDLE_WIDTH and GAP_OPEN_M > RING_WIDTH + 0.01
# such fingers close on the ring at most RING_SPARE_STEPS before their linkage's limit: closing on a third of
# their travel, they touch it within some 15 steps and the rest only creeps the linkage on (a card whose close on
# nothing took 53 steps instead of 42 made it 58, and 32 of 50 nuts were lost; 47 placed 48)
RING_SPARE_STEPS = 19
if RING and CLOSE_LIMIT_STEPS is not None:
    GRASP_MAX = min(GRASP_MAX, CLOSE_LIMIT_STEPS - RING_SPARE_STEPS)
# the ring held by two pads turns about the line between them under the handle's weight (the nut tilted 1 -> 8 deg
# in the carry and fell tilted onto the peg top): grip over its centre of mass, RING_COM_X toward the handle
# (square-nut.xml's boxes, one density: the ring's walls and the handle)
_RING_VOL = 2 * (0.021 * 0.0875 + 0.021 * 0.0625) * 0.02
_HANDLE_VOL = 0.0505 * 0.03175 * 0.02
RING_COM_X = 0.054 * _HANDLE_VOL / (_RING_VOL + _HANDLE_VOL)
RING_DZ = max(PAD_CENTRE_BELOW_SITE_M, FINGERTIP_BELOW_SITE_M - NUT_HALF_HEIGHT + RING_TIP_CLEAR)
# such a hand's palm is over the hole, the fingertips outside the ring: it holds the nut's centre RING_HOVER over
# the peg top (its underside 4 mm above) until the centre is within RING_ALIGN of the peg's (the clearance is
# 6.75 mm) and the eef has stopped (under RING_STILL a step, 2 steps running: coming off the carry at speed it ran
# 2 cm past the peg and set the nut on the peg top), then lowers it RING_ENGAGE onto the peg and opens there, at
# half speed, the eef sinking RING_SINK a step: the Robotiq85 snaps a finger shut as it opens from a squeeze and
# kicks the nut (released from 4 mm above the peg it landed tilted on the peg top; 1.5 cm onto it, tipped over
# its top: 46/50, 48/50 at 3 cm). Held eased by RING_EASE_STEPS (1: the nut kicked out when lowered;
# 3: slipped out in the lift, 42/50; 4: in every lift)
RING_HOVER, RING_ALIGN, RING_STILL, RING_ENGAGE = NUT_HALF_HEIGHT + 0.004, 0.003, 0.001, 0.03
RING_EASE_STEPS = 2
RING_SINK, RING_SINK_STEPS = 0.006, 16
EASE_STEPS = 1  # such fingers: this many GRIPPER_OPEN steps once closed, then 0 (hold the command where it is)
# steps with the gripper opening before retreating: a slow gripper needs half its full opening time
RELEASE_STEPS = 15 if OPEN_STEPS is None else max(15, min(OPEN_STEPS // 2, 80))

PHASE = "reach"
_state = {}


def reset():
    global PHASE
    PHASE = "reach"
    _state.clear()
    _state.update(t=0, count=0, still=0, q=None, peak=0.0, held=0, place_yaw=None, best=np.inf, since=0)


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
    return GRIPPER_OPEN if _state["held"] <= (RING_EASE_STEPS if RING else EASE_STEPS) else 0.0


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
    """a wrapped into [-period/2, period/2): the smallest rotation equivalent under that symmetry."""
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
    """Yaw of the eef's local x axis; the fingers close along local y, i.e. at eef_yaw + pi/2."""
    R = quat_to_mat(obs["robot0_eef_quat"])
    return np.arctan2(R[1, 0], R[0, 0])


def wrist_turn(obs, dyaw, period):
    """The yaw turn equivalent to dyaw modulo `period` that is smallest while keeping the wrist's last joint in range."""
    q_last = obs["robot0_joint_pos"][ARM_DOF - 1]
    turns = [wrap(dyaw, period) + k * period for k in range(-3, 4)]
    return min(turns, key=lambda a: (max(0.0, abs(q_last + LAST_JOINT_YAW_SIGN * a) - LAST_JOINT_LIMIT), abs(a)))


def unroll(obs):
    """The rotation about the nut's handle axis (made horizontal) that levels the nut's roll about it: a hand
    grasping inboard holds the handle by one pad against the other side's, and the nut rolls about the handle as it
    is carried (20 deg by the carry's end, 35 deg as it wedged in the peg's top: seeds 1, 17, 22, 27)."""
    Rn = quat_to_mat(obs[f"{NUT}_quat"])
    h = np.array([Rn[0, 0], Rn[1, 0], 0.0]); h /= max(np.linalg.norm(h), 1e-9)
    a = np.cross(Rn[:, 2], [0.0, 0.0, 1.0])
    ang = np.arcsin(np.clip(a @ h, -1, 1))
    K = np.array([[0.0, -h[2], h[1]], [h[2], 0.0, -h[0]], [-h[1], h[0], 0.0]])
    return np.eye(3) + np.sin(ang) * K + (1 - np.cos(ang)) * K @ K


def action(obs, target_pos, target_yaw, grip, tilt_max=None, pitch=0.0, level=None):
    """Servo the eef to target_pos, pointing straight down with its x axis at target_yaw (an arm with a jammed
    joint: the yaw only, and the hand levelled down to tilt_max if given), or pitched `pitch` rad toward the
    target's horizontal direction (the fingers lean toward it, the wrist stays back)."""
    R = quat_to_mat(obs["robot0_eef_quat"])
    psi = eef_yaw(obs)
    target_yaw = psi + np.clip(target_yaw - psi, -MAX_TURN, MAX_TURN)
    R_goal = rot_z(target_yaw) @ np.diag([1.0, -1.0, -1.0])
    dpos = KP_POS * (np.asarray(target_pos) - obs["robot0_eef_pos"])
    horizontal = np.array([dpos[0], dpos[1], 0.0])
    if pitch and np.linalg.norm(horizontal) > 1e-6:
        # rotate the goal about (direction to the target) x z: its approach axis (down) leans toward the target
        a = np.cross(horizontal / np.linalg.norm(horizontal), [0.0, 0.0, 1.0])
        K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
        R_goal = (np.eye(3) + np.sin(pitch) * K + (1 - np.cos(pitch)) * K @ K) @ R_goal
    if level is not None:
        R_goal = level @ R_goal
    drot = KP_ROT * axis_angle(R_goal @ R.T)   # world-frame rotation taking current to goal
    if JAMMED_JOINTS:
        # an arm short of a joint cannot point straight down everywhere: steer only the yaw, about world z,
        # by the yaw still to go (the tilted hand's own axis, or the straight-down goal's, gives next to none)
        axis = np.cross(R[:, 2], [0.0, 0.0, -1.0])   # sin(tilt) about the axis that levels the hand
        tilt = np.arcsin(min(1.0, np.linalg.norm(axis)))
        excess = 0.0 if tilt_max is None else max(0.0, tilt - tilt_max)
        drot = KP_LEVEL * excess * axis / max(np.linalg.norm(axis), 1e-9) + np.array([0.0, 0.0, KP_ROT * (target_yaw - psi)])
    return np.concatenate([np.clip(dpos, -1, 1), np.clip(drot, -1, 1), [grip]])


def place_yaw(obs, nut_yaw):
    """The nut's yaw over the peg: PLACE_YAW, but an arm with a jammed joint holds the nut level enough only
    with the eef beside the peg, not short of it (there the hand tilts 30 deg, and a nut held that tilted
    wedges on the peg): a quarter turn from PLACE_YAW, whichever needs the smaller turn. Chosen once."""
    if _state["place_yaw"] is None:
        if not JAMMED_JOINTS:
            _state["place_yaw"] = PLACE_YAW
        else:
            yaws = [PLACE_YAW + k * np.pi / 2 for k in (-1, 1)]
            _state["place_yaw"] = min(yaws, key=lambda a: abs(wrist_turn(obs, a - nut_yaw, 2 * np.pi)))
    return _state["place_yaw"]


def get_action(obs):
    global PHASE
    _state["t"] += 1
    eef = obs["robot0_eef_pos"]
    handle, peg = obs[HANDLE], obs[PEG]
    nut_pos, nut_yaw = obs[f"{NUT}_pos"], yaw_of(obs[f"{NUT}_quat"])
    psi = eef_yaw(obs)
    grasp_yaw = psi + wrist_turn(obs, nut_yaw - psi, np.pi)   # fingers across the handle (gripper: pi)
    grip_point = handle + rot_z(nut_yaw) @ [GRASP_OUT, 0, GRASP_DZ]
    if RING:   # across the ring: the fingers close along the nut's y, on its two outer faces
        grip_point = nut_pos + rot_z(nut_yaw) @ [RING_COM_X, 0.0, RING_DZ]

    # reach: above the handle, yaw aligned
    if PHASE == "reach":
        target = grip_point + [0, 0, HOVER]
        if np.linalg.norm(target - eef) < 2 * POS_TOL and abs(grasp_yaw - psi) < YAW_TOL:
            PHASE = "descend"
        return action(obs, target, grasp_yaw, GRIPPER_OPEN)

    # descend: straight down onto the handle, still tracking it
    if PHASE == "descend":
        target = grip_point
        dist = np.linalg.norm(target - eef)
        if dist < _state["best"] - STALL_GAIN:
            _state["best"], _state["since"] = dist, 0
        _state["since"] += 1
        # close where it stands if the descent stalls short of the grasp point (fingers of a tilted hand on the table)
        if dist < POS_TOL or _state["since"] > STALL_STEPS:
            PHASE, _state["t0"] = "grasp", _state["t"]
            _state.update(count=0, still=0, peak=0.0, held=0, q=np.array(obs["robot0_gripper_qpos"]))
        return action(obs, target, grasp_yaw, GRIPPER_OPEN)

    # grasp: close in place
    if PHASE == "grasp":
        if _closing(obs):
            PHASE = "lift"
        return action(obs, grip_point, grasp_yaw, GRIPPER_CLOSE)

    # place target: the grasped offset, in the nut's frame, rotated by the nut's yaw at placing (its
    # current yaw plus the turn still to go), so the eef heads for where it will hold the nut over the peg
    # and never swings beyond the peg while the wrist turns
    offset = rot_z(nut_yaw).T @ (eef - nut_pos)
    turn = wrist_turn(obs, place_yaw(obs, nut_yaw) - nut_yaw, 2 * np.pi)
    if _state.get("turn") is not None and PHASE in ("carry", "lower"):
        # keep the way round chosen when the carry began (the equivalent turn nearest the last one): re-chosen as
        # the wrist's last joint nears its limit, a small turn still to go became a full turn the other way
        kept = _state["turn"] + wrap(turn - _state["turn"])
        q_last = obs["robot0_joint_pos"][ARM_DOF - 1]
        if not (abs(q_last) > LAST_JOINT_LIMIT + 0.05 and abs(q_last + LAST_JOINT_YAW_SIGN * kept) > abs(q_last)):
            turn = kept
    _state["turn"] = turn
    carry_yaw = psi + turn
    over_peg = peg + rot_z(nut_yaw + turn) @ offset
    top = peg[2] + PEG_TOP

    # lift: straight up until the nut clears the peg top
    if PHASE == "lift":
        target = eef.copy()
        target[2] = top + CARRY_Z + offset[2]
        if nut_pos[2] > top + CARRY_Z - 0.02:
            PHASE = "carry"
            _state.update(best=np.inf, since=0, tilt_max=TILT_MAX, pitch=0.0, turn=None)
        # start the lift slowly (z action 0.15, 0.2, ... up to 1): at once at full speed (1.3 cm a step) the weak
        # grip of a three-finger hand let the nut fall back (seed 46: every finger closed past the handle by step 6)
        _state["lifted"] = _state.get("lifted", 0) + 1
        a = action(obs, target, psi, _holding())
        if not RING:   # a ring grasp, eased for a full-speed lift, let the nut slip in a slow one (7 of 8 such seeds)
            a[2] = min(a[2], 0.1 + 0.05 * _state["lifted"])
        return a

    # carry: nut centre over the peg, handle turned to the place yaw
    if PHASE == "carry":
        target = over_peg.copy()
        target[2] = top + CARRY_Z + offset[2]
        dist = np.linalg.norm((peg - nut_pos)[:2])
        if dist < _state["best"] - TILT_STALL_GAIN:
            _state["best"], _state["since"] = dist, 0
        _state["since"] += 1
        if _state["since"] > STALL_STEPS:   # the arm cannot get there this level: let it tilt a little more
            _state["tilt_max"], _state["since"] = _state["tilt_max"] + TILT_STEP, 0
            if not JAMMED_JOINTS and abs(carry_yaw - psi) < YAW_TOL:   # at full stretch: lean the fingers on
                _state["pitch"] = min(PITCH_MAX, _state["pitch"] + TILT_STEP)
        # lower once within 4 mm; a hand grasping inboard also once held within NEAR_TOL (inside the hole's
        # margin) for STALL_STEPS: at full stretch it stalled 5-7 mm short for 100 steps until the nut slipped out
        yaw_ok = abs(carry_yaw - psi) < YAW_TOL
        _state["near"] = _state.get("near", 0) + 1 if (INBOARD and dist < NEAR_TOL and yaw_ok) else 0
        if (dist < 0.004 and yaw_ok) or _state["near"] > STALL_STEPS:
            PHASE = "lower"
        return action(obs, target, carry_yaw, _holding(), _state["tilt_max"], _state["pitch"])

    # lower: slide the nut down over the peg (a hand on the ring: align over it first, then onto it)
    if PHASE == "lower" and RING:
        target = over_peg.copy()
        target[2] = top + RING_HOVER + offset[2]
        err = np.linalg.norm((peg - nut_pos)[:2])
        still = np.linalg.norm(eef - _state.get("prev_eef", eef)) < RING_STILL
        _state["prev_eef"] = eef.copy()
        near = abs(nut_pos[2] - (top + RING_HOVER)) < 0.003
        _state["aligned"] = _state.get("aligned", 0) + 1 if (near and still and err < RING_ALIGN) else 0
        if _state["aligned"] >= 2:
            _state["engage"] = True
        if _state.get("engage"):   # aligned: on down until the hole is RING_ENGAGE over the peg's top
            target[2] = top + NUT_HALF_HEIGHT - RING_ENGAGE + offset[2]
            _state["engage_steps"] = _state.get("engage_steps", 0) + 1
            if nut_pos[2] < top + NUT_HALF_HEIGHT - RING_ENGAGE + 0.002 or _state["engage_steps"] > 2 * STALL_STEPS:
                PHASE, _state["t0"] = "release", _state["t"]
        return action(obs, target, carry_yaw, _holding())
    if PHASE == "lower":
        target = over_peg.copy()
        # down only while the nut's centre is within LOWER_XY_TOL of the peg's axis, else hold the height and
        # re-centre: the carry's last motion carried on as the lower began, 2.6 cm past the axis by the peg top
        # (a 7-joint arm on seed 26: knocked onto its edge there)
        off_axis = np.linalg.norm((peg - nut_pos)[:2])
        target[2] = top - 2 * RELEASE_DZ + offset[2] if off_axis < LOWER_XY_TOL else eef[2]
        if nut_pos[2] < top - RELEASE_DZ:
            PHASE, _state["t0"] = "release", _state["t"]
        return action(obs, target, carry_yaw, _holding(), _state["tilt_max"], _state["pitch"],
                      unroll(obs) if INBOARD else None)

    # release: open, then back off upwards
    if PHASE == "release":
        if _state["t"] - _state["t0"] >= RELEASE_STEPS:
            PHASE = "done"
        if RING and _state["t"] - _state["t0"] < RING_SINK_STEPS:   # follow the fingertips' rise down: the nut stays put
            # and open at half speed (GRIPPER_OPEN every other step)
            slow = GRIPPER_OPEN if (_state["t"] - _state["t0"]) % 2 == 0 else 0.0
            return action(obs, eef - [0.0, 0.0, RING_SINK], psi, slow)
        return action(obs, eef, psi, GRIPPER_OPEN)

    # done: move up and away from the nut
    return action(obs, eef + [0, 0, 0.05], psi, GRIPPER_OPEN)
