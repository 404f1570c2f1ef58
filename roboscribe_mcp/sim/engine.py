"""The evaluation engine: evaluations as jobs on the worker pool, their progress, reports and stored runs.

The engine runs in the caller's process (CLI or MCP server) and never imports MuJoCo. It composes the
worker pool (pool.py: workers and the fair scheduler), report assembly (report.py) and the run store
(runs.py). Concurrent evaluations share the pool fairly and each gets its own report.
"""

from __future__ import annotations

import atexit
import os
import threading
import time
import weakref
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from roboscribe_mcp.errors import BadFrameRequest, BadProbeRequest, EngineError, NextStep, RunStillRunning, UnknownEpisode, WorkerFailed
from roboscribe_mcp.models.eval import EpisodeProgress, EpisodeResult, EvalReport, EvalRequest, PolicySource, SandboxLevel
from roboscribe_mcp.models.common import DEFAULT_CONTROLLER, DEFAULT_ROBOT
from roboscribe_mcp.models.trace import EpisodeTrace, ProbeResult
from roboscribe_mcp.paths import cache_dir
from roboscribe_mcp.sim import diagnostics, report as reports
from roboscribe_mcp.sim.media import check_frames, contact_sheet, step_caption
from roboscribe_mcp.sim.pool import WorkerHandle, WorkerPool
from roboscribe_mcp.sim.registry import get_card
from roboscribe_mcp.sim.requests import env_config
from roboscribe_mcp.sim.runs import DEFAULT_MAX_AGE_S, DEFAULT_MAX_BYTES, RunStore, atomic_target, new_run_id, write_atomic
from roboscribe_mcp.sim.sandbox.handle import SandboxLimits
from roboscribe_mcp.sim.trace import Trace, trace_page
from roboscribe_mcp.sim.worker.episode import EpisodeRun, EpisodeTask

_OPEN_ENGINES: "weakref.WeakSet[Engine]" = weakref.WeakSet()
# A probe is a look, not an episode: longer runs belong to test_policy.
MAX_PROBE_STEPS = 200


@atexit.register
def _close_open_engines() -> None:
    for engine in list(_OPEN_ENGINES):
        engine.close()


@dataclass(frozen=True)
class JobProgress:
    """Where an evaluation stands: queued with its place in line, running with its episodes in flight, or finished."""

    state: Literal["queued", "running", "finished"]
    place: int | None
    done: int
    total: int
    successes: int
    running: tuple[EpisodeProgress, ...] = ()

    @property
    def fraction(self) -> float:
        """Episodes done, counting the running ones by their steps: a steady progress value."""
        return self.done + sum(min(1.0, e.steps / e.horizon) for e in self.running if e.horizon)


ProgressFn = Callable[[JobProgress], None]


@dataclass
class EvalJob:
    """An evaluation in progress: its episodes, the results so far, and how to cancel it."""

    id: str
    request: EvalRequest
    policy: PolicySource
    seeds: list[int]
    on_progress: ProgressFn | None = None
    results: dict[int, EpisodeResult] = field(default_factory=dict)
    traces: dict[int, Trace] = field(default_factory=dict)
    init_states: dict[int, np.ndarray] = field(default_factory=dict)
    running: dict[int, EpisodeProgress] = field(default_factory=dict)
    sandbox: SandboxLevel | None = None
    extra_obs: list[str] = field(default_factory=list)
    cancelled: threading.Event = field(default_factory=threading.Event)
    done: threading.Event = field(default_factory=threading.Event)
    lock: threading.Lock = field(default_factory=threading.Lock)
    started: float = field(default_factory=time.perf_counter)
    report: EvalReport | None = None
    error: BaseException | None = None

    @property
    def total(self) -> int:
        return len(self.seeds)


