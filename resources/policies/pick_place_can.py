"""Reference policy: PickPlaceCan (OSC_POSE, control_freq 20, horizon 500), robot-generic.

Measured: success per robot over seeds 0-49 (Wilson 95% interval) is the README's "Reference policies across
robots" table, by bench/reference_policies.py --robots all; roboscribe://reference/pick_place_can/<robot> is this
file with the robot-constants block below rendered from that robot's card.

Phases: reach -> descend -> grasp -> lift -> carry -> lower -> release -> retreat
(-> reach again if the can slipped out of the gripper on the way).
Strategy: the can (5 cm across, 8 cm tall, origin at its centre) starts anywhere in bin1; its target is
the centre of its bin2 quadrant (scene fact target_bin_pos), ~0.87 m from the robot's base at carry
height, beyond a 7-joint arm's reach pointing down, so the can is put down PLACE_SHIFT from it, toward the
robot (still 5 cm inside the quadrant). Grasp the can from above 1.5 cm over its centre (round, so no
yaw; the hand is 3.1 cm above the eef and would land on the can's top from lower; an arm with a jammed
joint (JAMMED_JOINTS) reaches with the hand tilted, 30-50 deg over the far side of bin1, and until it grasps
turns it about its own axis so the fingers close along the axis it tilts about: closing across the tilt,
the lower finger lands on the can's top and tips it over; holding the can, it does not turn the hand),
the can's axis
aimed GRASP_ACROSS off the eef when the finger axis slants across the hand (a three-finger hand's thumb standing
3 mm across from the middle of its pair: aimed there, the thumb pushes the can through its axis; such a hand keeps
the eef on that aim while its slow fingers close, until one slows on the can, and starts the lift over
LIFT_RAMP_STEPS), lift it straight up
until its centre is CARRY_DZ above the bin base (clear of the 10 cm bin walls and the bin2 dividers),
steer the can itself over the target, lower it until its bottom is RELEASE_GAP above the bin floor,
open, and go straight up. An arm that stalls at the hover height short of the can, or short of the target
while carrying (a 7-joint arm at its reach cannot point the hand down there), lets the hand tilt from then on,
through the descent, grasp, release and retreat (turning it back down while the fingers open drags the can out); one that stalls lowering opens from there if the can's
bottom is within STALL_DROP + RELEASE_GAP of the floor. Fingers that leave their range under a held close and close on nothing
to within 5 mm of the can's width (PINCH: a soft linkage) close on nothing and reopen over the can, so
that they close on the can into a fingertip pinch rather than a creeping inner-knuckle squeeze, descend fully
open, and close on the can for PINCH_CLOSE_STEPS before easing off. Such fingers, and any that close on nothing to
within 5 mm of the can's width (SLANT), grasp it with the hand rolled SLANT_RAD about the horizontal axis normal to
the finger axis, so that the fingers cross the can along a chord of SLANT_CHORD (5.7 cm) and stop mid-range rather
than at the end of the linkage's travel; the hand stays rolled until it has let go. Success = can inside its quadrant and the eef
more than 4.3 cm from it.
"""

import numpy as np

ENV = "PickPlaceCan"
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
EXTRA_OBS = ["target_bin_pos", "bin1_pos"]
PHASE = "reach"

