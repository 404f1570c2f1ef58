"""The simulation worker: a trusted process that keeps robosuite environments warm and runs episodes.

It steps the simulator, validates and clips the actions the sandboxed policy returns, decides success
itself, records the per-step trace, renders frames on request by replaying an episode's actions, and
describes envs for introspection. The engine's pool starts it as `python -m roboscribe_mcp.sim.worker`
and talks to it over pipes; during an episode it sends a short progress message about every 0.5 s.
"""

from __future__ import annotations

import os
import select
import time
import traceback
from collections import OrderedDict
from multiprocessing.connection import Connection

import numpy as np

from roboscribe_mcp.models.common import EnvConfig
from roboscribe_mcp.models.eval import EpisodeResult
from roboscribe_mcp.models.trace import ProbeStep
from roboscribe_mcp.sim import scene
from roboscribe_mcp.sim.worker import recording, robot_signals, warmup
from roboscribe_mcp.sim.sandbox.handle import PolicyFailed, Sandbox, SandboxDied, SandboxLimits, SandboxTimeout, level_from_report
from roboscribe_mcp.sim.worker.episode import (Ending, Episode, EpisodeOver, EpisodeRun, EpisodeTask, ProgressFn,
                                               ending_fields, policy_ending, trace_object_keys)
from roboscribe_mcp.sim.worker.probe import (ScriptedActions, default_fields, ended_text, probe_refusal,
                                             probe_result, probe_step)
from roboscribe_mcp.sim.worker.render import MOVING_CAMERAS, aim, close_env, release_renderer

