"""Introspection: what a live robosuite env says about itself (observations, actions, success source, scene).

The env is built on a simulation worker (an `introspect` request to the pool), so the caller (the
asyncio server) never imports MuJoCo: robosuite and mujoco are imported only inside the worker-side
functions. Results are cached on disk, keyed by everything that can change them.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import inspect
import json
import re
import textwrap
import traceback
from typing import Any

import numpy as np
from pydantic import ValidationError

from roboscribe_mcp.models.common import DEFAULT_CONTROLLER, DEFAULT_ROBOT, SUPPORTED_ROBOTS, EnvConfig
from roboscribe_mcp.models.env import (
    ActionComponent,
    ActionInfo,
    ArmInfo,
    EnvCard,
    Introspection,
    ObservationInfo,
    RobotInfo,
    SceneValue,
    SourceSnippet,
)
from roboscribe_mcp.paths import cache_dir
from roboscribe_mcp.errors import ConfigError, IntrospectionError, WorkerFailed
from roboscribe_mcp.sim.pool import WorkerPool
from roboscribe_mcp.sim import robot_text
from roboscribe_mcp.sim.registry import get_card
from roboscribe_mcp.sim.robot_cards import load_robot_card
from roboscribe_mcp.sim.requests import env_config
from roboscribe_mcp.sim.runs import write_atomic
from roboscribe_mcp.sim.sandbox.handle import SandboxLimits

# Bump when the Introspection model or what the child collects changes, so old cache files are ignored.
CACHE_FORMAT = 5
WORKER_TIMEOUT_S = 300.0
SAMPLE_LEN = 8
# Objects dropped from where robosuite places them come to rest within this much physics (Lift's cube: 1 cm in
# about 0.05 s); a value that moves by more than REST_TOLERANCE meanwhile is reported at rest too.
SETTLE_S = 0.5
RESET_NOTE = "; the command is 0 at reset"
REST_TOLERANCE = 0.001
SOURCE_METHODS = ("reward", "_check_success", "staged_rewards")
# Classes whose reward/_check_success are abstract stubs or generic helpers, not task definitions.
_GENERIC_CLASSES = frozenset({"MujocoEnv", "RobotEnv", "ManipulationEnv", "TwoArmEnv"})


def introspect(
    env: str,
    robot: str = DEFAULT_ROBOT,
    controller: str = DEFAULT_CONTROLLER,
    horizon: int | None = None,
    control_freq: int = 20,
    pool: WorkerPool | None = None,
    configuration: str | None = None,
) -> Introspection:
    """Observation keys, action layout, success source, geometry, scene facts and probes of a live env.

    It runs on a worker of `pool` (the engine's, so a server builds envs only in its workers), or, without
    one, on a worker started for this call.
    """
    # Validated here (UnknownEnv, ConfigError), so a typo costs no simulation.
    cfg = env_config(env, robot, controller, horizon, control_freq, configuration)
    # A bimanual robot has no robot card: its env card keeps the default wording.
    card = get_card(cfg.env, cfg.robot if cfg.robot in SUPPORTED_ROBOTS else None)
    layout = f"{cfg.configuration}-" if cfg.configuration else ""
    path = cache_dir() / "introspect" / f"{cfg.env}-{cfg.robot}-{cfg.controller}-{layout}{cache_key(cfg, card)}.json"
    if path.is_file():
        try:
            return Introspection.model_validate_json(path.read_text(encoding="utf-8"))
        except (OSError, ValidationError):
            pass  # unreadable or from an older format: recompute and overwrite
    if pool is None:
        with WorkerPool(1, SandboxLimits()) as own:
            raw = run_on_worker(own, cfg.model_dump(), card.two_arm)
    else:
        raw = run_on_worker(pool, cfg.model_dump(), card.two_arm)
    result = _with_card(raw, card)
    write_atomic(path, result.model_dump_json(indent=1))  # a concurrent reader sees the old file or the new one
    return result


def _version(package: str) -> str:
    try:
        return importlib.metadata.version(package)
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def cache_key(cfg: EnvConfig, card: EnvCard) -> str:
    """Hash of everything an introspection result depends on, read without importing MuJoCo."""
    parts = {
        "format": CACHE_FORMAT,
        "robosuite": _version("robosuite"),
        "mujoco": _version("mujoco"),
        "env": cfg.env,
        "robot": cfg.robot,
        "controller": cfg.controller,
        "configuration": cfg.configuration,
        "horizon": cfg.horizon,
        "control_freq": cfg.control_freq,
        # The result embeds the card's geometry and key meanings, so a card edit must invalidate it.
        "card": hashlib.sha256(card.model_dump_json().encode("utf-8")).hexdigest(),
        # and words the gripper entry from the robot card.
        "robot_card": hashlib.sha256(load_robot_card(cfg.robot).model_dump_json().encode("utf-8")).hexdigest()
        if cfg.robot in SUPPORTED_ROBOTS else None,
    }
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode("utf-8")).hexdigest()[:16]


def _with_card(raw: dict[str, Any], card: EnvCard) -> Introspection:
    """The live env's description with the card's meanings, and the gripper entry worded from the robot card."""
    specs = {spec.key: spec for spec in card.obs_keys}
    for obs in raw["observations"]:
        spec = specs.get(obs["key"])
        if spec is not None:
            obs["unit"], obs["meaning"] = spec.unit, spec.meaning
    components = raw["action"]["components"] if raw["robot"] in SUPPORTED_ROBOTS else []
    robot = load_robot_card(raw["robot"]) if components else None
    for component in components:
        if component["name"].endswith("gripper"):
            drift = robot_text.reset_drift(robot)
            # The drift says again that the command starts at 0, with what that does to this gripper.
            note = component["meaning"].removesuffix(RESET_NOTE) if drift else component["meaning"]
            component["meaning"] = (f"{robot_text.gripper_command(robot, with_reset=False)}; {note}"
                                    f"{'; ' + drift if drift else ''}. {robot_text.close_timing(robot)}")
    return Introspection.model_validate({**raw, "geometry": [g.model_dump() for g in card.geometry]})


def run_on_worker(pool: WorkerPool, cfg: dict[str, Any], two_arm: bool) -> dict[str, Any]:
    """Run _collect on a worker of `pool` and return its result."""
    try:
        reply = pool.call({"op": "introspect", "config": cfg, "two_arm": two_arm}, timeout=WORKER_TIMEOUT_S)
    except TimeoutError:
        raise IntrospectionError(
            f"introspecting {cfg['env']} took longer than {WORKER_TIMEOUT_S:.0f} s; the machine may be overloaded, try again"
        ) from None
    except WorkerFailed as exc:
        raise IntrospectionError(
            f"the simulation worker failed while introspecting {cfg['env']} ({exc}); try again, and check its stderr "
            "and the machine's memory if it keeps failing"
        ) from None
    status, payload = reply["reply"]
    if status == "config":
        raise ConfigError(payload)
    if status != "ok":
        raise IntrospectionError(
            f"robosuite failed while building {cfg['env']} with {cfg['robot']} / {cfg['controller']}; "
            f"try another robot or controller. The worker's traceback:\n{payload}"
        )
    return payload


def collect_reply(cfg: dict[str, Any], two_arm: bool) -> tuple[str, Any]:
    """On the worker: ("ok", result), ("config", message) or ("error", traceback text)."""
    try:
        return "ok", _collect(EnvConfig(**cfg), two_arm)
    except ConfigError as exc:
        return "config", str(exc)
    except Exception:  # noqa: BLE001 - whatever happened, the caller gets the traceback as text
        return "error", traceback.format_exc()


def _collect(cfg: EnvConfig, two_arm: bool) -> dict[str, Any]:
    from roboscribe_mcp.sim.worker.envs import make_env, quiet_robosuite, reset_with_seed

    quiet_robosuite()
    import mujoco
    import robosuite

    from roboscribe_mcp.sim import scene

    env = make_env(cfg)
    try:
        obs = reset_with_seed(env, 0)
        facts = [_scene_value(f, f.compute(env)) for f in scene.scene_facts(cfg.env)]
        probes = [_scene_value(p, p.compute(env)) for p in scene.probes(cfg.env)]
        observations = [_obs_info(key, value) for key, value in obs.items()]
        rest = _settle(env)
        for info, item in [*zip(facts, scene.scene_facts(cfg.env)), *zip(probes, scene.probes(cfg.env))]:
            info["at_rest"] = _changed(info["value"], item.compute(env))
        for info in observations:
            if info["key"] in rest and not info["truncated"]:
                info["sample_at_rest"] = _changed(info["sample"], rest[info["key"]])
        return {
            "env": cfg.env,
            "robot": cfg.robot,
            "controller": cfg.controller,
            "configuration": cfg.configuration,
            "horizon": cfg.horizon,
            "control_freq": cfg.control_freq,
            "robosuite_version": robosuite.__version__,
            "mujoco_version": mujoco.__version__,
            "robots": [_robot_info(r) for r in env.robots],
            "arms": _arms(env),
            "observations": observations,
            "action": _action_info(env),
            "source": _sources(env),
            "scene_facts": facts,
            "probes": probes,
        }
    finally:
        env.close()


def _settle(env) -> dict[str, Any]:
    """The observations once the objects have dropped to rest: SETTLE_S of physics with every robot joint (arm and
    fingers) held where reset put it, so that no controller (an absolute or torque one would not hold still on a
    zero action) moves the robot. Only for describing the scene: the env is not used for an episode after this."""
    import mujoco

    m, d = env.sim.model._model, env.sim.data._data
    qpos, qvel = [], []
    for robot in env.robots:
        qpos += list(robot._ref_joint_pos_indexes)
        qvel += list(robot._ref_joint_vel_indexes)
        for arm in robot.arms:
            qpos += list(robot._ref_gripper_joint_pos_indexes.get(arm, []))
            qvel += list(robot._ref_gripper_joint_vel_indexes.get(arm, []))
    held = d.qpos[qpos].copy()
    for _ in range(int(round(SETTLE_S / m.opt.timestep))):
        d.qpos[qpos], d.qvel[qvel] = held, 0.0
        mujoco.mj_step(m, d)
    d.qpos[qpos], d.qvel[qvel] = held, 0.0
    mujoco.mj_forward(m, d)
    return env._get_observations(force_update=True)


def _changed(before: float | list[float], after) -> float | list[float] | None:
    """`after`, rounded as samples are, where it differs from `before` by more than REST_TOLERANCE; else None."""
    value = _plain(after)
    a, b = np.atleast_1d(np.asarray(before, dtype=float)), np.atleast_1d(np.asarray(value, dtype=float))
    if a.shape != b.shape or np.abs(a - b).max(initial=0.0) > REST_TOLERANCE:
        return value
    return None


def _plain(value) -> float | list[float]:
    array = np.round(np.asarray(value, dtype=float), 4)
    return float(array) if array.ndim == 0 else array.ravel().tolist()


def _obs_info(key: str, value) -> dict[str, Any]:
    array = np.asarray(value)
    sample = _plain(array)
    truncated = isinstance(sample, list) and len(sample) > SAMPLE_LEN
    return ObservationInfo(
        key=key,
        shape=list(array.shape),
        dtype=str(array.dtype),
        scalar=array.ndim == 0,
        sample=sample[:SAMPLE_LEN] if truncated else sample,
        truncated=truncated,
    ).model_dump()


def _scene_value(item, value) -> dict[str, Any]:
    return SceneValue(name=item.name, unit=item.unit, description=item.description, value=_plain(value)).model_dump()


def _robot_info(robot) -> dict[str, Any]:
    grippers = {arm: type(g).__name__ for arm, g in robot.gripper.items()}
    return RobotInfo(name=robot.name, arms=list(robot.arms), grippers=grippers).model_dump()


def _arms(env) -> list[dict[str, Any]]:
    """Each arm of a two-arm scene (none for one arm): its action entries, obs prefix and base frame."""
    from roboscribe_mcp.sim.worker.robot_signals import arm_slots, slot_layout

    slots = arm_slots(env)
    if len(slots) < 2:
        return []
    out = []
    for slot in slots:
        robot = env.robots[int(slot.prefix[len("robot")])]
        arm = slot.prefix.rstrip("_").split("_")[-1] if len(robot.arms) > 1 else robot.arms[0]
        pos, rot = robot.composite_controller.get_controller_base_pose(arm)
        indices = sorted(i for _, a, b in slot.parts for i in range(a, b))
        out.append(ArmInfo(name=slot.label, robot=slot.robot, obs_prefix=slot.prefix, action_indices=indices,
                           action_layout=slot_layout(slot), base_pos=np.round(pos, 4).tolist(),
                           base_yaw_deg=round(float(np.degrees(np.arctan2(rot[1, 0], rot[0, 0]))), 2)).model_dump())
    return out


def _frame_note(cc, part: str, frame: str) -> str:
    """Name the frame and say whether its axes coincide with the world's in this scene."""
    if frame != "base":
        return f"the {frame} frame"
    try:
        _, rot = cc.get_controller_base_pose(part)
    except (ValueError, KeyError):
        return "the robot base frame"
    if np.allclose(rot, np.eye(3), atol=1e-3):
        return "the robot base frame (its axes are the world axes in this scene)"
    rows = "; ".join(", ".join(f"{v:.3f}" for v in row) for row in rot)
    return f"the robot base frame (rotated from the world: base-to-world matrix rows [{rows}])"


def _arm_components(cc, part: str, config: dict[str, Any], joints: list[str]) -> list[tuple[str, str]]:
    """(name, meaning) for each action entry of an arm part, from its controller config dict."""
    kind = config.get("type", "")
    in_lo, in_hi = config.get("input_min", -1), config.get("input_max", 1)
    out_lo, out_hi = config.get("output_min"), config.get("output_max")
    absolute = config.get("input_type", "delta") == "absolute"

    def scaled(i: int, unit: str) -> str:
        lo = out_lo[i] if isinstance(out_lo, list) else out_lo
        hi = out_hi[i] if isinstance(out_hi, list) else out_hi
        return f"[{in_lo}, {in_hi}] maps linearly to [{lo}, {hi}] {unit}"

    if kind in ("OSC_POSE", "OSC_POSITION"):
        frame = _frame_note(cc, part, config.get("input_ref_frame", "base"))
        out = []
        for i, axis in enumerate("xyz"):
            if absolute:
                out.append((axis, f"absolute target eef {axis} position in {frame}, m"))
            else:
                out.append((f"d{axis}", f"eef {axis} position change, set as a goal offset from the current position every "
                                        f"control step: {scaled(i, 'm')}, along {frame}"))
        if kind == "OSC_POSE":
            for i, axis in enumerate("xyz"):
                out.append((f"da{axis}", f"eef rotation, axis-angle component about {axis}: {scaled(3 + i, 'rad')}, "
                                         f"applied to the current orientation, axes of {frame}"))
        return out
    if kind == "IK_POSE":
        pos, ori = config.get("ik_pos_limit"), config.get("ik_ori_limit")
        out = [(f"d{a}", f"eef {a} position change in m (not rescaled), clipped to ±{pos}; robosuite documents it "
                         "in the world frame") for a in "xyz"]
        out += [(f"da{a}", f"eef rotation about {a} in rad (axis-angle, not rescaled), clipped to ±{ori}; robosuite "
                           "documents it relative to the current eef frame") for a in "xyz"]
        return out
    units = {"JOINT_POSITION": ("rad", "target joint angle change" if not absolute else "target joint angle"),
             "JOINT_VELOCITY": ("rad/s", "target joint velocity"),
             "JOINT_TORQUE": ("N·m", "joint torque")}
    unit, what = units.get(kind, ("", "command"))
    return [(f"q{i}", f"{what} for {joint}: {scaled(i, unit)}") for i, joint in enumerate(joints)]


def _action_info(env) -> dict[str, Any]:
    low, high = env.action_spec
    components: list[ActionComponent] = []
    offset = 0
    for robot_index, robot in enumerate(env.robots):
        cc = robot.composite_controller
        prefix = f"robot{robot_index}_" if len(env.robots) > 1 else ""
        for part, (start, end) in cc._action_split_indexes.items():
            if part in cc.grippers:
                gripper = cc.grippers[part]
                note = "only its sign counts (0.3 acts as 1)"
                speed = float(getattr(gripper, "speed", 0.0) or 0.0)
                if speed > 0:
                    note += (f": each control step moves robosuite's finger command {speed:g} toward that end "
                             f"({round(2 / speed)} steps from one end to the other), and 0 holds the command where it "
                             f"stands (0 is not 'half open'){RESET_NOTE}")
                entries = [("gripper", note)] * (end - start)
            else:
                config = robot.part_controller_config.get(part, {})
                joints = list(getattr(cc.part_controllers[part], "joint_names", []))
                entries = _arm_components(cc, part, config, joints)[: end - start]
                entries += [(f"{part}{i}", "command") for i in range(len(entries), end - start)]
            if len(robot.arms) > 1:
                # a bimanual robot: name each entry by its arm too (right_dx, left_gripper)
                entries = [(part if part in cc.grippers else f"{part}_{short}", meaning) for short, meaning in entries]
            for i, (short, meaning) in enumerate(entries):
                index = offset + start + i
                components.append(ActionComponent(
                    index=index,
                    name=prefix + short,
                    part=prefix + part,
                    low=float(low[index]),
                    high=float(high[index]),
                    meaning=meaning,
                ))
        offset += robot.action_dim
    return ActionInfo(
        dim=int(env.action_dim),
        low=[float(v) for v in low],
        high=[float(v) for v in high],
        components=components,
    ).model_dump()


def _owner(cls: type, name: str) -> type | None:
    return next((c for c in cls.__mro__ if name in c.__dict__), None)


def _sources(env) -> list[dict[str, Any]]:
    """Source of the task's reward and success methods, plus the env helpers _check_success calls."""
    cls = type(env)
    names = list(SOURCE_METHODS)
    out = []
    while names:
        name = names.pop(0)
        owner = _owner(cls, name)
        if owner is None or owner.__name__ in _GENERIC_CLASSES or not callable(owner.__dict__[name]):
            continue
        source = textwrap.dedent(inspect.getsource(owner.__dict__[name]))
        out.append(SourceSnippet(name=name, defined_in=f"{owner.__module__}.{owner.__name__}", source=source).model_dump())
        if name == "_check_success":
            # Success often hides in helpers (not_in_bin, on_peg, _check_tool_on_frame): include them too.
            seen = set(SOURCE_METHODS) | {s["name"] for s in out}
            names += [h for h in dict.fromkeys(re.findall(r"self\.(\w+)\(", source)) if h not in seen]
    return out
