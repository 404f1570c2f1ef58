"""Reference policy: TwoArmLift (two Pandas, configuration 'opposed', OSC_POSE, control_freq 20, horizon 400).

Measured: 50/50 seeds 0-49 succeeded (100%, Wilson 95% CI 93-100%) through `roboscribe-mcp test --env TwoArmLift
-n 50`, mean 92 steps to success (83-106), 4624 steps in 398 s on 2 workers on this shared 2-core machine under load
(load average 5-6), 2026-12-19, robosuite 1.5.2, mujoco 3.9.0.

Phases: reach -> descend -> grasp -> lift -> hold.
Strategy: each arm takes its own handle (robot0 handle0, robot1 handle1). Targets are worked out in world
coordinates and turned into each robot's base frame, because in the 'opposed' layout robot0's base is turned
+90 deg about z and robot1's -90 deg: the OSC takes position and rotation deltas in the base frame, and
robotN_eef_quat is the hand's orientation in the world frame. The gripper points down with its fingers closing
along the line from the pot centre to the handle, so they close across the handle bar. Both arms descend, close,
then rise together along one shared height target, so the pot stays level. Success is the pot bottom 0.10 m
above the table top.
"""

import numpy as np

ENV = "TwoArmLift"
ROBOT = "Panda"
CONFIGURATION = "opposed"
CONTROLLER = "OSC_POSE"
HORIZON = 400
EXTRA_OBS = []
PHASE = "reach"

# Base yaw of robot0 and robot1 in the 'opposed' layout (base-to-world rotation about z), and base positions.
BASE_YAW = (np.pi / 2, -np.pi / 2)
KP_POS = 10.0  # action per metre of position error (1.0 = 5 cm goal step)
KP_ORI = 2.0  # action per radian of orientation error
MAX_STEP = 0.6  # action cap while reaching, so the two arms arrive at about the same time
HOVER = 0.08  # reach this far above the handle before descending (m)
GRASP_DZ = -0.005  # eef height relative to the handle site when closing (m)
XY_TOL = 0.01
Z_TOL = 0.008
YAW_TOL = 0.1
GRASP_STEPS = 18
LIFT = 0.18  # rise of the shared height target above the grasp height (m)
LIFT_RATE = 0.004  # metres per step the shared height target rises

_s = {}


def reset():
    global PHASE
    PHASE = "reach"
    _s.clear()
    _s.update(count=0, z0=None, lift=0.0)


def _quat2mat(q):
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def _rz(yaw):
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _down(psi):
    """Gripper pointing down, eef x axis at yaw psi; the fingers close along the eef y axis."""
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])


def _yaw_of(R):
    return np.arctan2(R[1, 0], R[0, 0])


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def _arm(obs, i, target_world, psi_world, grip, cap=1.0):
    """One robot's 7 entries: P-control toward a world target with the gripper down at world yaw psi."""
    Rb = _rz(BASE_YAW[i])
    R = _quat2mat(obs[f"robot{i}_eef_quat"])  # hand orientation, world frame
    psi = psi_world
    # the hand is symmetric under a half turn: pick the nearer of psi and psi + pi
    if abs(_wrap(psi - _yaw_of(R))) > np.pi / 2:
        psi += np.pi
    Rd = _down(psi)
    ori_err = 0.5 * sum(np.cross(R[:, k], Rd[:, k]) for k in range(3))
    err_base = Rb.T @ (target_world - obs[f"robot{i}_eef_pos"])
    pos = np.clip(KP_POS * err_base, -cap, cap)
    rot = np.clip(KP_ORI * (Rb.T @ ori_err), -1, 1)
    yaw_err = abs(_wrap(psi - _yaw_of(R)))
    return np.concatenate([pos, rot, [grip]]), yaw_err


def get_action(obs):
    global PHASE
    pot = obs["pot_pos"]
    handles = [obs["handle0_xpos"], obs["handle1_xpos"]]
    # fingers close along the radial line pot centre -> handle: eef y axis along it, so eef x at +90 deg
    psis = [np.arctan2(h[1] - pot[1], h[0] - pot[0]) + np.pi / 2 for h in handles]
    eefs = [obs["robot0_eef_pos"], obs["robot1_eef_pos"]]

    if PHASE == "reach":
        targets = [h + np.array([0, 0, HOVER]) for h in handles]
        acts = [_arm(obs, i, targets[i], psis[i], -1.0, MAX_STEP) for i in range(2)]
        if all(np.linalg.norm((targets[i] - eefs[i])[:2]) < XY_TOL and acts[i][1] < YAW_TOL for i in range(2)):
            PHASE = "descend"
        return np.concatenate([a for a, _ in acts])

    if PHASE == "descend":
        targets = [h + np.array([0, 0, GRASP_DZ]) for h in handles]
        acts = [_arm(obs, i, targets[i], psis[i], -1.0, MAX_STEP) for i in range(2)]
        if all(abs(targets[i][2] - eefs[i][2]) < Z_TOL and np.linalg.norm((targets[i] - eefs[i])[:2]) < XY_TOL
               for i in range(2)):
            PHASE = "grasp"
            _s["count"] = 0
            _s["grasp"] = [t.copy() for t in targets]
        return np.concatenate([a for a, _ in acts])

    if PHASE == "grasp":
        _s["count"] += 1
        acts = [_arm(obs, i, _s["grasp"][i], psis[i], 1.0) for i in range(2)]
        if _s["count"] >= GRASP_STEPS:
            PHASE = "lift"
            _s["lift"] = 0.0
        return np.concatenate([a for a, _ in acts])

    # lift, then hold: one shared height target for both hands, so the pot stays level
    _s["lift"] = min(LIFT, _s["lift"] + LIFT_RATE)
    if _s["lift"] >= LIFT:
        PHASE = "hold"
    z = max(g[2] for g in _s["grasp"]) + _s["lift"]
    targets = [np.array([g[0], g[1], z]) for g in _s["grasp"]]
    acts = [_arm(obs, i, targets[i], psis[i], 1.0) for i in range(2)]
    return np.concatenate([a for a, _ in acts])
