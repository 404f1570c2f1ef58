"""Reference policy: PickPlaceBread (Panda, OSC_POSE, control_freq 20, horizon 500).

Measured: 49/50 seeds 0-49 succeeded (98%, Wilson 95% CI 89.5-99.6%), mean 142 steps to success,
1.2 s of simulation per episode on this shared 2-core machine, 2026-12-13, robosuite 1.5.2, mujoco 3.9.0.
Below the 100% of the others: seed 6 fails, the bread in a corner of bin1 (7.7 cm from one wall, 8.2 cm
from the other) where no top-down yaw keeps the low hand off a wall top, so the descent stalls.

Phases: reach -> descend -> grasp -> lift -> carry -> lower -> release -> retreat
(-> reach again if the loaf slipped out of the gripper on the way).
Strategy: the bread (4.8 x 4 cm, 4.8 cm tall, origin 2.3 cm above its bottom) starts anywhere in bin1,
at any yaw; its target is the centre of its bin2 quadrant (scene fact target_bin_pos). Reach above it
with the gripper pointing down and turned to a pair of faces (bread yaw mod 90 deg; both widths fit the
7.8 cm opening): the pair that keeps the 20 cm long hand inside bin1's walls (scene fact bin1_pos; at
the grasp the hand is below the wall tops), or, when neither does, the hand's long axis along the
nearest walls (the fingers square the bread up as they close). Descend until the eef is at the bread's
origin (the hand is 3.1 cm above the eef, the top 2.5 cm above the origin), close, lift straight up until
the bread clears the 10 cm bin walls, steer the bread itself over the target, lower it until its bottom
is RELEASE_GAP above the bin floor, open, and go straight up.
Success = bread inside its quadrant and the eef more than 4.3 cm from its origin.
"""

import numpy as np

ENV = "PickPlaceBread"
ROBOT = "Panda"
CONTROLLER = "OSC_POSE"
HORIZON = 500
EXTRA_OBS = ["target_bin_pos", "bin1_pos"]
PHASE = "reach"

OBJ = "Bread"
OBJ_REST_DZ = 0.023  # the bread's origin (obs Bread_pos) sits this far above the floor it rests on (m)
YAW_PERIOD = np.pi / 2  # 4.8 x 4 cm: either pair of faces fits between the fingers
BIN_INNER = np.array([0.19, 0.24])  # bin1 walls' inner faces, x and y from bin1_pos (m)
HAND_HALF = (0.104, 0.032)  # Panda hand half length along the finger axis, half width across it (m)
WALL_MARGIN = 0.01  # keep the hand's footprint this far inside bin1's walls if a face-aligned yaw can (m)
FLOOR_DZ = 0.02  # bin floor top above target_bin_pos z (m)
KP_POS = 10.0  # action per metre of position error
KP_ORI = 2.0  # action per radian of orientation error
HOVER = 0.08  # reach this far above the bread's origin before descending (top is 2.5 cm above it) (m)
GRASP_DZ = 0.0  # eef above the bread's origin when closing: the hand is 3.1 cm above the eef (m)
XY_TOL = 0.01  # xy error to leave reach (m)
Z_TOL = 0.01  # z error to close the gripper (m)
YAW_TOL = 0.1  # yaw error to start descending (rad)
GRASP_STEPS = 15  # steps with the gripper closing before lifting
CARRY_DZ = 0.20  # carry the bread's origin this far above target_bin_pos z: bottom 7 cm over the walls (m)
PLACE_SHIFT = np.array([0.0, 0.0])  # aim this far from the quadrant centre (m)
CARRY_TOL = 0.01  # xy error over the target to start lowering (m)
RELEASE_GAP = 0.02  # open when the bread's bottom is this far above the bin floor (m)
RELEASE_STEPS = 10  # steps with the gripper opening before retreating
SLIP_DIST = 0.03  # bread moved this far from where it sat in the gripper at grasp time = lost it (m)

_s = {}


def reset():
    global PHASE
    PHASE = "reach"
    _s.clear()
    _s.update(count=0, grasp_pos=None, rel=np.zeros(3), psi=0.0)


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


def _wrap(angle, period):
    """angle folded into [-period/2, period/2)."""
    return (angle + period / 2) % period - period / 2


def _hand_margin(psi, obj, bin_pos):
    """Smallest gap between the hand's footprint at yaw psi over obj and bin1's walls (m)."""
    axis = np.abs([np.sin(psi), np.cos(psi)])  # |x|, |y| of the finger axis
    extent = HAND_HALF[0] * axis + HAND_HALF[1] * axis[::-1]
    return np.min(BIN_INNER - np.abs(obj[:2] - bin_pos[:2]) - extent)


