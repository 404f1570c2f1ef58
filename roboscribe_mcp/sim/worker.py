"""The simulation worker: a trusted process that keeps robosuite environments warm and runs episodes.

It steps the simulator, validates and clips the actions the sandboxed policy returns, decides success
itself, records the per-step trace, and renders frames on request by replaying an episode's actions.
It is started with the spawn method and talks to the engine over a multiprocessing pipe.
"""

from __future__ import annotations

import os
import select
import sys
import time
import traceback
from collections import OrderedDict
from dataclasses import dataclass, field
from multiprocessing.connection import Connection

import numpy as np

from roboscribe_mcp.models.common import EnvConfig
from roboscribe_mcp.sim import scene
from roboscribe_mcp.sim.sandbox import PolicyFailed, Sandbox, SandboxDied, SandboxLimits, SandboxTimeout

MAX_WARM_ENVS = 4
# MuJoCo resets the state itself on these (mjWARN_BADQACC etc.); any increase during an episode means the
# simulation went unstable, so the rest of the episode is not physics any more.
_UNSTABLE_WARNINGS = ("mjWARN_BADQACC", "mjWARN_BADQVEL", "mjWARN_BADQPOS")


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


@dataclass
class Trace:
    """Per-step record of one episode; row t is the state the policy acted on at step t."""

    actions: np.ndarray
    eef_pos: np.ndarray
    eef_quat: np.ndarray
    gripper: np.ndarray
    reward: np.ndarray
    phase_ids: np.ndarray
    phase_names: list[str]
    objects: dict[str, np.ndarray]
    probes: dict[str, np.ndarray]

    def to_arrays(self, prefix: str) -> dict[str, np.ndarray]:
        out = {
            f"{prefix}actions": self.actions,
            f"{prefix}eef_pos": self.eef_pos,
            f"{prefix}eef_quat": self.eef_quat,
            f"{prefix}gripper": self.gripper,
            f"{prefix}reward": self.reward,
            f"{prefix}phase_ids": self.phase_ids,
            f"{prefix}phase_names": np.array(self.phase_names, dtype=str),
        }
        out.update({f"{prefix}obj/{k}": v for k, v in self.objects.items()})
        out.update({f"{prefix}probe/{k}": v for k, v in self.probes.items()})
        return out

    @classmethod
    def from_arrays(cls, arrays, prefix: str) -> "Trace":
        objects = {k[len(prefix) + 4:]: arrays[k] for k in arrays if k.startswith(f"{prefix}obj/")}
        probes = {k[len(prefix) + 6:]: arrays[k] for k in arrays if k.startswith(f"{prefix}probe/")}
        return cls(
            actions=arrays[f"{prefix}actions"],
            eef_pos=arrays[f"{prefix}eef_pos"],
            eef_quat=arrays[f"{prefix}eef_quat"],
            gripper=arrays[f"{prefix}gripper"],
            reward=arrays[f"{prefix}reward"],
            phase_ids=arrays[f"{prefix}phase_ids"],
            phase_names=[str(p) for p in arrays[f"{prefix}phase_names"]],
            objects=objects,
            probes=probes,
        )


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


class _Recorder:
    def __init__(self, horizon: int, adim: int, objects: list[tuple[str, str]], probes) -> None:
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

    def record(self, t: int, obs: dict, action: np.ndarray, phase: str | None) -> None:
        self.actions[t] = action
        self.eef_pos[t] = obs["robot0_eef_pos"]
        self.eef_quat[t] = obs["robot0_eef_quat"]
        self.gripper[t] = float(np.abs(obs["robot0_gripper_qpos"]).sum())
        self.phase_ids[t] = self.phase_id(phase)
        for name, key in self.object_keys:
            self.objects[name][t] = obs[key]

    def record_after(self, t: int, env, reward: float) -> None:
        self.reward[t] = reward
        for probe in self.probe_fns:
            self.probes[probe.name][t] = probe.compute(env)

    def finish(self, steps: int) -> Trace:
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
        )