OBJ = "Can"
OBJ_REST_DZ = 0.04  # the can's origin (obs Can_pos) sits this far above the floor it stands on (m)
FLOOR_DZ = 0.02  # bin floor top above target_bin_pos z (m)
KP_POS = 10.0  # action per metre of position error
KP_ORI = 2.0  # action per radian of orientation error
HOVER = 0.10  # reach this far above the can's centre before descending (m)
CAN_HALF = 0.04  # the can's half height (m)
# eef above the can's origin when closing: pads at its centre, but the palm over its top and the fingertips
# off the floor
GRASP_DZ = max(PAD_CENTRE_BELOW_SITE_M, CAN_HALF - PALM_ABOVE_SITE_M + 0.005, FINGERTIP_BELOW_SITE_M - CAN_HALF + 0.006)
XY_TOL = 0.01  # xy error to leave reach, and to close the gripper (m)
# a finger axis slanted across the hand (a three-finger hand whose thumb's pad stands across from the
# middle of the pair's by this share of the pads' distance) has the can's axis aimed that far across from the
# eef, at the open gap: on the thumb's line, so the thumb pushes it through its axis, not round toward one finger
# of the pair (aimed at the eef, 9 of 22 failures closed on the thumb and one finger and dropped the can); 0 for
# fingers that close straight across the hand (m, in the robot0_eef_quat frame)
_f = np.asarray(FINGER_AXIS_IN_HAND, dtype=float) / np.linalg.norm(FINGER_AXIS_IN_HAND)
_main = np.eye(3)[int(np.argmax(np.abs(_f[:2])))]
GRASP_ACROSS = GAP_OPEN_M * (_f - (_f @ _main) * _main - _f[2] * np.eye(3)[2])
# such a hand (the thumb across from a pair of force-limited fingers) keeps the eef's xy on that aim, off the can as
# it stands, while its slow fingers close, until the first of them slows on the can, then holds there: held at the
# eef's position from the end of the descent, the arm drifted 7 mm in the 40 steps before the fingers touched and
# the pair pushed the can out past the thumb (seeds 4, 6, 38); followed through the whole close, the hand went with
# the can the fingers pushed and let it go in the lift (seeds 27, 32). It also starts the lift at a tenth of full
# speed, up by a tenth a step (LIFT_RAMP_STEPS): its fingers press 0.3 N each at most and the can, held centred by
# all three, slid out in the first 3 steps of the full-speed lift (seeds 5, 19)
THUMB_ACROSS = bool(np.any(np.abs(GRASP_ACROSS) > 1e-4))
TOUCH_FRACTION = 0.5  # a finger has touched when its step falls below this share of the fastest finger step
LIFT_RAMP_STEPS = 10 if THUMB_ACROSS else 0
# an arm whose OSC stalls short of a small xy error (the fast descent pushes the eef 2-3 cm off the can, and a
# 1 cm step command no longer moves it) gets this share of its summed xy error added, per step, while
# descending; at most I_MAX of it (m); an axis whose error has changed sign drops its sum (a slow arm's fast descent
# overshot 1.3 cm at far reach and the wound-up sum swung the hand 3.7 cm back, onto the can's top: seed 13)
KI_XY, I_MAX = 0.1, 0.05
# the reach aims short of the can by the eef's xy motion over this many steps, so it does not coast past it (an arm
# that overshoots to a straight elbow can no longer be pulled back by OSC)
LEAD_STEPS = 3
# fingers that open much wider than the can are closed to this gap before descending, so they clear the bin walls
PRESHAPE_GAP = 0.08
PRESHAPE_STEPS = 0 if OPEN_STEPS is None else max(0, int((GAP_OPEN_M - PRESHAPE_GAP) / ((GAP_OPEN_M - GAP_CLOSED_M) / CLOSE_STEPS)))
CAN_WIDTH = 0.05  # the can's diameter (m)
# fingers that leave their range under a held close and close on nothing to no narrower than CAN_WIDTH - 5 mm (a
# soft linkage, 4.7-5.0 cm on nothing) hold the can only by the linkage's last travel, in one of two modes:
# the inner knuckles squeezing the can's top, the inner finger joint turned to -0.7 rad (the squeeze creeps and the
# linkage leaves its range 60-80 steps after the close began, flinging the can), or the fingertips pinching it, the
# inner finger joint near -0.4 (it holds). Which one depends on how the fingers were opened: opened from a close they
# rest with the inner finger joint at -0.44 rad (from reset, -0.35) and close into the pinch. Such fingers close on
# nothing for PRECLOSE_STEPS once over the can (pre-closed at the start of a long reach, 60-130 steps, the close
# still broke the linkage: seeds 3, 4, 13), then open fully (no preshape: its close, run on through the descent, is
# what broke the linkage) and close on the can for PINCH_CLOSE_STEPS before the ease
# (a card's OPEN_STEPS None was measured after a close held past CLOSE_LIMIT_STEPS: pre-closed for PRECLOSE_STEPS
# only, such fingers reopen, 0.4 to -0.07 rad in 8 steps; they are given CLOSE_STEPS to reopen here)
PINCH = CLOSE_LIMIT_STEPS is not None and GAP_CLOSED_M > CAN_WIDTH - 0.005
REOPEN_STEPS = OPEN_STEPS if OPEN_STEPS is not None else CLOSE_STEPS
PRECLOSE_STEPS = int(0.6 * CLOSE_LIMIT_STEPS) if PINCH else 0
PINCH_CLOSE_STEPS = 2 * CLOSE_LIMIT_STEPS // 3 if PINCH else None
# fingers that close on nothing to within 5 mm of the can's width (SLANT) grasp it with the hand rolled by SLANT_RAD
# about the horizontal axis normal to the finger axis, one pad higher on the can's wall than the other, so the
# finger axis crosses the can along a chord of SLANT_CHORD (the cube diagonal's 5.7 cm, where Stack's linkage stops
# mid-range) and the fingers stop short of the linkage's last travel; the hand stays rolled until it lets go (the can
# held upright), and the pads' centre goes SLANT_PAD_DZ above the can's centre (rolled, the lower open finger drops
# 2.6 cm; its tip stays off the bin floor), the lower finger on the side toward bin1's centre. Closing level, the can took the linkage's last travel and it snapped
# 30-35 steps after contact (5/10 and 31/50 on the two such arms); rolled 29 deg, 10/10 on each (seeds 0-9)
SLANT = GAP_CLOSED_M > CAN_WIDTH - 0.005
SLANT_CHORD = 0.057
SLANT_RAD = float(np.arccos(CAN_WIDTH / SLANT_CHORD)) if SLANT else 0.0
SLANT_PAD_DZ = 0.005
_k = np.cross(np.asarray(FINGER_AXIS_IN_HAND, dtype=float), [0.0, 0.0, 1.0])
_k = _k / max(np.linalg.norm(_k), 1e-9)
_K = np.array([[0.0, -_k[2], _k[1]], [_k[2], 0.0, -_k[0]], [-_k[1], _k[0], 0.0]])
SLANT_ROT = np.eye(3) + np.sin(SLANT_RAD) * _K + (1 - np.cos(SLANT_RAD)) * _K @ _K  # the roll, in the hand's frame
Z_TOL = 0.01  # z error to close the gripper (m)
GRASP_MIN = 4  # close at least this many steps
STOP_FRACTION = 0.25  # the fingers have stopped when they move less than this share of their fastest step
# close at most this many steps, and before fingers that leave their range under a held close do so
GRASP_MAX = CLOSE_STEPS + 5 if CLOSE_LIMIT_STEPS is None else min(CLOSE_STEPS + 5, CLOSE_LIMIT_STEPS - 5)
GRASP_MAX = PINCH_CLOSE_STEPS if PINCH else GRASP_MAX
EASE_STEPS = 1  # such fingers: this many GRIPPER_OPEN steps once closed, then 0 (hold the command where it is)
CARRY_DZ = 0.20  # carry the can's centre this far above target_bin_pos z (m)
PLACE_SHIFT = np.array([-0.045, -0.06])  # aim this far from the quadrant centre, toward the robot: the centre
#   (0.20, 0.40) is ~0.87 m from the robot base at carry height, beyond a 7-joint arm's reach pointing down (m)
CARRY_TOL = 0.01  # xy error over the target to start lowering (m)
RELEASE_GAP = 0.02  # open when the can's bottom is this far above the bin floor (m)
# steps with the gripper opening before retreating: a slow gripper needs half its full opening time
RELEASE_STEPS = 10 if OPEN_STEPS is None else max(10, min(OPEN_STEPS // 2, 80))
ALIGN_MIN_SIN = np.sin(np.radians(3.0))  # an arm with a jammed joint aligns the fingers with a hand tilted beyond this
SLIP_DIST = 0.03  # can moved this far (hand frame) from where it sat in the closed gripper = lost it (m)
# an arm that cannot hold the hand pointing down over the target (near its reach, the OSC stalls short of it)
# lets the hand tilt from then on: carrying, the can's xy error fell less than STALL_M over STALL_STEPS steps
STALL_STEPS, STALL_M = 10, 0.002
# lowering, such an arm stalled 1.6-4 cm above the release height (seed 4: OSC at full reach, no contact but the
# can's): it opens there if the can's bottom is within STALL_DROP + RELEASE_GAP of the bin floor (m); at 3 cm a
# three-finger arm, stalled 3.2-3.7 cm above it, crept the rest in 100-140 steps and ran out of time (seeds 3, 17, 24, 30, 45)
STALL_DROP = 0.05

_s = {}


def reset():
    global PHASE
    PHASE = "reach"
    _s.clear()
    _s.update(count=0, grasp_pos=None, rel=np.zeros(3), still=0, q=None, peak=0.0, held=0, i_xy=np.zeros(2), opening=0,
              prev=None, tilt=False, hist=[], hover=False, touch=False, fpeak=0.0, roll=0)


def _approach_grip():
    """The gripper command while reaching and descending: open, then (fingers much wider than the can) narrowed;
    pinching fingers (PINCH) closed on nothing first, then open."""
    if PINCH and not _s["hover"]:
        return GRIPPER_OPEN
    _s["opening"] += 1
    if PINCH:
        return GRIPPER_CLOSE if _s["opening"] <= PRECLOSE_STEPS else GRIPPER_OPEN
    if not PRESHAPE_STEPS:
        return GRIPPER_OPEN
    if _s["opening"] <= OPEN_STEPS:
        return GRIPPER_OPEN
    return GRIPPER_CLOSE if _s["opening"] <= OPEN_STEPS + PRESHAPE_STEPS else 0.0


def _integrated(err):
    """err with the summed xy error (KI_XY of it per step, at most I_MAX) added, against a stalled OSC."""
    _s["i_xy"] = _s["i_xy"] + KI_XY * np.asarray(err[:2])
    _s["i_xy"] = np.where(_s["i_xy"] * np.asarray(err[:2]) < 0, 0.0, _s["i_xy"])
    n = np.linalg.norm(_s["i_xy"])
    if n > I_MAX:
        _s["i_xy"] *= I_MAX / n
    return np.array([err[0] + _s["i_xy"][0], err[1] + _s["i_xy"][1], err[2]])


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


def _align_yaw(obs, R):
    """The turn about the hand's own axis that puts the finger axis along the axis the hand tilts about.

    Fingers closing across the tilt sit at different heights and the lower one lands on the can's top;
    closing along it, both stay level and the pads vertical. Gripper symmetric under a half turn: the
    smaller turn, unless it takes the wrist's last joint out of its range. 0 while the hand is near level."""
    a = R[:, 2]
    axis = np.cross(a, [0.0, 0.0, -1.0])  # the hand tilts about this (horizontal) axis, by asin(|axis|)
    if np.linalg.norm(axis) < ALIGN_MIN_SIN:
        return 0.0
    f = R @ np.asarray(FINGER_AXIS_IN_HAND, dtype=float)
    turn = np.arctan2(np.cross(f, axis) @ a, f @ axis)
    turn = (turn + np.pi / 2) % np.pi - np.pi / 2
    if LAST_JOINT_RANGE_RAD is not None:
        q_last = obs["robot0_joint_pos"][ARM_DOF - 1]
        lo, hi = LAST_JOINT_RANGE_RAD
        # a turn about the hand's approach axis (pointing down) is a yaw of -turn about world z, which moves the
        # last joint by LAST_JOINT_YAW_SIGN times that yaw (about as much, on an arm whose joint turns against it):
        # keep it 0.1 rad inside its range
        if not lo + 0.1 < q_last - LAST_JOINT_YAW_SIGN * turn < hi - 0.1:
            turn = turn - np.pi if turn > 0 else turn + np.pi
    return float(turn)


def _roll_sign(obs):
    """The way to roll the hand (SLANT) that puts the lower finger on the side of the can toward bin1's centre: rolled
    the other way, by a wall, the lower finger landed on the wall's top (seeds 29, 31: stuck in the descent)."""
    f = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]) @ SLANT_ROT @ np.asarray(FINGER_AXIS_IN_HAND, dtype=float)
    lower = f if f[2] < 0 else -f
    return 1 if lower[:2] @ (obs["bin1_pos"][:2] - obs[OBJ + "_pos"][:2]) >= 0 else -1


