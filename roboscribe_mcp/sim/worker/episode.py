"""One episode in a worker: act, validate, clip, step and record, until exactly one ending.

The policy acts in its sandbox; the worker validates and clips its actions, steps the simulator, decides success
itself and records the per-step trace (task and robot side) that diagnostics read.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from roboscribe_mcp.models.common import EnvConfig
from roboscribe_mcp.models.eval import EpisodeResult, Outcome, SandboxLevel
from roboscribe_mcp.sim import scene
from roboscribe_mcp.sim.sandbox.handle import PolicyFailed, Sandbox, SandboxDied, SandboxLimits, SandboxTimeout
from roboscribe_mcp.sim.trace import Trace
from roboscribe_mcp.sim.worker import recording, robot_signals

PROGRESS_EVERY_S = 0.5

ProgressFn = Callable[[int, "str | None"], None]


@dataclass
class EpisodeTask:
    """One episode of one evaluation, as sent to a worker."""

    eval_id: str
    index: int
    seed: int
    config: EnvConfig
    code: str
    filename: str
    success_hold: int
    step_timeout_s: float
    import_timeout_s: float
    episode_timeout_s: float
    limits: SandboxLimits = field(default_factory=SandboxLimits)
    output_limit: int = 8192
    # Set by `record`: add its noise to the actions, and collect (or replay a kept episode into) a dataset's arrays.
    record: recording.RecordSpec | None = None


@dataclass
class EpisodeRun:
    """What a worker sends back for one episode."""

    result: EpisodeResult
    trace: Trace | None = None
    init_state: np.ndarray | None = None
    sandbox: SandboxLevel | None = None
    extra_obs: list[str] = field(default_factory=list)
    # For a recorded episode that was kept: its dataset arrays (recording.DemoArrays.finish).
    recording: dict | None = None


@dataclass(frozen=True)
class Ending:
    """Why an episode ended: exactly one outcome, with the fields that explain it."""

    outcome: Outcome
    error: str | None = None
    failure_step: int | None = None
    steps_to_success: int | None = None
    error_type: str | None = None
    error_line: int | None = None
    signal: str | None = None


class EpisodeOver(Exception):
    """Raised inside the step loop to end an episode with its ending."""

    def __init__(self, ending: Ending) -> None:
        super().__init__(ending.outcome)
        self.ending = ending


def trace_object_keys(env_name: str, obs: dict) -> list[tuple[str, str]]:
    """(object name, obs key of its position) for the objects worth tracing: the env card's, else a guess."""
    try:
        from roboscribe_mcp.sim.registry import get_card

        card = get_card(env_name)
        declared = [(o.name, o.pos_key) for o in card.trace_objects if o.pos_key in obs]
        if declared:
            return declared
    except Exception:  # noqa: BLE001 - a missing or broken card must not stop an evaluation
        pass
    keys = [k for k in obs if k.endswith("_pos") and not k.startswith("robot") and "_to_" not in k]
    return [(k[: -len("_pos")], k) for k in keys]


def trace_object_quat_keys(env_name: str, obs: dict, traced: list[tuple[str, str]]) -> list[tuple[str, str]]:
    """(object name, obs key of its xyzw quaternion) for the traced objects that have one: the card's quat_key,
    else the `<name>_quat` key beside the position's."""
    try:
        declared = {o.name: o.quat_key for o in _card_objects(env_name)}
    except Exception:  # noqa: BLE001 - a missing or broken card must not stop an evaluation
        declared = {}
    out = []
    for name, pos_key in traced:
        key = declared.get(name) or (pos_key[: -len("_pos")] + "_quat" if pos_key.endswith("_pos") else None)
        value = obs.get(key) if key else None
        if value is not None and np.shape(value) == (4,):
            out.append((name, key))
    return out


def _card_objects(env_name: str) -> list:
    from roboscribe_mcp.sim.registry import get_card

    return list(get_card(env_name).trace_objects)


# Robot-scene contact pairs kept per change (every change is kept: at most one row of 4 pairs per step).
CONTACT_PAIRS_KEPT = 4


