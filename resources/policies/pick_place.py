"""Reference policy: PickPlace, all four objects (Panda, OSC_POSE, control_freq 20, horizon 1500).

Measured: 50/50 seeds 0-49 succeeded (100%, Wilson 95% CI 93-100%), mean 751 steps to success,
17.4 s of wall time per episode with 2 workers on this 2-core machine shared with other jobs,
2026-12-19, robosuite 1.5.2, mujoco 3.9.0, through `roboscribe-mcp test -n 50`.

Phases, per object: reach -> descend -> grasp -> lift -> carry -> lower -> release -> retreat -> transit, each
named with the object ("lift Milk") (-> reach again if the object slipped out of the gripper; after MAX_TRIES
misses the object goes to the back of the pick order).
Strategy: the four single-object references one after another, each with its own grasp (PARAMS), in
PICK_ORDER: tallest first (Cereal, then Milk), since a tall box next to the hand is what gets knocked over,
then Can and Bread. An object already inside its quadrant's success box is skipped. The grasp yaw keeps the
20 cm hand off bin1's walls and off the objects still there (the round can takes whichever yaw clears them);
for the bread in a corner of bin1, where no yaw does, the hand is tilted so its end over the nearer wall rises.
An object knocked onto its side is grasped across its long axis, at its centre. Each object is lifted until
its bottom is CLEARANCE above the wall tops and every other object's top (in bin1 as in bin2: a box carried
lower sweeps a standing carton over), carried over its quadrant (scene facts <Obj>_target_pos), lowered
and released. After a release the hand rises only until it clears the object just placed, then goes to
TRANSIT, a waypoint between the bins: rising to carry height over the far row straightens the elbow (joint 4
at -0.36 rad, its limit -0.07) and the OSC stalls there.
Success = all four objects inside their quadrants with the eef more than 4.3 cm from each, at one step.
"""

import numpy as np

ENV = "PickPlace"
ROBOT = "Panda"
CONTROLLER = "OSC_POSE"
HORIZON = 1500
EXTRA_OBS = ["Milk_target_pos", "Bread_target_pos", "Cereal_target_pos", "Can_target_pos", "bin1_pos"]
PHASE = "reach Cereal"

PICK_ORDER = ("Cereal", "Milk", "Can", "Bread")
# per object: top = its top above its origin standing up; radius = its footprint's radius; grasp = eef above the
# origin when closing (the Panda hand is 3.1 cm above the eef); hover = eef above the origin before descending;
# period/center = grasp yaw taken mod period in center +- 90 deg (joint 7 winds up 0.5-0.9 rad on the swing to
# bin2); period 0 = round, any yaw; shift = aim this far from the quadrant centre (m). From the single-object
# references (98-100% over 50 seeds each).
PARAMS = {
    "Milk": dict(top=0.083, radius=0.03, grasp=0.06, hover=0.13, period=np.pi, center=0.5, shift=(0.0, 0.0)),
    "Bread": dict(top=0.025, radius=0.032, grasp=0.0, hover=0.08, period=np.pi / 2, center=None, shift=(0.0, 0.0)),
    "Cereal": dict(top=0.075, radius=0.052, grasp=0.052, hover=0.13, period=np.pi, center=0.5, shift=(0.0, 0.0)),
    # the Can quadrant's centre is ~0.87 m from the robot base at carry height, beyond the Panda's reach pointing
    # down: aim toward the robot, still 5 cm inside the quadrant
    "Can": dict(top=0.04, radius=0.026, grasp=0.015, hover=0.10, period=0.0, center=0.5, shift=(-0.045, -0.06)),
}
QUADRANT_HALF = np.array([0.0975, 0.1225])  # success box half sizes around <Obj>_target_pos, x and y (m)
SUCCESS_TOP_DZ = 0.1  # an object counts only with its centre below target z + this (m)
FLOOR_DZ = 0.02  # bin floor top above the bins' base z (m)
WALL_TOP_DZ = 0.10  # bin wall tops above the bins' base z (m)
CLEARANCE = 0.04  # carried object's bottom above the walls and the placed objects' tops (m)
MIN_CARRY_DZ = 0.20  # carry an object's origin at least this far above the bins' base z (m)
BIN_INNER = np.array([0.19, 0.24])  # bin1 walls' inner faces, x and y from bin1_pos (m)
HAND_HALF = (0.104, 0.032)  # Panda hand half length along the finger axis, half width across it (m)
CORNER_TILT = 0.45  # in a corner of bin1, tilt the hand this much so its end over the nearer wall clears the wall top (rad)
CORNER_GRASP_DZ = 0.01  # ... and close this much higher, so the lower finger stays off the floor (m)
WALL_MARGIN = 0.01  # keep the hand's footprint this far inside bin1's walls if a face-aligned yaw can (m)
RETREAT_DZ = 0.06  # after a release, rise until the eef is this far above the placed object's top (m)
TRANSIT = np.array([0.0, 0.0, 1.10])  # waypoint between the bins on the way back to bin1 (world, m)
TRANSIT_TOL = 0.05  # distance to TRANSIT to go on to the next object (m)
KP_POS = 10.0  # action per metre of position error
KP_ORI = 2.0  # action per radian of orientation error
XY_TOL = 0.01  # xy error to leave reach (m)
Z_TOL = 0.01  # z error to close the gripper (m)
YAW_TOL = 0.1  # yaw error to start descending (rad)
GRASP_STEPS = 15  # steps with the gripper closing before lifting
CARRY_TOL = 0.01  # xy error over the target to start lowering (m)
RELEASE_GAP = 0.02  # open when the object's bottom is this far above the bin floor (m)
RELEASE_STEPS = 10  # steps with the gripper opening before retreating
SLIP_DIST = 0.03  # object moved this far from where it sat in the gripper at grasp time = lost it (m)
MAX_TRIES = 3  # grasp attempts on one object before trying the others first
TIP_COS = 0.7  # an object whose body z axis is further than this (cos) from vertical lies on its side
YAW_SLACK = 0.02  # a round object's grasp yaw: clearance beyond this buys nothing (m)
LYING_GRASP_DZ = 0.005  # eef above a lying object's origin when closing (m)

