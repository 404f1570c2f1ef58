"""The simulation worker: a trusted process that keeps robosuite environments warm and runs episodes.

It steps the simulator, validates and clips the actions the sandboxed policy returns, decides success
itself, records the per-step trace, renders frames on request by replaying an episode's actions, and
describes envs for introspection. The engine's pool starts it as `python -m roboscribe_mcp.sim.worker`
and talks to it over pipes; during an episode it sends a short progress message about every 0.5 s.
"""

from __future__ import annotations

import os
import select
import sys
import time
import traceback
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from multiprocessing.connection import Connection

import numpy as np

from roboscribe_mcp.models.common import EnvConfig
from roboscribe_mcp.models.eval import EpisodeResult, Outcome, SandboxLevel
from roboscribe_mcp.models.trace import JointLimit, ProbeResult, ProbeStep
from roboscribe_mcp.sim import scene
from roboscribe_mcp.sim.worker import recording, robot_signals
from roboscribe_mcp.sim.sandbox.handle import PolicyFailed, Sandbox, SandboxDied, SandboxLimits, SandboxTimeout, level_from_report
from roboscribe_mcp.sim.trace import Trace

MAX_WARM_ENVS = 4
# Sandboxes kept loaded per worker, one per evaluation: the fair scheduler interleaves evaluations.
MAX_WARM_SANDBOXES = 3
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
    # Set by `record`: add its noise to the actions, and replay a kept episode into a dataset's arrays.
    record: recording.RecordSpec | None = None


@dataclass
class EpisodeRun:
    """What a worker sends back for one episode."""

    result: EpisodeResult
    trace: Trace | None = None
    init_state: np.ndarray | None = None
    sandbox: SandboxLevel | None = None
    extra_obs: list[str] = field(default_factory=list)
    # For a recorded episode that was kept: the arrays of recording.replay.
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


class _EpisodeOver(Exception):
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


# Robot-scene contact pairs kept per change (every change is kept: at most one row of 4 pairs per step).
CONTACT_PAIRS_KEPT = 4


class _Recorder:
    def __init__(self, horizon: int, adim: int, objects: list[tuple[str, str]], probes,
                 tables: robot_signals.RobotTables) -> None:
        self.actions = np.zeros((horizon, adim))
        self.eef_pos = np.zeros((horizon, 3))
        self.eef_quat = np.zeros((horizon, 4))
        self.gripper = np.zeros(horizon)
        self.reward = np.zeros(horizon)
        self.phase_ids = np.zeros(horizon, dtype=np.int16)
        self.phase_names: list[str] = []
        self._phase_index: dict[str, int] = {}
        self.object_keys = objects
        self.objects = {name: np.zeros((horizon, 3)) for name, _ in objects}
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
        self.eef_pos[t] = obs["robot0_eef_pos"]
        self.eef_quat[t] = obs["robot0_eef_quat"]
        self.phase_ids[t] = self.phase_id(phase)
        for name, key in self.object_keys:
            self.objects[name][t] = obs[key]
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
        self.eef_achieved[t] = obs["robot0_eef_pos"] - self.eef_pos[t]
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
        )