class Recorder:
    def __init__(self, horizon: int, adim: int, objects: list[tuple[str, str]], probes,
                 tables: robot_signals.RobotTables, eef_prefixes: list[str] | None = None,
                 object_quats: list[tuple[str, str]] | None = None) -> None:
        prefixes = eef_prefixes or ["robot0_"]
        # The first arm fills eef_pos/eef_quat (and the robot-side series); a second arm's eef is traced beside it.
        self.eef_key = prefixes[0]
        self.eef1_key = prefixes[1] if len(prefixes) > 1 else None
        self.actions = np.zeros((horizon, adim))
        self.eef_pos = np.zeros((horizon, 3))
        self.eef_quat = np.zeros((horizon, 4))
        self.eef1_pos = np.zeros((horizon, 3)) if self.eef1_key else None
        self.eef1_quat = np.zeros((horizon, 4)) if self.eef1_key else None
        self.gripper = np.zeros(horizon)
        self.reward = np.zeros(horizon)
        self.phase_ids = np.zeros(horizon, dtype=np.int16)
        self.phase_names: list[str] = []
        self._phase_index: dict[str, int] = {}
        self.object_keys = objects
        self.objects = {name: np.zeros((horizon, 3)) for name, _ in objects}
        self.quat_keys = object_quats or []
        self.object_quats = {name: np.zeros((horizon, 4), dtype=np.float32) for name, _ in self.quat_keys}
        self.probe_fns = probes
        self.probes = {p.name: np.zeros(horizon) for p in probes}
        self.tables = tables
        n = len(tables.joint_names)
        # float32 halves what the robot-side series add to traces.npz and keeps 1e-7 rad / 0.1 µm of precision.
        self.joint_pos = np.zeros((horizon, n), dtype=np.float32)
        self.joint_vel = np.zeros((horizon, n), dtype=np.float32)
        self.eef_cmd = np.zeros((horizon, 3), dtype=np.float32) if tables.cmd_scale is not None else None
        self.eef_achieved = np.zeros((horizon, 3), dtype=np.float32)
        self.gripper_cmd = np.zeros(horizon, dtype=np.float32)
        self.contact_count = np.zeros(horizon, dtype=np.int16)
        self.contact_steps: list[int] = []
        self.contact_pairs: list[np.ndarray] = []
        self._last_pairs: bytes | None = None

    def phase_id(self, phase: str | None) -> int:
        name = phase if phase is not None else "-"
        index = self._phase_index.get(name)
        if index is None:
            if len(self.phase_names) >= 256:
                name = "<other>"
                index = self._phase_index.get(name)
            if index is None:
                index = self._phase_index[name] = len(self.phase_names)
                self.phase_names.append(name)
        return index

    def record(self, t: int, obs: dict, action: np.ndarray, phase: str | None, env) -> None:
        tables = self.tables
        self.actions[t] = action
        self.eef_pos[t] = obs[self.eef_key + "eef_pos"]
        self.eef_quat[t] = obs[self.eef_key + "eef_quat"]
        if self.eef1_key:
            self.eef1_pos[t] = obs[self.eef1_key + "eef_pos"]
            self.eef1_quat[t] = obs[self.eef1_key + "eef_quat"]
        self.phase_ids[t] = self.phase_id(phase)
        for name, key in self.object_keys:
            self.objects[name][t] = obs[key]
        for name, key in self.quat_keys:
            self.object_quats[name][t] = obs[key]
        data = env.sim.data._data
        self.joint_pos[t] = data.qpos[tables.qpos_idx]
        self.joint_vel[t] = data.qvel[tables.qvel_idx]
        self.gripper[t] = robot_signals.finger_gap(tables, env)
        if tables.gripper_action_idx.size:
            self.gripper_cmd[t] = action[tables.gripper_action_idx].mean()
        if self.eef_cmd is not None:
            self.eef_cmd[t] = action[:3] * tables.cmd_scale
        pairs = robot_signals.robot_contacts(tables, env)
        self.contact_count[t] = len(pairs)
        key = pairs[:CONTACT_PAIRS_KEPT].tobytes()
        if key != self._last_pairs:
            self._last_pairs = key
            self.contact_steps.append(t)
            self.contact_pairs.append(pairs[:CONTACT_PAIRS_KEPT])

    def record_after(self, t: int, env, obs: dict, reward: float) -> None:
        self.reward[t] = reward
        self.eef_achieved[t] = obs[self.eef_key + "eef_pos"] - self.eef_pos[t]
        for probe in self.probe_fns:
            self.probes[probe.name][t] = probe.compute(env)

    def _contacts(self, steps: int) -> tuple[np.ndarray, np.ndarray, list[str]]:
        kept = [(s, p) for s, p in zip(self.contact_steps, self.contact_pairs) if s < steps]
        used = sorted({int(g) for _, p in kept for g in p.ravel()})
        local = {g: i for i, g in enumerate(used)}
        table = np.full((len(kept), CONTACT_PAIRS_KEPT, 2), -1, dtype=np.int16)
        for row, (_, pairs) in enumerate(kept):
            for i, (a, b) in enumerate(pairs):
                table[row, i] = (local[int(a)], local[int(b)])
        return np.array([s for s, _ in kept], dtype=np.int32), table, [self.tables.geom_names[g] for g in used]

    def finish(self, steps: int) -> Trace:
        contact_steps, contact_pairs, contact_geoms = self._contacts(steps)
        return Trace(
            actions=self.actions[:steps].copy(),
            eef_pos=self.eef_pos[:steps].copy(),
            eef_quat=self.eef_quat[:steps].copy(),
            gripper=self.gripper[:steps].copy(),
            reward=self.reward[:steps].copy(),
            phase_ids=self.phase_ids[:steps].copy(),
            phase_names=list(self.phase_names),
            objects={k: v[:steps].copy() for k, v in self.objects.items()},
            object_quats={k: v[:steps].copy() for k, v in self.object_quats.items()},
            probes={k: v[:steps].copy() for k, v in self.probes.items()},
            gripper_unit=self.tables.gap_unit,
            joint_names=list(self.tables.joint_names),
            joint_range=self.tables.joint_range.copy(),
            joint_pos=self.joint_pos[:steps].copy(),
            joint_vel=self.joint_vel[:steps].copy(),
            eef_cmd=self.eef_cmd[:steps].copy() if self.eef_cmd is not None else None,
            eef_achieved=self.eef_achieved[:steps].copy(),
            gripper_cmd=self.gripper_cmd[:steps].copy(),
            contact_count=self.contact_count[:steps].copy(),
            contact_steps=contact_steps,
            contact_pairs=contact_pairs,
            contact_geoms=contact_geoms,
            eef1_pos=self.eef1_pos[:steps].copy() if self.eef1_pos is not None else None,
            eef1_quat=self.eef1_quat[:steps].copy() if self.eef1_quat is not None else None,
        )


