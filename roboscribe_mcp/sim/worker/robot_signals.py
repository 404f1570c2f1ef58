"""Robot-side signals of a live env, read on the worker: joints against their limits, finger gap, robot-scene
contacts, the eef Jacobian, and MuJoCo's tables for naming the joint that went unstable.

`RobotTables` is built once per episode (a hard reset rebuilds the sim); each measurement is a few array
lookups, so recording them every step costs microseconds next to a 5.6 ms env.step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# The MuJoCo warnings that mean the state went bad; MuJoCo resets the state itself when one fires.
UNSTABLE_WARNINGS = ("mjWARN_BADQACC", "mjWARN_BADQVEL", "mjWARN_BADQPOS")
GAP_UNIT_M = "m"
GAP_UNIT_FRACTION = "fraction open"
_BOX = 6


@dataclass(frozen=True)
class RobotTables:
    """Index tables of robot 0 (and every robot's geoms) in one env's model."""

    joint_names: list[str]
    qpos_idx: np.ndarray
    qvel_idx: np.ndarray
    joint_range: np.ndarray
    left_pads: np.ndarray
    right_pads: np.ndarray
    finger_qpos_idx: np.ndarray
    finger_range: np.ndarray
    robot_geom: np.ndarray
    geom_names: list[str]
    eef_site: int
    gripper_action_idx: np.ndarray
    cmd_scale: np.ndarray | None
    all_joint_names: list[str]
    joint_bodies: list[str]
    jnt_qposadr: np.ndarray
    dof_jntid: np.ndarray
    warning_kinds: dict[str, int]

    @property
    def gap_unit(self) -> str:
        """Metres between the finger pads, or a 0 (closed) to 1 (open) fraction of the finger joints' range without pads."""
        return GAP_UNIT_M if self.left_pads.size and self.right_pads.size else GAP_UNIT_FRACTION


@dataclass(frozen=True)
class ArmSlot:
    """One arm of the scene: its observation key prefix and its entries of the concatenated action."""

    label: str
    prefix: str
    robot: str
    parts: tuple[tuple[str, int, int], ...]

    @property
    def size(self) -> int:
        return sum(end - start for _, start, end in self.parts)


def arm_slots(env) -> list[ArmSlot]:
    """Every arm in action order: robot0's arms, then robot1's; a bimanual robot's arms are 'right' then 'left'.

    Observation prefixes are robosuite's: robot<i>_ for a one-arm robot, robot<i>_<arm>_ for a bimanual one.
    """
    slots, offset = [], 0
    for i, robot in enumerate(env.robots):
        split = robot.composite_controller._action_split_indexes
        for arm in robot.arms:
            parts = tuple((part, offset + a, offset + b) for part, (a, b) in split.items()
                          if part in (arm, f"{arm}_gripper"))
            one = len(robot.arms) == 1
            slots.append(ArmSlot(label=f"robot{i}" if one else f"robot{i} {arm} arm",
                                 prefix=f"robot{i}_" if one else f"robot{i}_{arm}_", robot=robot.name, parts=parts))
        offset += robot.action_dim
    return slots


def slot_layout(slot: ArmSlot) -> str:
    """One arm's entries of the action, e.g. '0-5 arm, 6 gripper' (a bimanual robot's grippers come after both arms)."""
    spans = []
    for part, a, b in sorted(slot.parts, key=lambda p: p[1]):
        where = str(a) if b - a == 1 else f"{a}-{b - 1}"
        spans.append(f"{where} {'gripper' if part.endswith('gripper') else 'arm'}")
    return ", ".join(spans)


def action_layout(slots: list[ArmSlot]) -> str:
    """The concatenated action entry by entry, e.g. 'robot0 (Panda): 0-5 arm, 6 gripper; robot1 (Panda): 7-12 arm, 13 gripper'."""
    return "; ".join(f"{s.label} ({s.robot}): {slot_layout(s)}" for s in slots)


def build_tables(env) -> RobotTables:
    """The tables of `env` as its sim stands now."""
    import mujoco

    model = env.sim.model._model
    robot = env.robots[0]
    arm = robot.arms[0]
    gripper = robot.gripper[arm]

    def name(kind, i: int) -> str:
        return mujoco.mj_id2name(model, kind, i) or f"#{i}"

    def geom_ids(names: list[str]) -> np.ndarray:
        ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, n) for n in names]
        return np.array([i for i in ids if i >= 0], dtype=int)

    joint_ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in robot.robot_joints]
    limited = model.jnt_limited[joint_ids].astype(bool)
    joint_range = np.where(limited[:, None], model.jnt_range[joint_ids], np.nan)
    finger_ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in gripper.joints]
    roots = {mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, r.robot_model.root_body) for r in env.robots}
    robot_geom = np.isin(model.body_rootid[model.geom_bodyid], list(roots))
    cc = robot.composite_controller
    grip_part = next((p for p in cc._action_split_indexes if p in cc.grippers), None)
    grip_idx = np.arange(*cc._action_split_indexes[grip_part]) if grip_part else np.zeros(0, dtype=int)
    config = robot.part_controller_config.get(arm, {})
    cmd_scale = None
    if config.get("type") in ("OSC_POSE", "OSC_POSITION") and config.get("input_type", "delta") == "delta":
        # The OSC maps [input_min, input_max] linearly onto [output_min, output_max]: symmetric in every default.
        cmd_scale = _position_part(config.get("output_max", 1.0)) / _position_part(config.get("input_max", 1.0))
    warning_kinds = {w: int(getattr(mujoco.mjtWarning, w)) for w in UNSTABLE_WARNINGS}
    return RobotTables(
        joint_names=list(robot.robot_joints),
        qpos_idx=np.asarray(robot._ref_joint_pos_indexes, dtype=int),
        qvel_idx=np.asarray(robot._ref_joint_vel_indexes, dtype=int),
        joint_range=joint_range,
        left_pads=geom_ids(gripper.important_geoms.get("left_fingerpad", [])),
        right_pads=geom_ids(gripper.important_geoms.get("right_fingerpad", [])),
        finger_qpos_idx=model.jnt_qposadr[finger_ids].astype(int),
        finger_range=model.jnt_range[finger_ids].copy(),
        robot_geom=robot_geom,
        # An unnamed geom (robosuite's bin floors, walls and dividers) is named by its body, so a contact says "bin1".
        geom_names=[mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, i)
                    or f"{name(mujoco.mjtObj.mjOBJ_BODY, int(model.geom_bodyid[i]))} geom #{i}" for i in range(model.ngeom)],
        eef_site=int(robot.eef_site_id[arm]),
        gripper_action_idx=grip_idx,
        cmd_scale=cmd_scale,
        all_joint_names=[name(mujoco.mjtObj.mjOBJ_JOINT, i) for i in range(model.njnt)],
        joint_bodies=[name(mujoco.mjtObj.mjOBJ_BODY, int(b)) for b in model.jnt_bodyid],
        jnt_qposadr=model.jnt_qposadr.copy(),
        dof_jntid=model.dof_jntid.copy(),
        warning_kinds=warning_kinds,
    )


