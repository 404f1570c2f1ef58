"""Reference policy: NutAssembly (Panda, OSC_POSE, control_freq 20, horizon 1000).

Measured: 50/50 seeds 0-49 succeeded (100%, Wilson 95% CI 92.9-100%), mean 334 steps to success
(305-387), 4.0-5.8 s per episode on this shared 2-core machine, 2026-12-13, robosuite 1.5.2, mujoco 3.9.0.

Phases, square nut then round nut: reach -> descend -> grasp -> lift -> carry -> lower -> release ->
retreat, PHASE "<phase>_square" / "<phase>_round"; then done.
Strategy: the NutAssemblySquare and NutAssemblyRound policies one after the other, the square nut onto
peg1 and the round nut onto peg2. Gripper yaw = nut yaw (from the (x, y, z, w) quaternion) modulo pi,
each yaw goal the smallest equivalent turn that keeps joint 7 in range; the grasped offset, in the nut's
frame and rotated by the nut's yaw at placing, puts the nut's centre over its peg; placing yaw is pi
(handle toward the robot: elsewhere the eef sits at or beyond the peg, near full stretch). Between the
nuts the eef rises above the peg tops, so it cannot sweep the placed nut or a peg. Success needs both
nuts on their pegs at once, the eef more than ~4.2 cm from both nut centres.
"""

import numpy as np

ENV = "NutAssembly"
ROBOT = "Panda"
CONTROLLER = "OSC_POSE"
HORIZON = 1000
EXTRA_OBS = ["peg1_pos", "peg2_pos", "SquareNut_handle_pos", "RoundNut_handle_pos"]

# per nut, in order: obs prefix, phase label, peg and handle facts, and how far beyond the handle site to
# grasp, clear of the nut's ring (m)
NUTS = (
    dict(name="SquareNut", label="square", peg="peg1_pos", handle="SquareNut_handle_pos", grasp_out=0.008),
    dict(name="RoundNut", label="round", peg="peg2_pos", handle="RoundNut_handle_pos", grasp_out=0.012),
)
# nut yaw over the peg: pi points the handle at the robot (fits both pegs: the square one takes any
# multiple of pi/2); with the handle at +x or +-y the arm is near full stretch over the peg and OSC
# cannot pull a straight arm back
PLACE_YAW = np.pi
Q7_LIMIT = 2.8             # Panda joint 7 range is +-2.9 rad; it changes by minus the eef yaw change
MAX_TURN = 1.0             # largest yaw step asked of the wrist at once (rad)
KP_POS = 10.0              # action per metre of position error (1.0 = 5 cm step)
KP_ROT = 4.0               # action per radian of orientation error (1.0 = 0.5 rad step)
HOVER = 0.08               # reach height above the handle (m)
GRASP_DZ = 0.003           # grip site height above the handle centre when closing (m)
CARRY_Z = 0.08             # nut-centre height above the peg top while carrying (m)
PEG_TOP = 0.10             # peg body position is its centre; its half height is 0.1 m
RELEASE_DZ = 0.02          # open when the nut's centre is this far below the peg top (m)
RETREAT_Z = 0.06           # rise this far above the peg tops before going for the next nut (m)
POS_TOL, YAW_TOL = 0.006, 0.05
GRASP_STEPS, RELEASE_STEPS = 12, 15

PHASE = "reach_square"
_state = {}


def reset():
    global PHASE
    PHASE = "reach_square"
    _state.clear()
    _state.update(t=0, nut=0, phase="reach")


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
    if _state["nut"] == len(NUTS):
        PHASE = "done"
        return action(obs, obs["robot0_eef_pos"] + [0, 0, 0.05], eef_yaw(obs), -1)
    nut = NUTS[_state["nut"]]
    act = nut_step(obs, nut)
    PHASE = f"{_state['phase']}_{nut['label']}"
    return act


def nut_step(obs, nut):
    """One step of putting `nut` on its peg; _state["phase"] is the phase within."""
    eef = obs["robot0_eef_pos"]
    handle, peg = obs[nut["handle"]], obs[nut["peg"]]
    nut_pos, nut_yaw = obs[f"{nut['name']}_pos"], yaw_of(obs[f"{nut['name']}_quat"])
    psi = eef_yaw(obs)
    grasp_yaw = psi + wrist_turn(obs, nut_yaw - psi, np.pi)   # fingers across the handle (gripper: pi)
    grip_point = handle + rot_z(nut_yaw) @ [nut["grasp_out"], 0, GRASP_DZ]
    phase = _state["phase"]

    # reach: above the handle, yaw aligned
    if phase == "reach":
        target = grip_point + [0, 0, HOVER]
        if np.linalg.norm(target - eef) < 2 * POS_TOL and abs(grasp_yaw - psi) < YAW_TOL:
            _state["phase"] = "descend"
        return action(obs, target, grasp_yaw, -1)

    # descend: straight down onto the handle, still tracking it
    if phase == "descend":
        target = grip_point
        if np.linalg.norm(target - eef) < POS_TOL:
            _state["phase"], _state["t0"] = "grasp", _state["t"]
        return action(obs, target, grasp_yaw, -1)

    # grasp: close in place
    if phase == "grasp":
        if _state["t"] - _state["t0"] >= GRASP_STEPS:
            _state["phase"] = "lift"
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
    if phase == "lift":
        target = eef.copy()
        target[2] = top + CARRY_Z + offset[2]
        if nut_pos[2] > top + CARRY_Z - 0.02:
            _state["phase"] = "carry"
        return action(obs, target, psi, 1)

    # carry: nut centre over the peg, handle turned toward the robot
    if phase == "carry":
        target = over_peg.copy()
        target[2] = top + CARRY_Z + offset[2]
        if np.linalg.norm((peg - nut_pos)[:2]) < 0.004 and abs(carry_yaw - psi) < YAW_TOL:
            _state["phase"] = "lower"
        return action(obs, target, carry_yaw, 1)

    # lower: slide the nut down over the peg
    if phase == "lower":
        target = over_peg.copy()
        target[2] = top - 2 * RELEASE_DZ + offset[2]
        if nut_pos[2] < top - RELEASE_DZ:
            _state["phase"], _state["t0"] = "release", _state["t"]
        return action(obs, target, carry_yaw, 1)

    # release: open in place
    if phase == "release":
        if _state["t"] - _state["t0"] >= RELEASE_STEPS:
            _state["phase"] = "retreat"
        return action(obs, eef, psi, -1)

    # retreat: straight up above the peg tops, then on to the next nut
    if eef[2] > top + RETREAT_Z:
        _state.update(nut=_state["nut"] + 1, phase="reach")
    return action(obs, [eef[0], eef[1], top + RETREAT_Z + 0.02], psi, -1)
