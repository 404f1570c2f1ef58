"""The evaluation engine: a pool of warm simulation workers, episode scheduling, reports and stored runs.

The engine runs in the caller's process (CLI or MCP server) and never imports MuJoCo. Each worker is a
spawned process with its own warm environments; episodes of all evaluations share one FIFO queue, so
concurrent evaluations queue on the pool and each still gets its own report.
"""

from __future__ import annotations

import atexit
import itertools
import os
import queue
import secrets
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import weakref
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, field
from datetime import datetime, timezone
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np

from roboscribe_mcp import __version__
from roboscribe_mcp.models.eval import EpisodeResult, EvalReport, EvalRequest, PolicySource
from roboscribe_mcp.paths import cache_dir
from roboscribe_mcp.sim import diagnostics
from roboscribe_mcp.sim.sandbox import SandboxLimits, level_from_report, level_note
from roboscribe_mcp.sim.worker import EpisodeTask, Trace
from roboscribe_mcp.errors import EngineError, UnknownRun, UnknownEpisode, WorkerFailed

WORKER_START_TIMEOUT_S = 120.0
KEEP_FINISHED_JOBS = 64
_STOP, _RENDER, _EPISODE = 0, 1, 2
_OPEN_ENGINES: "weakref.WeakSet[Engine]" = weakref.WeakSet()


@atexit.register
def _close_open_engines() -> None:
    for engine in list(_OPEN_ENGINES):
        engine.close()


@dataclass
class EvalJob:
    """An evaluation in progress: its episodes, the results so far, and how to cancel it."""

    id: str
    request: EvalRequest
    policy: PolicySource
    seeds: list[int]
    on_episode: Callable[[EpisodeResult, int, int, int], None] | None = None
    results: dict[int, EpisodeResult] = field(default_factory=dict)
    traces: dict[int, Trace] = field(default_factory=dict)
    init_states: dict[int, np.ndarray] = field(default_factory=dict)
    levels: dict = field(default_factory=dict)
    cancelled: threading.Event = field(default_factory=threading.Event)
    done: threading.Event = field(default_factory=threading.Event)
    lock: threading.Lock = field(default_factory=threading.Lock)
    undispatched: int = 0
    started: float = field(default_factory=time.perf_counter)
    report: EvalReport | None = None
    error: BaseException | None = None

    @property
    def total(self) -> int:
        return len(self.seeds)

    def progress(self) -> tuple[int, int, int]:
        """(episodes done, total, successes so far)."""
        with self.lock:
            done = len(self.results)
            ok = sum(r.success for r in self.results.values())
        return done, self.total, ok


class _WorkerHandle:
    """One worker process (`python -m roboscribe_mcp.sim.worker`), restarted if it dies."""

    def __init__(self, index: int) -> None:
        self.index = index
        self.process: subprocess.Popen | None = None
        self.conn_in: Connection | None = None
        self.conn_out: Connection | None = None
        self.cancel_fd = -1
        self.ready = False
        self.current_job: EvalJob | None = None

    def start(self) -> None:
        to_worker_r, to_worker_w = os.pipe()
        from_worker_r, from_worker_w = os.pipe()
        cancel_r, cancel_w = os.pipe()
        child_fds = (to_worker_r, from_worker_w, cancel_r)
        env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
        try:
            # A fresh interpreter, not a fork, and not multiprocessing's spawn (which re-imports __main__).
            self.process = subprocess.Popen(
                [sys.executable, "-m", "roboscribe_mcp.sim.worker", *map(str, child_fds)],
                stdin=subprocess.DEVNULL, stdout=sys.stderr.fileno() if _has_fileno(sys.stderr) else subprocess.DEVNULL,
                pass_fds=child_fds, env=env,
                # MuJoCo writes MUJOCO_LOG.TXT into the cwd on warnings: keep it out of the user's folders.
                cwd=str(_worker_dir()),
            )
        finally:
            for fd in child_fds:
                os.close(fd)
        self.conn_out = Connection(to_worker_w, readable=False)
        self.conn_in = Connection(from_worker_r, writable=False)
        self.cancel_fd = cancel_w
        self.ready = False

    def request_cancel(self) -> None:
        try:
            os.write(self.cancel_fd, b"x")
        except OSError:
            pass

    def ensure_ready(self) -> None:
        if self.process is None or self.process.poll() is not None:
            self._close_pipes()
            self.start()
        if not self.ready:
            if not self.conn_in.poll(WORKER_START_TIMEOUT_S):
                raise WorkerFailed(f"simulation worker {self.index} did not start within {WORKER_START_TIMEOUT_S:g} s")
            try:
                self.conn_in.recv()
            except (EOFError, OSError):
                raise WorkerFailed(self._death_note("while starting (is robosuite importable?)")) from None
            self.ready = True

    def call(self, message: dict) -> dict:
        self.ensure_ready()
        try:
            self.conn_out.send(message)
            reply = self.conn_in.recv()
        except (EOFError, OSError, BrokenPipeError):
            note = self._death_note("during the call")
            self.process = None
            raise WorkerFailed(note) from None
        if reply.get("op") == "error":
            raise WorkerFailed(reply.get("error", "worker error"))
        return reply

    def _death_note(self, when: str) -> str:
        code = None
        if self.process is not None:
            try:
                code = self.process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.process.kill()
        return f"the simulation worker died {when} (exit code {code}); it is restarted for the next episode"

    def stop(self) -> None:
        if self.process is not None:
            try:
                self.conn_out.send({"op": "shutdown"})
            except (OSError, BrokenPipeError):
                pass
            try:
                self.process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=5)
            self.process = None
        self._close_pipes()

    def _close_pipes(self) -> None:
        for conn in (self.conn_in, self.conn_out):
            if conn is not None:
                conn.close()
        self.conn_in = self.conn_out = None
        if self.cancel_fd >= 0:
            os.close(self.cancel_fd)
            self.cancel_fd = -1