def _action(obs, pos_err, grip, psi=0.0, align=False, free=False):
    """P-control on a position error; gripper held pointing straight down at yaw psi (an arm with a jammed joint:
    the hand let tilt, and turned to align the fingers with the tilt if `align`, else not turned at all; `free`:
    the hand let go where the position control takes it)."""
    R = _quat2mat(obs["robot0_eef_quat"])
    c, s = np.cos(psi), np.sin(psi)
    Rd = np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])
    if SLANT:
        Rd = Rd @ (SLANT_ROT if _s["roll"] > 0 else SLANT_ROT.T)  # (rolled about the axis normal to the fingers')
    ori_err = 0.5 * sum(np.cross(R[:, i], Rd[:, i]) for i in range(3))
    if JAMMED_JOINTS:
        # an arm short of a joint cannot point straight down everywhere: let the hand tilt, and until the grasp
        # turn it about its own axis until the fingers close along the axis it tilts about (both fingers level,
        # beside the can); holding the can, not at all (the tilt turns round on the way to bin2, and following
        # it swung the can through a half turn against the wrist's range: seed 38 stuck in lower)
        ori_err = (_align_yaw(obs, R) if align else 0.0) * R[:, 2]
    if free:
        ori_err = np.zeros(3)
    pos = np.clip(KP_POS * np.asarray(pos_err), -1, 1)
    rot = np.clip(KP_ORI * ori_err, -1, 1)
    return np.concatenate([pos, rot, [grip]])


