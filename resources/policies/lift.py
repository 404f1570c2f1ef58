"""Reference policy: Lift (Panda, OSC_POSE, control_freq 20, horizon 300).

Measured: 50/50 seeds 0-49 succeeded (100%, Wilson 95% CI 92.9-100%), mean 51 steps to success,
0.3 s of simulation per episode on this shared 2-core machine, 2026-12-13, robosuite 1.5.2, mujoco 3.9.0.

Phases: reach -> descend -> grasp -> lift (-> reach again if the cube slipped).
Strategy: proportional control of the eef position toward a point above the cube, gripper pointing straight
down with its yaw turned to the nearest cube face (cube yaw mod 90 deg), descend until the finger pads are at
the cube centre, close for GRASP_STEPS, then lift the cube LIFT_HEIGHT above where it was grasped. Success is
the cube centre 4 cm above the table top.
"""

import numpy as np

ENV = "Lift"
ROBOT = "Panda"
CONTROLLER = "OSC_POSE"
HORIZON = 300
EXTRA_OBS = []
PHASE = "reach"

KP_POS = 10.0  # action per metre of position error (1.0 = 5 cm goal step)
KP_ORI = 2.0  # action per radian of orientation error (1.0 = 0.5 rad goal step)
HOVER = 0.08  # reach this far above the cube centre before descending (m)
GRASP_DZ = 0.0  # eef height relative to the cube centre when closing (m)
XY_TOL = 0.01  # xy error to leave reach (m)
Z_TOL = 0.01  # z error to close the gripper (m)
YAW_TOL = 0.1  # yaw error to start descending (rad)
GRASP_STEPS = 15  # steps with the gripper closing before lifting
LIFT_HEIGHT = 0.15  # lift target above the grasp point (m)
SLIP_DIST = 0.04  # cube farther than this from the eef while lifting = lost it (m)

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


def _action(obs, target, psi, grip):
    """P-control toward target position and the down-pointing orientation at yaw psi."""
    R = _quat2mat(obs["robot0_eef_quat"])
    Rd = _down(psi)
    ori_err = 0.5 * sum(np.cross(R[:, i], Rd[:, i]) for i in range(3))
    pos = np.clip(KP_POS * (target - obs["robot0_eef_pos"]), -1, 1)
    rot = np.clip(KP_ORI * ori_err, -1, 1)
    return np.concatenate([pos, rot, [grip]])


def get_action(obs):
    global PHASE
    eef, cube = obs["robot0_eef_pos"], obs["cube_pos"]
    # nearest cube face: cube yaw folded into [-45, 45) deg
    psi = (_yaw(obs["cube_quat"]) + np.pi / 4) % (np.pi / 2) - np.pi / 4
    gripper_yaw = _yaw(obs["robot0_eef_quat"])

    # reach
    if PHASE == "reach":
        target = cube + [0, 0, HOVER]
        yaw_err = abs((psi - gripper_yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4)
        if np.linalg.norm((target - eef)[:2]) < XY_TOL and abs(target[2] - eef[2]) < 0.02 and yaw_err < YAW_TOL:
            PHASE = "descend"
        return _action(obs, target, psi, -1)

    # descend
    if PHASE == "descend":
        target = cube + [0, 0, GRASP_DZ]
        if abs(target[2] - eef[2]) < Z_TOL:
            PHASE, _s["count"], _s["grasp_pos"], _s["psi"] = "grasp", 0, eef.copy(), psi
        return _action(obs, target, psi, -1)

    # grasp
    if PHASE == "grasp":
        _s["count"] += 1
        if _s["count"] >= GRASP_STEPS:
            PHASE = "lift"
        return _action(obs, _s["grasp_pos"], _s["psi"], 1)

    # lift
    if np.linalg.norm(cube - eef) > SLIP_DIST:
        PHASE = "reach"
        return _action(obs, eef + [0, 0, 0.05], psi, -1)
    return _action(obs, _s["grasp_pos"] + [0, 0, LIFT_HEIGHT], _s["psi"], 1)