class Episode:
    """One episode in progress: each step is act, validate, clip, step, record; an ending stops it."""

    def __init__(self, task: EpisodeTask, env, sandbox: Sandbox, facts, cancel, on_progress: ProgressFn | None) -> None:
        from roboscribe_mcp.sim.worker.envs import reset_with_seed

        self.task, self.env, self.sandbox, self.facts, self.cancel = task, env, sandbox, facts, cancel
        self.on_progress = on_progress
        self.started = time.perf_counter()
        self.obs = reset_with_seed(env, task.seed)
        self.init_state = env.sim.get_state().flatten()
        self.low, self.high = env.action_spec
        self.tables = robot_signals.build_tables(env)
        self.arms = robot_signals.arm_slots(env)
        traced = trace_object_keys(task.config.env, self.obs)
        self.recorder = Recorder(task.config.horizon, self.low.size, traced, scene.probes(task.config.env), self.tables,
                                  [s.prefix for s in self.arms], trace_object_quat_keys(task.config.env, self.obs, traced))
        # MuJoCo resets the state itself on a bad qacc/qvel/qpos; any rise in these counts means the simulation
        # went unstable, so the rest of the episode is not physics any more.
        self.warnings_at_start = robot_signals.warning_counts(self.tables, env)
        self.steps = self.clipped = self.hold = 0
        self.total_reward, self.max_reward = 0.0, float("-inf")
        self.phase: str | None = None
        self._last_progress = self.started
        spec = task.config.horizon, self.low.size
        self.noise = task.record.noise.draw(task.seed, *spec, self.tables.gripper_action_idx) if task.record else None
        # A recorded episode keeps its state before every action, to verify its replay against.
        self.states = np.zeros((spec[0], self.init_state.size)) if task.record else None
        # Without cameras it collects the dataset's arrays as it goes (dropped if the episode is not kept).
        self.arrays = None
        if task.record is not None and task.record.single_pass:
            traced = [(o.name, o.pos_key) for o in _card_objects(task.config.env)]
            self.arrays = recording.DemoArrays(env, spec[0], facts, task.record, traced, self.tables.gripper_action_idx)
        self.last_reward = 0.0
        # Called with (step, obs) before each action: a probe reads the observations it was asked for.
        self.observer: Callable[[int, dict], None] | None = None

    def run(self) -> Ending:
        self.phase = self.sandbox.reset(self.task.step_timeout_s)
        horizon = self.task.config.horizon
        self._ask()
        for t in range(horizon):
            self._check_budget(t)
            if self.observer is not None:
                self.observer(t, self.obs)
            raw = self._act()
            action = self._clip(self._perturb(t, self._validate(t, raw)))
            if self.states is not None:
                self.states[t] = self.env.sim.get_state().flatten()
            self.recorder.record(t, self.obs, action, self.phase, self.env)
            if self.arrays is not None:
                self._collect(t, action)
            self.steps = t + 1
            reward = self.last_reward = self._step(t, action)
            # Ask for the next action before checking this step, so the policy's compute and its two process
            # wake-ups overlap our bookkeeping; if the episode ends here, the sandbox reads and drops that reply.
            if t + 1 < horizon:
                self._ask()
            self._record(t, reward)
            if self._succeeded():
                return Ending("success", steps_to_success=t + 1)
        return Ending("horizon")

    def _collect(self, t: int, action: np.ndarray) -> None:
        """The dataset arrays of the state before action t (and the end of step t-1).

        Here, just before env.step (whose first call is sim.forward): the extra sim.forward of settled_obs changes
        nothing the step computes, and the policy's obs, the trace and the success check of step t-1 were all
        taken before it, as in any episode.
        """
        obs = recording.settled_obs(self.env)
        if t == 0:
            self.arrays.start(obs)
        else:
            self.arrays.after(t - 1, obs, self.last_reward, False)
        self.arrays.before(t, action)

    def collected(self) -> dict:
        """A kept single-pass episode's arrays, its last step closed with the state it ended in (unverified)."""
        last = self.steps - 1
        self.arrays.after(last, recording.settled_obs(self.env), self.last_reward, True)
        return self.arrays.finish(self.steps, self.recorder.actions[: self.steps], self.states, None)

    def _ask(self) -> None:
        if self.facts:
            self.obs.update(scene.compute_extra_obs(self.env, self.facts))
        self.sandbox.send_obs(self.obs)

    def _check_budget(self, t: int) -> None:
        if self.cancel.is_set():
            raise EpisodeOver(Ending("cancelled", error="the evaluation was cancelled"))
        now = time.perf_counter()
        if now - self.started > self.task.episode_timeout_s:
            raise EpisodeOver(Ending("episode_timeout", error=f"the episode used its whole budget of {self.task.episode_timeout_s:g} s at step {t}"))
        if self.on_progress is not None and now - self._last_progress >= PROGRESS_EVERY_S:
            self._last_progress = now
            self.on_progress(t, self.phase)

    def _act(self) -> np.ndarray:
        # The first call may JIT-compile (numba in robosuite.utils.transform_utils): give it the import budget.
        budget = self.task.step_timeout_s if self.sandbox.warmed else max(self.task.step_timeout_s, self.task.import_timeout_s)
        raw, self.phase = self.sandbox.receive_action(budget)
        return raw

    def _validate(self, t: int, raw: np.ndarray) -> np.ndarray:
        problem = action_problem(raw, self.low.size, self.arms)
        if problem:
            self.recorder.record(t, self.obs, np.zeros(self.low.size), self.phase, self.env)
            self.steps = t + 1
            raise EpisodeOver(Ending("invalid_action", error=f"step {t}: {problem}", failure_step=t))
        return raw

    def _perturb(self, t: int, action: np.ndarray) -> np.ndarray:
        return action if self.noise is None else action + self.noise[t]

    def _clip(self, raw: np.ndarray) -> np.ndarray:
        action = np.clip(raw, self.low, self.high)
        if not np.array_equal(action, raw):
            self.clipped += 1
        return action

    def _step(self, t: int, action: np.ndarray) -> float:
        qvel_before = np.array(self.env.sim.data._data.qvel)
        try:
            self.obs, reward, _, _ = self.env.step(action)
        except Exception as exc:  # noqa: BLE001 - MuJoCo/robosuite failing mid-step is an unstable sim
            where = robot_signals.unstable_description(self.tables, self.env, t, self.warnings_at_start, qvel_before)
            raise EpisodeOver(Ending("unstable", failure_step=t, error=f"{where}; the simulator raised "
                                      f"{type(exc).__name__}: {exc}")) from None
        counts = robot_signals.warning_counts(self.tables, self.env)
        if any(counts[k] > self.warnings_at_start[k] for k in counts) or not np.isfinite(self.env.sim.data.qpos).all():
            raise EpisodeOver(Ending("unstable", failure_step=t, error=robot_signals.unstable_description(
                self.tables, self.env, t, self.warnings_at_start, qvel_before)))
        return float(reward)

    def _record(self, t: int, reward: float) -> None:
        self.recorder.record_after(t, self.env, self.obs, reward)
        self.total_reward += reward
        self.max_reward = max(self.max_reward, reward)

    def _succeeded(self) -> bool:
        if not self.env._check_success():
            self.hold = 0
            return False
        self.hold += 1
        return self.hold >= self.task.success_hold

    def play(self) -> tuple[Ending, bool]:
        """Run the episode to its ending; also whether the sandbox is still usable (alive, not killed)."""
        try:
            return self.run(), True
        except EpisodeOver as over:
            return over.ending, True
        except (PolicyFailed, SandboxTimeout, SandboxDied) as exc:
            return self.ending_for(exc), isinstance(exc, PolicyFailed)

    def ending_for(self, exc: Exception) -> Ending:
        """The ending of a sandbox failure during the loop."""
        steps = self.steps
        if isinstance(exc, PolicyFailed):
            return policy_ending(exc.info, "step", failure_step=steps)
        if isinstance(exc, SandboxTimeout):
            limit = self.task.step_timeout_s if steps else max(self.task.step_timeout_s, self.task.import_timeout_s)
            return Ending("step_timeout", failure_step=steps, error=f"step {steps}: get_action did not return within "
                          f"{limit:g} s (phase {self.phase!r}); the policy process was killed")
        assert isinstance(exc, SandboxDied)
        return Ending("crash", signal=exc.signal_name, failure_step=steps, error=f"step {steps}: {exc}")

    def result(self, ending: Ending, output: tuple[str, int]) -> EpisodeResult:
        trace_probes = self.recorder.probes
        return EpisodeResult(
            index=self.task.index, seed=self.task.seed, success=ending.outcome == "success", outcome=ending.outcome,
            steps=self.steps, steps_to_success=ending.steps_to_success, error=ending.error, error_type=ending.error_type,
            error_line=ending.error_line, signal=ending.signal, failure_step=ending.failure_step,
            clipped_actions=self.clipped, total_reward=self.total_reward,
            max_reward=self.max_reward if self.steps else 0.0, final_phase=self.phase,
            probes_final={k: float(v[self.steps - 1]) for k, v in trace_probes.items() if self.steps},
            output=output[0], output_chars=output[1], sim_seconds=time.perf_counter() - self.started,
        )


