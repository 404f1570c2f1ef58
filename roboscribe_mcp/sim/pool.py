"""The pool of simulation workers, and the fair scheduler that picks which job's episode a free worker runs.

Each worker is a fresh interpreter (`python -m roboscribe_mcp.sim.worker`) with its own warm environments,
served by one dispatch thread here. One-off calls (renders, introspection) go before any episode. Episodes
are shared across jobs fairly: the job that has been served the fewest episodes goes next, so jobs in
flight take turns episode by episode, and a job that arrives late starts only a short head start behind
the others (HEAD_START_ROUNDS rounds of the pool), so a short check is not stuck behind long runs.
"""

from __future__ import annotations

import itertools
import os
import subprocess
import sys
import threading
from collections import deque
from collections.abc import Callable, Hashable, Sequence
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

from roboscribe_mcp.errors import EngineError, WorkerFailed
from roboscribe_mcp.paths import cache_dir
from roboscribe_mcp.sim.sandbox.handle import SandboxLimits

WORKER_START_TIMEOUT_S = 120.0
# A newcomer may go this many rounds of the pool (rounds x workers episodes) ahead of the jobs in flight.
HEAD_START_ROUNDS = 2

# Runs one episode item of a job on a worker; returns what to do once the worker's sandbox is released.
EpisodeRunner = Callable[["WorkerHandle", str, Any], Callable[[], None]]
ProgressFn = Callable[[int, "str | None"], None]


@dataclass
class _Entry:
    job_id: str
    order: int
    served: int
    pending: deque = field(default_factory=deque)
    started: bool = False


class FairScheduler:
    """Which job's episode goes next: plain bookkeeping, no threads, no workers.

    `served` counts the episodes a job has been handed, starting from a virtual value for a job that
    arrives while others run (the least served in flight minus the head start, but not below a job
    still waiting for its first episode). The next episode goes to the least served job with episodes
    left; a tie goes to the worker's previous job (its sandbox is loaded), then to the earlier job.
    """

    def __init__(self, head_start: int) -> None:
        self.head_start = head_start
        self._entries: dict[str, _Entry] = {}
        self._order = itertools.count()

    def add(self, job_id: str, items: Sequence[Any]) -> None:
        entries = self._entries.values()
        # Below zero when the others have just begun: the head start holds however far they have got.
        start = min(e.served for e in entries) - self.head_start if entries else 0
        # Never ahead of a job that is still waiting for its first episode: newcomers keep their arrival order.
        start = max([start] + [e.served for e in entries if not e.started])
        self._entries[job_id] = _Entry(job_id, next(self._order), start, deque(items))

    def take(self, affinity: Hashable | None = None) -> tuple[str, Any] | None:
        """The next (job id, item), or None when no job has episodes left."""
        if not self._entries:
            return None
        low = min(e.served for e in self._entries.values())
        tied = [e for e in self._entries.values() if e.served == low]
        chosen = next((e for e in tied if e.job_id == affinity), tied[0])
        chosen.served += 1
        chosen.started = True
        item = chosen.pending.popleft()
        if not chosen.pending:
            del self._entries[chosen.job_id]
        return chosen.job_id, item

    def drop(self, job_id: str) -> list[Any]:
        """Remove a job; returns the items it still had queued."""
        entry = self._entries.pop(job_id, None)
        return list(entry.pending) if entry is not None else []

    def pending(self, job_id: str) -> int:
        entry = self._entries.get(job_id)
        return len(entry.pending) if entry is not None else 0

    def places(self) -> dict[str, int]:
        """Place in line (1 = next to start) of each job none of whose episodes has been handed out yet."""
        queued = sorted((e for e in self._entries.values() if not e.started), key=lambda e: (e.served, e.order))
        return {e.job_id: place for place, e in enumerate(queued, start=1)}


class WorkerHandle:
    """One worker process, restarted if it dies."""

    def __init__(self, index: int) -> None:
        self.index = index
        self.process: subprocess.Popen | None = None
        self.conn_in: Connection | None = None
        self.conn_out: Connection | None = None
        self.cancel_fd = -1
        self.ready = False
        self.current_job: str | None = None
        self.last_job: str | None = None
        # Jobs whose sandbox this worker may still hold.
        self.loaded: set[str] = set()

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
        self.loaded.clear()

    def request_cancel(self, job_id: str) -> None:
        """Stop the worker's episode of `job_id` at its next step, or at its first if it has not begun."""
        try:
            os.write(self.cancel_fd, job_id.encode() + b"\n")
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

    def call(self, message: dict, on_progress: ProgressFn | None = None) -> dict:
        """Send one request and return its reply; progress messages on the way go to `on_progress`."""
        self.ensure_ready()
        try:
            self.conn_out.send(message)
            reply = self.conn_in.recv()
            while reply.get("op") == "progress":
                if on_progress is not None:
                    on_progress(reply["steps"], reply["phase"])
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
                try:
                    self.process.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    pass  # killed but not yet reaped (a machine this loaded is slow to): nothing of it is used again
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