def _position_part(value) -> np.ndarray:
    """The x, y, z entries of a controller limit given as a scalar or as a 3- or 6-vector."""
    array = np.atleast_1d(np.asarray(value, dtype=float))
    return np.full(3, array[0]) if array.size == 1 else array[:3]


def _pad_centre(xpos: np.ndarray, pads: np.ndarray) -> np.ndarray:
    return xpos[pads[0]] if pads.size == 1 else xpos[pads].mean(axis=0)


def _half_extent(data, model, geom: int, axis: np.ndarray) -> float:
    """Half the thickness of a pad geom along `axis` (a box's extent projected; other shapes their radius)."""
    if model.geom_type[geom] == _BOX:
        rot = data.geom_xmat[geom].reshape(3, 3)
        return float(np.abs(axis @ rot) @ model.geom_size[geom])
    return float(model.geom_size[geom][0])


def finger_gap(tables: RobotTables, env) -> float:
    """The gap between the inner faces of the finger pads in metres (GAP_UNIT_FRACTION without pads)."""
    data = env.sim.data._data
    if tables.gap_unit != GAP_UNIT_M:
        low, high = tables.finger_range[:, 0], tables.finger_range[:, 1]
        span = np.where(high > low, high - low, 1.0)
        return float(np.clip((data.qpos[tables.finger_qpos_idx] - low) / span, 0.0, 1.0).mean())
    model = env.sim.model._model
    xpos = data.geom_xpos
    between = _pad_centre(xpos, tables.right_pads) - _pad_centre(xpos, tables.left_pads)
    distance = math.sqrt(float(between @ between))
    if distance == 0.0:
        return 0.0
    axis = between / distance
    # Between the nearest faces, as the robot card measures it: the innermost face of the right pads less the
    # innermost face of the left ones (a three-finger hand has two pads on one side; their mean centre is not a face).
    right = min(float(xpos[g] @ axis) - _half_extent(data, model, int(g), axis) for g in tables.right_pads)
    left = max(float(xpos[g] @ axis) + _half_extent(data, model, int(g), axis) for g in tables.left_pads)
    return max(0.0, right - left)