class Engine:
    """Evaluates policies over randomized episodes on a pool of warm simulation workers."""

    def __init__(self, workers: int | None = None, runs_dir: Path | None = None, limits: SandboxLimits | None = None,
                 runs_max_bytes: int = DEFAULT_MAX_BYTES, runs_max_age_s: float = DEFAULT_MAX_AGE_S) -> None:
        os.environ.setdefault("MUJOCO_GL", "egl")
        self.workers = max(1, workers or os.cpu_count() or 1)
        self.store = RunStore(Path(runs_dir) if runs_dir else cache_dir() / "runs", runs_max_bytes, runs_max_age_s)
        self.limits = limits or SandboxLimits()
        self.pool = WorkerPool(self.workers, self.limits, self._run_episode)
        self._live: dict[str, EvalJob] = {}
        # Runs a caller still holds a handle to (see release): never pruned.
        self._held: set[str] = set()
        self._lock = threading.Lock()
        self._closed = False
        _OPEN_ENGINES.add(self)

    @property
    def runs_dir(self) -> Path:
        return self.store.root

    # lifecycle
    def start(self) -> None:
        """Start the worker processes now (they import robosuite in the background)."""
        self.pool.start()

    def close(self) -> None:
        """Stop the workers (their sandboxes die with them)."""
        if not self._closed:
            self._closed = True
            self.pool.close()

    def worker_pids(self) -> list[int]:
        """The process ids of this engine's running workers (their sandboxes are their descendants)."""
        return self.pool.worker_pids()

    def __enter__(self) -> Engine:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # evaluation
    def submit(self, policy: PolicySource, request: EvalRequest, on_progress: ProgressFn | None = None) -> EvalJob:
        """Queue an evaluation and return at once; its run is kept from pruning until `release(job)`.

        `on_progress(JobProgress)` is called from worker threads whenever an episode starts, advances or ends.
        """
        if self._closed:
            raise EngineError("the engine is closed")
        seeds = request.seed_list()
        job = EvalJob(id=new_run_id(), request=request, policy=policy, seeds=seeds, on_progress=on_progress)
        with self._lock:
            self._live[job.id] = job
            self._held.add(job.id)
        self.pool.add(job.id, list(enumerate(seeds)))
        return job

    def evaluate(self, policy: PolicySource, request: EvalRequest, on_progress: ProgressFn | None = None) -> EvalReport:
        """Run an evaluation to the end and return its report."""
        job = self.submit(policy, request, on_progress)
        try:
            report = self.wait(job, None)
        finally:
            self.release(job)
        assert report is not None
        return report

    def wait(self, job: EvalJob, timeout: float | None) -> EvalReport | None:
        """The job's report once it is done, or None if `timeout` passes first."""
        if not job.done.wait(timeout):
            return None
        if job.error is not None:
            raise job.error
        return job.report

    def release(self, job: EvalJob) -> None:
        """The caller no longer holds the job's handle: its run may be pruned like any other."""
        with self._lock:
            self._held.discard(job.id)

    def cancel(self, job: EvalJob) -> None:
        """Stop a job: queued episodes are counted as cancelled at once, running ones stop at their next step."""
        job.cancelled.set()
        for index, seed in self.pool.drop(job.id):
            self._record(job, EpisodeRun(EpisodeResult(
                index=index, seed=seed, success=False, outcome="cancelled", steps=0,
                error="the evaluation was cancelled before this episode started")))
        self.pool.interrupt(job.id)

    def progress(self, job: EvalJob) -> JobProgress:
        """A snapshot of the job: queued (and its place), running (and its episodes in flight), or finished."""
        place = None if job.done.is_set() else self.pool.places().get(job.id)
        with job.lock:
            done = len(job.results)
            ok = sum(r.success for r in job.results.values())
            running = tuple(job.running[i] for i in sorted(job.running))
        state = "finished" if job.done.is_set() else "queued" if place is not None else "running"
        return JobProgress(state, place, done, job.total, ok, running)

    # stored runs
    def load_report(self, run_id: str) -> EvalReport:
        """The stored report of a run; RunStillRunning while its evaluation goes on."""
        self._refuse_running(run_id)
        return self.store.load_report(run_id)

    def episode_trace(self, run_id: str, episode: int, fields: list[str] | None = None, start: int = 0,
                      end: int | None = None, every: int = 1) -> EpisodeTrace:
        """A page of a stored episode's per-step series (see trace.trace_page); RunStillRunning while it runs."""
        self._refuse_running(run_id)
        _, trace = self.store.load_episode(run_id, episode)
        return trace_page(trace, run_id, episode, fields, start, end, every)

    def probe(self, env: str, seed: int, *, robot: str = DEFAULT_ROBOT, controller: str = DEFAULT_CONTROLLER,
              configuration: str | None = None, actions: list[list[float]] | None = None, code: str | None = None, steps: int | None = None,
              fields: list[str] | None = None, jacobian: bool = False, joint_limits: bool = False,
              step_timeout_s: float = 2.0, import_timeout_s: float = 30.0) -> ProbeResult:
        """Run a short action list, or a sandboxed policy for `steps` steps, from `seed`, and return what each step showed.

        It runs on a worker's warm env ahead of queued episodes, so a probe does not wait behind an evaluation.
        """
        if (actions is None) == (code is None):
            raise BadProbeRequest("give exactly one of actions (a list of action vectors) or code (a policy to run)")
        if actions is not None:
            if not actions:
                raise BadProbeRequest("actions is empty; give at least one action vector")
            if steps is not None and steps != len(actions):
                raise BadProbeRequest(f"steps={steps} but {len(actions)} actions were given; leave steps out with actions")
            steps = len(actions)
        steps = MAX_PROBE_STEPS if steps is None else steps
        if not 1 <= steps <= MAX_PROBE_STEPS:
            raise BadProbeRequest(f"a probe runs 1-{MAX_PROBE_STEPS} steps (got {steps}); use test_policy for whole episodes")
        env_cfg = env_config(env, robot, controller, configuration=configuration)
        cfg = env_cfg.model_copy(update={"horizon": steps})
        array = None
        if actions is not None:
            try:
                array = np.array(actions, dtype=float)
            except ValueError:
                raise BadProbeRequest("actions must be a list of equally long lists of numbers") from None
        args = dict(cfg=cfg, env_cfg=env_cfg, seed=seed, actions=array, code=code, fields=fields, jacobian=jacobian,
                    joint_limits=joint_limits, limits=self.limits, step_timeout_s=step_timeout_s,
                    import_timeout_s=import_timeout_s)
        reply = self.pool.call({"op": "probe", "args": args})
        if "refused" in reply:
            raise BadProbeRequest(reply["refused"], NextStep("inspect_env", "for the env's observation keys and action layout"))
        return reply["result"]

    def render_contact_sheet(self, run_id: str, episode: int, steps: list[int] | None = None, camera: str = "frontview",
                             size: int = 192, focus: str | None = None) -> tuple[bytes, str, Path]:
        """PNG contact sheet of an episode's frames, replayed from its seed and actions.

        By default the key frames (start, phase changes, failure, end) from the front camera; `steps`, `camera`,
        `size` and `focus` (the gripper or a traced object, for a close-up) choose otherwise.
        """
        self._refuse_running(run_id)
        return self._contact_sheet(run_id, episode, steps, camera, size, focus)

    def render_video(self, run_id: str, episode: int, out_dir: Path | None = None, camera: str = "frontview", size: int = 256) -> Path:
        """An mp4 of a whole episode (written to a temporary name, then renamed)."""
        self._refuse_running(run_id)
        return self._video(run_id, episode, out_dir, camera, size)

    def _refuse_running(self, run_id: str) -> None:
        with self._lock:
            job = self._live.get(run_id)
        if job is None:
            return
        p = self.progress(job)
        if p.state == "queued":
            where = f"it is still queued ({_ordinal(p.place)} in line for a worker), none of its {p.total} episodes started"
        else:
            where = f"it is still running: {p.done}/{p.total} episodes done, {p.successes} succeeded"
            if p.running:
                where += "; now " + ", ".join(episode_line(e) for e in p.running)
        raise RunStillRunning(f"run {run_id} has no report yet: {where}.")

    def _contact_sheet(self, run_id: str, episode: int, steps: list[int] | None = None, camera: str = "frontview",
                       size: int = 192, focus: str | None = None) -> tuple[bytes, str, Path]:
        report, trace = self.store.load_episode(run_id, episode)
        result = report.episodes[episode]
        if steps is None:
            moments = diagnostics.key_frame_steps(result)
            check_frames([s for s, _ in moments], result.steps, size)
        else:
            moments = [(s, step_caption(trace, result, s)) for s in check_frames(steps, result.steps, size)]
        reply = self._render(report, result, trace, [s for s, _ in moments], camera, size, None, focus)
        frames = [(reply["frames"][s], f"t={s} {caption}") for s, caption in moments if s in reply["frames"]]
        view = camera + (f", close-up on {focus}" if focus else "")
        config = report.config
        png = contact_sheet(frames, f"{config.env} {config.robot} ep {episode} seed {result.seed}: {result.outcome} | {view}")
        title = f"{config.env} ({config.robot}) run {run_id} episode {episode} (seed {result.seed}): {result.outcome}; {view}"
        default = steps is None and camera == "frontview" and focus is None
        path = self.store.frames_path(run_id, episode, default)
        write_atomic(path, png)
        caption = f"{title}; frames at steps {', '.join(str(s) for s, _ in moments)}"
        if result.evidence:
            caption += f". {result.evidence[:300]}"
        return png, caption, path

    def _video(self, run_id: str, episode: int, out_dir: Path | None, camera: str, size: int) -> Path:
        report, trace = self.store.load_episode(run_id, episode)
        result = report.episodes[episode]
        target = self.store.video_path(run_id, episode)
        if out_dir is not None:
            target = Path(out_dir).resolve() / target.name
        with atomic_target(target) as tmp:
            self._render(report, result, trace, [], camera, size, str(tmp))
        return target

    def _render(self, report: EvalReport, result: EpisodeResult, trace: Trace, steps: list[int], camera: str, size: int,
                video_path: str | None, focus: str | None = None) -> dict:
        args = dict(cfg=report.config, seed=result.seed, actions=trace.actions, steps=steps, camera=camera, size=size,
                    video_path=video_path, fps=report.config.control_freq, focus=focus)
        reply = self.pool.call({"op": "render", "args": args})
        if "refused" in reply:
            raise BadFrameRequest(reply["refused"])
        return reply

    # on the pool's dispatch threads
    def _run_episode(self, handle: WorkerHandle, job_id: str, item: tuple[int, int]) -> Callable[[], None]:
        """Run one episode of a job on `handle`; returns the step that records its result."""
        with self._lock:
            job = self._live[job_id]
        index, seed = item
        horizon = job.request.config.horizon
        failed = dict(index=index, seed=seed, success=False, outcome="crash", steps=0)
        if job.cancelled.is_set():
            run = EpisodeRun(EpisodeResult(**failed | {"outcome": "cancelled", "error": "the evaluation was cancelled before this episode started"}))
            return lambda: self._record(job, run)

        def advanced(steps: int, phase: str | None) -> None:
            with job.lock:
                job.running[index] = EpisodeProgress(index=index, seed=seed, steps=steps, horizon=horizon, phase=phase)
            self._notify(job)

        advanced(0, None)
        request = job.request
        task = EpisodeTask(
            eval_id=job.id, index=index, seed=seed, config=request.config, code=job.policy.code,
            filename=job.policy.filename, success_hold=request.success_hold, step_timeout_s=request.step_timeout_s,
            import_timeout_s=request.import_timeout_s, episode_timeout_s=request.episode_timeout_s, limits=self.limits,
            output_limit=request.output_limit,
        )
        try:
            run = handle.call({"op": "episode", "task": task}, on_progress=advanced)["run"]
        except WorkerFailed as exc:
            run = EpisodeRun(EpisodeResult(**failed, error=f"{exc}: the simulator itself crashed on this episode"))
        except Exception as exc:  # noqa: BLE001 - whatever went wrong, the job must still finish with an answer
            run = EpisodeRun(EpisodeResult(**failed, error=f"internal error while running this episode: {type(exc).__name__}: {exc}"))
        return lambda: self._record(job, run)

    def _record(self, job: EvalJob, run: EpisodeRun) -> None:
        result = reports.annotate_episode(run.result, run.trace, job.request.config.horizon, get_card(job.request.config.env))
        with job.lock:
            job.results[result.index] = result
            job.running.pop(result.index, None)
            if run.trace is not None:
                job.traces[result.index] = run.trace
            if run.init_state is not None:
                job.init_states[result.index] = run.init_state
            if run.sandbox is not None and job.sandbox is None:
                job.sandbox, job.extra_obs = run.sandbox, run.extra_obs
            finished = len(job.results) == job.total
        self._notify(job)
        if finished:
            threading.Thread(target=self._finish, args=(job,), daemon=True, name=f"roboscribe-finish-{job.id}").start()

    def _notify(self, job: EvalJob) -> None:
        if job.on_progress is not None:
            try:
                job.on_progress(self.progress(job))
            except Exception:  # noqa: BLE001 - a progress callback must not break the evaluation
                pass

    def _finish(self, job: EvalJob) -> None:
        try:
            results = [job.results[i] for i in range(job.total)]
            job.report = reports.build_report(
                job.id, job.request, job.policy, job.seeds, results, job.sandbox, job.extra_obs,
                wall_seconds=time.perf_counter() - job.started, workers=self.workers,
            )
            self.store.save(job.report, job.policy.code, job.traces, job.init_states)
            self._media(job)
            with self._lock:
                keep = set(self._live) | self._held
            self.store.prune(keep)
        except BaseException as exc:  # noqa: BLE001 - handed to whoever waits on the job
            job.error = exc
        finally:
            # The traces are on disk now; keep only the report in memory.
            job.traces.clear()
            job.init_states.clear()
            with self._lock:
                self._live.pop(job.id, None)
            job.done.set()
            self._notify(job)

    def _media(self, job: EvalJob) -> None:
        request, report = job.request, job.report
        changed = False
        if request.frames:
            episode = request.frames_episode
            if episode is None:
                episode = next((r.index for r in report.episodes if not r.success), 0)
            try:
                _, _, path = self._contact_sheet(report.run_id, episode)
                report.contact_sheet = str(path)
                changed = True
            except UnknownEpisode:
                pass
        for episode in request.video_episodes:
            if 0 <= episode < report.requested and report.episodes[episode].steps:
                out_dir = Path(request.video_dir) if request.video_dir else None
                report.videos.append(str(self._video(report.run_id, episode, out_dir, "frontview", 256)))
                changed = True
        if changed:
            self.store.save_report(report)


def episode_line(e: EpisodeProgress) -> str:
    """'episode 3 at step 240/500 in phase 'lift''."""
    text = f"episode {e.index} at step {e.steps}/{e.horizon}"
    return text + (f" in phase {e.phase!r}" if e.phase else "")


def _ordinal(n: int | None) -> str:
    n = n or 1
    suffix = "th" if 10 <= n % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(n % 10, "th")
    return f"{n}{suffix}"