def _warning_counts(env) -> int:
    import mujoco

    data = env.sim.data._data
    return sum(int(data.warning[getattr(mujoco.mjtWarning, name)].number) for name in _UNSTABLE_WARNINGS)


class Worker:
    """The state of one worker process: warm environments and the current evaluation's sandbox."""

    def __init__(self, cancel_event) -> None:
        self.cancel = cancel_event
        self.envs: OrderedDict[tuple, object] = OrderedDict()
        self.eval_id: str | None = None
        self.sandbox: Sandbox | None = None
        self.fatal: dict | None = None
        self.levels: dict = {}
        self.spare: Sandbox | None = None
        self.spare_limits: SandboxLimits | None = None

    # environments
    def env_for(self, cfg: EnvConfig, offscreen: bool = False, camera: str = "frontview", size: int = 256):
        from roboscribe_mcp.sim.envs import make_env

        key = (cfg, offscreen, camera if offscreen else None, size if offscreen else None)
        env = self.envs.get(key)
        if env is None:
            env = make_env(cfg, offscreen=offscreen, camera=camera, size=size)
            self.envs[key] = env
            while len(self.envs) > MAX_WARM_ENVS:
                _, old = self.envs.popitem(last=False)
                try:
                    old.close()
                except Exception:  # noqa: BLE001 - closing an evicted env is best effort
                    pass
        else:
            self.envs.move_to_end(key)
        return env

    # sandbox lifecycle
    def _switch_eval(self, task: EpisodeTask) -> None:
        if self.eval_id == task.eval_id:
            return
        self.close_sandbox()
        self.eval_id = task.eval_id
        self.fatal = None

    def close_sandbox(self) -> None:
        if self.sandbox is not None:
            self.sandbox.close()
            self.sandbox = None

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
        if self.sandbox is not None and self.sandbox.alive():
            return self.sandbox
        if self.sandbox is not None:
            self.sandbox.kill()
        self.prepare_spare(task.limits)
        self.sandbox, self.spare = self.spare, None
        self.sandbox.load(task.code, task.filename, task.import_timeout_s)
        self.levels = dict(self.sandbox.levels, extra_obs=list(self.sandbox.extra_obs))
        return self.sandbox

    # episodes
    def run_episode(self, task: EpisodeTask) -> tuple[dict, Trace | None, np.ndarray | None]:
        self._switch_eval(task)
        result = {"index": task.index, "seed": task.seed, "success": False, "steps": 0}
        if self.fatal is not None:
            return result | self.fatal, None, None
        try:
            sandbox = self._ensure_sandbox(task)
            facts = scene.resolve_extra_obs(task.config.env, sandbox.extra_obs)
        except PolicyFailed as exc:
            self.fatal = _failure_fields(exc.info, "import")
            return result | self.fatal, None, None
        except SandboxTimeout as exc:
            self.fatal = {"outcome": "step_timeout", "error": str(exc), "error_type": "ImportTimeout"}
            return result | self.fatal, None, None
        except SandboxDied as exc:
            self.fatal = {"outcome": "crash", "error": f"at import: {exc}", "signal": exc.signal_name}
            return result | self.fatal, None, None
        except scene.UnknownSceneFact as exc:
            self.fatal = {"outcome": "exception", "error": str(exc.args[0]), "error_type": "UnknownSceneFact"}
            return result | self.fatal, None, None

        from roboscribe_mcp.sim.envs import reset_with_seed

        env = self.env_for(task.config)
        started = time.perf_counter()
        obs = reset_with_seed(env, task.seed)
        init_state = env.sim.get_state().flatten()
        low, high = env.action_spec
        horizon = task.config.horizon
        recorder = _Recorder(horizon, low.size, trace_object_keys(task.config.env, obs), scene.probes(task.config.env))
        warnings_at_start = _warning_counts(env)
        fields: dict = {"outcome": "horizon"}
        clipped = 0
        hold = 0
        total_reward = 0.0
        max_reward = float("-inf")
        steps = 0
        phase: str | None = None
        self.cancel.clear()
        try:
            phase = sandbox.reset(task.step_timeout_s)
            if facts:
                obs.update(scene.compute_extra_obs(env, facts))
            sandbox.send_obs(obs)
            for t in range(horizon):
                # The policy is computing its action for `obs` (sent as soon as it existed) while we got here.
                if self.cancel.is_set():
                    fields = {"outcome": "cancelled", "error": "the evaluation was cancelled"}
                    break
                if time.perf_counter() - started > task.episode_timeout_s:
                    fields = {"outcome": "episode_timeout", "error": f"the episode used its whole budget of {task.episode_timeout_s:g} s at step {t}"}
                    break
                # The first call may JIT-compile (numba in robosuite.utils.transform_utils): give it the import budget.
                budget = task.step_timeout_s if sandbox.warmed else max(task.step_timeout_s, task.import_timeout_s)
                raw, phase = sandbox.receive_action(budget)
                problem = _action_problem(raw, low.size)
                if problem:
                    recorder.record(t, obs, np.zeros(low.size), phase)
                    steps = t + 1
                    fields = {"outcome": "invalid_action", "error": f"step {t}: {problem}", "failure_step": t}
                    break
                action = np.clip(raw, low, high)
                if not np.array_equal(action, raw):
                    clipped += 1
                recorder.record(t, obs, action, phase)
                steps = t + 1
                try:
                    obs, reward, _, _ = env.step(action)
                except Exception as exc:  # noqa: BLE001 - MuJoCo/robosuite failing mid-step is an unstable sim
                    fields = {"outcome": "unstable", "error": f"step {t}: the simulator raised {type(exc).__name__}: {exc}", "failure_step": t}
                    break
                if facts:
                    obs.update(scene.compute_extra_obs(env, facts))
                # Ask for the next action before checking this step, so the policy's compute and its two process
                # wake-ups overlap our bookkeeping; if the episode ends here, that reply is read and dropped.
                if t + 1 < horizon:
                    sandbox.send_obs(obs)
                reward = float(reward)
                recorder.record_after(t, env, reward)
                total_reward += reward
                max_reward = max(max_reward, reward)
                if _warning_counts(env) > warnings_at_start or not np.isfinite(env.sim.data.qpos).all():
                    fields = {"outcome": "unstable", "error": f"step {t}: MuJoCo reported an unstable simulation (bad qacc/qvel/qpos); check for huge or oscillating actions", "failure_step": t}
                    break
                if env._check_success():
                    hold += 1
                    if hold >= task.success_hold:
                        fields = {"outcome": "success", "success": True, "steps_to_success": t + 1}
                        break
                else:
                    hold = 0
        except PolicyFailed as exc:
            fields = _failure_fields(exc.info, "step") | {"failure_step": steps}
        except SandboxTimeout:
            limit = task.step_timeout_s if steps else max(task.step_timeout_s, task.import_timeout_s)
            fields = {"outcome": "step_timeout", "failure_step": steps,
                      "error": f"step {steps}: get_action did not return within {limit:g} s (phase {phase!r}); the policy process was killed"}
            self.sandbox = None
        except SandboxDied as exc:
            fields = {"outcome": "crash", "signal": exc.signal_name, "failure_step": steps, "error": f"step {steps}: {exc}"}
            self.sandbox = None
        if self.sandbox is not None:
            self.sandbox.collect_output()
            text, chars = self.sandbox.take_output()
            fields["output"], fields["output_chars"] = text, chars
        elif sandbox is not None:
            text, chars = sandbox.take_output()
            fields["output"], fields["output_chars"] = text, chars
        result.update(fields)
        result.update(
            steps=steps,
            clipped_actions=clipped,
            total_reward=total_reward,
            max_reward=max_reward if steps else 0.0,
            final_phase=phase,
            sim_seconds=time.perf_counter() - started,
        )
        trace = recorder.finish(steps)
        result["probes_final"] = {k: float(v[-1]) for k, v in trace.probes.items() if v.size}
        return result, trace, init_state

    # rendering
    def render(self, cfg: EnvConfig, seed: int, actions: np.ndarray, steps: list[int], camera: str, size: int,
               video_path: str | None, fps: int) -> dict:
        from roboscribe_mcp.sim.envs import reset_with_seed

        env = self.env_for(cfg, offscreen=True, camera=camera, size=size)
        reset_with_seed(env, seed)
        wanted = set(steps)
        frames: dict[int, np.ndarray] = {}
        writer = None
        if video_path:
            import imageio.v2 as imageio

            writer = imageio.get_writer(video_path, fps=fps, codec="libx264", quality=7, macro_block_size=1)

        def grab() -> np.ndarray:
            return env.sim.render(camera_name=camera, width=size, height=size)[::-1].copy()

        try:
            for t in range(len(actions) + 1):
                if t in wanted or writer is not None:
                    image = grab()
                    if t in wanted:
                        frames[t] = image
                    if writer is not None:
                        writer.append_data(image)
                if t < len(actions):
                    env.step(actions[t])
        finally:
            if writer is not None:
                writer.close()
        return {"frames": frames, "success": bool(env._check_success())}


