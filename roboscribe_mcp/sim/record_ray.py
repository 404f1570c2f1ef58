"""`record --ray`: the same recording with its workers as Ray actors, each writing a shard, merged at the end.

Each actor hosts one simulation worker process (the very `python -m roboscribe_mcp.sim.worker` the local pool
starts, with its policy sandbox) and the shard file its kept demos go to, written by the same `_Writer`. Here, in the
caller's process, attempts are handed to idle actors seed by seed and their outcomes taken in seed order exactly as
the local recording does, so the dataset holds the same demos whatever the number of actors. At the end every actor
sends its shard back (so a cluster needs no shared file system), its env_args are checked against this recording's,
and the demos are copied, in seed order, into the partial file, numbered on from the demos it already holds; the
masks and total are recomputed and the partial file is renamed onto the target as in a local recording.

Demos reach the partial file only at the merge: a recording interrupted before it keeps nothing of this run, and
--resume starts again from the seed after the last merged one.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

from roboscribe_mcp.errors import NextStep, RayNotInstalled, RecordingError
from roboscribe_mcp.models.eval import EvalRequest, PolicySource
from roboscribe_mcp.sim.pool import WorkerHandle
from roboscribe_mcp.sim.record import (RecordOptions, RecordProgress, RecordSummary, _Writer, attempt_plan, cancelled,
                                       env_args, env_kwargs_message, finish_recording, judge, open_partial,
                                       partial_path, run_attempt)
from roboscribe_mcp.sim.registry import get_card
from roboscribe_mcp.sim.runs import new_run_id
from roboscribe_mcp.sim.sandbox.handle import SandboxLimits

_WAIT_S = 0.2


def _ray():
    try:
        import ray
    except ImportError:
        raise RayNotInstalled("--ray needs the ray package, an optional extra of roboscribe-mcp: "
                              "pip install 'roboscribe-mcp[ray]'") from None
    return ray


class ShardRecorder:
    """One Ray actor: a simulation worker process and the shard file its kept demos are written to."""

    def __init__(self, index: int, job_id: str, policy: PolicySource, request: EvalRequest, options: RecordOptions,
                 limits: SandboxLimits) -> None:
        os.environ.setdefault("MUJOCO_GL", "egl")
        self.job_id, self.policy, self.request, self.options, self.limits = job_id, policy, request, options, limits
        self.handle = WorkerHandle(index)
        self.folder = Path(tempfile.mkdtemp(prefix="roboscribe-shard-"))
        self.path = self.folder / f"shard-{index}.hdf5"
        self.writer: _Writer | None = None
        self.card = get_card(request.config.env)
        # attempt() and finish() take turns; interrupt() may run beside attempt() (the actor has two threads).
        self.lock = threading.Lock()

    def env_kwargs(self) -> dict:
        with self.lock:
            return self.handle.call(env_kwargs_message(self.request.config, self.options.spec))["kwargs"]

    def open(self, args: dict) -> None:
        with self.lock:
            self.writer = _Writer(self.path, args, resume=False, verify=self.options.spec.verify)

    def attempt(self, seed: int) -> tuple[int, str | None, tuple[str, str] | None]:
        """(seed, the demo's group in the shard or None, the failure or None)."""
        with self.lock:
            run = run_attempt(self.handle, self.job_id, seed, self.policy, self.request, self.options.spec, self.limits)
            result, failure = judge(run, self.request.config.horizon, self.card)
            group = None
            if failure is None:
                group = self.writer.add_demo(run, result.phases, self.options.spec, self.options.subtasks)
                self.writer.file.flush()
            return seed, group, failure

    def interrupt(self) -> None:
        """Stop the episode in flight at its next step."""
        self.handle.request_cancel(self.job_id)

    def finish(self) -> bytes | None:
        """The shard's bytes (None when it holds no demo); the worker is stopped and the shard folder removed."""
        with self.lock:
            try:
                if self.writer is None:
                    return None
                demos = self.writer.demos
                self.writer.close()
                return self.path.read_bytes() if demos else None
            finally:
                self.handle.stop()
                shutil.rmtree(self.folder, ignore_errors=True)


def record_on_ray(policy: PolicySource, request: EvalRequest, options: RecordOptions,
                  on_progress: Callable[[RecordProgress], None] | None, limits: SandboxLimits,
                  cancel: threading.Event, job_id: str | None = None) -> RecordSummary:
    """`record` with `options.workers` Ray actors on `options.ray` (an address, or "local"); see the module doc."""
    ray = _ray()
    target = Path(options.out).resolve()
    workers = max(1, options.workers or os.cpu_count() or 1)
    job_id = job_id or new_run_id()
    started_here = not ray.is_initialized()
    if started_here:
        local = options.ray == "local"
        try:
            ray.init(address=None if local else options.ray, num_cpus=workers if local else None,
                     include_dashboard=False, logging_level=logging.WARNING, log_to_driver=False)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise RecordingError(f"cannot connect to the Ray cluster at {options.ray!r}: {exc}",
                                 NextStep("check the address (ray status on the head node), or pass --ray local", "")) from exc
    actor_class = ray.remote(num_cpus=1, max_concurrency=2)(ShardRecorder)
    actors = [actor_class.remote(i, job_id, policy, request, options, limits) for i in range(workers)]
    writer = None
    started = time.perf_counter()
    try:
        args = env_args(request.config.env, ray.get(actors[0].env_kwargs.remote()))
        writer = open_partial(target, args, options.resume, options.spec.verify)
        ray.get([a.open.remote(args) for a in actors])
        summary, accepted = _attempts(ray, actors, writer, request, options, on_progress, started, target, cancel)
        shards = ray.get([a.finish.remote() for a in actors])
        _merge(writer, shards, accepted, args, policy.sha256, target)
    except BaseException:
        if writer is not None:
            try:
                writer.close()
            except OSError:
                pass
        raise
    finally:
        for actor in actors:
            ray.kill(actor)
        if started_here:
            ray.shutdown()
    finish_recording(writer, summary, target, options.valid_fraction)
    return summary


def _attempts(ray, actors: list, writer: _Writer, request: EvalRequest, options: RecordOptions, on_progress,
              started: float, target: Path, cancel: threading.Event):
    """Hand seeds to idle actors and take their outcomes in seed order until enough demos are kept or the cap is hit.

    Returns the summary and the accepted outcomes in seed order: (seed, actor index, group or None, failure or None).
    """
    summary = RecordSummary(path=target, kept=0, total_demos=writer.demos, tried=0, seconds=0.0)
    seeds = attempt_plan(writer, options)
    pending = iter(seeds)
    idle = list(range(len(actors)))
    in_flight: dict = {}
    arrived: dict[int, tuple[int, str | None, tuple[str, str] | None]] = {}
    accepted = []
    try:
        for seed in seeds:
            while seed not in arrived:
                if cancel.is_set():
                    raise cancelled(summary, target)
                while idle and (next_seed := next(pending, None)) is not None:
                    index = idle.pop()
                    in_flight[actors[index].attempt.remote(next_seed)] = index
                ready, _ = ray.wait(list(in_flight), num_returns=1, timeout=_WAIT_S)
                for ref in ready:
                    index = in_flight.pop(ref)
                    idle.append(index)
                    done_seed, group, failure = ray.get(ref)
                    arrived[done_seed] = (index, group, failure)
            index, group, failure = arrived.pop(seed)
            accepted.append((seed, index, group, failure))
            summary.count(seed, failure)
            progress = summary.progress(options.demos, started)
            if on_progress is not None:
                on_progress(progress)
            if summary.total_demos >= options.demos:
                break
    finally:
        for index in in_flight.values():
            actors[index].interrupt.remote()
    return summary, accepted


def _merge(writer: _Writer, shards: list[bytes | None], accepted: list, args: dict, policy_sha256: str,
           target: Path) -> None:
    """Copy the accepted demos from the shards into the partial file in seed order, after checking their env_args."""
    import h5py

    folder = Path(tempfile.mkdtemp(prefix=".shards-", dir=partial_path(target).parent))
    try:
        files = {}
        for index, data in enumerate(shards):
            if data is None:
                continue
            path = folder / f"shard-{index}.hdf5"
            path.write_bytes(data)
            files[index] = h5py.File(path, "r")
            found = files[index]["data"].attrs["env_args"]
            if json.loads(found) != args:
                raise RecordingError(f"shard {index} was recorded with other env_args than this recording "
                                     f"({found[:200]}); the cluster's nodes run different robosuite setups",
                                     NextStep("install the same roboscribe-mcp and robosuite on every node", ""))
        for seed, index, group, failure in accepted:
            if group is not None:
                writer.copy_demo(files[index]["data"][group])
            writer.note_seed(seed, failure, policy_sha256)
        for f in files.values():
            f.close()
    finally:
        shutil.rmtree(folder, ignore_errors=True)

