"""Reference policy: NutAssemblySquare (Panda, OSC_POSE, control_freq 20, horizon 500).

Measured: 50/50 seeds 0-49 succeeded (100%, Wilson 95% CI 92.9-100%), mean 155 steps to success
(139-187), 1.6-2.5 s per episode on this shared 2-core machine, 2026-12-13, robosuite 1.5.2, mujoco 3.9.0.

Phases: reach -> descend -> grasp -> lift -> carry -> lower -> release -> done.
Strategy: the handle sticks out along the nut's local +x and the fingers close along the eef's local y,
so the gripper's yaw must equal the nut's yaw (from the (x, y, z, w) quaternion: atan2(2(wz + xy),
1 - 2(y^2 + z^2))) modulo pi, the gripper being symmetric under a half turn. Every yaw goal is the
smallest equivalent turn that keeps joint 7 inside its range, servoed from the current eef quaternion
with the gripper pointing straight down. The grasp is 8 mm beyond the handle site, clear of the ring.
To place, the grasped offset (eef - nut centre, in the nut's frame) is rotated by the nut's yaw at
placing: eef target = peg + Rz(yaw + turn still to go) @ offset puts the nut's centre over the peg.
Placing yaw is pi (handle toward the robot): any multiple of pi/2 fits the square peg (4-fold symmetry),
but with the handle at 0 or +-pi/2 the eef sits at or beyond the peg, where the arm is near full
stretch. Success needs the nut's centre within 3 cm of the peg in x and y, below table + 5 cm, and the
eef more than ~4.2 cm from the nut's centre (holding the handle 6 cm out already is).
"""

import numpy as np

ENV = "NutAssemblySquare"
ROBOT = "Panda"
CONTROLLER = "OSC_POSE"
HORIZON = 500
EXTRA_OBS = ["peg1_pos", "SquareNut_handle_pos"]

NUT, PEG, HANDLE = "SquareNut", "peg1_pos", "SquareNut_handle_pos"
# nut yaw over the peg: any multiple of pi/2 fits the square peg (4-fold symmetry), pi points the handle
# at the robot so the eef stays 6 cm short of the peg; at pi/2 or 0 the arm is near full stretch there
# and OSC cannot pull a straight arm back
PLACE_YAW = np.pi
Q7_LIMIT = 2.8             # Panda joint 7 range is +-2.9 rad; it changes by minus the eef yaw change
MAX_TURN = 1.0             # largest yaw step asked of the wrist at once (rad)
KP_POS = 10.0              # action per metre of position error (1.0 = 5 cm step)
KP_ROT = 4.0               # action per radian of orientation error (1.0 = 0.5 rad step)
HOVER = 0.08               # reach height above the handle (m)
GRASP_OUT = 0.008          # grasp this far beyond the handle site, away from the nut's ring (m)
GRASP_DZ = 0.003           # grip site height above the handle centre when closing (m)
CARRY_Z = 0.08             # nut-centre height above the peg top while carrying (m)
PEG_TOP = 0.10             # peg body position is its centre; its half height is 0.1 m
RELEASE_DZ = 0.02          # open when the nut's centre is this far below the peg top (m)
POS_TOL, YAW_TOL = 0.006, 0.05
GRASP_STEPS, RELEASE_STEPS = 12, 15

PHASE = "reach"
_state = {}


def reset():
    global PHASE
    PHASE = "reach"
    _state.clear()
    _state["t"] = 0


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
    """The yaw turn equivalent to dyaw modulo `period` that is smallest while keeping joint 7 in range."""
    q7 = obs["robot0_joint_pos"][6]
    turns = [wrap(dyaw, period) + k * period for k in range(-3, 4)]
    return min(turns, key=lambda a: (max(0.0, abs(q7 - a) - Q7_LIMIT), abs(a)))


