"""Reference policy: TwoArmHandover (two Pandas, configuration 'opposed', OSC_POSE, control_freq 20, horizon 500).

Measured: 50/50 seeds 0-49 succeeded (100%, Wilson 95% CI 93-100%) through `roboscribe-mcp test --env
TwoArmHandover -n 50`, mean 188 steps to success (161-279), 9387 steps in 786 s on 2 workers on this shared 2-core
machine under load, 2026-12-19, robosuite 1.5.2, mujoco 3.9.0.

Phases: reach -> descend -> grasp -> lift -> carry -> approach -> insert -> handoff -> release -> retreat.
Strategy: robot0 (the -y side) grasps the hammer's handle top-down, 3.5 cm from its middle toward the head,
lifts it and turns it so the head points at itself (world -y) and the free end of the handle at robot1. robot1
waits with its gripper tipped 50 deg toward robot0, then moves onto the free end along its approach axis and closes; robot0
opens and backs away. Success (robosuite's _check_success): robot1 holds the handle, robot0 touches no part of
the hammer, and the hammer is more than 0.10 m above the table. Targets are world coordinates turned into each
robot's base frame: in the 'opposed' layout robot0's base is turned +90 deg about z and robot1's -90 deg, the OSC
takes position and rotation deltas in the base frame, and robotN_eef_quat is the hand's orientation in the world.
A gripper pointing straight down reaches only about 0.7 m from its base, so the hand-over happens with robot0's
hand at y = -0.06 (pointing down) and robot1's tipped 50 deg toward robot0, which reaches farther.
"""

import numpy as np

ENV = "TwoArmHandover"
ROBOT = "Panda"
CONFIGURATION = "opposed"
CONTROLLER = "OSC_POSE"
HORIZON = 500
EXTRA_OBS = []
PHASE = "reach"

BASE_YAW = (np.pi / 2, -np.pi / 2)  # base-to-world rotation about z of robot0 and robot1 ('opposed')
KP_POS = 10.0
KP_ORI = 2.0
HOVER = 0.08
GRASP_Z = 0.822  # robot0's eef height when closing on the handle lying on the table (m)
G0_OFFSET = 0.035  # robot0 grasps this far from the handle's middle toward the head (m)
G1_OFFSET = 0.045  # robot1 grasps this far from the handle's middle toward the free end (m)
CARRY_Z = 1.0  # handle height during the hand-over (m)
HANDOVER_G0 = np.array([0.0, -0.06, CARRY_Z])  # robot0's hand during the hand-over
WAIT1 = np.array([0.0, 0.25, 1.10])  # robot1 waits here, its gripper tipped toward robot0
PITCH1 = np.radians(50)  # robot1's tip: a gripper pointing straight down reaches about 0.7 m from its base
PITCH_STEPS = 60  # robot1 tips its gripper over this many steps from the start
PRE = 0.08  # robot1 lines up this far back along its approach axis before moving onto the handle (m)
YAW_RATE = 0.05  # rad per step robot0 turns the hammer
Q7_LIMIT = 2.75  # keep Panda joint 7 inside this (its range is +-2.90 rad)
XY_TOL, Z_TOL, POS_TOL, YAW_TOL = 0.01, 0.008, 0.012, 0.1
CLOSE_STEPS = 15
OPEN_STEPS = 10
RETREAT = np.array([0.0, -0.12, 0.08])  # robot0 backs off by this after letting go (m)

_s = {}


def reset():
    global PHASE
    PHASE = "reach"
    _s.clear()
    _s.update(count=0)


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
    """Gripper pointing down, eef x axis at world yaw psi; the fingers close along the eef y axis."""
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])


def _pitched(psi, pitch):
    """_down(psi) tipped by `pitch` about its own finger axis, the fingertips leaning toward the eef x axis."""
    c, s = np.cos(pitch), np.sin(pitch)
    return _down(psi) @ np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _yaw(R):
    return np.arctan2(R[1, 0], R[0, 0])


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def _arm(obs, i, target, Rd, grip):
    """One robot's 7 entries: P-control toward a world target position and world orientation Rd."""
    Rb = _rz(BASE_YAW[i])
    R = _quat2mat(obs[f"robot{i}_eef_quat"])
    ori_err = 0.5 * sum(np.cross(R[:, k], Rd[:, k]) for k in range(3))
    pos = np.clip(KP_POS * (Rb.T @ (target - obs[f"robot{i}_eef_pos"])), -1, 1)
    rot = np.clip(KP_ORI * (Rb.T @ ori_err), -1, 1)
    return np.concatenate([pos, rot, [grip]])


