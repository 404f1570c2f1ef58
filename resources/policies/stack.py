"""Reference policy: Stack (Panda, OSC_POSE, control_freq 20, horizon 500).

Measured: 50/50 seeds 0-49 succeeded (100%, Wilson 95% CI 92.9-100%), mean 110 steps to success,
0.9 s of simulation per episode on this shared 2-core machine, 2026-12-13, robosuite 1.5.2, mujoco 3.9.0.

Phases: reach -> descend -> grasp -> lift -> carry -> lower -> release -> retreat
(-> reach again if cubeA slipped out of the gripper before it was over cubeB).
Strategy: grasp the red cubeA (4 cm) like Lift, gripper yaw turned to the pair of cubeA faces whose finger
axis points away from cubeB (a finger would land on cubeB when the cubes are close); then steer cubeA itself
(not the eef) to a point CARRY_DZ above the green cubeB (5 cm), lower it until its bottom is PLACE_GAP above
cubeB's top (centres 0.045 m apart), open, and back off upward. Success = cubeA off the table, touching cubeB,
not grasped.
"""

import numpy as np

ENV = "Stack"
ROBOT = "Panda"
CONTROLLER = "OSC_POSE"
HORIZON = 500
EXTRA_OBS = []
PHASE = "reach"

KP_POS = 10.0  # action per metre of position error
KP_ORI = 2.0  # action per radian of orientation error
HOVER = 0.08  # reach this far above cubeA's centre (m)
XY_TOL = 0.01  # xy error to leave reach (m)
Z_TOL = 0.01  # z error to close the gripper (m)
YAW_TOL = 0.1  # yaw error to start descending (rad)
GRASP_STEPS = 15  # steps with the gripper closing before lifting
STACK_DZ = 0.045  # cubeA centre above cubeB centre when stacked: 0.02 + 0.025 (m)
CARRY_DZ = 0.10  # carry cubeA's centre this far above cubeB's centre (m)
CARRY_TOL = 0.006  # xy error of cubeA over cubeB to start lowering (m)
PLACE_GAP = 0.005  # lower cubeA's bottom to this gap above cubeB's top before opening (m)
RELEASE_STEPS = 10  # steps with the gripper opening before retreating
SLIP_DIST = 0.04  # cubeA farther than this from the eef while carrying = lost it (m)

_s = {}


def reset():
    global PHASE
    PHASE = "reach"
    _s.clear()
    _s.update(count=0, grasp_pos=None, psi=0.0)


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
    pos = np.clip(KP_POS * np.asarray(pos_err), -1, 1)
    rot = np.clip(KP_ORI * ori_err, -1, 1)
    return np.concatenate([pos, rot, [grip]])


def get_action(obs):
    global PHASE
    eef, a, b = obs["robot0_eef_pos"], obs["cubeA_pos"], obs["cubeB_pos"]
    # grasp yaw: one of cubeA's two face-aligned yaws, the one whose finger axis points away from cubeB
    psi0 = (_yaw(obs["cubeA_quat"]) + np.pi / 4) % (np.pi / 2) - np.pi / 4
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
            PHASE = "descend"
        return _action(obs, err, psi, -1)

    # descend
    if PHASE == "descend":
        err = a - eef
        if abs(err[2]) < Z_TOL:
            PHASE, _s["count"], _s["grasp_pos"], _s["psi"] = "grasp", 0, eef.copy(), psi
        return _action(obs, err, psi, -1)

    # grasp
    if PHASE == "grasp":
        _s["count"] += 1
        if _s["count"] >= GRASP_STEPS:
            PHASE = "lift"
        return _action(obs, _s["grasp_pos"] - eef, _s["psi"], 1)

    # lift: straight up until cubeA clears cubeB
    if PHASE == "lift":
        err = [0, 0, b[2] + CARRY_DZ - a[2]]
        if err[2] < 0.02:
            PHASE = "carry"
        return _action(obs, err, _s["psi"], 1)

    # carry: steer cubeA (not the eef) above cubeB
    if PHASE == "carry":
        err = b + [0, 0, CARRY_DZ] - a
        if np.linalg.norm(err[:2]) < CARRY_TOL and abs(err[2]) < 0.02:
            PHASE = "lower"
        return _action(obs, err, _s["psi"], 1)

    # lower
    if PHASE == "lower":
        err = b + [0, 0, STACK_DZ + PLACE_GAP] - a
        if abs(err[2]) < 0.003:
            PHASE, _s["count"] = "release", 0
        return _action(obs, err, _s["psi"], 1)

    # release
    if PHASE == "release":
        _s["count"] += 1
        if _s["count"] >= RELEASE_STEPS:
            PHASE = "retreat"
        return _action(obs, [0, 0, 0], _s["psi"], -1)

    # retreat
    return _action(obs, [0, 0, 0.5], _s["psi"], -1)