def action(obs, target_pos, target_yaw, grip):
    """Servo the eef to target_pos, pointing straight down with its x axis at target_yaw."""
    R = quat_to_mat(obs["robot0_eef_quat"])
    psi = eef_yaw(obs)
    target_yaw = psi + np.clip(target_yaw - psi, -MAX_TURN, MAX_TURN)
    R_goal = rot_z(target_yaw) @ np.diag([1.0, -1.0, -1.0])
    dpos = KP_POS * (np.asarray(target_pos) - obs["robot0_eef_pos"])
    drot = KP_ROT * axis_angle(R_goal @ R.T)   # world-frame rotation taking current to goal
    return np.concatenate([np.clip(dpos, -1, 1), np.clip(drot, -1, 1), [grip]])


def get_action(obs):
    global PHASE
    _state["t"] += 1
    eef = obs["robot0_eef_pos"]
    handle, peg = obs[HANDLE], obs[PEG]
    nut_pos, nut_yaw = obs[f"{NUT}_pos"], yaw_of(obs[f"{NUT}_quat"])
    psi = eef_yaw(obs)
    grasp_yaw = psi + wrist_turn(obs, nut_yaw - psi, np.pi)   # fingers across the handle (gripper: pi)
    grip_point = handle + rot_z(nut_yaw) @ [GRASP_OUT, 0, GRASP_DZ]

    # reach: above the handle, yaw aligned
    if PHASE == "reach":
        target = grip_point + [0, 0, HOVER]
        if np.linalg.norm(target - eef) < 2 * POS_TOL and abs(grasp_yaw - psi) < YAW_TOL:
            PHASE = "descend"
        return action(obs, target, grasp_yaw, -1)

    # descend: straight down onto the handle, still tracking it
    if PHASE == "descend":
        target = grip_point
        if np.linalg.norm(target - eef) < POS_TOL:
            PHASE, _state["t0"] = "grasp", _state["t"]
        return action(obs, target, grasp_yaw, -1)

    # grasp: close in place
    if PHASE == "grasp":
        if _state["t"] - _state["t0"] >= GRASP_STEPS:
            PHASE = "lift"
        return action(obs, grip_point, grasp_yaw, 1)

    # place target: the grasped offset, in the nut's frame, rotated by the nut's yaw at placing (its
    # current yaw plus the turn still to go), so the eef heads for where it will hold the nut over the peg
    # and never swings beyond the peg while the wrist turns
    turn = wrist_turn(obs, PLACE_YAW - nut_yaw, 2 * np.pi)   # handle toward the robot
    carry_yaw = psi + turn
    offset = rot_z(nut_yaw).T @ (eef - nut_pos)
    over_peg = peg + rot_z(nut_yaw + turn) @ offset
    top = peg[2] + PEG_TOP

    # lift: straight up until the nut clears the peg top
    if PHASE == "lift":
        target = eef.copy()
        target[2] = top + CARRY_Z + offset[2]
        if nut_pos[2] > top + CARRY_Z - 0.02:
            PHASE = "carry"
        return action(obs, target, psi, 1)

    # carry: nut centre over the peg, handle turned toward the robot
    if PHASE == "carry":
        target = over_peg.copy()
        target[2] = top + CARRY_Z + offset[2]
        if np.linalg.norm((peg - nut_pos)[:2]) < 0.004 and abs(carry_yaw - psi) < YAW_TOL:
            PHASE = "lower"
        return action(obs, target, carry_yaw, 1)

    # lower: slide the nut down over the peg
    if PHASE == "lower":
        target = over_peg.copy()
        target[2] = top - 2 * RELEASE_DZ + offset[2]
        if nut_pos[2] < top - RELEASE_DZ:
            PHASE, _state["t0"] = "release", _state["t"]
        return action(obs, target, carry_yaw, 1)

    # release: open, then back off upwards
    if PHASE == "release":
        if _state["t"] - _state["t0"] >= RELEASE_STEPS:
            PHASE = "done"
        return action(obs, eef, psi, -1)

    # done: move up and away from the nut
    return action(obs, eef + [0, 0, 0.05], psi, -1)
