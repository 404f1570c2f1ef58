"""Worker side of `roboscribe-mcp record`: action noise, and replaying a kept episode into a dataset's arrays.

An episode to record runs in the sandbox exactly like one of test_policy (the same warm env, no cameras). If it is
kept, the worker replays its applied actions from its saved initial state in an env with the requested cameras,
checks every state against the one the episode went through, and collects what robomimic and MimicGen read:
states, obs, next_obs, rewards, dones and datagen_info. Rendering only in the replay means failed attempts cost no
frames.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# A replay whose states stray further than this from the episode's (max abs over the flattened state) is not kept.
STATE_TOLERANCE = 1e-6


@dataclass(frozen=True)
class ActionNoise:
    """Noise added to the policy's actions before clipping: per step, on the chosen entries, from the episode's seed."""

    kind: str = "gaussian"  # "gaussian" (scale = standard deviation) or "uniform" (scale = half width)
    scale: float = 0.0
    entries: tuple[int, ...] | None = None  # None: every entry but the gripper's

    def draw(self, seed: int, horizon: int, adim: int, gripper_idx: np.ndarray) -> np.ndarray | None:
        """The noise of every step of the episode with `seed` (reproducible), or None without noise."""
        if self.scale <= 0:
            return None
        entries = list(self.entries) if self.entries is not None else [i for i in range(adim) if i not in set(gripper_idx.tolist())]
        # A generator of its own, so the noise does not move the env's or the policy's random streams.
        rng = np.random.default_rng([seed, 0x5EED])
        noise = np.zeros((horizon, adim))
        if self.kind == "uniform":
            noise[:, entries] = rng.uniform(-self.scale, self.scale, (horizon, len(entries)))
        else:
            noise[:, entries] = rng.normal(0.0, self.scale, (horizon, len(entries)))
        return noise


@dataclass(frozen=True)
class RecordSpec:
    """What a recorded episode keeps: cameras, their size, depth, the noise, and whether failures are kept too."""

    cameras: tuple[str, ...] = ()
    size: int = 84
    depth: bool = False
    noise: ActionNoise = field(default_factory=ActionNoise)
    keep_failures: bool = False


def _pose(pos: np.ndarray, quat_xyzw: np.ndarray) -> np.ndarray:
    from robosuite.utils.transform_utils import quat2mat

    pose = np.eye(4)
    pose[:3, :3] = quat2mat(quat_xyzw)
    pose[:3, 3] = pos
    return pose


def _metres(env, depth: np.ndarray) -> np.ndarray:
    """MuJoCo's normalized depth buffer as distances in metres (robosuite's camera_utils.get_real_depth_map).

    Computed here: importing robosuite.utils.camera_utils prints gym warnings to the terminal.
    """
    extent = env.sim.model.stat.extent
    near, far = env.sim.model.vis.map.znear * extent, env.sim.model.vis.map.zfar * extent
    return (near / (1.0 - depth * (1.0 - near / far))).astype(np.float32)


def _target_pose(env, eef_pose: np.ndarray, action: np.ndarray) -> np.ndarray | None:
    """The pose an OSC delta action aims the eef at, as MimicGen's robosuite interface computes it."""
    from robosuite.utils.transform_utils import axisangle2quat, quat2mat

    config = env.robots[0].part_controller_config.get("right", {})
    if config.get("type") not in ("OSC_POSE", "OSC_POSITION") or config.get("input_type", "delta") != "delta":
        return None
    scale = np.asarray(config.get("output_max", 1.0), dtype=float) / np.asarray(config.get("input_max", 1.0), dtype=float)
    scale = np.broadcast_to(scale, (6,))
    target = eef_pose.copy()
    target[:3, 3] += action[:3] * scale[:3]
    if config["type"] == "OSC_POSE":
        target[:3, :3] = quat2mat(axisangle2quat(action[3:6] * scale[3:6])) @ eef_pose[:3, :3]
    return target


def object_bodies(env, obs: dict, traced: list[tuple[str, str]]) -> dict[str, int]:
    """The bodies whose poses are MimicGen's object_poses: each scene object's root body, by the object's name.

    A traced object (name, position obs key) whose position is that of another body (Door's swinging door under
    its fixed frame) adds that body under its own name.
    """
    model, data = env.sim.model, env.sim.data
    bodies = {obj.name: model.body_name2id(obj.root_body) for obj in env.model.mujoco_objects}
    for name, pos_key in traced:
        if name in bodies or pos_key not in obs:
            continue
        match = [b for b in range(model.nbody) if np.allclose(data.body_xpos[b], obs[pos_key], atol=1e-9)]
        if match and match[0] not in bodies.values():
            bodies[name] = match[0]
    return bodies