def _has_fileno(stream) -> bool:
    try:
        stream.fileno()
    except (AttributeError, OSError, ValueError):
        return False
    return True


class Engine:
    """Evaluates policies over randomized episodes on a pool of warm simulation workers."""

    def __init__(self, workers: int | None = None, runs_dir: Path | None = None, limits: SandboxLimits | None = None) -> None:
        os.environ.setdefault("MUJOCO_GL", "egl")
        self.workers = max(1, workers or os.cpu_count() or 1)
        self.runs_dir = (Path(runs_dir) if runs_dir else cache_dir() / "runs").resolve()
        self.limits = limits or SandboxLimits()
        # Renders (show_episode, videos) jump the queue of episodes; the stop sentinel jumps both.
        self._queue: queue.PriorityQueue = queue.PriorityQueue()
        self._seq = itertools.count()
        self._handles = [_WorkerHandle(i) for i in range(self.workers)]
        self._threads: list[threading.Thread] = []
        self._jobs: dict[str, EvalJob] = {}
        self._closed = False
        self._lock = threading.Lock()
        _OPEN_ENGINES.add(self)

    def _put(self, priority: int, item) -> None:
        self._queue.put((priority, next(self._seq), item))

    # lifecycle
    def start(self) -> None:
        """Start the worker processes now (they import robosuite in the background)."""
        with self._lock:
            if self._threads:
                return
            for handle in self._handles:
                handle.start()
                thread = threading.Thread(target=self._dispatch, args=(handle,), daemon=True, name=f"roboscribe-dispatch-{handle.index}")
                thread.start()
                self._threads.append(thread)

    def close(self) -> None:
        """Stop the workers (their sandboxes die with them)."""
        if self._closed:
            return
        self._closed = True
        for _ in self._threads:
            self._put(_STOP, None)
        for thread in self._threads:
            thread.join(timeout=10)
        for handle in self._handles:
            handle.stop()

    def worker_pids(self) -> list[int]:
        """The process ids of this engine's running workers (their sandboxes are their descendants)."""
        return [h.process.pid for h in self._handles if h.process is not None and h.process.poll() is None]

    def __enter__(self) -> "Engine":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # evaluation
    def submit(self, policy: PolicySource, request: EvalRequest,
               on_episode: Callable[[EpisodeResult, int, int, int], None] | None = None) -> EvalJob:
        """Queue an evaluation and return at once; `wait` or `job.done` tells when it is finished."""
        if self._closed:
            raise EngineError("the engine is closed")
        self.start()
        seeds = request.seed_list()
        job = EvalJob(id=_new_run_id(), request=request, policy=policy, seeds=seeds, on_episode=on_episode)
        job.undispatched = len(seeds)
        with self._lock:
            self._jobs[job.id] = job
        for index, seed in enumerate(seeds):
            self._put(_EPISODE, ("episode", job, index, seed))
        return job

    def evaluate(self, policy: PolicySource, request: EvalRequest,
                 on_episode: Callable[[EpisodeResult, int, int, int], None] | None = None) -> EvalReport:
        """Run an evaluation to the end and return its report."""
        job = self.submit(policy, request, on_episode)
        report = self.wait(job, None)
        assert report is not None
        return report

    def wait(self, job: EvalJob, timeout: float | None) -> EvalReport | None:
        """The job's report once it is done, or None if `timeout` passes first."""
        if not job.done.wait(timeout):
            return None
        if job.error is not None:
            raise job.error
        return job.report

    def get_job(self, job_id: str) -> EvalJob | None:
        with self._lock:
            return self._jobs.get(job_id)

    def cancel(self, job: EvalJob) -> None:
        """Stop a job: queued episodes are skipped and running ones stop at their next step."""
        job.cancelled.set()
        for handle in self._handles:
            if handle.current_job is job:
                handle.request_cancel()

    # frames and video
    def render_contact_sheet(self, run_id: str, episode: int, camera: str = "frontview", size: int = 192) -> tuple[bytes, str, Path]:
        """PNG contact sheet of an episode's key frames, replayed from its seed and actions."""
        from roboscribe_mcp.sim.media import contact_sheet

        report, trace = self._load_episode(run_id, episode)
        result = report.episodes[episode]
        moments = diagnostics.key_frame_steps(result)
        reply = self._render(report, result, trace, [s for s, _ in moments], camera, size, None)
        frames = [(reply["frames"][s], f"t={s} {caption}") for s, caption in moments if s in reply["frames"]]
        title = f"{report.config.env} run {run_id} episode {episode} (seed {result.seed}): {result.outcome}"
        png = contact_sheet(frames, title)
        path = self.runs_dir / run_id / f"episode_{episode}_frames.png"
        _write_atomic(path, png)
        caption = f"{title}; frames at steps {', '.join(str(s) for s, _ in moments)}"
        if result.evidence:
            caption += f". {result.evidence[:300]}"
        return png, caption, path

    def render_video(self, run_id: str, episode: int, out_dir: Path | None = None, camera: str = "frontview", size: int = 256) -> Path:
        """An mp4 of a whole episode (written to a temporary name, then renamed)."""
        report, trace = self._load_episode(run_id, episode)
        result = report.episodes[episode]
        target_dir = (Path(out_dir) if out_dir else self.runs_dir / run_id).resolve()
        target_dir.mkdir(parents=True, exist_ok=True)
        target = target_dir / f"{run_id}_episode_{episode}.mp4"
        fd, tmp = tempfile.mkstemp(suffix=".mp4", dir=target_dir, prefix=".partial-")
        os.close(fd)
        try:
            self._render(report, result, trace, [], camera, size, tmp)
            os.replace(tmp, target)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
        return target

    def _render(self, report: EvalReport, result: EpisodeResult, trace: Trace, steps: list[int], camera: str, size: int,
                video_path: str | None) -> dict:
        future: Future = Future()
        args = dict(cfg=report.config, seed=result.seed, actions=trace.actions, steps=steps, camera=camera, size=size,
                    video_path=video_path, fps=report.config.control_freq)
        self.start()
        self._put(_RENDER, ("render", args, future))
        return future.result()

    def load_report(self, run_id: str) -> EvalReport:
        path = self._run_dir(run_id) / "report.json"
        return EvalReport.model_validate_json(path.read_text(encoding="utf-8"))

    def _run_dir(self, run_id: str) -> Path:
        if not run_id or not all(ch.isalnum() or ch == "-" for ch in run_id) or len(run_id) > 64:
            raise UnknownRun(f"{run_id!r} is not a run id; run ids look like '20261213-101500-a1b2c3' and come from test_policy")
        path = self.runs_dir / run_id
        if not (path / "report.json").is_file():
            raise UnknownRun(f"no run {run_id!r} is stored; run test_policy first and use the run_id of its report")
        return path

    def _load_episode(self, run_id: str, episode: int) -> tuple[EvalReport, Trace]:
        report = self.load_report(run_id)
        if not 0 <= episode < len(report.episodes):
            raise UnknownEpisode(f"run {run_id} has episodes 0-{len(report.episodes) - 1}; episode {episode} does not exist")
        prefix = f"ep{episode}/"
        with np.load(self._run_dir(run_id) / "traces.npz", allow_pickle=False) as arrays:
            found = {k: arrays[k] for k in arrays.files if k.startswith(prefix)}
        if f"{prefix}actions" not in found:
            result = report.episodes[episode]
            raise UnknownEpisode(f"episode {episode} of run {run_id} ran no simulation steps ({result.outcome}: {result.error}); "
                                 "there are no frames to show: fix that error first")
        return report, Trace.from_arrays(found, prefix)

    # worker side
    def _dispatch(self, handle: _WorkerHandle) -> None:
        open_job: EvalJob | None = None
        while True:
            try:
                _, _, item = self._queue.get(timeout=0.2 if open_job is not None else None)
            except queue.Empty:
                # Idle with a sandbox still loaded: the job has no more episodes for us, so let it go.
                self._end_eval(handle)
                open_job = None
                continue
            if item is None:
                return
            if item[0] == "render":
                _, args, future = item
                try:
                    future.set_result(handle.call({"op": "render", "args": args}))
                except BaseException as exc:  # noqa: BLE001 - delivered to the waiting caller
                    future.set_exception(exc)
                continue
            _, job, index, seed = item
            with job.lock:
                job.undispatched -= 1
                exhausted = job.undispatched == 0
            handle.current_job = job
            try:
                recorded = self._run_task(handle, job, index, seed)
            finally:
                handle.current_job = None
            # Let the sandbox go before the last result lands, so a finished evaluation leaves nothing running.
            if exhausted or job.cancelled.is_set():
                self._end_eval(handle)
                open_job = None
            else:
                open_job = job
            self._record(job, *recorded)

    def _end_eval(self, handle: _WorkerHandle) -> None:
        try:
            handle.call({"op": "end_eval", "limits": self.limits})
        except WorkerFailed:
            pass

    def _run_task(self, handle: _WorkerHandle, job: EvalJob, index: int, seed: int) -> tuple:
        """Run one episode on `handle`; returns the arguments for _record."""
        failed = {"index": index, "seed": seed, "success": False, "outcome": "crash", "steps": 0}
        if job.cancelled.is_set():
            return failed | {"outcome": "cancelled", "error": "the evaluation was cancelled before this episode started"}, None, None, {}
        request = job.request
        task = EpisodeTask(
            eval_id=job.id, index=index, seed=seed, config=request.config, code=job.policy.code,
            filename=job.policy.filename, success_hold=request.success_hold, step_timeout_s=request.step_timeout_s,
            import_timeout_s=request.import_timeout_s, episode_timeout_s=request.episode_timeout_s, limits=self.limits,
        )
        try:
            reply = handle.call({"op": "episode", "task": task})
            return reply["result"], reply["trace"], reply["init_state"], reply.get("levels") or {}
        except WorkerFailed as exc:
            return failed | {"error": f"{exc}: the simulator itself crashed on this episode"}, None, None, {}
        except Exception as exc:  # noqa: BLE001 - whatever went wrong, the job must still finish with an answer
            return failed | {"error": f"internal error while running this episode: {type(exc).__name__}: {exc}"}, None, None, {}

    def _record(self, job: EvalJob, raw: dict, trace: Trace | None, init_state, levels: dict) -> None:
        result = EpisodeResult.model_validate(raw)
        if trace is not None:
            result.phases = diagnostics.phase_spans(trace)
        failure_class, evidence, step = diagnostics.classify(result, trace, job.request.config.horizon)
        result.failure_class, result.evidence = failure_class, evidence
        if step is not None and result.failure_step is None:
            result.failure_step = step
        with job.lock:
            job.results[result.index] = result
            if trace is not None:
                job.traces[result.index] = trace
            if init_state is not None:
                job.init_states[result.index] = init_state
            if levels and not job.levels:
                job.levels = levels
            done = len(job.results)
            ok = sum(r.success for r in job.results.values())
            finished = done == job.total
        if job.on_episode is not None:
            try:
                job.on_episode(result, done, job.total, ok)
            except Exception:  # noqa: BLE001 - a progress callback must not break the evaluation
                pass
        if finished:
            threading.Thread(target=self._finish, args=(job,), daemon=True).start()

    def _finish(self, job: EvalJob) -> None:
        try:
            job.report = self._build_report(job)
            self._store(job)
            self._media(job)
        except BaseException as exc:  # noqa: BLE001 - handed to whoever waits on the job
            job.error = exc
        finally:
            # The traces are on disk now; keep only the report in memory, and only for recent jobs.
            job.traces.clear()
            job.init_states.clear()
            job.done.set()
            self._prune_jobs()

    def _prune_jobs(self) -> None:
        with self._lock:
            finished = [j for j in self._jobs.values() if j.done.is_set()]
            for old in finished[:-KEEP_FINISHED_JOBS]:
                del self._jobs[old.id]

    def forget(self, job_id: str) -> None:
        """Drop a finished job from memory (its run stays on disk)."""
        with self._lock:
            job = self._jobs.get(job_id)
            if job is not None and job.done.is_set():
                del self._jobs[job_id]

    def _build_report(self, job: EvalJob) -> EvalReport:
        results = [job.results[i] for i in range(job.total)]
        succeeded = sum(r.success for r in results)
        interval = diagnostics.wilson_interval(succeeded, len(results))
        steps = [r.steps_to_success for r in results if r.success and r.steps_to_success]
        outcomes: dict[str, int] = {}
        for r in results:
            outcomes[r.outcome] = outcomes.get(r.outcome, 0) + 1
        stats = diagnostics.phase_statistics(results)
        clusters = diagnostics.failure_clusters(results)
        sandbox = level_from_report(job.levels)
        report = EvalReport(
            run_id=job.id,
            config=job.request.config,
            policy_sha256=job.policy.sha256,
            policy_filename=job.policy.filename,
            seeds=job.seeds,
            requested=len(results),
            succeeded=succeeded,
            failed=len(results) - succeeded,
            success_rate=succeeded / len(results),
            wilson_low=interval[0],
            wilson_high=interval[1],
            mean_steps_to_success=float(np.mean(steps)) if steps else None,
            outcomes=outcomes,
            episodes=results,
            phase_stats=stats,
            failure_clusters=clusters,
            sandbox=sandbox,
            extra_obs=list(job.levels.get("extra_obs", [])),
            wall_seconds=time.perf_counter() - job.started,
            sim_steps=sum(r.steps for r in results),
            workers=self.workers,
            package_version=__version__,
            robosuite_version=_robosuite_version(),
        )
        report.diagnosis = diagnostics.diagnosis_text(
            env=job.request.config.env, run_id=job.id, results=results, succeeded=succeeded, interval=interval,
            stats=stats, clusters=clusters, sandbox_note=level_note(sandbox),
        )
        return report

    def _store(self, job: EvalJob) -> None:
        run_dir = self.runs_dir / job.id
        run_dir.mkdir(parents=True, exist_ok=True)
        arrays: dict[str, np.ndarray] = {}
        for index, trace in job.traces.items():
            arrays.update(trace.to_arrays(f"ep{index}/"))
        for index, state in job.init_states.items():
            arrays[f"ep{index}/init_state"] = state
        fd, tmp = tempfile.mkstemp(suffix=".npz", dir=run_dir, prefix=".partial-")
        with os.fdopen(fd, "wb") as handle:
            np.savez_compressed(handle, **arrays)
        os.replace(tmp, run_dir / "traces.npz")
        _write_atomic(run_dir / "policy.py", job.policy.code.encode("utf-8"))
        _write_atomic(run_dir / "report.json", job.report.model_dump_json(indent=1).encode("utf-8"))

    def _media(self, job: EvalJob) -> None:
        request, report = job.request, job.report
        changed = False
        if request.frames:
            episode = request.frames_episode
            if episode is None:
                episode = next((r.index for r in report.episodes if not r.success), 0)
            try:
                _, _, path = self.render_contact_sheet(report.run_id, episode)
                report.contact_sheet = str(path)
                changed = True
            except UnknownEpisode:
                pass
        for episode in request.video_episodes:
            if 0 <= episode < report.requested and report.episodes[episode].steps:
                out_dir = Path(request.video_dir) if request.video_dir else None
                report.videos.append(str(self.render_video(report.run_id, episode, out_dir)))
                changed = True
        if changed:
            _write_atomic(self.runs_dir / report.run_id / "report.json", report.model_dump_json(indent=1).encode("utf-8"))

    def prune_runs(self, keep: int = 200) -> None:
        """Delete the oldest stored runs beyond `keep`."""
        if not self.runs_dir.is_dir():
            return
        runs = sorted(p for p in self.runs_dir.iterdir() if p.is_dir())
        for old in runs[:-keep]:
            shutil.rmtree(old, ignore_errors=True)


def _worker_dir() -> Path:
    path = cache_dir() / "worker"
    path.mkdir(parents=True, exist_ok=True)
    return path


def _new_run_id() -> str:
    return f"{datetime.now(timezone.utc):%Y%m%d-%H%M%S}-{secrets.token_hex(3)}"


def _write_atomic(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".partial-")
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _robosuite_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("robosuite")
    except PackageNotFoundError:
        return "unknown"