def robot_contacts(tables: RobotTables, env) -> np.ndarray:
    """(k, 2) geom ids of the distinct robot geom (first) and scene geom (second) pairs in contact, sorted."""
    data = env.sim.data._data
    if data.ncon == 0:
        return np.zeros((0, 2), dtype=int)
    geoms = np.asarray(data.contact.geom, dtype=int)
    robot = tables.robot_geom[geoms]
    scene = robot[:, 0] != robot[:, 1]
    pairs = geoms[scene]
    flip = robot[scene, 1]
    pairs[flip] = pairs[flip][:, ::-1]
    if len(pairs) < 2:
        return pairs
    # One code per pair: np.unique over rows is ten times slower than over these.
    n = len(tables.geom_names)
    codes = np.unique(pairs[:, 0] * n + pairs[:, 1])
    return np.stack((codes // n, codes % n), axis=1)


def warning_counts(tables: RobotTables, env) -> dict[str, int]:
    warnings = env.sim.data._data.warning
    return {name: int(warnings[kind].number) for name, kind in tables.warning_kinds.items()}


def unstable_description(tables: RobotTables, env, step: int, counts_before: dict[str, int],
                         qvel_before: np.ndarray | None) -> str:
    """Which joint went unstable at `step` (see instability.unstable_joint), from the warnings that rose."""
    from roboscribe_mcp.sim.instability import unstable_joint

    data = env.sim.data._data
    now = warning_counts(tables, env)
    rose = {name: int(data.warning[tables.warning_kinds[name]].lastinfo) for name in now if now[name] > counts_before.get(name, 0)}
    return unstable_joint(step, joint_names=tables.all_joint_names, joint_bodies=tables.joint_bodies,
                          jnt_qposadr=tables.jnt_qposadr, dof_jntid=tables.dof_jntid, warnings=rose,
                          qpos=np.asarray(data.qpos), qvel_before=qvel_before)


def eef_jacobian(tables: RobotTables, env) -> np.ndarray:
    """(6, n) Jacobian of the eef site (translation rows, then rotation) over the arm joints, world frame."""
    import mujoco

    model, data = env.sim.model._model, env.sim.data._data
    jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    mujoco.mj_jacSite(model, data, jacp, jacr, tables.eef_site)
    return np.vstack((jacp[:, tables.qvel_idx], jacr[:, tables.qvel_idx]))