_s = {}


def reset():
    global PHASE
    _s.clear()
    _s.update(order=list(PICK_ORDER), name=PICK_ORDER[0], tries=0, count=0, grasp_pos=None, rel=np.zeros(3), psi=0.0,
              rest=0.0, tilt=0.0)
    _set("reach")


def _set(step):
    global PHASE
    _s["step"] = step
    PHASE = step if step == "done" else f"{step} {_s['name']}"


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


def _hand_margin(psi, name, obs, others=True):
    """Smallest gap between the hand's footprint at yaw psi over `name` and bin1's walls or (with `others`) the
    other objects still in bin1 (m)."""
    obj, bin_pos = obs[name + "_pos"], obs["bin1_pos"]
    along = np.array([np.sin(psi), -np.cos(psi)])  # the finger axis (eef y) in the world's xy
    across = np.array([np.cos(psi), np.sin(psi)])
    extent = HAND_HALF[0] * np.abs(along) + HAND_HALF[1] * np.abs(across)
    margin = np.min(BIN_INNER - np.abs(obj[:2] - bin_pos[:2]) - extent)
    for other in PARAMS if others else ():
        d = obs[other + "_pos"][:2] - obj[:2]
        if other == name or np.any(np.abs(obs[other + "_pos"][:2] - bin_pos[:2]) > BIN_INNER):
            continue
        gap = np.maximum(np.abs([d @ along, d @ across]) - HAND_HALF, 0.0)
        margin = min(margin, np.hypot(*gap) - PARAMS[other]["radius"])
    return margin


def _grasp_yaw(name, obs):
    """Gripper yaw for a top-down grasp of `name`: across its narrow faces, the hand kept off bin1's walls and
    the other objects (period 0: round, any yaw)."""
    p = PARAMS[name]
    lying = _lying_yaw(name, obs)
    if lying is not None:
        return lying
    if p["period"] == 0.0:
        # yaws in center +- 90 deg; past YAW_SLACK of clearance the one nearest center, for joint 7's sake
        options = p["center"] + np.linspace(-np.pi / 2, np.pi / 2, 12, endpoint=False)
        return max(options, key=lambda a: min(_hand_margin(a, name, obs), YAW_SLACK) - 0.001 * abs(a - p["center"]))
    obj_yaw = _yaw(obs[name + "_quat"])
    if p["center"] is not None:
        return _wrap(obj_yaw - p["center"], p["period"]) + p["center"]
    faces = [_wrap(obj_yaw, p["period"]), _wrap(obj_yaw + p["period"], np.pi)]
    psi = max(faces, key=lambda a: _hand_margin(a, name, obs))
    if _hand_margin(psi, name, obs) >= WALL_MARGIN:
        return psi
    return max([0.0, -np.pi / 2] + faces, key=lambda a: _hand_margin(a, name, obs))