def _action_problem(raw: np.ndarray, expected: int) -> str | None:
    if raw.size != expected:
        return f"get_action returned {raw.size} values; this controller expects {expected}"
    bad = np.flatnonzero(~np.isfinite(raw))
    if bad.size:
        return f"get_action returned a non-finite value ({raw[bad[0]]}) at index {int(bad[0])}"
    return None


def _failure_fields(info: dict, stage: str) -> dict:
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
    return {"outcome": outcome, "error": message, "error_type": info.get("type"), "error_line": line}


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
    """Serve the engine's requests until told to stop or the engine goes away."""
    from roboscribe_mcp.sim.envs import quiet_robosuite

    worker = Worker(cancel)
    # The first sandbox starts (and imports numpy) on the other core while this process imports robosuite.
    worker.prepare_spare(SandboxLimits())
    quiet_robosuite()
    import robosuite  # noqa: F401 - pay the import once, at start

    conn_out.send({"op": "ready", "pid": os.getpid()})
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
                result, trace, init_state = worker.run_episode(message["task"])
                conn_out.send({"op": "episode", "result": result, "trace": trace, "init_state": init_state, "levels": worker.levels})
            elif op == "end_eval":
                worker.close_sandbox()
                worker.eval_id = None
                conn_out.send({"op": "ok"})
                worker.prepare_spare(message.get("limits") or SandboxLimits())
            elif op == "warm":
                worker.env_for(message["config"])
                conn_out.send({"op": "ok"})
            elif op == "render":
                conn_out.send({"op": "render", **worker.render(**message["args"])})
            else:
                conn_out.send({"op": "error", "error": f"unknown op {op!r}"})
        except Exception as exc:  # noqa: BLE001 - report to the engine and keep serving
            conn_out.send({"op": "error", "error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()})
    worker.close_sandbox()
    worker.close_spare()


def main(argv: list[str]) -> None:
    """`python -m roboscribe_mcp.sim.worker IN_FD OUT_FD CANCEL_FD`, started by the engine."""
    in_fd, out_fd, cancel_fd = (int(x) for x in argv[:3])
    serve(Connection(in_fd, writable=False), Connection(out_fd, readable=False), PipeFlag(cancel_fd))


if __name__ == "__main__":
    # Nothing a worker (robosuite, MuJoCo, a renderer) prints may reach the MCP stdio stream.
    os.dup2(2, 1)
    os.environ.setdefault("MUJOCO_GL", "egl")
    # Run the module under its real name, so what it pickles (Trace) unpickles in the engine.
    from roboscribe_mcp.sim.worker import main as _main

    _main(sys.argv[1:])
