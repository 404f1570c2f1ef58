"""Scene facts and probes: fixed or hidden geometry read from the live simulator by the trusted worker.

A scene fact is an extra observation a policy asks for by name (module-level `EXTRA_OBS = [...]`);
the worker computes it each step and adds it to the obs dict, so a policy never needs the simulator.
A probe is a scalar the worker records in every trace step for diagnostics (latch angle, nut-to-peg
distance, grasp state). Both are declared per env here, next to its card in resources/envs/.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from roboscribe_mcp.errors import UnknownSceneFact


@dataclass(frozen=True)
class SceneFact:
    """An extra observation: name, unit, meaning, and how the worker computes it from the env."""

    name: str
    unit: str
    description: str
    compute: Callable[[object], np.ndarray]


@dataclass(frozen=True)
class Probe:
    """A scalar recorded each step for diagnostics."""

    name: str
    unit: str
    description: str
    compute: Callable[[object], float]


def _body_pos(body: str) -> Callable[[object], np.ndarray]:
    return lambda env: np.array(env.sim.data.body_xpos[env.sim.model.body_name2id(body)])


def _site_pos(site: str) -> Callable[[object], np.ndarray]:
    return lambda env: np.array(env.sim.data.site_xpos[env.sim.model.site_name2id(site)])


def _joint_anchor(joint: str) -> Callable[[object], np.ndarray]:
    return lambda env: np.array(env.sim.data.xanchor[env.sim.model.joint_name2id(joint)])


def _joint_axis(joint: str) -> Callable[[object], np.ndarray]:
    return lambda env: np.array(env.sim.data.xaxis[env.sim.model.joint_name2id(joint)])


_PEGS = (
    SceneFact("peg1_pos", "m", "world position of peg1 (square nut's peg), base of the peg", _body_pos("peg1")),
    SceneFact("peg2_pos", "m", "world position of peg2 (round nut's peg), base of the peg", _body_pos("peg2")),
)
_SQUARE_NUT = (
    SceneFact("SquareNut_handle_pos", "m", "world position of the square nut's handle (grasp here)", _site_pos("SquareNut_handle_site")),
)
_ROUND_NUT = (
    SceneFact("RoundNut_handle_pos", "m", "world position of the round nut's handle (grasp here)", _site_pos("RoundNut_handle_site")),
)
_DOOR = (
    SceneFact("door_hinge_pos", "m", "world position of a point on the door's hinge axis", _joint_anchor("Door_hinge")),
    SceneFact("door_hinge_axis", "unit vector", "world direction of the door's hinge axis", _joint_axis("Door_hinge")),
    SceneFact("door_latch_axis", "unit vector", "world direction of the latch (handle) rotation axis", _joint_axis("Door_latch_joint")),
    SceneFact("door_latch_pos", "m", "world position of the latch pivot: the handle turns about door_latch_axis through here", _joint_anchor("Door_latch_joint")),
)


def _target_bin_pos(env) -> np.ndarray:
    return np.array(env.target_bin_placements[env.object_id])


_BIN1 = SceneFact(
    "bin1_pos",
    "m",
    "centre of bin1, where the objects start, at its base height (z 0.8); the walls' inner faces are at "
    "x +-0.19 m and y +-0.24 m from this centre, the floor top 0.02 m and the wall tops 0.1 m above this z",
    lambda env: np.array(env.bin1_pos, dtype=float),
)
_PICK_PLACE_SINGLE = (
    SceneFact(
        "target_bin_pos",
        "m",
        "centre of the bin2 quadrant the active object must end up in, at the bin's base height (z 0.8); success needs "
        "the object's x within +-0.0975 m and y within +-0.1225 m of it, its z between this z and z+0.1, "
        "and the eef at least 0.043 m from the object (released)",
        _target_bin_pos,
    ),
    _BIN1,
)


def _object_target(obj: str) -> SceneFact:
    index = {"Milk": 0, "Bread": 1, "Cereal": 2, "Can": 3}[obj]
    return SceneFact(
        f"{obj}_target_pos", "m",
        f"centre of the bin2 quadrant {obj} must end up in, at the bin's base height (z 0.8)",
        lambda env: np.array(env.target_bin_placements[index]),
    )


_PICK_PLACE_ALL = tuple(_object_target(o) for o in ("Milk", "Bread", "Cereal", "Can")) + (_BIN1,)
def _stand_cavity_pos(env) -> np.ndarray:
    d, m = env.sim.data, env.sim.model
    site = m.site_name2id("stand_mount_site")
    x, y = env.stand_args["mount_location"]
    return np.array(d.site_xpos[site] + d.site_xmat[site].reshape(3, 3) @ np.array([x, y, 0.0]))


def _hook_axis(env) -> np.ndarray:
    s, m = env.sim.data.site_xpos, env.sim.model
    axis = s[m.site_name2id("frame_intersection_site")] - s[m.site_name2id("frame_hang_site")]
    return axis / np.linalg.norm(axis)


def _hook_nub_top_pos(env) -> np.ndarray:
    d, m = env.sim.data, env.sim.model
    geom = m.geom_name2id("frame_hook_frame")
    up = d.geom_xmat[geom].reshape(3, 3)[:, 2]
    return np.array(d.geom_xpos[geom] + up * m.geom_size[geom][2])


_TOOL_HANG = (
    SceneFact("stand_mount_pos", "m", "world position of the stand's centre top (stand_mount_site); the cavity the frame's "
              "tip goes into is not here but 4.5 cm to +y of it: use stand_cavity_pos", _site_pos("stand_mount_site")),
    SceneFact("stand_cavity_pos", "m", "world centre of the mount cavity's opening, at the stand's top: a square tube "
              "1.0 cm across inside its walls (1.2 cm outside), 15 cm deep; the frame's rod (0.75 cm) goes in tip first",
              _stand_cavity_pos),
    SceneFact("frame_tip_pos", "m", "world position of the frame's insertion tip (goes into the stand)", _site_pos("frame_tip_site")),
    SceneFact("frame_hang_pos", "m", "world position of the free end of the frame's hook, on the arm's centre line (the "
              "tool's hole goes over it); a 1.2 cm nub stands on the arm's top at this end: see frame_hook_nub_top_pos",
              _site_pos("frame_hang_site")),
    SceneFact("frame_hook_axis", "unit vector", "world direction along the hook arm, from its free end (frame_hang_pos) to "
              "the corner over the rod; the tool's hole must end 5-100% of the way along it", _hook_axis),
    SceneFact("frame_hook_nub_top_pos", "m", "world centre of the top face of the nub (0.75 x 0.75 cm, 1.2 cm tall) on the "
              "hook's free end: the hole must pass over this point to get onto the arm", _hook_nub_top_pos),
    SceneFact("tool_hole_pos", "m", "world position of the centre of the tool's hanging hole", _site_pos("tool_hole1_center")),
)


def _table_top_pos(env) -> np.ndarray:
    pos = np.array(env.sim.data.body_xpos[env.sim.model.body_name2id("table")])
    pos[2] += env.table_full_size[2] / 2
    return pos


_WIPE = (
    SceneFact(
        "table_top_pos",
        "m",
        "centre of the table's top surface (0.5 x 0.8 m); the dirt markers' centres are sampled within "
        "x +-0.13 m and y +-0.22 m of it",
        _table_top_pos,
    ),
)

SCENE_FACTS: dict[str, tuple[SceneFact, ...]] = {
    "PickPlace": _PICK_PLACE_ALL,
    "ToolHang": _TOOL_HANG,
    "NutAssembly": _PEGS + _SQUARE_NUT + _ROUND_NUT,
    "NutAssemblySingle": _PEGS + _SQUARE_NUT + _ROUND_NUT,
    "NutAssemblySquare": _PEGS + _SQUARE_NUT,
    "NutAssemblyRound": _PEGS + _ROUND_NUT,
    "Door": _DOOR,
    "PickPlaceSingle": _PICK_PLACE_SINGLE,
    "PickPlaceMilk": _PICK_PLACE_SINGLE,
    "PickPlaceBread": _PICK_PLACE_SINGLE,
    "PickPlaceCereal": _PICK_PLACE_SINGLE,
    "PickPlaceCan": _PICK_PLACE_SINGLE,
    "Wipe": _WIPE,
}

# Probes run every step, so each must stay in the tens of microseconds: ids are looked up once per
# simulator and contacts are scanned as integer geom ids, not through robosuite's name-based helpers.


def _cached(env, key: str, build: Callable[[object], object]):
    """Per-env lookup table, rebuilt when a hard reset replaces the simulator."""
    cache = env.__dict__.setdefault("_roboscribe_probe_ids", {})
    entry = cache.get(key)
    if entry is None or entry[0] is not env.sim:
        entry = (env.sim, build(env))
        cache[key] = entry
    return entry[1]


def _geom_ids(env, names) -> frozenset[int]:
    return frozenset(env.sim.model.geom_name2id(name) for name in names)


def _touching(env, geoms: frozenset[int]) -> set[int]:
    """Geoms currently in contact with any of `geoms`."""
    data = env.sim.data._data
    if data.ncon == 0:
        return set()
    touching = set()
    for a, b in data.contact.geom.tolist():
        if a in geoms:
            touching.add(b)
        elif b in geoms:
            touching.add(a)
    return touching


def _grasping(obj: Callable[[object], object], key: str) -> Callable[[object], float]:
    """1.0 when both finger pads of some gripper touch the object: ManipulationEnv._check_grasp, by geom id."""

    def build(env):
        pads = [
            (_geom_ids(env, g.important_geoms["left_fingerpad"]), _geom_ids(env, g.important_geoms["right_fingerpad"]))
            for g in env.robots[0].gripper.values()
        ]
        return _geom_ids(env, obj(env).contact_geoms), pads

    def compute(env) -> float:
        geoms, pads = _cached(env, key, build)
        touching = _touching(env, geoms)
        if not touching:
            return 0.0
        return float(any(not touching.isdisjoint(left) and not touching.isdisjoint(right) for left, right in pads))

    return compute


def _in_contact(a: Callable[[object], object], b: Callable[[object], object], key: str) -> Callable[[object], float]:
    """1.0 when any geom of object `a` touches any geom of object `b` (robosuite's check_contact)."""

    def build(env):
        return _geom_ids(env, a(env).contact_geoms), _geom_ids(env, b(env).contact_geoms)

    def compute(env) -> float:
        geoms_a, geoms_b = _cached(env, key, build)
        return float(not _touching(env, geoms_a).isdisjoint(geoms_b))

    return compute


def _eef_site(env) -> int:
    return env.robots[0].eef_site_id["right"]


def _lift_probes() -> tuple[Probe, ...]:
    def height(env) -> float:
        return float(env.sim.data.body_xpos[env.cube_body_id][2] - env.table_offset[2])

    def reach(env) -> float:
        d = env.sim.data
        return float(np.linalg.norm(d.site_xpos[_eef_site(env)] - d.body_xpos[env.cube_body_id]))

    return (
        Probe("cube_height", "m", "cube centre above the table surface; success needs > 0.04", height),
        Probe("cube_grasped", "bool", "1 when both finger pads touch the cube (_check_grasp)", _grasping(lambda e: e.cube, "grasp_cube")),
        Probe("gripper_to_cube", "m", "distance from the gripper's eef site to the cube centre", reach),
    )


def _stack_probes() -> tuple[Probe, ...]:
    def above(env) -> float:
        x = env.sim.data.body_xpos
        return float(x[env.cubeA_body_id][2] - x[env.cubeB_body_id][2])

    def xy(env) -> float:
        x = env.sim.data.body_xpos
        return float(np.linalg.norm(x[env.cubeA_body_id][:2] - x[env.cubeB_body_id][:2]))

    return (
        Probe("cubeA_above_cubeB", "m", "cubeA centre z minus cubeB centre z; about 0.045 when stacked", above),
        Probe("cubeA_to_cubeB_xy", "m", "horizontal distance between the cube centres", xy),
        Probe("cubeA_grasped", "bool", "1 when both finger pads touch cubeA", _grasping(lambda e: e.cubeA, "grasp_cubeA")),
        Probe("cubes_touching", "bool", "1 when cubeA touches cubeB (needed for success, with cubeA released)",
              _in_contact(lambda e: e.cubeA, lambda e: e.cubeB, "contact_cubes")),
    )


def _pick_place_probes(names: tuple[str, ...]) -> tuple[Probe, ...]:
    ids = {"Milk": 0, "Bread": 1, "Cereal": 2, "Can": 3}
    out: list[Probe] = []
    for name in names:
        i = ids[name]

        def to_target(env, name=name, i=i) -> float:
            pos = env.sim.data.body_xpos[env.obj_body_id[name]]
            return float(np.linalg.norm(pos[:2] - env.target_bin_placements[i, :2]))

        def in_bin(env, name=name, i=i) -> float:
            return float(not env.not_in_bin(env.sim.data.body_xpos[env.obj_body_id[name]], i))

        out += [
            Probe(f"{name}_to_target_xy", "m", f"horizontal distance from {name}'s centre to the centre of its bin2 quadrant", to_target),
            Probe(f"{name}_in_bin", "bool", f"1 when {name}'s centre is inside its quadrant's success box (gripper clearance not checked)", in_bin),
            Probe(f"{name}_grasped", "bool", f"1 when both finger pads touch {name}",
                  _grasping(lambda e, i=i: e.objects[i], f"grasp_{name}")),
        ]
    return tuple(out)


def _nut_probes(names: tuple[str, ...]) -> tuple[Probe, ...]:
    index = {"SquareNut": 0, "RoundNut": 1}
    out: list[Probe] = []
    for name in names:
        i = index[name]
        peg = "peg1" if i == 0 else "peg2"

        def to_peg(env, name=name, i=i) -> float:
            x = env.sim.data.body_xpos
            peg_id = env.peg1_body_id if i == 0 else env.peg2_body_id
            return float(np.linalg.norm(x[env.obj_body_id[name]][:2] - x[peg_id][:2]))

        def height(env, name=name) -> float:
            return float(env.sim.data.body_xpos[env.obj_body_id[name]][2] - env.table_offset[2])

        out += [
            Probe(f"{name}_to_peg_xy", "m", f"horizontal distance from {name}'s centre to {peg}; success needs |dx| and |dy| < 0.03", to_peg),
            Probe(f"{name}_height", "m", f"{name}'s centre above the table surface; success needs < 0.05 (pushed down the peg)", height),
            Probe(f"{name}_grasped", "bool", f"1 when both finger pads touch {name}", _grasping(lambda e, i=i: e.nuts[i], f"grasp_{name}")),
        ]
    return tuple(out)


def _door_probes() -> tuple[Probe, ...]:
    def latch(env) -> float:
        return float(env.sim.data.qpos[env.handle_qpos_addr])

    def hinge(env) -> float:
        return float(env.sim.data.qpos[env.hinge_qpos_addr])

    def reach(env) -> float:
        d = env.sim.data
        return float(np.linalg.norm(d.site_xpos[_eef_site(env)] - d.site_xpos[env.door_handle_site_id]))

    return (
        Probe("latch_angle", "rad", "handle_qpos: handle rotation; the door stays latched until |angle| is about 1.2", latch),
        Probe("hinge_angle", "rad", "hinge_qpos: door opening; success needs > 0.3", hinge),
        Probe("gripper_to_handle", "m", "distance from the gripper's eef site to the handle site", reach),
    )


def _wipe_probes() -> tuple[Probe, ...]:
    def wiped(env) -> float:
        return len(env.wiped_markers) / env.num_markers

    def contact(env) -> float:
        return float(env._has_gripper_contact)

    def height(env) -> float:
        return float(env.sim.data.site_xpos[_eef_site(env)][2] - env.table_offset[2])

    return (
        Probe("fraction_wiped", "fraction", "share of the dirt markers wiped so far; success needs 1.0", wiped),
        Probe("in_contact", "bool", "1 when the wiping tool presses with more than contact_threshold (1 N)", contact),
        Probe("eef_height", "m", "eef site above the table surface", height),
    )


_COS_10_DEG = float(np.cos(np.pi / 18))


def _frame_assembled(env) -> float:
    """ToolHang._check_frame_assembled without its name lookups and np.cross calls (285 us there, a few us here)."""

    def build(env):
        site, geom = env.obj_site_id, env.obj_geom_id
        return (geom["stand_base"], site["stand_mount_site"], site["frame_tip_site"], site["frame_mount_site"],
                site["frame_intersection_site"], [geom[f"stand_wall_{i}"] for i in range(4)])

    base_id, mount_id, tip_id, hook_end_id, corner_id, wall_ids = _cached(env, "frame_assembled", build)
    data = env.sim.data._data
    gx, sx = data.geom_xpos, data.site_xpos
    base = gx[base_id]
    shaft = sx[mount_id] - base
    if shaft[2] <= _COS_10_DEG * np.linalg.norm(shaft) or np.linalg.norm(sx[tip_id] - base) >= 0.05:
        return 0.0
    hook_end = sx[hook_end_id]
    hook = sx[corner_id] - hook_end
    hook = hook / np.linalg.norm(hook)
    walls = gx[wall_ids] - hook_end
    sides = walls[:, [1, 2, 0]] * hook[[2, 0, 1]] - walls[:, [2, 0, 1]] * hook[[1, 2, 0]]
    return float(sides[0] @ sides[2] < 0 and sides[1] @ sides[3] < 0)


def _tool_hang_probes() -> tuple[Probe, ...]:
    def tip_to_base(env) -> float:
        d = env.sim.data
        tip = d.site_xpos[env.obj_site_id["frame_tip_site"]]
        return float(np.linalg.norm(tip - d.geom_xpos[env.obj_geom_id["stand_base"]]))

    def hole_to_hook(env) -> float:
        s = env.sim.data.site_xpos
        return float(np.linalg.norm(s[env.obj_site_id["tool_hole1_center"]] - s[env.obj_site_id["frame_hang_site"]]))

    return (
        Probe("frame_tip_to_base", "m", "frame insertion tip to the stand base; assembly needs < 0.05", tip_to_base),
        Probe("frame_assembled", "bool", "1 when the frame stands in the mount (_check_frame_assembled: the first half of success)",
              _frame_assembled),
        Probe("tool_hole_to_hook_end", "m", "tool hole centre to the free end of the frame's hook", hole_to_hook),
        Probe("frame_grasped", "bool", "1 when both finger pads touch the frame", _grasping(lambda e: e.frame, "grasp_frame")),
        Probe("tool_grasped", "bool", "1 when both finger pads touch the tool (must be 0 for success)", _grasping(lambda e: e.tool, "grasp_tool")),
    )


def _arm_gripper(env, k: int):
    """Gripper k of a two-arm scene as TwoArmEnv numbers them: robot k's, or a bimanual robot's right (0) / left (1)."""
    if env.env_configuration == "single-robot":
        return env.robots[0].gripper["right" if k == 0 else "left"]
    return env.robots[k].gripper["right"]


def _arm_grasping(k: int, geoms: Callable[[object], object], key: str) -> Callable[[object], float]:
    """1.0 when both finger pads of arm k's gripper touch `geoms` (an object or a list of geom names)."""

    def build(env):
        g = _arm_gripper(env, k)
        target = geoms(env)
        names = target.contact_geoms if hasattr(target, "contact_geoms") else target
        return (_geom_ids(env, names), _geom_ids(env, g.important_geoms["left_fingerpad"]),
                _geom_ids(env, g.important_geoms["right_fingerpad"]))

    def compute(env) -> float:
        target, left, right = _cached(env, key, build)
        touching = _touching(env, target)
        return float(not touching.isdisjoint(left) and not touching.isdisjoint(right))

    return compute


def _arm_touching(k: int, geoms: Callable[[object], object], key: str) -> Callable[[object], float]:
    """1.0 when any geom of arm k's gripper touches the object."""

    def build(env):
        return _geom_ids(env, geoms(env).contact_geoms), _geom_ids(env, _arm_gripper(env, k).contact_geoms)

    def compute(env) -> float:
        target, gripper = _cached(env, key, build)
        return float(not _touching(env, target).isdisjoint(gripper))

    return compute


def _arm_eef_to(k: int, point: Callable[[object], np.ndarray]) -> Callable[[object], float]:
    """Distance from arm k's grip site to a point of the scene."""

    def compute(env) -> float:
        site = env.robots[0].eef_site_id["right" if k == 0 else "left"] if env.env_configuration == "single-robot" \
            else env.robots[k].eef_site_id["right"]
        return float(np.linalg.norm(env.sim.data.site_xpos[site] - point(env)))

    return compute


def _two_arm_lift_probes() -> tuple[Probe, ...]:
    def pot_height(env) -> float:
        s = env.sim.data.site_xpos
        return float(s[env.pot_center_id][2] - env.pot.top_offset[2] - s[env.table_top_id][2])

    def tilt(env) -> float:
        # robosuite pays the lifting reward only while this stays within 30 deg
        z = env.sim.data.body_xmat[env.pot_body_id].reshape(3, 3)[:, 2]
        return float(np.degrees(np.arccos(np.clip(z[2], -1.0, 1.0))))

    def handle(k: int) -> Callable[[object], np.ndarray]:
        return lambda env: np.array(env.sim.data.site_xpos[env.handle0_site_id if k == 0 else env.handle1_site_id])

    return (
        Probe("pot_bottom_height", "m", "pot bottom above the table surface; success needs > 0.10", pot_height),
        Probe("pot_tilt", "deg", "angle between the pot's up axis and world up (the lifting reward is 0 beyond 30)", tilt),
        Probe("gripper0_to_handle0", "m", "arm 0's grip site to handle0 (its handle)", _arm_eef_to(0, handle(0))),
        Probe("gripper1_to_handle1", "m", "arm 1's grip site to handle1 (its handle)", _arm_eef_to(1, handle(1))),
        Probe("handle0_grasped", "bool", "1 when both of arm 0's finger pads touch handle0",
              _arm_grasping(0, lambda e: e.pot.handle0_geoms, "grasp_handle0")),
        Probe("handle1_grasped", "bool", "1 when both of arm 1's finger pads touch handle1",
              _arm_grasping(1, lambda e: e.pot.handle1_geoms, "grasp_handle1")),
    )


def _two_arm_handover_probes() -> tuple[Probe, ...]:
    def height(env) -> float:
        _, _, hammer, table = env._get_task_info()
        return float(hammer - table)

    def handle(env) -> np.ndarray:
        return np.array(env.sim.data.geom_xpos[env.hammer_handle_geom_id])

    return (
        Probe("hammer_height", "m", "hammer height above the table as _check_success measures it (tilt included); "
                                    "success needs > 0.10", height),
        Probe("gripper0_to_handle", "m", "arm 0's grip site to the handle's middle", _arm_eef_to(0, handle)),
        Probe("gripper1_to_handle", "m", "arm 1's grip site to the handle's middle", _arm_eef_to(1, handle)),
        Probe("arm0_touches_hammer", "bool", "1 while any part of arm 0's gripper touches the hammer (must be 0 for success)",
              _arm_touching(0, lambda e: e.hammer, "touch0_hammer")),
        Probe("arm0_grasps_hammer", "bool", "1 when both of arm 0's finger pads touch the hammer",
              _arm_grasping(0, lambda e: e.hammer, "grasp0_hammer")),
        Probe("arm1_grasps_handle", "bool", "1 when both of arm 1's finger pads touch the handle (needed for success)",
              _arm_grasping(1, lambda e: e.hammer.handle_geoms, "grasp1_handle")),
    )


def _two_arm_peg_probes() -> tuple[Probe, ...]:
    # The peg is fixed to arm 0's hand and the hole to arm 1's: what matters is how they meet.
    def part(i: int) -> Callable[[object], float]:
        return lambda env: float(env._compute_orientation()[i])

    return (
        Probe("peg_t", "m", "peg position along its axis relative to the hole's centre; success needs -0.12 to 0.14", part(0)),
        Probe("peg_d", "m", "distance from the hole's centre to the peg's axis; success needs < 0.06", part(1)),
        Probe("peg_cos", "", "|cos| of the angle between the peg's axis and the hole's normal; success needs > 0.95", part(2)),
    )


def _two_arm_transport_probes() -> tuple[Probe, ...]:
    def flag(name: str) -> Callable[[object], float]:
        return lambda env: float(getattr(env.transport, name))

    def body(attr: str) -> Callable[[object], np.ndarray]:
        return lambda env: np.array(getattr(env.transport, f"{attr}_pos"))

    return (
        Probe("payload_in_target_bin", "bool", "1 when the payload touches the target bin's base (half of success)",
              flag("payload_in_target_bin")),
        Probe("trash_in_trash_bin", "bool", "1 when the trash touches the trash bin's base (the other half)",
              flag("trash_in_trash_bin")),
        Probe("gripper0_to_payload", "m", "arm 0's grip site to the payload", _arm_eef_to(0, body("payload"))),
        Probe("gripper1_to_trash", "m", "arm 1's grip site to the trash", _arm_eef_to(1, body("trash"))),
    )


PROBES: dict[str, tuple[Probe, ...]] = {
    "Lift": _lift_probes(),
    "Stack": _stack_probes(),
    "PickPlace": _pick_place_probes(("Milk", "Bread", "Cereal", "Can")),
    "PickPlaceMilk": _pick_place_probes(("Milk",)),
    "PickPlaceBread": _pick_place_probes(("Bread",)),
    "PickPlaceCereal": _pick_place_probes(("Cereal",)),
    "PickPlaceCan": _pick_place_probes(("Can",)),
    "NutAssembly": _nut_probes(("SquareNut", "RoundNut")),
    "NutAssemblySquare": _nut_probes(("SquareNut",)),
    "NutAssemblyRound": _nut_probes(("RoundNut",)),
    "Door": _door_probes(),
    "Wipe": _wipe_probes(),
    "ToolHang": _tool_hang_probes(),
    "TwoArmLift": _two_arm_lift_probes(),
    "TwoArmHandover": _two_arm_handover_probes(),
    "TwoArmPegInHole": _two_arm_peg_probes(),
    "TwoArmTransport": _two_arm_transport_probes(),
}


def _eef_jacobian(env) -> np.ndarray:
    import mujoco

    site, dofs = _cached(env, "eef_jacobian", lambda e: (
        int(e.robots[0].eef_site_id[e.robots[0].arms[0]]), np.asarray(e.robots[0]._ref_joint_vel_indexes, dtype=int)))
    model, data = env.sim.model._model, env.sim.data._data
    jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    mujoco.mj_jacSite(model, data, jacp, jacr, site)
    return np.concatenate((jacp[:, dofs], jacr[:, dofs])).ravel()


# Offered in every env: what a joint-space policy needs to move the hand.
ROBOT_FACTS = (
    SceneFact("robot0_eef_jacobian", "m/rad (rows 0-2), rad/rad (rows 3-5)",
              "the 6 x n Jacobian of the grip site (robot0_eef_pos, rows 0-2) and of the hand's rotation (world axes, "
              "rows 3-5) over the first arm's n joints in robot0_joint_pos order, at this step, flattened row by row: "
              "use np.reshape(obs['robot0_eef_jacobian'], (6, -1)). For JOINT_POSITION, a wanted eef motion v (6 values "
              "per step) becomes joint deltas dq = J.T @ inv(J @ J.T + 1e-4 * I) @ v", _eef_jacobian),
)


def scene_facts(env_name: str) -> tuple[SceneFact, ...]:
    """The extra observations `env_name` offers, in declaration order: its own, then ROBOT_FACTS."""
    return SCENE_FACTS.get(env_name, ()) + ROBOT_FACTS


def probes(env_name: str) -> tuple[Probe, ...]:
    """The diagnostic probes recorded for `env_name`."""
    return PROBES.get(env_name, ())


def resolve_extra_obs(env_name: str, names: list[str]) -> tuple[SceneFact, ...]:
    """Check a policy's EXTRA_OBS request against what `env_name` offers."""
    offered = {fact.name: fact for fact in scene_facts(env_name)}
    missing = [name for name in names if name not in offered]
    if missing:
        available = ", ".join(offered) or "none"
        raise UnknownSceneFact(
            f"EXTRA_OBS asks for {', '.join(map(repr, missing))}, which {env_name} does not provide; available: {available}"
        )
    return tuple(offered[name] for name in names)


def compute_extra_obs(env, facts: tuple[SceneFact, ...]) -> dict[str, np.ndarray]:
    """The requested scene facts for the env's current state."""
    return {fact.name: fact.compute(env) for fact in facts}


class SceneFactsEnv:
    """A robosuite env whose reset() and step() observations also hold the scene facts a policy asked for.

    Everything else (action_spec, sim, render, close, ...) is the wrapped env's own.
    """

    _OWN = frozenset({"env", "facts"})

    def __init__(self, env, facts: tuple[SceneFact, ...]) -> None:
        object.__setattr__(self, "env", env)
        object.__setattr__(self, "facts", facts)

    def reset(self) -> dict:
        obs = self.env.reset()
        obs.update(compute_extra_obs(self.env, self.facts))
        return obs

    def step(self, action):
        obs, reward, done, info = self.env.step(action)
        obs.update(compute_extra_obs(self.env, self.facts))
        return obs, reward, done, info

    def __getattr__(self, name: str):
        return getattr(self.env, name)

    def __setattr__(self, name: str, value) -> None:
        # Settings such as env.hard_reset must reach the env itself, not stop at the wrapper.
        if name in self._OWN:
            object.__setattr__(self, name, value)
        else:
            setattr(self.env, name, value)


def with_scene_facts(env, policy) -> SceneFactsEnv:
    """Wrap a robosuite env so its observations carry the scene facts `policy` asks for in EXTRA_OBS.

    `policy` is the imported policy module (or a list of fact names). This is how a policy that reads scene
    facts runs in a plain robosuite loop, the same facts computed the same way as in `roboscribe-mcp test`:

        import robosuite, my_policy
        from roboscribe_mcp import with_scene_facts
        env = with_scene_facts(robosuite.make("Door", robots="Panda"), my_policy)
    """
    names = list(policy) if isinstance(policy, (list, tuple)) else list(getattr(policy, "EXTRA_OBS", None) or [])
    base = env.env if isinstance(env, SceneFactsEnv) else env
    return SceneFactsEnv(base, resolve_extra_obs(type(base).__name__, names))