def _placed(name, obs):
    """True when `name`'s centre is inside its quadrant's success box."""
    pos, target = obs[name + "_pos"], obs[name + "_target_pos"]
    return bool(np.all(np.abs(pos[:2] - target[:2]) < QUADRANT_HALF) and pos[2] < target[2] + SUCCESS_TOP_DZ)


def _carry_z(name, obs):
    """Height for the carried object's origin: its bottom CLEARANCE over the walls and every other object's top
    (those still in bin1 as well as those placed: a carried box swung low knocks a standing carton over)."""
    base_z = obs[name + "_target_pos"][2]
    top = base_z + WALL_TOP_DZ
    for other in PARAMS:
        if other != name:
            top = max(top, obs[other + "_pos"][2] + PARAMS[other]["top"])
    return max(base_z + MIN_CARRY_DZ, top + CLEARANCE + _s["rest"])


def _lying_yaw(name, obs):
    """For an object knocked onto its side: the yaw that closes the fingers across its long (body z) axis, or None
    while it stands (body z within TIP_COS of vertical)."""
    z_axis = _quat2mat(obs[name + "_quat"])[:, 2]
    if abs(z_axis[2]) > TIP_COS:
        return None
    psi = np.arctan2(-z_axis[1], -z_axis[0])
    center = PARAMS[name]["center"] or 0.0
    return _wrap(psi - center, np.pi) + center


def _corner(name, obs):
    """(yaw, tilt) for an object in a corner of bin1, where no yaw keeps the low hand inside the walls: fingers on
    the pair of faces whose axis points most at the nearest wall, the hand tilted about its across axis so the
    end over that wall rises above it; None elsewhere."""
    # only for the box with two graspable face pairs (the bread): the other grasps are not made for a tilted hand
    if PARAMS[name]["period"] != np.pi / 2 or _lying_yaw(name, obs) is not None:
        return None
    if _hand_margin(_grasp_yaw(name, obs), name, obs, others=False) >= 0:
        return None
    obj, bin_pos = obs[name + "_pos"], obs["bin1_pos"]
    offset = obj[:2] - bin_pos[:2]
    k = int(np.argmin(BIN_INNER - np.abs(offset)))
    wall = np.zeros(2)
    wall[k] = np.sign(offset[k])  # toward the nearest wall
    faces = [_wrap(_yaw(obs[name + "_quat"]), np.pi / 2) + a for a in (0.0, np.pi / 2)]
    psi = max(faces, key=lambda a: abs(np.array([np.sin(a), -np.cos(a)]) @ wall))
    center = PARAMS[name]["center"] or 0.0
    psi = _wrap(psi - center, np.pi) + center
    along = np.array([np.sin(psi), -np.cos(psi)])
    # tilting by +t about the eef x axis lowers the finger axis' (eef y) positive end
    return psi, -CORNER_TILT if along @ wall > 0 else CORNER_TILT


def _action(obs, pos_err, grip, psi, tilt=0.0):
    """P-control on a position error; gripper pointing straight down at yaw psi (tilted by `tilt` about its x axis)."""
    R = _quat2mat(obs["robot0_eef_quat"])
    c, s = np.cos(psi), np.sin(psi)
    Rd = np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])
    if tilt:
        ct, st = np.cos(tilt), np.sin(tilt)
        Rd = Rd @ np.array([[1.0, 0.0, 0.0], [0.0, ct, -st], [0.0, st, ct]])
    ori_err = 0.5 * sum(np.cross(R[:, i], Rd[:, i]) for i in range(3))
    pos = np.clip(KP_POS * np.asarray(pos_err), -1, 1)
    rot = np.clip(KP_ORI * ori_err, -1, 1)
    return np.concatenate([pos, rot, [grip]])


def _next_object(obs):
    """The first object in the pick order not yet inside its quadrant; None when all four are."""
    return next((name for name in _s["order"] if not _placed(name, obs)), None)