def action_problem(raw: np.ndarray, expected: int, arms: list[robot_signals.ArmSlot] | None = None) -> str | None:
    if raw.size != expected:
        problem = f"get_action returned {raw.size} values; this controller expects {expected}"
        if arms and len(arms) > 1:
            single = " (one arm's action)" if raw.size in {a.size for a in arms} else ""
            problem = (f"get_action returned {raw.size} values{single}; this two-arm scene expects {expected}, every "
                       f"arm's action in one vector: {robot_signals.action_layout(arms)}. Return "
                       "np.concatenate([action_robot0, action_robot1])")
        return problem
    bad = np.flatnonzero(~np.isfinite(raw))
    if bad.size:
        return f"get_action returned a non-finite value ({raw[bad[0]]}) at index {int(bad[0])}"
    return None


def policy_ending(info: dict, stage: str, failure_step: int | None = None) -> Ending:
    kind = info.get("kind", "exception")
    where = info.get("where", stage)
    line = info.get("line")
    at = f" (policy line {line})" if line else ""
    message = f"{where}: {info.get('type', 'Error')}: {info.get('message', '')}{at}"
    outcome = {"memory_limit": "memory_limit", "invalid_action": "invalid_action"}.get(kind, "exception")
    if outcome == "memory_limit":
        message += "; the policy hit the sandbox's address-space limit"
    elif kind == "process_limit":
        message += f"; the policy hit the sandbox's cap of {info.get('process_cap')} processes (threads count too)"
    return Ending(outcome, error=message, error_type=info.get("type"), error_line=line, failure_step=failure_step)


def ending_fields(ending: Ending) -> dict:
    return {k: v for k, v in ending.__dict__.items() if v is not None}
