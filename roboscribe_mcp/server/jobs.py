"""Job handles over the engine's evaluations and recordings: progress fan-out, bounded waits, lifetimes, submissions.

Two kinds of job share one table, one status shape and one wait: an evaluation (test_policy, submit_policy) and a
recording (record_demos), which runs sim.record on the engine's pool in a thread of its own. The engine (or the
recording) calls `on_progress` from its threads as episodes start, advance and end. Nothing
here touches the event loop from those threads: each waiting tool call owns a thread-safe queue that
the callback fills, and drains it from the loop through `anyio.to_thread`. A job outlives the call that
started it; its handle is kept for `ttl_s` after it finishes, and its run is not pruned while it lives.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field

import anyio
import anyio.to_thread

from pathlib import Path

from roboscribe_mcp.models.eval import EvalReport, EvalRequest, PolicySource
from roboscribe_mcp.models.server import FailureCount, JobKind, JobStatus, PolicyReport, RecordingResult, Submission
from roboscribe_mcp.sim.engine import Engine, EvalJob, JobProgress, episode_line
from roboscribe_mcp.sim.record import RecordOptions, RecordProgress, RecordSummary, record
from roboscribe_mcp.sim.runs import new_run_id
from roboscribe_mcp.errors import BadRequest, RoboscribeError, UnknownJob, TooManyJobs

# A waiting call wakes at least this often, so a thread abandoned by a cancelled call ends soon.
_POLL_S = 1.0
_FINISHED = object()

ProgressFn = Callable[[object], Awaitable[None]]
# Runs in the job's watcher thread once the report exists (submit_policy writes its file here).
FinishFn = Callable[[EvalReport], Submission]


class _Listeners:
    """Progress fan-out to the tool calls waiting on a job (needs `_listeners`, `_lock` and `finished`)."""

    _listeners: list[queue.SimpleQueue]
    _lock: threading.Lock
    finished: threading.Event
    finished_at: float | None

    def _publish(self, item: object) -> None:
        with self._lock:
            listeners = list(self._listeners)
        for listener in listeners:
            listener.put(item)

    def listen(self) -> queue.SimpleQueue:
        listener: queue.SimpleQueue = queue.SimpleQueue()
        with self._lock:
            self._listeners.append(listener)
        if self.finished.is_set():
            listener.put(_FINISHED)
        return listener

    def unlisten(self, listener: queue.SimpleQueue) -> None:
        with self._lock:
            if listener in self._listeners:
                self._listeners.remove(listener)

    def mark_finished(self) -> None:
        """Stamp the end, wake whoever waits on `finished`, and tell every listener."""
        self.finished_at = time.monotonic()
        self.finished.set()
        self._publish(_FINISHED)


@dataclass
class JobRecord(_Listeners):
    """One job: the engine's EvalJob plus what the server adds (kind, listeners, submission, lifetime)."""

    kind: JobKind
    engine: Engine
    on_finish: FinishFn | None = None
    job: EvalJob | None = None
    started: float = field(default_factory=time.monotonic)
    finished_at: float | None = None
    finished: threading.Event = field(default_factory=threading.Event)
    report: EvalReport | None = None
    submission: Submission | None = None
    error: str | None = None
    _listeners: list[queue.SimpleQueue] = field(default_factory=list)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    @property
    def id(self) -> str:
        assert self.job is not None
        return self.job.id

    def on_progress(self, progress: JobProgress) -> None:
        self._publish(progress)

    def progress(self) -> JobProgress:
        assert self.job is not None
        return self.engine.progress(self.job)

    def progress_note(self, progress: JobProgress) -> tuple[float, float | None, str]:
        """(progress, total, message) of a progress notification."""
        return progress.fraction, progress.total, f"job {self.id} {progress_text(progress, self.engine.workers)}"

    def cancel(self) -> None:
        self.engine.cancel(self.job)

    def release(self) -> None:
        self.engine.release(self.job)

    def status(self, ttl_s: float) -> JobStatus:
        """A snapshot as the tool result shows it."""
        progress = self.progress()
        done, total, successes = progress.done, progress.total, progress.successes
        now = time.monotonic()
        end = self.finished_at if self.finished_at is not None else now
        if not self.finished.is_set():
            state = "queued" if progress.state == "queued" else "running"
            message = (f"job {self.id} {progress_text(progress, self.engine.workers)}. "
                       f"Call get_test_result(job_id={self.id!r}) to wait for it, or cancel_test to stop it.")
        elif self.error is not None:
            state, message = "failed", f"job {self.id} failed: {self.error}"
        elif self.job.cancelled.is_set():
            state, message = "cancelled", (
                f"job {self.id} was cancelled after {done - self._cancelled_episodes()} of {total} episodes ran; "
                "the report counts the rest as 'cancelled'"
            )
        else:
            state, message = "done", f"job {self.id} finished: {successes}/{total} episodes succeeded"
        expires = None
        if self.finished_at is not None:
            expires = round(max(0.0, self.finished_at + ttl_s - now), 1)
        return JobStatus(
            job_id=self.id,
            kind=self.kind,
            status=state,
            queue_place=progress.place if state == "queued" else None,
            running_episodes=list(progress.running) if state == "running" else [],
            episodes_done=done,
            episodes_total=total,
            successes=successes,
            elapsed_s=round(end - self.started, 2),
            expires_in_s=expires,
            message=message,
            report=PolicyReport.from_report(self.report) if self.report is not None else None,
            submission=self.submission,
            error=self.error,
        )

    def _cancelled_episodes(self) -> int:
        if self.report is None:
            return 0
        return self.report.outcomes.get("cancelled", 0)