def get_action(obs):
    global PHASE
    eef, obj = obs["robot0_eef_pos"], obs[OBJ + "_pos"]
    vel = np.zeros(3) if _s["prev"] is None else eef - _s["prev"]
    _s["prev"] = eef.copy()
    goal = obs["target_bin_pos"] + np.append(PLACE_SHIFT, 0.0)
    carry_z = goal[2] + CARRY_DZ
    release_z = goal[2] + FLOOR_DZ + OBJ_REST_DZ + RELEASE_GAP

    # the can's offset from the eef in the hand's frame (a hand let tilt turns it in the world's)
    rel = _quat2mat(obs["robot0_eef_quat"]).T @ (obj - eef)
    if PHASE in ("lift", "carry", "lower") and np.linalg.norm(rel - _s["rel"]) > SLIP_DIST:
        PHASE = "reach"
        _s.update(i_xy=np.zeros(2), opening=0, hist=[], hover=False, roll=0)
    # where the eef goes for the can: GRASP_ACROSS off its axis, in the hand's frame
    over = obj - _quat2mat(obs["robot0_eef_quat"]) @ GRASP_ACROSS

    # reach: above the can (rise first if below the hover height, so we never sweep through a wall); an arm that
    # stalls at the hover height short of the can (a three-finger arm pointing down, 1.7-2.1 cm short of bin1's far corner)
    # lets the hand tilt from then on, as the carry does
    if PHASE == "reach":
        if SLANT and not _s["roll"]:
            _s["roll"] = _roll_sign(obs)
        err = over + [0, 0, HOVER] - eef
        if err[2] > 0.03:
            err[:2] *= 0.2
            _s["hist"] = []
        else:
            _s["hist"].append(np.linalg.norm(err[:2]))
        if len(_s["hist"]) > STALL_STEPS and _s["hist"][-STALL_STEPS - 1] - _s["hist"][-1] < STALL_M and _s["hist"][-1] > XY_TOL:
            _s["tilt"] = True
        # (pinching fingers pre-close once over the can, and descend once reopened most of the way)
        above = np.linalg.norm(err[:2]) < XY_TOL and abs(err[2]) < 0.02
        _s["hover"] = _s["hover"] or above
        opened = not PINCH or _s["opening"] >= PRECLOSE_STEPS + REOPEN_STEPS // 2
        if above and opened:
            PHASE, _s["i_xy"] = "descend", np.zeros(2)
        err[:2] -= LEAD_STEPS * vel[:2]
        return _action(obs, err, _approach_grip(), align=True, free=_s["tilt"])

    # descend
    if PHASE == "descend":
        err = over + [0, 0, GRASP_DZ] - eef
        if SLANT:
            # (a rolled hand: the pads' centre, on its tilted approach axis, SLANT_PAD_DZ over the can's centre)
            err = over + [0, 0, SLANT_PAD_DZ] - PAD_CENTRE_BELOW_SITE_M * _quat2mat(obs["robot0_eef_quat"])[:, 2] - eef
        if abs(err[2]) < Z_TOL and np.linalg.norm(err[:2]) < XY_TOL:
            PHASE, _s["count"], _s["grasp_pos"] = "grasp", 0, eef.copy()
            _s.update(still=0, peak=0.0, held=0, q=np.array(obs["robot0_gripper_qpos"]), touch=not THUMB_ACROSS, fpeak=0.0)
        return _action(obs, _integrated(err), _approach_grip(), align=True, free=_s["tilt"])

    # grasp
    if PHASE == "grasp":
        q_before = _s["q"]
        if _closing(obs):
            # where the closed fingers hold it (a three-finger close shoved the can 2.4 cm off the eef: the offset
            # from before the close, 2.4-3 cm off once the hand tilted, read as a slip: seed 6 let go over bin2)
            PHASE, _s["rel"] = "lift", rel
        if not _s["touch"]:
            # (a thumb across from its pair: on the aim until a finger slows on the can, then held there)
            dq = np.abs(_s["q"] - q_before)
            _s["fpeak"] = max(_s["fpeak"], dq.max())
            if _s["count"] >= GRASP_MIN and dq.min() < TOUCH_FRACTION * _s["fpeak"]:
                _s["touch"], _s["grasp_pos"][:2] = True, eef[:2]
            else:
                _s["grasp_pos"][:2] = (over + [0, 0, GRASP_DZ])[:2]
        return _action(obs, _s["grasp_pos"] - eef, GRIPPER_CLOSE, align=True, free=_s["tilt"])

    # lift: straight up out of bin1
    if PHASE == "lift":
        err = np.array([0, 0, carry_z - obj[2]])
        if err[2] < 0.03:
            PHASE, _s["hist"] = "carry", []
        act = _action(obs, err, _holding())
        if LIFT_RAMP_STEPS:
            act[2] = min(act[2], _s["held"] / LIFT_RAMP_STEPS)
        return act

    # carry: steer the can over its target quadrant (the hand let tilt once the arm stalls short of it)
    if PHASE == "carry":
        err = np.array([goal[0] - obj[0], goal[1] - obj[1], carry_z - obj[2]])
        _s["hist"].append(np.linalg.norm(err[:2]))
        if len(_s["hist"]) > STALL_STEPS and _s["hist"][-STALL_STEPS - 1] - _s["hist"][-1] < STALL_M:
            _s["tilt"] = True
        if np.linalg.norm(err[:2]) < CARRY_TOL:
            PHASE, _s["hist"] = "lower", []
        return _action(obs, err, _holding(), free=_s["tilt"])

    # lower (an arm near its reach that stalls above the release height lets go from there, if that is low enough)
    if PHASE == "lower":
        err = np.array([goal[0] - obj[0], goal[1] - obj[1], release_z - obj[2]])
        _s["hist"].append(obj[2])
        stalled = len(_s["hist"]) > STALL_STEPS and _s["hist"][-STALL_STEPS - 1] - _s["hist"][-1] < STALL_M
        if abs(err[2]) < 0.01 or (stalled and -err[2] < STALL_DROP):
            PHASE, _s["count"] = "release", 0
        return _action(obs, err, _holding(), free=_s["tilt"])

    # release
    if PHASE == "release":
        _s["count"] += 1
        if _s["count"] >= RELEASE_STEPS:
            PHASE = "retreat"
        return _action(obs, [0, 0, 0], GRIPPER_OPEN, free=_s["tilt"])

    # retreat (a tilted hand stays tilted: turning it back down while the fingers open drags the can out)
    return _action(obs, [0, 0, 0.5], GRIPPER_OPEN, free=_s["tilt"])