def _plan(obs):
    """robot0's grasp yaw and its turn bringing the head to -y, with the wrist joint (joint 7) kept in its range.

    With the gripper pointing down, turning the hand by +d in world yaw moves joint 7 by about -d (measured).
    """
    a = _quat2mat(obs["hammer_quat"])[:, 2]  # handle axis, toward the head
    theta = np.arctan2(a[1], a[0])
    turn = _wrap(-np.pi / 2 - theta)
    yaw0 = _yaw(_quat2mat(obs["robot0_eef_quat"]))
    q7 = float(obs["robot0_joint_pos"][6])
    options = []
    for psi in (theta, theta + np.pi):  # eef x along the handle: the fingers close across it
        d = _wrap(psi - yaw0)
        for t in (turn, turn - 2 * np.pi, turn + 2 * np.pi):
            ends = (q7 - d, q7 - d - t)
            if all(abs(q) < Q7_LIMIT for q in ends):
                options.append((abs(d) + abs(t), yaw0 + d, t))
    if not options:  # cannot happen with a 5.8 rad joint range; keep the shortest turn
        options.append((0.0, yaw0 + _wrap(theta - yaw0), turn))
    _, psi, turn = min(options)
    _s.update(psi=psi, turn=turn, done=0.0)


def get_action(obs):
    global PHASE
    c = obs["hammer_pos"]  # the handle's middle
    a = _quat2mat(obs["hammer_quat"])[:, 2]
    e0, e1 = obs["robot0_eef_pos"], obs["robot1_eef_pos"]
    _s["t"] = _s.get("t", -1) + 1
    wait1 = _pitched(BASE_YAW[1], PITCH1 * min(1.0, _s["t"] / PITCH_STEPS))
    hold1 = _arm(obs, 1, WAIT1, wait1, -1.0)
    if "psi" not in _s:
        _plan(obs)
    psi = _s["psi"]

    if PHASE in ("reach", "descend"):
        g0 = c + G0_OFFSET * a
        if PHASE == "reach":
            target = np.array([g0[0], g0[1], GRASP_Z + HOVER])
            R0 = _quat2mat(obs["robot0_eef_quat"])
            if np.linalg.norm((target - e0)[:2]) < XY_TOL and abs(_wrap(psi - _yaw(R0))) < YAW_TOL:
                PHASE = "descend"
        else:
            target = np.array([g0[0], g0[1], GRASP_Z])
            if abs(target[2] - e0[2]) < Z_TOL and np.linalg.norm((target - e0)[:2]) < XY_TOL:
                PHASE = "grasp"
                _s.update(count=0, g0=target)
        return np.concatenate([_arm(obs, 0, target, _down(psi), -1.0), hold1])

    if PHASE == "grasp":
        _s["count"] += 1
        if _s["count"] >= CLOSE_STEPS:
            PHASE = "lift"
        return np.concatenate([_arm(obs, 0, _s["g0"], _down(psi), 1.0), hold1])

    if PHASE == "lift":
        target = np.array([_s["g0"][0], _s["g0"][1], CARRY_Z])
        if abs(target[2] - e0[2]) < 0.05:  # held off centre, the hand sags a few cm under the P-control
            PHASE = "carry"
        return np.concatenate([_arm(obs, 0, target, _down(psi), 1.0), hold1])

    # from here on robot0 turns the hammer (gradually, so the orientation error stays small) and holds it
    if PHASE == "carry":
        step = np.clip(_s["turn"] - _s["done"], -YAW_RATE, YAW_RATE)
        _s["done"] += step
    down0 = _down(psi + _s["done"])
    if PHASE == "carry":
        if abs(_s["turn"] - _s["done"]) < 1e-9 and np.linalg.norm(HANDOVER_G0 - e0) < POS_TOL:
            PHASE = "approach"
        return np.concatenate([_arm(obs, 0, HANDOVER_G0, down0, 1.0), hold1])

    g1 = c - G1_OFFSET * a
    # robot1's eef x along the handle toward the head, fingers across it, tipped by PITCH1
    R1d = _pitched(np.arctan2(a[1], a[0]), PITCH1)
    if PHASE == "approach":
        target = g1 - PRE * R1d[:, 2]
        if np.linalg.norm(target - e1) < POS_TOL:
            PHASE = "insert"
        return np.concatenate([_arm(obs, 0, HANDOVER_G0, down0, 1.0), _arm(obs, 1, target, R1d, -1.0)])

    if PHASE == "insert":
        if np.linalg.norm(g1 - e1) < POS_TOL * 0.7:
            PHASE = "handoff"
            _s.update(count=0, g1=g1.copy())
        return np.concatenate([_arm(obs, 0, HANDOVER_G0, down0, 1.0), _arm(obs, 1, g1, R1d, -1.0)])

    if PHASE == "handoff":
        _s["count"] += 1
        if _s["count"] >= CLOSE_STEPS:
            PHASE = "release"
            _s["count"] = 0
        return np.concatenate([_arm(obs, 0, HANDOVER_G0, down0, 1.0), _arm(obs, 1, _s["g1"], R1d, 1.0)])

    if PHASE == "release":
        _s["count"] += 1
        if _s["count"] >= OPEN_STEPS:
            PHASE = "retreat"
        return np.concatenate([_arm(obs, 0, HANDOVER_G0, down0, -1.0), _arm(obs, 1, _s["g1"], R1d, 1.0)])

    # retreat: robot0 backs away open, robot1 keeps the hammer where it took it
    return np.concatenate([_arm(obs, 0, HANDOVER_G0 + RETREAT, down0, -1.0), _arm(obs, 1, _s["g1"], R1d, 1.0)])