@dataclass
class RecordingJob(_Listeners):
    """A record_demos job: sim.record running on the engine's pool in its own thread, with the same surface as JobRecord."""

    id: str
    engine: Engine
    out: Path
    wanted: int
    kind: JobKind = "record"
    started: float = field(default_factory=time.monotonic)
    finished_at: float | None = None
    finished: threading.Event = field(default_factory=threading.Event)
    cancelled: threading.Event = field(default_factory=threading.Event)
    last: RecordProgress | None = None
    summary: RecordSummary | None = None
    error: str | None = None
    thread: threading.Thread | None = None
    _listeners: list[queue.SimpleQueue] = field(default_factory=list)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def run(self, policy: PolicySource, request: EvalRequest, options: RecordOptions) -> None:
        try:
            self.summary = record(policy, request, options, self.on_progress, pool=self.engine.pool,
                                  cancel=self.cancelled, job_id=self.id)
        except RoboscribeError as exc:
            self.error = exc.describe("mcp")
        except Exception as exc:  # noqa: BLE001 - reported to whoever asks for the job, with its type
            self.error = f"{type(exc).__name__}: {exc}"
        finally:
            self.mark_finished()

    def on_progress(self, progress: RecordProgress) -> None:
        self.last = progress
        self._publish(progress)

    def progress(self) -> RecordProgress:
        return self.last or RecordProgress(0, self.wanted, 0, time.monotonic() - self.started, 0.0, None)

    def progress_note(self, progress: RecordProgress) -> tuple[float, float | None, str]:
        return float(progress.kept), float(progress.wanted), f"job {self.id} {_record_text(progress)}"

    def cancel(self) -> None:
        self.cancelled.set()

    def release(self) -> None:
        pass

    def status(self, ttl_s: float) -> JobStatus:
        progress = self.progress()
        now = time.monotonic()
        end = self.finished_at if self.finished_at is not None else now
        if not self.finished.is_set():
            place = self.engine.pool.places().get(self.id)
            state = "queued" if place is not None else "running"
            message = (f"job {self.id} {_record_text(progress)}. Call get_test_result(job_id={self.id!r}) to wait for "
                       "it, or cancel_test to stop it (the demos so far stay in a partial file that resume=true continues).")
        elif self.summary is not None:
            place, state = None, "done"
            s = self.summary
            short = "" if s.total_demos >= self.wanted else f": only {s.total_demos} of the {self.wanted} wanted, the attempt cap was reached"
            message = (f"job {self.id} finished: {s.path} holds {s.total_demos} demos ({s.kept} new, {s.tried} tried, "
                       f"{s.seconds:.1f} s){short}")
        else:
            place = None
            state = "cancelled" if self.cancelled.is_set() else "failed"
            message = f"job {self.id} {'was cancelled' if state == 'cancelled' else 'failed'}: {self.error}"
        expires = None
        if self.finished_at is not None:
            expires = round(max(0.0, self.finished_at + ttl_s - now), 1)
        return JobStatus(
            job_id=self.id, kind=self.kind, status=state, queue_place=place, episodes_done=progress.tried,
            episodes_total=self.wanted, successes=progress.kept, elapsed_s=round(end - self.started, 2),
            expires_in_s=expires, message=message, recording=self._result(progress),
            error=self.error if state == "failed" else None,
        )

    def _result(self, progress: RecordProgress) -> RecordingResult:
        s = self.summary
        if s is None:
            return RecordingResult(path=str(self.out), demos_wanted=self.wanted, demos_in_file=progress.kept,
                                   demos_kept=progress.kept, tried=progress.tried, seconds=round(progress.seconds, 2),
                                   demos_per_s=round(progress.demos_per_s, 3), eta_s=progress.eta_s)
        failures = [FailureCount(failure_class=cls, count=len(items), seeds=[seed for seed, _ in items[:20]],
                                 example=items[0][1][:300])
                    for cls, items in sorted(s.failures.items(), key=lambda kv: -len(kv[1]))]
        return RecordingResult(path=str(s.path), demos_wanted=self.wanted, demos_in_file=s.total_demos, demos_kept=s.kept,
                               tried=s.tried, seconds=round(s.seconds, 2),
                               demos_per_s=round(s.kept / s.seconds, 3) if s.seconds > 0 else 0.0, failures=failures)