def _body_pose(env, body: int) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = env.sim.data.body_xmat[body].reshape(3, 3)
    pose[:3, 3] = env.sim.data.body_xpos[body]
    return pose


def replay(env, seed: int, init_state: np.ndarray, actions: np.ndarray, states: np.ndarray, facts, spec: RecordSpec,
           traced: list[tuple[str, str]], gripper_idx: np.ndarray) -> dict:
    """Replay `actions` from `init_state` in `env` (with an offscreen renderer for `spec.cameras`) and collect the
    dataset arrays.

    Every observation is computed from the state it belongs to, as robomimic regenerates observations from states
    (what env.step returns has site poses one physics substep old). `states` are the episode's own states before each action; the reply's "max_state_error" says how far the replay
    strayed from them. `traced` are the card's traced objects (name, position obs key), for object_bodies.
    """
    from roboscribe_mcp.sim import scene
    from roboscribe_mcp.sim.worker.envs import reset_with_seed

    reset_with_seed(env, seed)
    env.sim.set_state_from_flattened(init_state)
    env.sim.forward()
    obs = env._get_observations(force_update=True)
    steps = len(actions)
    bodies = object_bodies(env, obs, traced)

    def frame(o: dict) -> dict:
        if facts:
            o.update(scene.compute_extra_obs(env, facts))
        # robomimic names robosuite's object-state "object".
        out = {"object" if k == "object-state" else k: np.atleast_1d(np.asarray(v, dtype=np.float64)) for k, v in o.items()}
        if spec.cameras:
            # Each env has its own EGL context; robosuite draws into whichever is current.
            env.sim._render_context_offscreen.gl_ctx.make_current()
        for camera in spec.cameras:
            rendered = env.sim.render(camera_name=camera, width=spec.size, height=spec.size, depth=spec.depth)
            image, depth = rendered if spec.depth else (rendered, None)
            # robosuite renders bottom-up (OpenGL); robomimic's datasets hold images upright, depth in metres H x W x 1.
            out[f"{camera}_image"] = np.ascontiguousarray(image[::-1])
            if depth is not None:
                out[f"{camera}_depth"] = _metres(env, depth[::-1]).reshape(spec.size, spec.size, 1)
        return out

    frames = [frame(obs)]
    replayed = np.zeros_like(states)
    rewards = np.zeros(steps)
    dones = np.zeros(steps, dtype=np.int64)
    eef = np.zeros((steps, 4, 4))
    target = np.zeros((steps, 4, 4))
    poses = {name: np.zeros((steps, 4, 4)) for name in bodies}
    has_target = True
    for t in range(steps):
        replayed[t] = env.sim.get_state().flatten()
        eef[t] = _pose(obs["robot0_eef_pos"], obs["robot0_eef_quat"])
        for name, body in bodies.items():
            poses[name][t] = _body_pose(env, body)
        aim = _target_pose(env, eef[t], actions[t])
        has_target = has_target and aim is not None
        if aim is not None:
            target[t] = aim
        _, reward, _, _ = env.step(actions[t])
        # After mj_step the positions are new but the derived quantities (site poses) are one substep old.
        env.sim.forward()
        obs = env._get_observations(force_update=True)
        rewards[t] = reward
        # robomimic's convention: done at success and at the last step.
        dones[t] = int(t == steps - 1 or bool(env._check_success()))
        frames.append(frame(obs))
    keys = list(frames[0])
    stacked = {k: np.stack([f[k] for f in frames]) for k in keys}
    datagen = {"eef_pose": eef, "object_poses": poses,
               "gripper_action": actions[:, gripper_idx] if gripper_idx.size else np.zeros((steps, 1))}
    if has_target:
        datagen["target_pose"] = target
    return {
        "states": replayed,
        "max_state_error": float(np.max(np.abs(replayed - states))) if steps else 0.0,
        "obs": {k: v[:-1] for k, v in stacked.items()},
        "next_obs": {k: v[1:] for k, v in stacked.items()},
        "rewards": rewards,
        "dones": dones,
        "datagen_info": datagen,
        "model_file": env.sim.model.get_xml(),
        "success": bool(env._check_success()),
    }