class WorkerPool:
    """Warm workers, each fed by a dispatch thread: one-off calls first, then episodes in fair order."""

    def __init__(self, workers: int, limits: SandboxLimits, run_episode: EpisodeRunner | None = None) -> None:
        self.size = workers
        self.limits = limits
        self._run_episode = run_episode
        self._handles = [WorkerHandle(i) for i in range(workers)]
        self._scheduler = FairScheduler(head_start=HEAD_START_ROUNDS * workers)
        # Jobs that run their items with a runner of their own (a recording) instead of `run_episode`.
        self._runners: dict[str, EpisodeRunner] = {}
        self._calls: deque[tuple[dict, Future]] = deque()
        self._cond = threading.Condition()
        self._threads: list[threading.Thread] = []
        self._closed = False

    def start(self) -> None:
        """Start the worker processes now (they import robosuite in the background)."""
        with self._cond:
            if self._closed:
                raise EngineError("the engine is closed")
            if self._threads:
                return
            for handle in self._handles:
                handle.start()
                thread = threading.Thread(target=self._dispatch, args=(handle,), daemon=True,
                                          name=f"roboscribe-dispatch-{handle.index}")
                thread.start()
                self._threads.append(thread)

    def worker_pids(self) -> list[int]:
        """The process ids of the running workers (their sandboxes are their descendants)."""
        return [h.process.pid for h in self._handles if h.process is not None and h.process.poll() is None]

    def close(self) -> None:
        """Stop the workers (their sandboxes die with them); calls still waiting fail."""
        with self._cond:
            if self._closed:
                return
            self._closed = True
            waiting, self._calls = list(self._calls), deque()
            self._cond.notify_all()
        for _, future in waiting:
            future.set_exception(EngineError("the engine closed before this request ran"))
        for thread in self._threads:
            thread.join(timeout=10)
        for handle in self._handles:
            handle.stop()

    def __enter__(self) -> WorkerPool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def call(self, message: dict, timeout: float | None = None) -> dict:
        """Run one request on the next free worker, ahead of queued episodes; TimeoutError if `timeout` passes."""
        self.start()
        future: Future = Future()
        with self._cond:
            self._calls.append((message, future))
            self._cond.notify()
        try:
            return future.result(timeout)
        except FutureTimeout:
            raise TimeoutError(f"no worker answered within {timeout:g} s") from None

    def add(self, job_id: str, items: Sequence[Any], runner: EpisodeRunner | None = None) -> None:
        """Queue a job's episode items, run by `runner` (default the pool's `run_episode`); jobs share workers fairly."""
        self.start()
        with self._cond:
            if runner is not None:
                self._runners[job_id] = runner
            self._scheduler.add(job_id, items)
            self._cond.notify_all()

    def drop(self, job_id: str) -> list[Any]:
        """Unqueue a job's episodes that no worker has started; returns them."""
        with self._cond:
            self._cond.notify_all()  # idle workers holding its sandbox can let it go
            self._runners.pop(job_id, None)
            return self._scheduler.drop(job_id)

    def interrupt(self, job_id: str) -> None:
        """Ask the workers running an episode of the job to stop it at its next step."""
        for handle in self._handles:
            if handle.current_job == job_id:
                handle.request_cancel(job_id)

    def places(self) -> dict[str, int]:
        with self._cond:
            return self._scheduler.places()

    def _next(self, handle: WorkerHandle) -> tuple | None:
        with self._cond:
            while not self._closed:
                if self._calls:
                    return ("call", *self._calls.popleft())
                # Sandboxes of jobs with nothing left to hand out are of no more use on this worker.
                stale = [job_id for job_id in handle.loaded if self._scheduler.pending(job_id) == 0]
                if stale:
                    return ("release", stale)
                taken = self._scheduler.take(handle.last_job)
                if taken is not None:
                    handle.last_job = handle.current_job = taken[0]
                    runner = self._runners.get(taken[0], self._run_episode)
                    if not self._scheduler.pending(taken[0]):
                        self._runners.pop(taken[0], None)
                        self._cond.notify_all()  # idle workers holding its sandbox can let it go
                    return ("episode", *taken, runner)
                self._cond.wait()
            return None

    def _dispatch(self, handle: WorkerHandle) -> None:
        while (work := self._next(handle)) is not None:
            if work[0] == "call":
                _, message, future = work
                try:
                    future.set_result(handle.call(message))
                except BaseException as exc:  # noqa: BLE001 - delivered to the waiting caller
                    future.set_exception(exc)
            elif work[0] == "release":
                for job_id in work[1]:
                    self._release(handle, job_id)
            else:
                _, job_id, item, runner = work
                handle.loaded.add(job_id)
                try:
                    deliver = runner(handle, job_id, item)
                finally:
                    handle.current_job = None
                with self._cond:
                    exhausted = self._scheduler.pending(job_id) == 0
                # Let the sandbox go before the last result lands, so a finished evaluation leaves nothing running.
                if exhausted:
                    self._release(handle, job_id)
                deliver()

    def _release(self, handle: WorkerHandle, job_id: str) -> None:
        try:
            handle.call({"op": "end_eval", "eval_id": job_id, "limits": self.limits})
        except WorkerFailed:
            pass
        handle.loaded.discard(job_id)


def _has_fileno(stream) -> bool:
    try:
        stream.fileno()
    except (AttributeError, OSError, ValueError):
        return False
    return True


def _worker_dir() -> Path:
    path = cache_dir() / "worker"
    path.mkdir(parents=True, exist_ok=True)
    return path
