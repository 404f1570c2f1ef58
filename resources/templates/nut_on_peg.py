"""Template: grasp an object by a handle, put it over and onto a target (runs as NutAssemblySquare).

Copy, then adapt the lines marked `# TUNE:`. As it stands it is a working NutAssemblySquare policy
(Panda, OSC_POSE, control_freq 20, horizon 500; the tuned reference, resources/policies/
nut_assembly_square.py, measured 50/50 seeds). For the round nut use "RoundNut", "peg2_pos",
"RoundNut_handle_pos" and GRASP_OUT = 0.012.

Phases: reach -> descend -> grasp -> lift -> carry -> lower -> release -> done.
The geometry, all recomputed every step from the current obs (closed loop):
- object yaw from robosuite's (x, y, z, w) quaternion: yaw = atan2(2(wz + xy), 1 - 2(y^2 + z^2));
- the Panda's fingers close along the eef's local y, the eef yaw is the heading of its local x axis; to
  close across a handle that sticks out along the object's local +x, eef yaw = object yaw, modulo pi
  (the gripper is symmetric under a half turn): take the smallest turn that keeps joint 7 in range;
- the grasped offset, expressed in the object's frame, offset = Rz(yaw)^T (eef - obj_pos), is rotated by
  the object's yaw at placing, so eef target = target_pos + Rz(place_yaw) @ offset puts the object's
  centre (not the handle) over the target.
"""

import numpy as np

ENV = "NutAssemblySquare"   # TUNE: env
# The tasks this pattern serves (set OBJ, TARGET and HANDLE for the round nut: RoundNut, peg2_pos).
APPLIES_TO = ("NutAssemblySquare", "NutAssemblyRound", "NutAssembly")
ROBOT = "Panda"
CONTROLLER = "OSC_POSE"
HORIZON = 500
OBJ = "SquareNut"                     # TUNE: obs prefix of the object (<OBJ>_pos, <OBJ>_quat)
TARGET = "peg1_pos"                   # TUNE: scene fact: where the object's centre goes (base of the peg)
HANDLE = "SquareNut_handle_pos"       # TUNE: scene fact: the handle to grasp
EXTRA_OBS = [TARGET, HANDLE]

PLACE_YAW = np.pi      # TUNE: object yaw over the target: the handle toward the robot keeps the eef short
                       # of the target (at +x or +-y the Panda is near full stretch there and gets stuck)
GRASP_OUT = 0.008      # TUNE: grasp this far beyond the handle site, along the handle, clear of the body (m)
GRASP_DZ = 0.003       # TUNE: grip site height above the handle centre when closing (m)
TARGET_TOP = 0.10      # TUNE: height of the target's top above TARGET (peg half height) (m)
CARRY_Z = 0.08         # TUNE: object-centre clearance above the target's top while carrying (m)
RELEASE_DZ = 0.02      # TUNE: open once the object's centre is this far below the target's top (m)
HOVER = 0.08           # reach height above the grasp point (m)
KP_POS, KP_ROT = 10.0, 4.0   # action per metre / per radian of error (1.0 = 5 cm / 0.5 rad goal step)
Q7_LIMIT = 2.8         # Panda joint 7 range is +-2.9 rad; it changes by minus the eef yaw change
MAX_TURN = 1.0         # largest yaw step asked of the wrist at once (rad)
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
    """a wrapped into [-period/2, period/2)."""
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
    R = quat_to_mat(obs["robot0_eef_quat"])
    return np.arctan2(R[1, 0], R[0, 0])


def wrist_turn(obs, dyaw, period):
    """The turn equivalent to dyaw modulo `period` (pi: gripper symmetry; pi/2: a square object's) that
    is smallest while keeping joint 7 in range."""
    q7 = obs["robot0_joint_pos"][6]
    turns = [wrap(dyaw, period) + k * period for k in range(-3, 4)]
    return min(turns, key=lambda a: (max(0.0, abs(q7 - a) - Q7_LIMIT), abs(a)))