def _record_text(progress: RecordProgress) -> str:
    """'is recording: 3/10 demos kept, 4 tried, 0.21 demos/s, about 33 s left'."""
    text = f"is recording: {progress.kept}/{progress.wanted} demos kept, {progress.tried} tried"
    if progress.demos_per_s > 0:
        text += f", {progress.demos_per_s:.2f} demos/s"
    if progress.eta_s is not None:
        text += f", about {progress.eta_s:.0f} s left"
    return text


Job = JobRecord | RecordingJob


class JobTable:
    """The live jobs of one server, keyed by job id (which is also the run id)."""

    def __init__(self, engine: Engine, ttl_s: float, max_active: int) -> None:
        self.engine = engine
        self.ttl_s = ttl_s
        self.max_active = max_active
        self._records: dict[str, Job] = {}
        self._lock = threading.Lock()

    def _check_room(self) -> None:
        active = sum(not r.finished.is_set() for r in self._records.values())
        if active >= self.max_active:
            raise TooManyJobs(
                f"{active} jobs are already queued or running (the limit is {self.max_active}); "
                "wait for one with get_test_result or stop one with cancel_test, then try again"
            )

    def submit(self, policy: PolicySource, request: EvalRequest, kind: JobKind, on_finish: FinishFn | None = None) -> JobRecord:
        self.prune()
        with self._lock:
            self._check_room()
            record = JobRecord(kind=kind, engine=self.engine, on_finish=on_finish)
            record.job = self.engine.submit(policy, request, on_progress=record.on_progress)
            self._records[record.id] = record
        threading.Thread(target=self._watch, args=(record,), daemon=True, name=f"roboscribe-job-{record.id}").start()
        return record

    def submit_recording(self, policy: PolicySource, request: EvalRequest, options: RecordOptions) -> RecordingJob:
        """Start a recording on the engine's pool; it returns at once (the recording runs in its own thread)."""
        self.prune()
        with self._lock:
            self._check_room()
            for other in self._records.values():
                if isinstance(other, RecordingJob) and not other.finished.is_set() and other.out == options.out:
                    raise BadRequest(f"job {other.id} is already recording into {options.out}; wait for it or cancel it "
                                     "with cancel_test, or record into another output")
            job = RecordingJob(id=new_run_id(), engine=self.engine, out=options.out, wanted=options.demos)
            job.thread = threading.Thread(target=job.run, args=(policy, request, options), daemon=True,
                                          name=f"roboscribe-record-{job.id}")
            self._records[job.id] = job
        job.thread.start()
        return job

    def _watch(self, record: JobRecord) -> None:
        try:
            record.report = self.engine.wait(record.job, None)
            if record.on_finish is not None and record.report is not None:
                record.submission = record.on_finish(record.report)
        except Exception as exc:  # noqa: BLE001 - reported to whoever asks for the job, with its type
            record.error = f"{type(exc).__name__}: {exc}"
        finally:
            record.mark_finished()

    def get(self, job_id: str) -> Job:
        self.prune()
        with self._lock:
            record = self._records.get(job_id)
        if record is None:
            raise UnknownJob(
                f"no job {job_id!r}: it never existed or its handle expired ({self.ttl_s:g} s after it finished). "
                "A finished run's frames and traces are still available through show_episode(run_id=...) and "
                "get_episode_trace(run_id=...); "
                "otherwise start a new test_policy"
            )
        return record

    def cancel(self, record: Job) -> None:
        record.cancel()

    def cancel_all(self, wait_s: float = 10.0) -> None:
        """Cancel every running job; recordings get up to `wait_s` to close their partial files."""
        with self._lock:
            records = list(self._records.values())
        for record in records:
            if not record.finished.is_set():
                record.cancel()
        for record in records:
            if isinstance(record, RecordingJob):
                record.finished.wait(wait_s)

    def prune(self) -> None:
        """Forget handles that expired; their runs become prunable like any other."""
        now = time.monotonic()
        with self._lock:
            expired = [r for r in self._records.values() if r.finished_at is not None and now - r.finished_at > self.ttl_s]
            for record in expired:
                del self._records[record.id]
        for record in expired:
            record.release()


