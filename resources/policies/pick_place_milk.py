"""Reference policy: PickPlaceMilk (Panda, OSC_POSE, control_freq 20, horizon 500).

Measured: 50/50 seeds 0-49 succeeded (100%, Wilson 95% CI 92.9-100%), mean 135 steps to success,
1.1 s of simulation per episode on this shared 2-core machine, 2026-12-13, robosuite 1.5.2, mujoco 3.9.0.

Phases: reach -> descend -> grasp -> lift -> carry -> lower -> release -> retreat
(-> reach again if the carton slipped out of the gripper on the way).
Strategy: the milk carton (4 x 4 cm, 14.4 cm tall, origin 6.1 cm above its bottom, a gable top whose
ridge runs along its local y) starts anywhere in bin1, at any yaw; its target is the centre of its bin2
quadrant (scene fact target_bin_pos). Reach above it with the gripper pointing down and its fingers
turned to close on the carton's gable ends (its local y axis; yaw mod 180 deg, picked in YAW_CENTER
+- 90 deg so joint 7 keeps room for the swing to bin2), descend until the eef is 6 cm above the origin
(the hand is 3.1 cm above the eef and the ridge 8.3 cm above the origin: a lower grasp drives the palm
into the ridge and knocks the carton over), close, lift straight up until the carton's bottom clears the
10 cm bin walls, steer the carton itself over the target, lower it until its bottom is RELEASE_GAP above
the bin floor, open, and go straight up.
Success = carton inside its quadrant and the eef more than 4.3 cm from its origin.
"""

import numpy as np

ENV = "PickPlaceMilk"
ROBOT = "Panda"
CONTROLLER = "OSC_POSE"
HORIZON = 500
EXTRA_OBS = ["target_bin_pos"]
PHASE = "reach"

OBJ = "Milk"
OBJ_REST_DZ = 0.061  # the carton's origin (obs Milk_pos) sits this far above the floor it stands on (m)
YAW_PERIOD = np.pi  # close on the two gable-end faces (body +-y): they stay 4 cm wide up to the ridge
YAW_CENTER = 0.5  # pick the grasp yaw in YAW_CENTER +- 90 deg: the swing to bin2 winds joint 7 up by
#   0.5-0.9 rad while the yaw is held, so grasp with the wrist wound the other way (rad)
FLOOR_DZ = 0.02  # bin floor top above target_bin_pos z (m)
KP_POS = 10.0  # action per metre of position error
KP_ORI = 2.0  # action per radian of orientation error
HOVER = 0.13  # reach this far above the carton's origin before descending (ridge is 8.3 cm above it) (m)
GRASP_DZ = 0.06  # eef above the carton's origin when closing: the hand is 3.1 cm above the eef, the ridge 8.3 (m)
XY_TOL = 0.01  # xy error to leave reach (m)
Z_TOL = 0.01  # z error to close the gripper (m)
YAW_TOL = 0.1  # yaw error to start descending (rad)
GRASP_STEPS = 15  # steps with the gripper closing before lifting
CARRY_DZ = 0.23  # carry the carton's origin this far above target_bin_pos z: bottom 4 cm over the walls (m)
PLACE_SHIFT = np.array([0.0, 0.0])  # aim this far from the quadrant centre (m)
CARRY_TOL = 0.01  # xy error over the target to start lowering (m)
RELEASE_GAP = 0.02  # open when the carton's bottom is this far above the bin floor (m)
RELEASE_STEPS = 10  # steps with the gripper opening before retreating
SLIP_DIST = 0.03  # carton moved this far from where it sat in the gripper at grasp time = lost it (m)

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
    # eef x axis along the carton's x axis: the fingers (eef y axis) close along the carton's y axis
    psi = _wrap(_yaw(obs[OBJ + "_quat"]) - YAW_CENTER, YAW_PERIOD) + YAW_CENTER

    if PHASE in ("lift", "carry", "lower") and np.linalg.norm(obj - eef - _s["rel"]) > SLIP_DIST:
        PHASE = "reach"

    # reach: above the carton (rise first if below the hover height, so we never sweep through a wall)
    if PHASE == "reach":
        err = obj + [0, 0, HOVER] - eef
        if err[2] > 0.03:
            err[:2] *= 0.2
        yaw_err = abs(_wrap(psi - _yaw(obs["robot0_eef_quat"]), YAW_PERIOD))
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

    # carry: steer the carton over its target quadrant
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
