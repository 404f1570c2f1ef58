"""Job handles over the engine's evaluations: progress fan-out, bounded waits, lifetimes and submissions.

The engine calls `on_progress` from its dispatch threads as episodes start, advance and end. Nothing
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

from roboscribe_mcp.models.eval import EvalReport, EvalRequest, PolicySource
from roboscribe_mcp.models.server import JobKind, JobStatus, PolicyReport, Submission
from roboscribe_mcp.sim.engine import Engine, EvalJob, JobProgress, episode_line
from roboscribe_mcp.errors import UnknownJob, TooManyJobs

# A waiting call wakes at least this often, so a thread abandoned by a cancelled call ends soon.
_POLL_S = 1.0
_FINISHED = object()

ProgressFn = Callable[[JobProgress], Awaitable[None]]
# Runs in the job's watcher thread once the report exists (submit_policy writes its file here).
FinishFn = Callable[[EvalReport], Submission]


@dataclass
class JobRecord:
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

    def _publish(self, item: object) -> None:
        with self._lock:
            listeners = list(self._listeners)
        for listener in listeners:
            listener.put(item)

    def on_progress(self, progress: JobProgress) -> None:
        self._publish(progress)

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

    def progress(self) -> JobProgress:
        assert self.job is not None
        return self.engine.progress(self.job)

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


class JobTable:
    """The live jobs of one server, keyed by job id (which is also the run id)."""

    def __init__(self, engine: Engine, ttl_s: float, max_active: int) -> None:
        self.engine = engine
        self.ttl_s = ttl_s
        self.max_active = max_active
        self._records: dict[str, JobRecord] = {}
        self._lock = threading.Lock()

    def submit(self, policy: PolicySource, request: EvalRequest, kind: JobKind, on_finish: FinishFn | None = None) -> JobRecord:
        self.prune()
        with self._lock:
            active = sum(not r.finished.is_set() for r in self._records.values())
            if active >= self.max_active:
                raise TooManyJobs(
                    f"{active} evaluations are already queued or running (the limit is {self.max_active}); "
                    "wait for one with get_test_result or stop one with cancel_test, then try again"
                )
            record = JobRecord(kind=kind, engine=self.engine, on_finish=on_finish)
            record.job = self.engine.submit(policy, request, on_progress=record.on_progress)
            self._records[record.id] = record
        threading.Thread(target=self._watch, args=(record,), daemon=True, name=f"roboscribe-job-{record.id}").start()
        return record

    def _watch(self, record: JobRecord) -> None:
        try:
            record.report = self.engine.wait(record.job, None)
            if record.on_finish is not None and record.report is not None:
                record.submission = record.on_finish(record.report)
        except Exception as exc:  # noqa: BLE001 - reported to whoever asks for the job, with its type
            record.error = f"{type(exc).__name__}: {exc}"
        finally:
            record.finished_at = time.monotonic()
            record.finished.set()
            record._publish(_FINISHED)

    def get(self, job_id: str) -> JobRecord:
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

    def cancel(self, record: JobRecord) -> None:
        self.engine.cancel(record.job)

    def cancel_all(self) -> None:
        with self._lock:
            records = list(self._records.values())
        for record in records:
            if not record.finished.is_set():
                self.engine.cancel(record.job)

    def prune(self) -> None:
        """Forget handles that expired; their runs become prunable like any other."""
        now = time.monotonic()
        with self._lock:
            expired = [r for r in self._records.values() if r.finished_at is not None and now - r.finished_at > self.ttl_s]
            for record in expired:
                del self._records[record.id]
        for record in expired:
            self.engine.release(record.job)


async def wait_for(record: JobRecord, timeout: float, on_progress: ProgressFn | None = None) -> None:
    """Wait up to `timeout` seconds for the job to finish, calling `on_progress(JobProgress)` as it moves."""
    listener = record.listen()
    last: JobProgress | None = None

    async def report(progress: JobProgress) -> None:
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