def action(obs, target_pos, target_yaw, grip):
    """Servo the eef to target_pos, gripper straight down, its x axis at target_yaw (OSC_POSE deltas are
    in the base frame, which here has the world's orientation; the rotation is applied on the left)."""
    R = quat_to_mat(obs["robot0_eef_quat"])
    psi = eef_yaw(obs)
    target_yaw = psi + np.clip(target_yaw - psi, -MAX_TURN, MAX_TURN)
    R_goal = rot_z(target_yaw) @ np.diag([1.0, -1.0, -1.0])   # x along target_yaw, z pointing down
    dpos = KP_POS * (np.asarray(target_pos) - obs["robot0_eef_pos"])
    drot = KP_ROT * axis_angle(R_goal @ R.T)
    return np.concatenate([np.clip(dpos, -1, 1), np.clip(drot, -1, 1), [grip]])


def get_action(obs):
    global PHASE
    _state["t"] += 1
    eef, handle, target_pos = obs["robot0_eef_pos"], obs[HANDLE], obs[TARGET]
    obj_pos, obj_yaw = obs[f"{OBJ}_pos"], yaw_of(obs[f"{OBJ}_quat"])
    psi = eef_yaw(obs)
    grasp_yaw = psi + wrist_turn(obs, obj_yaw - psi, np.pi)   # TUNE: + pi/2 if the handle runs along local y
    grip_point = handle + rot_z(obj_yaw) @ [GRASP_OUT, 0, GRASP_DZ]

    # reach: above the grasp point, yaw aligned
    if PHASE == "reach":
        goal = grip_point + [0, 0, HOVER]
        if np.linalg.norm(goal - eef) < 2 * POS_TOL and abs(grasp_yaw - psi) < YAW_TOL:
            PHASE = "descend"
        return action(obs, goal, grasp_yaw, -1)

    # descend: straight down, tracking the handle
    if PHASE == "descend":
        if np.linalg.norm(grip_point - eef) < POS_TOL:
            PHASE, _state["t0"] = "grasp", _state["t"]
        return action(obs, grip_point, grasp_yaw, -1)

    # grasp: close in place
    if PHASE == "grasp":
        if _state["t"] - _state["t0"] >= GRASP_STEPS:
            PHASE = "lift"
        return action(obs, grip_point, grasp_yaw, 1)

    # place geometry: grasped offset in the object's frame, rotated by the yaw it will have at placing
    turn = wrist_turn(obs, PLACE_YAW - obj_yaw, 2 * np.pi)   # TUNE: period pi/2 if any square yaw will do
    offset = rot_z(obj_yaw).T @ (eef - obj_pos)
    over_target = target_pos + rot_z(obj_yaw + turn) @ offset
    top = target_pos[2] + TARGET_TOP

    # lift: straight up until the object clears the target's top
    if PHASE == "lift":
        goal = np.array([eef[0], eef[1], top + CARRY_Z + offset[2]])
        if obj_pos[2] > top + CARRY_Z - 0.02:
            PHASE = "carry"
        return action(obs, goal, psi, 1)

    # carry: object centre over the target, turning to PLACE_YAW
    if PHASE == "carry":
        goal = over_target + [0, 0, top + CARRY_Z + offset[2] - over_target[2]]
        if np.linalg.norm((target_pos - obj_pos)[:2]) < 0.004 and abs(turn) < YAW_TOL:
            PHASE = "lower"
        return action(obs, goal, psi + turn, 1)

    # lower: down over the target
    if PHASE == "lower":
        goal = over_target + [0, 0, top - 2 * RELEASE_DZ + offset[2] - over_target[2]]
        if obj_pos[2] < top - RELEASE_DZ:
            PHASE, _state["t0"] = "release", _state["t"]
        return action(obs, goal, psi + turn, 1)

    # release: open in place
    if PHASE == "release":
        if _state["t"] - _state["t0"] >= RELEASE_STEPS:
            PHASE = "done"
        return action(obs, eef, psi, -1)

    # done: back off upwards
    return action(obs, eef + [0, 0, 0.05], psi, -1)