def get_action(obs):
    eef = obs["robot0_eef_pos"]
    step = _s["step"]

    # done: every object is placed; hold still with the gripper open (and start over if one gets knocked out)
    if step in ("reach", "transit", "done"):
        name = _next_object(obs)
        if name is None:
            _set("done")
            return _action(obs, [0, 0, 0], -1, _s["psi"])
        _s["name"] = name
        _set("reach" if step == "done" else step)
        step = _s["step"]
    name = _s["name"]
    p = PARAMS[name]
    obj = obs[name + "_pos"]
    goal = obs[name + "_target_pos"] + np.append(p["shift"], 0.0)
    psi, tilt = _grasp_yaw(name, obs), 0.0
    corner = _corner(name, obs)
    if corner is not None:
        psi, tilt = corner

    if step in ("lift", "carry", "lower") and np.linalg.norm(obj - eef - _s["rel"]) > SLIP_DIST:
        _s["tries"] += 1
        if _s["tries"] >= MAX_TRIES:
            _s["order"].remove(name)
            _s["order"].append(name)
            _s["tries"] = 0
        _set("reach")
        return _action(obs, [0, 0, 0.5], -1, _s["psi"])

    # transit: from bin2 back over the middle of the bins before reaching into bin1
    if step == "transit":
        err = TRANSIT - eef
        if np.linalg.norm(err) < TRANSIT_TOL:
            _set("reach")
        return _action(obs, err, -1, _s["psi"])

    # reach: above the object (rise first if below the hover height, so we never sweep through a wall)
    if step == "reach":
        err = obj + [0, 0, p["hover"]] - eef
        if err[2] > 0.03:
            err[:2] *= 0.2
        period = p["period"] or np.pi
        yaw_err = abs(_wrap(psi - _yaw(obs["robot0_eef_quat"]), period))
        if np.linalg.norm(err[:2]) < XY_TOL and abs(err[2]) < 0.02 and yaw_err < YAW_TOL:
            _set("descend")
        return _action(obs, err, -1, psi, tilt)

    # descend
    if step == "descend":
        grasp_dz = p["grasp"] if _lying_yaw(name, obs) is None else LYING_GRASP_DZ
        if tilt:
            grasp_dz += CORNER_GRASP_DZ
        err = obj + [0, 0, grasp_dz] - eef
        if abs(err[2]) < Z_TOL:
            # the origin's height over the floor, measured here: an object lying on its side rests lower
            rest = obj[2] - obs["bin1_pos"][2] - FLOOR_DZ
            _s.update(count=0, grasp_pos=eef.copy(), psi=psi, rel=obj - eef, rest=rest, tilt=tilt)
            _set("grasp")
        return _action(obs, err, -1, psi, tilt)

    # grasp
    if step == "grasp":
        _s["count"] += 1
        if _s["count"] >= GRASP_STEPS:
            _set("lift")
        return _action(obs, _s["grasp_pos"] - eef, 1, _s["psi"], _s["tilt"])

    carry_z = _carry_z(name, obs)

    # lift: straight up out of bin1
    if step == "lift":
        err = np.array([0, 0, carry_z - obj[2]])
        if err[2] < 0.03:
            _set("carry")
        return _action(obs, err, 1, _s["psi"], _s["tilt"])

    # carry: steer the object over its quadrant
    if step == "carry":
        err = np.array([goal[0] - obj[0], goal[1] - obj[1], carry_z - obj[2]])
        if np.linalg.norm(err[:2]) < CARRY_TOL:
            _set("lower")
        return _action(obs, err, 1, _s["psi"], _s["tilt"])

    # lower
    if step == "lower":
        release_z = goal[2] + FLOOR_DZ + _s["rest"] + RELEASE_GAP
        err = np.array([goal[0] - obj[0], goal[1] - obj[1], release_z - obj[2]])
        if abs(err[2]) < 0.01:
            _s["count"] = 0
            _set("release")
        return _action(obs, err, 1, _s["psi"], _s["tilt"])

    # release
    if step == "release":
        _s["count"] += 1
        if _s["count"] >= RELEASE_STEPS:
            _set("retreat")
        return _action(obs, [0, 0, 0], -1, _s["psi"], _s["tilt"])

    # retreat: straight up only until the fingers clear the object just placed: rising to carry height over the
    # far row straightens the elbow (joint 4 to -0.36 rad of its -0.07 limit) and the transit then stalls
    err = np.array([0.0, 0.0, obj[2] + p["top"] + RETREAT_DZ - eef[2]])
    if err[2] < 0.01:
        _s["tries"] = 0
        _set("transit")
    return _action(obs, err, -1, _s["psi"])