async def wait_for(record: Job, timeout: float, on_progress: ProgressFn | None = None) -> None:
    """Wait up to `timeout` seconds for the job to finish, calling `on_progress(snapshot)` as it moves."""
    listener = record.listen()
    last: object | None = None

    async def report(progress: object) -> None:
        nonlocal last
        if on_progress is not None and progress != last:
            last = progress
            await on_progress(progress)

    try:
        await report(record.progress())
        deadline = anyio.current_time() + timeout
        while not record.finished.is_set():
            remaining = deadline - anyio.current_time()
            if remaining <= 0:
                return
            item = await anyio.to_thread.run_sync(_next, listener, min(remaining, _POLL_S), abandon_on_cancel=True)
            if item is _FINISHED:
                await report(record.progress())
                return
            if item is not None:
                await report(item)
    finally:
        record.unlisten(listener)


def _next(listener: queue.SimpleQueue, timeout: float) -> object | None:
    """The newest item within `timeout` (progress that piled up is collapsed to the latest), or None."""
    try:
        item = listener.get(timeout=timeout)
    except queue.Empty:
        return None
    while item is not _FINISHED:
        try:
            item = listener.get_nowait()
        except queue.Empty:
            break
    return item


def progress_text(progress: JobProgress, workers: int) -> str:
    """'is queued: 1st in line ...' or 'is running: 3/20 episodes done, ...; now episode 4 at step 240/500 ...'."""
    if progress.state == "queued":
        ahead = progress.place - 1 if progress.place else 0
        when = ("it starts as soon as a worker finishes its current episode" if not ahead
                else f"{ahead} queued job{'s' if ahead > 1 else ''} start{'s' if ahead == 1 else ''} before it")
        busy = "the simulation worker is" if workers == 1 else f"all {workers} simulation workers are"
        return (f"is queued: {busy} busy with other jobs' episodes, and {when}; "
                f"none of its {progress.total} episodes has started")
    text = f"is running: {progress.done}/{progress.total} episodes done, {progress.successes} succeeded"
    if progress.running:
        text += "; now " + ", ".join(episode_line(e) for e in progress.running)
    return text
