"""Worker side of `roboscribe-mcp record`: action noise, and replaying a kept episode into a dataset's arrays.

An episode to record runs in the sandbox exactly like one of test_policy (the same warm env, no cameras). What
robomimic and MimicGen read (states, obs, next_obs, rewards, dones, datagen_info) is collected by DemoArrays, each
observation computed from the state it belongs to. Without cameras the episode collects them itself as it runs
(a single pass); a kept one is then replayed from its saved initial state only to compare its states (`verify`
"all"), or not at all ("none"). With cameras the kept episode is replayed in an env with the renderer and the
replay collects them: failed attempts cost no frames.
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
    # "all": every kept demo is replayed from its initial state and its states compared; "none": no replay.
    verify: str = "all"

    @property
    def single_pass(self) -> bool:
        """Whether the episode itself collects the dataset's arrays (no cameras: nothing needs a renderer)."""
        return not self.cameras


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



def settled_obs(env) -> dict:
    """The observations of the current state (after sim.forward, every observable forced), as robomimic regenerates
    them from states, leaving the observables' sampling clocks and cache as they were.

    What env.step returns has site poses one physics substep old. Forcing an update advances each observable's
    clock, which would move when the next env.step samples; restoring it keeps what the policy sees unchanged.
    """
    observables = list(env._observables.values())
    clocks = [(o._time_since_last_sample, o._sampled, o._current_delay, o._current_observed_value) for o in observables]
    cache = dict(env._obs_cache)
    env.sim.forward()
    obs = env._get_observations(force_update=True)
    for o, (since, sampled, delay, value) in zip(observables, clocks):
        o._time_since_last_sample, o._sampled, o._current_delay, o._current_observed_value = since, sampled, delay, value
    env._obs_cache = cache
    return obs


class DemoArrays:
    """The dataset arrays of one episode of at most `horizon` steps, preallocated and filled step by step.

    start(obs) with the observations of the initial state, then per step t before(t, obs, action) with the
    observations of the state the action is applied in, and after(t, reward) once the env has stepped. `traced` are
    the card's traced objects (name, position obs key), for object_bodies.
    """

    def __init__(self, env, horizon: int, facts, spec: RecordSpec, traced: list[tuple[str, str]],
                 gripper_idx: np.ndarray) -> None:
        self.env, self.horizon, self.facts, self.spec, self.traced = env, horizon, facts, spec, traced
        self.gripper_idx = gripper_idx
        self.rewards = np.zeros(horizon)
        self.dones = np.zeros(horizon, dtype=np.int64)
        self.eef = np.zeros((horizon, 4, 4))
        self.target = np.zeros((horizon, 4, 4))
        self.has_target = True
        self.frames: dict[str, np.ndarray] = {}
        self.bodies: dict[str, int] = {}
        self.poses: dict[str, np.ndarray] = {}
        self.obs: dict | None = None

    def frame(self, o: dict) -> dict:
        env, spec = self.env, self.spec
        if self.facts:
            from roboscribe_mcp.sim import scene

            o.update(scene.compute_extra_obs(env, self.facts))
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

    def _put(self, t: int, obs: dict) -> None:
        self.obs = obs
        for key, value in self.frame(obs).items():
            if key not in self.frames:
                self.frames[key] = np.zeros((self.horizon + 1, *value.shape), dtype=value.dtype)
            self.frames[key][t] = value

    def start(self, obs: dict) -> None:
        self.bodies = object_bodies(self.env, obs, self.traced)
        self.poses = {name: np.zeros((self.horizon, 4, 4)) for name in self.bodies}
        self._put(0, obs)

    def before(self, t: int, action: np.ndarray) -> None:
        obs = self.obs
        self.eef[t] = _pose(obs["robot0_eef_pos"], obs["robot0_eef_quat"])
        for name, body in self.bodies.items():
            self.poses[name][t] = _body_pose(self.env, body)
        aim = _target_pose(self.env, self.eef[t], action)
        self.has_target = self.has_target and aim is not None
        if aim is not None:
            self.target[t] = aim

    def after(self, t: int, obs: dict, reward: float, last: bool) -> None:
        self.rewards[t] = reward
        # robomimic's convention: done at success and at the last step.
        self.dones[t] = int(last or bool(self.env._check_success()))
        self._put(t + 1, obs)

    def finish(self, steps: int, actions: np.ndarray, states: np.ndarray, max_state_error: float | None) -> dict:
        """The arrays of the first `steps` steps, as the writer stores them (the last done set at `steps`)."""
        dones = self.dones[:steps].copy()
        if steps:
            dones[-1] = 1
        datagen = {"eef_pose": self.eef[:steps].copy(), "object_poses": {k: v[:steps].copy() for k, v in self.poses.items()},
                   "gripper_action": actions[:, self.gripper_idx] if self.gripper_idx.size else np.zeros((steps, 1))}
        if self.has_target:
            datagen["target_pose"] = self.target[:steps].copy()
        return {
            "states": states[:steps].copy(),
            "verified": max_state_error is not None,
            "max_state_error": max_state_error,
            "obs": {k: v[:steps].copy() for k, v in self.frames.items()},
            "next_obs": {k: v[1:steps + 1].copy() for k, v in self.frames.items()},
            "rewards": self.rewards[:steps].copy(),
            "dones": dones,
            "datagen_info": datagen,
            "model_file": self.env.sim.model.get_xml(),
            "success": bool(self.env._check_success()),
        }


def _start(env, seed: int, init_state: np.ndarray) -> None:
    from roboscribe_mcp.sim.worker.envs import reset_with_seed

    reset_with_seed(env, seed)
    env.sim.set_state_from_flattened(init_state)
    env.sim.forward()


def verify(env, seed: int, init_state: np.ndarray, actions: np.ndarray, states: np.ndarray) -> float:
    """How far (max abs over the flattened state) a plain replay of `actions` from `init_state` strays from `states`.

    Nothing but env.step between the states, so a single-pass episode (which also ran sim.forward between its
    steps to observe each state) is checked against a trajectory that never did.
    """
    _start(env, seed, init_state)
    error = 0.0
    for t in range(len(actions)):
        error = max(error, float(np.max(np.abs(env.sim.get_state().flatten() - states[t]))))
        env.step(actions[t])
    return error


def replay(env, seed: int, init_state: np.ndarray, actions: np.ndarray, states: np.ndarray, facts, spec: RecordSpec,
           traced: list[tuple[str, str]], gripper_idx: np.ndarray) -> dict:
    """Replay `actions` from `init_state` in `env` (with an offscreen renderer for `spec.cameras`) and collect the
    dataset arrays (DemoArrays).

    `states` are the episode's own states before each action; the reply's "max_state_error" says how far the replay
    strayed from them.
    """
    _start(env, seed, init_state)
    steps = len(actions)
    arrays = DemoArrays(env, steps, facts, spec, traced, gripper_idx)
    arrays.start(env._get_observations(force_update=True))
    replayed = np.zeros_like(states)
    for t in range(steps):
        replayed[t] = env.sim.get_state().flatten()
        arrays.before(t, actions[t])
        _, reward, _, _ = env.step(actions[t])
        # After mj_step the positions are new but the derived quantities (site poses) are one substep old.
        env.sim.forward()
        arrays.after(t, env._get_observations(force_update=True), reward, t == steps - 1)
    error = float(np.max(np.abs(replayed - states))) if steps else 0.0
    return arrays.finish(steps, actions, replayed, error)