def _grasp_yaw(obj, obj_yaw, bin_pos):
    faces = [_wrap(obj_yaw, YAW_PERIOD), _wrap(obj_yaw + YAW_PERIOD, np.pi)]
    psi = max(faces, key=lambda p: _hand_margin(p, obj, bin_pos))
    if _hand_margin(psi, obj, bin_pos) >= WALL_MARGIN:
        return psi
    return max([0.0, -np.pi / 2] + faces, key=lambda p: _hand_margin(p, obj, bin_pos))


def _action(obs, pos_err, grip, psi):
    """P-control on a position error; gripper held pointing straight down at yaw psi."""
    R = _quat2mat(obs["robot0_eef_quat"])
    c, s = np.cos(psi), np.sin(psi)
    Rd = np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])
    ori_err = 0.5 * sum(np.cross(R[:, i], Rd[:, i]) for i in range(3))
    pos = np.clip(KP_POS * np.asarray(pos_err), -1, 1)
    rot = np.clip(KP_ORI * ori_err, -1, 1)
    return np.concatenate([pos, rot, [grip]])


def get_action(obs):
    global PHASE
    eef, obj = obs["robot0_eef_pos"], obs[OBJ + "_pos"]
    goal = obs["target_bin_pos"] + np.append(PLACE_SHIFT, 0.0)
    carry_z = goal[2] + CARRY_DZ
    release_z = goal[2] + FLOOR_DZ + OBJ_REST_DZ + RELEASE_GAP
    # yaw: close on a pair of faces unless the hand (20 cm long, 3.1 cm above the eef, so below the wall tops
    # at the grasp) would then overhang a wall of bin1; then turn its long axis along the nearest walls
    psi = _grasp_yaw(obj, _yaw(obs[OBJ + "_quat"]), obs["bin1_pos"])

    if PHASE in ("lift", "carry", "lower") and np.linalg.norm(obj - eef - _s["rel"]) > SLIP_DIST:
        PHASE = "reach"

    # reach: above the bread (rise first if below the hover height, so we never sweep through a wall)
    if PHASE == "reach":
        err = obj + [0, 0, HOVER] - eef
        if err[2] > 0.03:
            err[:2] *= 0.2
        yaw_err = abs(_wrap(psi - _yaw(obs["robot0_eef_quat"]), np.pi))
        if np.linalg.norm(err[:2]) < XY_TOL and abs(err[2]) < 0.02 and yaw_err < YAW_TOL:
            PHASE = "descend"
        return _action(obs, err, -1, psi)

    # descend
    if PHASE == "descend":
        err = obj + [0, 0, GRASP_DZ] - eef
        if abs(err[2]) < Z_TOL:
            PHASE, _s["count"], _s["grasp_pos"], _s["psi"] = "grasp", 0, eef.copy(), psi
            _s["rel"] = obj - eef
        return _action(obs, err, -1, psi)

    # grasp
    if PHASE == "grasp":
        _s["count"] += 1
        if _s["count"] >= GRASP_STEPS:
            PHASE = "lift"
        return _action(obs, _s["grasp_pos"] - eef, 1, _s["psi"])

    # lift: straight up out of bin1
    if PHASE == "lift":
        err = np.array([0, 0, carry_z - obj[2]])
        if err[2] < 0.03:
            PHASE = "carry"
        return _action(obs, err, 1, _s["psi"])

    # carry: steer the bread over its target quadrant
    if PHASE == "carry":
        err = np.array([goal[0] - obj[0], goal[1] - obj[1], carry_z - obj[2]])
        if np.linalg.norm(err[:2]) < CARRY_TOL:
            PHASE = "lower"
        return _action(obs, err, 1, _s["psi"])

    # lower
    if PHASE == "lower":
        err = np.array([goal[0] - obj[0], goal[1] - obj[1], release_z - obj[2]])
        if abs(err[2]) < 0.01:
            PHASE, _s["count"] = "release", 0
        return _action(obs, err, 1, _s["psi"])

    # release
    if PHASE == "release":
        _s["count"] += 1
        if _s["count"] >= RELEASE_STEPS:
            PHASE = "retreat"
        return _action(obs, [0, 0, 0], -1, _s["psi"])

    # retreat
    return _action(obs, [0, 0, 0.5], -1, _s["psi"])