MAX_WARM_ENVS = 4
# Sandboxes kept loaded per worker, one per evaluation: the fair scheduler interleaves evaluations.
MAX_WARM_SANDBOXES = 3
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
        from roboscribe_mcp.sim.worker.fast_step import accelerate

        key = (cfg, offscreen)
        env = self.envs.get(key)
        if env is None:
            env = make_env(cfg, offscreen=offscreen)
            accelerate(env)
            self.envs[key] = env
            while len(self.envs) > MAX_WARM_ENVS:
                _, old = self.envs.popitem(last=False)
                close_env(old)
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
        self.cancel.forget(eval_id)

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
        sandbox.load(task.code, task.filename, task.import_timeout_s, task.output_limit)
        return sandbox

    def _load(self, task: EpisodeTask) -> tuple[Sandbox, list]:
        """The evaluation's loaded sandbox and the scene facts its policy asked for; raises EpisodeOver if it cannot load."""
        try:
            sandbox = self._ensure_sandbox(task)
            return sandbox, scene.resolve_extra_obs(task.config.env, sandbox.extra_obs)
        except PolicyFailed as exc:
            ending = policy_ending(exc.info, "import")
        except SandboxTimeout as exc:
            ending = Ending("step_timeout", error=str(exc), error_type="ImportTimeout")
        except SandboxDied as exc:
            ending = Ending("crash", error=f"at import: {exc}", signal=exc.signal_name)
        except scene.UnknownSceneFact as exc:
            ending = Ending("exception", error=str(exc.args[0]), error_type="UnknownSceneFact")
        self.fatal[task.eval_id] = ending
        raise EpisodeOver(ending)

    # episodes
    def run_episode(self, task: EpisodeTask, on_progress: ProgressFn | None = None) -> EpisodeRun:
        """Run one episode of `task` to its ending; `on_progress(step, phase)` is called about every 0.5 s."""
        try:
            fatal = self.fatal.get(task.eval_id)
            if fatal is not None:
                raise EpisodeOver(fatal)
            # The env first: a sandbox still starting finishes meanwhile on the other core.
            env = self.env_for(task.config)
            sandbox, facts = self._load(task)
        except EpisodeOver as over:
            return EpisodeRun(EpisodeResult(index=task.index, seed=task.seed, success=False, steps=0, **ending_fields(over.ending)))
        self.cancel.begin(task.eval_id)
        episode = Episode(task, env, sandbox, facts, self.cancel, on_progress)
        ending, sandbox_usable = episode.play()
        if not sandbox_usable:
            self.sandboxes.pop(task.eval_id, None)  # dead or killed: the next episode loads a fresh one
        # The next spare, once this evaluation's first episode is over (a fresh worker's start-up is not slowed by
        # it): with evaluations interleaved, the next switch should not wait for an interpreter.
        self.prepare_spare(task.limits)
        if self.sandboxes.get(task.eval_id) is sandbox:
            sandbox.collect_output()
        output = sandbox.take_output()
        trace = episode.recorder.finish(episode.steps)
        kept = task.record is not None and episode.steps and (ending.outcome == "success" or (
            task.record.keep_failures and ending.outcome in ("horizon", "exception", "step_timeout", "episode_timeout")))
        return EpisodeRun(episode.result(ending, output), trace, episode.init_state,
                          level_from_report(sandbox.levels), list(sandbox.extra_obs),
                          self._recording(task, episode, facts, trace.actions) if kept else None)

    def _recording(self, task: EpisodeTask, episode: Episode, facts, actions: np.ndarray) -> dict:
        """A kept episode's dataset arrays: collected in its single pass (then verified by a plain replay with
        verify "all"), or with cameras from a replay in an env with the renderer."""
        from roboscribe_mcp.sim.registry import get_card
        from roboscribe_mcp.sim.worker.envs import HARD_RESET_ENVS

        spec = task.record
        if episode.arrays is not None:
            rec = episode.collected()
            if spec.verify == "all":
                rec["max_state_error"] = recording.verify(episode.env, task.seed, episode.init_state, actions, rec["states"])
                rec["verified"] = True
            return rec
        env = self.env_for(task.config, offscreen=bool(spec.cameras))
        if spec.cameras and type(env).__name__ in HARD_RESET_ENVS:
            # The replay's hard reset builds a new sim and renderer; free the old renderer in its own GL context.
            release_renderer(env.sim)
        traced = [(o.name, o.pos_key) for o in get_card(task.config.env).trace_objects]
        return recording.replay(env, task.seed, episode.init_state, actions, episode.states[: len(actions)], facts, spec,
                                traced, episode.tables.gripper_action_idx)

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
                except EpisodeOver as over:
                    return {"result": probe_result(cfg, seed, None, [], ended_text(over.ending), False, None)}
            else:
                sandbox, facts = ScriptedActions(actions), []
            self.cancel.begin(None)
            episode = Episode(task, env, sandbox, facts, self.cancel, None)
            refused = probe_refusal(episode, actions, fields, jacobian, cfg)
            if refused:
                return {"refused": refused}
            keys = fields or default_fields(episode)
            steps: list[ProbeStep] = []

            def observe(t: int, obs: dict) -> None:
                steps.append(probe_step(t, obs, keys, episode, jacobian))

            episode.observer = observe
            ending, _ = episode.play()
            # An invalid action was never applied: the state after it is the one already observed.
            if ending.outcome != "invalid_action" and (not steps or steps[-1].step != episode.steps):
                observe(episode.steps, episode.obs)
            trace = episode.recorder.finish(episode.steps)
            for step in steps[:-1]:
                step.action = [round(float(x), 5) for x in trace.actions[step.step]] if step.step < trace.steps else None
            result = probe_result(cfg, seed, episode.tables if joint_limits else None, steps,
                                   "done" if ending.outcome in ("horizon", "success") else ended_text(ending),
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
            release_renderer(env.sim)
        obs = reset_with_seed(env, seed)
        aim_key = None
        if focus is not None:
            arms = robot_signals.arm_slots(env)
            grippers = {"gripper" if i == 0 else f"gripper{i}": a.prefix + "eef_pos" for i, a in enumerate(arms)}
            targets = grippers | dict(trace_object_keys(cfg.env, obs))
            if focus not in targets:
                return {"refused": f"focus {focus!r} is not in the {cfg.env} scene; choose one of {', '.join(targets)}"}
            if camera in MOVING_CAMERAS:
                return {"refused": f"focus moves a scene camera closer, and {camera} is carried by the robot; choose "
                                   f"one of {', '.join(c for c in cameras if c not in MOVING_CAMERAS)}"}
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
            aim(renderer.cam, env.sim, camera, obs[aim_key])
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


class PipeFlag:
    """Cancel flags the engine raises by writing a job id and a newline to a pipe; cheap to poll every step.

    A cancel names its job, so one written while the worker is still loading that job's episode (before `begin`)
    stops it at its first step, and one that lands after the job's episode ended cannot stop another job's.
    """

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.current: str | None = None
        self._cancelled: set[str] = set()
        self._partial = b""

    def _drain(self) -> None:
        while select.select([self.fd], [], [], 0)[0]:
            chunk = os.read(self.fd, 4096)
            if not chunk:
                break
            *ids, self._partial = (self._partial + chunk).split(b"\n")
            self._cancelled.update(i.decode(errors="replace") for i in ids)

    def begin(self, job_id: str | None) -> None:
        """The episode about to run belongs to `job_id` (None: a one-off call no cancel names)."""
        self._drain()
        self.current = job_id

    def is_set(self) -> bool:
        if self.current is None:
            return False
        if self.current not in self._cancelled:
            self._drain()
        return self.current in self._cancelled

    def forget(self, job_id: str | None) -> None:
        """The job is over on this worker (every job's when None)."""
        self._drain()
        if job_id is None:
            self._cancelled.clear()
        else:
            self._cancelled.discard(job_id)


def serve(conn_in: Connection, conn_out: Connection, cancel: PipeFlag, meshes: warmup.Warming | None = None) -> None:
    """Serve the pool's requests until told to stop or the pool goes away (`meshes`: warmup.begin's thread)."""
    from roboscribe_mcp.sim.worker.envs import quiet_robosuite
    from roboscribe_mcp.sim.introspect import collect_reply

    worker = Worker(cancel)
    quiet_robosuite()
    import robosuite  # noqa: F401 - pay the import once, at start

    warmup.finish(meshes)
    # The first sandbox starts (and imports numpy) on the other core while this process makes the first env. Started
    # earlier, it would compete with the imports and the asset thread for the two cores (measured: ready 0.1-0.3 s
    # later).
    worker.prepare_spare(SandboxLimits())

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


def main(argv: list[str], meshes: warmup.Warming | None = None) -> None:
    """`python -m roboscribe_mcp.sim.worker IN_FD OUT_FD CANCEL_FD`, started by the pool."""
    import signal

    # Ctrl-C in a terminal reaches the whole process group: the caller handles it and stops its workers through
    # the pipes (which also end a worker whose caller died), so a worker need not print a traceback of its own.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    in_fd, out_fd, cancel_fd = (int(x) for x in argv[:3])
    serve(Connection(in_fd, writable=False), Connection(out_fd, readable=False), PipeFlag(cancel_fd), meshes)

