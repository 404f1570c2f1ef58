"""Template: reach above an object, descend, close, wait, lift (runs as Lift).

Copy, then adapt the lines marked `# TUNE:`. As it stands it is a working Lift policy (Panda, OSC_POSE,
control_freq 20, horizon 300): 50/50 seeds 0-49, mean 51 steps, like the tuned reference
resources/policies/lift.py.
The same reach/descend/grasp/lift blocks start every pick task (Stack, PickPlace*): see
place_on_target.py for the carry/place half.

Phases: reach -> descend -> grasp -> lift (-> reach again if the object slipped).
The math, all recomputed every step from the current obs (closed loop):
- position: action[0:3] = clip(KP_POS * (target - eef_pos), -1, 1); 1.0 asks for a 5 cm step, so a
  gain of 10 saturates beyond 10 cm of error and slows down smoothly near the target;
- orientation: the goal frame for a gripper pointing straight down with yaw psi is
  R_goal = [[cos psi, sin psi, 0], [sin psi, -cos psi, 0], [0, 0, -1]] (psi = 0 is the reset pose);
  with R from robot0_eef_quat (x, y, z, w), the error 0.5 * sum_i cross(R[:, i], R_goal[:, i]) is an
  axis-angle-like vector in the base (= world) frame; action[3:6] = clip(KP_ORI * error, -1, 1);
- yaw: object yaw = atan2(2(w z + x y), 1 - 2(y^2 + z^2)) from its (x, y, z, w) quaternion; the
  Panda's fingers close along the eef's local y axis, so psi = object yaw puts them on the object's
  +-y faces; fold psi by the object's symmetry (a cube: pi/2, a box: pi) to the turn nearest zero;
- gripper: action[6] = -1 open, +1 close; closing takes ~10 steps, wait GRASP_STEPS before lifting.
"""

import numpy as np

ENV = "Lift"  # TUNE: env
APPLIES_TO = ("Lift", "Stack", "PickPlaceCan", "PickPlaceMilk", "PickPlaceBread", "PickPlaceCereal")
ROBOT = "Panda"
CONTROLLER = "OSC_POSE"
HORIZON = 300
EXTRA_OBS = []
OBJ = "cube"  # TUNE: obs prefix of the object to pick (<OBJ>_pos, <OBJ>_quat)

KP_POS = 10.0  # TUNE: action per metre of position error (5-15 works)
KP_ORI = 2.0  # TUNE: action per radian of orientation error
YAW_PERIOD = np.pi / 2  # TUNE: object symmetry about z: pi/2 cube, pi box, None = ignore yaw (a can)
HOVER = 0.08  # TUNE: reach this far above the object's origin before descending (m)
GRASP_DZ = 0.0  # TUNE: eef height above the object's origin when closing; keep the object's top < 3 cm
#   above the eef, or the hand (3.1 cm above the eef site) lands on it (m)
XY_TOL = 0.01  # TUNE: xy error to leave reach (m)
Z_TOL = 0.01  # TUNE: z error to close (m)
YAW_TOL = 0.1  # yaw error to start descending (rad)
GRASP_STEPS = 15  # TUNE: steps with the gripper closing before lifting
LIFT_HEIGHT = 0.15  # TUNE: lift target above the grasp point (m)
SLIP_DIST = 0.03  # object moved this far from where it sat in the gripper = lost it, reach again (m)

PHASE = "reach"
_s = {}


def reset():
    global PHASE
    PHASE = "reach"
    _s.clear()
    _s.update(count=0, grasp_pos=None, rel=None, psi=0.0)


def quat_to_mat(q):
    """Rotation matrix of a robosuite (x, y, z, w) quaternion."""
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


def wrap(a, period):
    """a folded into [-period/2, period/2)."""
    return (a + period / 2) % period - period / 2


def action(obs, target, psi, grip):
    """7-d OSC_POSE action: P-control toward target, gripper pointing down at yaw psi."""
    R = quat_to_mat(obs["robot0_eef_quat"])
    c, s = np.cos(psi), np.sin(psi)
    R_goal = np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])
    ori_err = 0.5 * sum(np.cross(R[:, i], R_goal[:, i]) for i in range(3))
    pos = np.clip(KP_POS * (np.asarray(target) - obs["robot0_eef_pos"]), -1, 1)
    rot = np.clip(KP_ORI * ori_err, -1, 1)
    return np.concatenate([pos, rot, [grip]])


def get_action(obs):
    global PHASE
    eef, obj = obs["robot0_eef_pos"], obs[OBJ + "_pos"]
    psi = 0.0 if YAW_PERIOD is None else wrap(yaw_of(obs[OBJ + "_quat"]), YAW_PERIOD)

    if PHASE == "lift" and np.linalg.norm(obj - eef - _s["rel"]) > SLIP_DIST:
        PHASE = "reach"

    # reach: above the object, turned to its faces
    if PHASE == "reach":
        target = obj + [0, 0, HOVER]
        yaw_err = 0.0 if YAW_PERIOD is None else abs(wrap(psi - yaw_of(obs["robot0_eef_quat"]), YAW_PERIOD))
        if np.linalg.norm((target - eef)[:2]) < XY_TOL and abs(target[2] - eef[2]) < 0.02 and yaw_err < YAW_TOL:
            PHASE = "descend"
        return action(obs, target, psi, -1)

    # descend: straight down onto the grasp height, gripper open
    if PHASE == "descend":
        target = obj + [0, 0, GRASP_DZ]
        if abs(target[2] - eef[2]) < Z_TOL:
            PHASE, _s["count"] = "grasp", 0
            _s["grasp_pos"], _s["rel"], _s["psi"] = eef.copy(), obj - eef, psi
        return action(obs, target, psi, -1)

    # grasp: hold still and close for GRASP_STEPS
    if PHASE == "grasp":
        _s["count"] += 1
        if _s["count"] >= GRASP_STEPS:
            PHASE = "lift"
        return action(obs, _s["grasp_pos"], _s["psi"], 1)

    # lift: straight up, still closing
    return action(obs, _s["grasp_pos"] + [0, 0, LIFT_HEIGHT], _s["psi"], 1)