class _Episode:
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
        self.recorder = _Recorder(task.config.horizon, self.low.size, trace_object_keys(task.config.env, self.obs),
                                  scene.probes(task.config.env), self.tables)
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
            self.steps = t + 1
            reward = self._step(t, action)
            # Ask for the next action before checking this step, so the policy's compute and its two process
            # wake-ups overlap our bookkeeping; if the episode ends here, the sandbox reads and drops that reply.
            if t + 1 < horizon:
                self._ask()
            self._record(t, reward)
            if self._succeeded():
                return Ending("success", steps_to_success=t + 1)
        return Ending("horizon")

    def _ask(self) -> None:
        if self.facts:
            self.obs.update(scene.compute_extra_obs(self.env, self.facts))
        self.sandbox.send_obs(self.obs)

    def _check_budget(self, t: int) -> None:
        if self.cancel.is_set():
            raise _EpisodeOver(Ending("cancelled", error="the evaluation was cancelled"))
        now = time.perf_counter()
        if now - self.started > self.task.episode_timeout_s:
            raise _EpisodeOver(Ending("episode_timeout", error=f"the episode used its whole budget of {self.task.episode_timeout_s:g} s at step {t}"))
        if self.on_progress is not None and now - self._last_progress >= PROGRESS_EVERY_S:
            self._last_progress = now
            self.on_progress(t, self.phase)

    def _act(self) -> np.ndarray:
        # The first call may JIT-compile (numba in robosuite.utils.transform_utils): give it the import budget.
        budget = self.task.step_timeout_s if self.sandbox.warmed else max(self.task.step_timeout_s, self.task.import_timeout_s)
        raw, self.phase = self.sandbox.receive_action(budget)
        return raw

    def _validate(self, t: int, raw: np.ndarray) -> np.ndarray:
        problem = _action_problem(raw, self.low.size)
        if problem:
            self.recorder.record(t, self.obs, np.zeros(self.low.size), self.phase, self.env)
            self.steps = t + 1
            raise _EpisodeOver(Ending("invalid_action", error=f"step {t}: {problem}", failure_step=t))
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
            raise _EpisodeOver(Ending("unstable", failure_step=t, error=f"{where}; the simulator raised "
                                      f"{type(exc).__name__}: {exc}")) from None
        counts = robot_signals.warning_counts(self.tables, self.env)
        if any(counts[k] > self.warnings_at_start[k] for k in counts) or not np.isfinite(self.env.sim.data.qpos).all():
            raise _EpisodeOver(Ending("unstable", failure_step=t, error=robot_signals.unstable_description(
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
        except _EpisodeOver as over:
            return over.ending, True
        except (PolicyFailed, SandboxTimeout, SandboxDied) as exc:
            return self.ending_for(exc), isinstance(exc, PolicyFailed)

    def ending_for(self, exc: Exception) -> Ending:
        """The ending of a sandbox failure during the loop."""
        steps = self.steps
        if isinstance(exc, PolicyFailed):
            return _policy_ending(exc.info, "step", failure_step=steps)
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


class Worker:
    """The state of one worker process: warm environments, and a loaded sandbox per recent evaluation."""

    def __init__(self, cancel_event) -> None:
        self.cancel = cancel_event
        self.envs: OrderedDict[tuple, object] = OrderedDict()
        self.sandboxes: OrderedDict[str, Sandbox] = OrderedDict()
        # An evaluation whose policy failed to load fails every later episode the same way, without a retry.
        self.fatal: dict[str, Ending] = {}
        self.spare: Sandbox | None = None
        self.spare_limits: SandboxLimits | None = None

    # environments
    def env_for(self, cfg: EnvConfig, offscreen: bool = False):
        """The warm env for `cfg` (with an offscreen renderer when asked), made on first use; LRU beyond MAX_WARM_ENVS."""
        from roboscribe_mcp.sim.worker.envs import make_env

        key = (cfg, offscreen)
        env = self.envs.get(key)
        if env is None:
            env = make_env(cfg, offscreen=offscreen)
            self.envs[key] = env
            while len(self.envs) > MAX_WARM_ENVS:
                _, old = self.envs.popitem(last=False)
                _close_env(old)
        else:
            self.envs.move_to_end(key)
        return env

    # sandbox lifecycle
    def end_eval(self, eval_id: str | None) -> None:
        """Let an evaluation's sandbox go (every evaluation's when `eval_id` is None)."""
        for key in list(self.sandboxes) if eval_id is None else [eval_id]:
            sandbox = self.sandboxes.pop(key, None)
            if sandbox is not None:
                sandbox.close()
        if eval_id is None:
            self.fatal.clear()
        else:
            self.fatal.pop(eval_id, None)

    def prepare_spare(self, limits: SandboxLimits) -> None:
        """Start the next evaluation's sandbox now, so its interpreter start is off the critical path."""
        if self.spare is None or not self.spare.alive() or self.spare_limits != limits:
            if self.spare is not None:
                self.spare.kill()
            self.spare, self.spare_limits = Sandbox.spawn(limits), limits

    def close_spare(self) -> None:
        if self.spare is not None:
            self.spare.kill()
            self.spare = None

    def _ensure_sandbox(self, task: EpisodeTask) -> Sandbox:
        sandbox = self.sandboxes.get(task.eval_id)
        if sandbox is not None and sandbox.alive():
            self.sandboxes.move_to_end(task.eval_id)
            return sandbox
        if sandbox is not None:
            sandbox.kill()
        self.prepare_spare(task.limits)
        sandbox, self.spare = self.spare, None
        self.sandboxes[task.eval_id] = sandbox
        while len(self.sandboxes) > MAX_WARM_SANDBOXES:
            _, old = self.sandboxes.popitem(last=False)
            old.close()
        sandbox.load(task.code, task.filename, task.import_timeout_s)
        # Start the next spare now: with evaluations interleaved, the next switch should not wait for an interpreter.
        self.prepare_spare(task.limits)
        return sandbox

    def _load(self, task: EpisodeTask) -> tuple[Sandbox, list]:
        """The evaluation's loaded sandbox and the scene facts its policy asked for; raises _EpisodeOver if it cannot load."""
        try:
            sandbox = self._ensure_sandbox(task)
            return sandbox, scene.resolve_extra_obs(task.config.env, sandbox.extra_obs)
        except PolicyFailed as exc:
            ending = _policy_ending(exc.info, "import")
        except SandboxTimeout as exc:
            ending = Ending("step_timeout", error=str(exc), error_type="ImportTimeout")
        except SandboxDied as exc:
            ending = Ending("crash", error=f"at import: {exc}", signal=exc.signal_name)
        except scene.UnknownSceneFact as exc:
            ending = Ending("exception", error=str(exc.args[0]), error_type="UnknownSceneFact")
        self.fatal[task.eval_id] = ending
        raise _EpisodeOver(ending)

    # episodes
    def run_episode(self, task: EpisodeTask, on_progress: ProgressFn | None = None) -> EpisodeRun:
        """Run one episode of `task` to its ending; `on_progress(step, phase)` is called about every 0.5 s."""
        try:
            fatal = self.fatal.get(task.eval_id)
            if fatal is not None:
                raise _EpisodeOver(fatal)
            sandbox, facts = self._load(task)
        except _EpisodeOver as over:
            return EpisodeRun(EpisodeResult(index=task.index, seed=task.seed, success=False, steps=0, **_fields(over.ending)))
        self.cancel.clear()
        episode = _Episode(task, self.env_for(task.config), sandbox, facts, self.cancel, on_progress)
        ending, sandbox_usable = episode.play()
        if not sandbox_usable:
            self.sandboxes.pop(task.eval_id, None)  # dead or killed: the next episode loads a fresh one
        if self.sandboxes.get(task.eval_id) is sandbox:
            sandbox.collect_output()
        output = sandbox.take_output()
        trace = episode.recorder.finish(episode.steps)
        kept = task.record is not None and episode.steps and (ending.outcome == "success" or (
            task.record.keep_failures and ending.outcome in ("horizon", "exception", "step_timeout", "episode_timeout")))
        return EpisodeRun(episode.result(ending, output), trace, episode.init_state,
                          level_from_report(sandbox.levels), list(sandbox.extra_obs),
                          self._replay(task, episode, facts, trace.actions) if kept else None)

    def _replay(self, task: EpisodeTask, episode: _Episode, facts, actions: np.ndarray) -> dict:
        """Replay a kept episode from its initial state in an env with the cameras to record: the dataset's arrays."""
        from roboscribe_mcp.sim.registry import get_card

        spec = task.record
        from roboscribe_mcp.sim.worker.envs import HARD_RESET_ENVS

        env = self.env_for(task.config, offscreen=bool(spec.cameras))
        if spec.cameras and type(env).__name__ in HARD_RESET_ENVS:
            # The replay's hard reset builds a new sim and renderer; free the old renderer in its own GL context.
            _release_renderer(env.sim)
        obs = episode.obs
        objects = [(o.name, o.pos_key, o.quat_key) for o in get_card(task.config.env).trace_objects
                   if o.quat_key and o.pos_key in obs and o.quat_key in obs]
        return recording.replay(env, task.seed, episode.init_state, actions, episode.states[: len(actions)], facts, spec,
                                objects, episode.tables.gripper_action_idx)

    # probing
    def probe(self, cfg: EnvConfig, env_cfg: EnvConfig, seed: int, actions: np.ndarray | None, code: str | None,
              fields: list[str] | None, jacobian: bool, joint_limits: bool, limits: SandboxLimits,
              step_timeout_s: float, import_timeout_s: float) -> dict:
        """Run `cfg.horizon` steps from `seed` in the warm env of `env_cfg`: the given actions, or a sandboxed policy.

        The reply has "result" (a ProbeResult), or only "refused" with a message naming the valid choices.
        """
        task = EpisodeTask(eval_id=f"probe-{os.getpid()}-{time.monotonic_ns()}", index=0, seed=seed, config=cfg,
                           code=code or "", filename="policy.py", success_hold=cfg.horizon + 1,
                           step_timeout_s=step_timeout_s, import_timeout_s=import_timeout_s,
                           episode_timeout_s=import_timeout_s + cfg.horizon * max(step_timeout_s, 1.0), limits=limits)
        env = self.env_for(env_cfg)
        try:
            if code is not None:
                try:
                    sandbox, facts = self._load(task)
                except _EpisodeOver as over:
                    return {"result": _probe_result(cfg, seed, None, [], _ended(over.ending), False, None)}
            else:
                sandbox, facts = _ScriptedActions(actions), []
            self.cancel.clear()
            episode = _Episode(task, env, sandbox, facts, self.cancel, None)
            refused = _probe_refusal(episode, actions, fields, jacobian, cfg)
            if refused:
                return {"refused": refused}
            keys = fields or [k for k in PROBE_DEFAULT_FIELDS if k in episode.obs]
            steps: list[ProbeStep] = []

            def observe(t: int, obs: dict) -> None:
                steps.append(_probe_step(t, obs, keys, episode, jacobian))

            episode.observer = observe
            ending, _ = episode.play()
            # An invalid action was never applied: the state after it is the one already observed.
            if ending.outcome != "invalid_action" and (not steps or steps[-1].step != episode.steps):
                observe(episode.steps, episode.obs)
            trace = episode.recorder.finish(episode.steps)
            for step in steps[:-1]:
                step.action = [round(float(x), 5) for x in trace.actions[step.step]] if step.step < trace.steps else None
            result = _probe_result(cfg, seed, episode.tables if joint_limits else None, steps,
                                   "done" if ending.outcome in ("horizon", "success") else _ended(ending),
                                   bool(env._check_success()), episode.tables.gap_unit)
            return {"result": result}
        finally:
            if code is not None:
                self.end_eval(task.eval_id)

    # rendering
    def render(self, cfg: EnvConfig, seed: int, actions: np.ndarray, steps: list[int], camera: str, size: int,
               video_path: str | None, fps: int, focus: str | None = None) -> dict:
        """Replay an episode and grab the frames at `steps` (and every frame into `video_path`).

        The reply has "frames" and "success", or only "refused" with a message naming the valid choices when the
        camera or focus is not in this scene.
        """
        from roboscribe_mcp.sim.worker.envs import HARD_RESET_ENVS, reset_with_seed

        env = self.env_for(cfg, offscreen=True)
        cameras = list(env.sim.model.camera_names)
        if camera not in cameras:
            return {"refused": f"camera {camera!r} is not in the {cfg.env} scene with {cfg.robot}; choose one of "
                               f"{', '.join(cameras)}"}
        if type(env).__name__ in HARD_RESET_ENVS:
            # A hard reset builds a new sim and renderer; the old renderer must be freed in its own GL context.
            _release_renderer(env.sim)
        obs = reset_with_seed(env, seed)
        aim_key = None
        if focus is not None:
            targets = {"gripper": "robot0_eef_pos"} | dict(trace_object_keys(cfg.env, obs))
            if focus not in targets:
                return {"refused": f"focus {focus!r} is not in the {cfg.env} scene; choose one of {', '.join(targets)}"}
            if camera in _MOVING_CAMERAS:
                return {"refused": f"focus moves a scene camera closer, and {camera} is carried by the robot; choose "
                                   f"one of {', '.join(c for c in cameras if c not in _MOVING_CAMERAS)}"}
            aim_key = targets[focus]
        renderer = env.sim._render_context_offscreen
        wanted = set(steps)
        frames: dict[int, np.ndarray] = {}
        writer = None
        if video_path:
            import imageio.v2 as imageio

            writer = imageio.get_writer(video_path, fps=fps, codec="libx264", quality=7, macro_block_size=1)

        def grab() -> np.ndarray:
            # Each env has its own EGL context and robosuite draws into whichever is current (the last one made):
            # drawing another env's scene there reads foreign textures and buffers, which gives noise.
            renderer.gl_ctx.make_current()
            if aim_key is None:
                return env.sim.render(camera_name=camera, width=size, height=size)[::-1].copy()
            _aim(renderer.cam, env.sim, camera, obs[aim_key])
            return env.sim.render(camera_name=None, width=size, height=size)[::-1].copy()

        try:
            for t in range(len(actions) + 1):
                if t in wanted or writer is not None:
                    image = grab()
                    if t in wanted:
                        frames[t] = image
                    if writer is not None:
                        writer.append_data(image)
                if t < len(actions):
                    obs, _, _, _ = env.step(actions[t])
        finally:
            if writer is not None:
                writer.close()
        return {"frames": frames, "success": bool(env._check_success())}


# Cameras carried by the robot: a close-up cannot start from their pose.
_MOVING_CAMERAS = frozenset({"robot0_eye_in_hand"})
FOCUS_DISTANCE_M = 0.45


def _aim(cam, sim, camera: str, target: np.ndarray) -> None:
    """Point MuJoCo's free camera at `target` from FOCUS_DISTANCE_M away, looking the way `camera` looks."""
    import mujoco

    xmat = sim.data.cam_xmat[sim.model.camera_name2id(camera)].reshape(3, 3)
    forward, up = -xmat[:, 2], xmat[:, 1]
    # Looking straight down (birdview) the heading comes from the camera's up vector instead.
    heading = forward if np.hypot(forward[0], forward[1]) > 1e-3 else up
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = target
    cam.distance = FOCUS_DISTANCE_M
    cam.azimuth = float(np.degrees(np.arctan2(heading[1], heading[0])))
    cam.elevation = float(np.degrees(np.arcsin(np.clip(forward[2], -1.0, 1.0))))


def _release_renderer(sim) -> None:
    """Free `sim`'s offscreen renderer inside its own GL context, so no other env's GL objects are deleted."""
    renderer = getattr(sim, "_render_context_offscreen", None)
    if renderer is None:
        return
    # mjr_freeContext deletes textures and buffers by id in the *current* context; ids repeat across contexts.
    renderer.gl_ctx.make_current()
    renderer.con.free()
    renderer.gl_ctx.free()
    sim._render_context_offscreen = None


def _close_env(env) -> None:
    """Close an evicted env, freeing its renderer (if any) in its own GL context first."""
    if env.sim is not None:
        _release_renderer(env.sim)
    try:
        env.close()
    except Exception:  # noqa: BLE001 - closing an evicted env is best effort
        pass


# A probe returns these observations unless asked for others.
PROBE_DEFAULT_FIELDS = ("robot0_eef_pos", "robot0_gripper_qpos")
PROBE_CONTACTS_KEPT = 8
# A probe's reply holds at most this many numbers.
MAX_PROBE_VALUES = 50_000


class _ScriptedActions:
    """Stands in for the sandbox in a probe with an action list: hands out the actions in order."""

    warmed = True

    def __init__(self, actions: np.ndarray) -> None:
        self.actions = actions
        self.given = 0

    def reset(self, timeout: float) -> None:
        self.given = 0

    def send_obs(self, obs: dict) -> None:
        pass

    def receive_action(self, timeout: float) -> tuple[np.ndarray, None]:
        self.given += 1
        return self.actions[self.given - 1], None


def _probe_refusal(episode: _Episode, actions: np.ndarray | None, fields: list[str] | None, jacobian: bool,
                   cfg: EnvConfig) -> str | None:
    """Why a probe cannot run as asked, naming the valid choices; None when it can."""
    obs = episode.obs
    unknown = [f for f in fields or [] if f not in obs]
    if unknown:
        return f"observation {unknown[0]!r} is not in {cfg.env} with {cfg.robot}; choose from {', '.join(obs)}"
    adim = episode.low.size
    if actions is not None and (actions.ndim != 2 or actions.shape[1] != adim):
        shape = "x".join(str(d) for d in actions.shape)
        return (f"actions must be a list of steps, each {adim} values for {cfg.robot} with {cfg.controller}; got an array "
                f"of shape {shape}")
    keys = fields or [k for k in PROBE_DEFAULT_FIELDS if k in obs]
    n = len(episode.tables.joint_names)
    per_step = sum(int(np.size(obs[k])) for k in keys) + 1 + n + adim + 2 * PROBE_CONTACTS_KEPT + (6 * n if jacobian else 0)
    total = per_step * (cfg.horizon + 1)
    if total > MAX_PROBE_VALUES:
        return (f"this probe would return {total} numbers, over the bound of {MAX_PROBE_VALUES}; ask for at most "
                f"{MAX_PROBE_VALUES // per_step - 1} steps, fewer fields, or no jacobian")
    return None


def _probe_step(t: int, obs: dict, keys: list[str], episode: _Episode, jacobian: bool) -> ProbeStep:
    tables, env = episode.tables, episode.env
    data = env.sim.data._data
    pairs = robot_signals.robot_contacts(tables, env)[:PROBE_CONTACTS_KEPT]
    return ProbeStep(
        step=t,
        obs={k: np.round(np.atleast_1d(np.asarray(obs[k], dtype=float)), 5).tolist() for k in keys},
        finger_gap=round(robot_signals.finger_gap(tables, env), 5),
        joint_pos=np.round(data.qpos[tables.qpos_idx], 5).tolist(),
        contacts=[(tables.geom_names[a], tables.geom_names[b]) for a, b in pairs],
        jacobian=np.round(robot_signals.eef_jacobian(tables, env), 5).tolist() if jacobian else None,
        phase=episode.phase,
    )


def _ended(ending: Ending) -> str:
    return f"{ending.outcome}: {ending.error}" if ending.error else ending.outcome


def _probe_result(cfg: EnvConfig, seed: int, tables: robot_signals.RobotTables | None, steps: list[ProbeStep],
                  ended: str, success: bool, gap_unit: str | None) -> ProbeResult:
    joints = []
    if tables is not None:
        joints = [JointLimit(name=n, low=None if np.isnan(lo) else float(lo), high=None if np.isnan(hi) else float(hi))
                  for n, (lo, hi) in zip(tables.joint_names, tables.joint_range)]
    return ProbeResult(env=cfg.env, robot=cfg.robot, controller=cfg.controller, seed=seed,
                       gripper_unit=gap_unit or robot_signals.GAP_UNIT_M, joints=joints, steps=steps, ended=ended,
                       success=success)


def _action_problem(raw: np.ndarray, expected: int) -> str | None:
    if raw.size != expected:
        return f"get_action returned {raw.size} values; this controller expects {expected}"
    bad = np.flatnonzero(~np.isfinite(raw))
    if bad.size:
        return f"get_action returned a non-finite value ({raw[bad[0]]}) at index {int(bad[0])}"
    return None


def _policy_ending(info: dict, stage: str, failure_step: int | None = None) -> Ending:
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


def _fields(ending: Ending) -> dict:
    return {k: v for k, v in ending.__dict__.items() if v is not None}


class PipeFlag:
    """A cancel flag the engine raises by writing a byte to a pipe; cheap to poll every step."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self._set = False

    def is_set(self) -> bool:
        if not self._set and select.select([self.fd], [], [], 0)[0]:
            self._set = True
        return self._set

    def clear(self) -> None:
        while select.select([self.fd], [], [], 0)[0]:
            if not os.read(self.fd, 4096):
                break
        self._set = False


def serve(conn_in: Connection, conn_out: Connection, cancel: PipeFlag) -> None:
    """Serve the pool's requests until told to stop or the pool goes away."""
    from roboscribe_mcp.sim.worker.envs import quiet_robosuite
    from roboscribe_mcp.sim.introspect import collect_reply

    worker = Worker(cancel)
    # The first sandbox starts (and imports numpy) on the other core while this process imports robosuite.
    worker.prepare_spare(SandboxLimits())
    quiet_robosuite()
    import robosuite  # noqa: F401 - pay the import once, at start

    conn_out.send({"op": "ready", "pid": os.getpid()})

    def progress(steps: int, phase: str | None) -> None:
        conn_out.send({"op": "progress", "steps": steps, "phase": phase})

    while True:
        try:
            message = conn_in.recv()
        except (EOFError, OSError):
            break
        op = message.get("op")
        if op == "shutdown":
            break
        try:
            if op == "episode":
                conn_out.send({"op": "episode", "run": worker.run_episode(message["task"], progress)})
            elif op == "end_eval":
                worker.end_eval(message.get("eval_id"))
                conn_out.send({"op": "ok"})
                worker.prepare_spare(message.get("limits") or SandboxLimits())
            elif op == "render":
                conn_out.send({"op": "render", **worker.render(**message["args"])})
            elif op == "probe":
                conn_out.send({"op": "probe", **worker.probe(**message["args"])})
            elif op == "env_kwargs":
                from roboscribe_mcp.sim.worker.envs import env_kwargs

                conn_out.send({"op": "env_kwargs", "kwargs": env_kwargs(**message["args"])})
            elif op == "introspect":
                conn_out.send({"op": "introspect", "reply": collect_reply(message["config"], message["two_arm"])})
            else:
                conn_out.send({"op": "error", "error": f"unknown op {op!r}"})
        except Exception as exc:  # noqa: BLE001 - report to the pool and keep serving
            conn_out.send({"op": "error", "error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()})
    worker.end_eval(None)
    worker.close_spare()


def main(argv: list[str]) -> None:
    """`python -m roboscribe_mcp.sim.worker IN_FD OUT_FD CANCEL_FD`, started by the pool."""
    import signal

    # Ctrl-C in a terminal reaches the whole process group: the caller handles it and stops its workers through
    # the pipes (which also end a worker whose caller died), so a worker need not print a traceback of its own.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    in_fd, out_fd, cancel_fd = (int(x) for x in argv[:3])
    serve(Connection(in_fd, writable=False), Connection(out_fd, readable=False), PipeFlag(cancel_fd))

