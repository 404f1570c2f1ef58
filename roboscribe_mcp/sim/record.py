"""`roboscribe-mcp record`: a working policy's episodes as a robomimic (and MimicGen) HDF5 dataset.

Caller side: it runs in the CLI's process and never imports MuJoCo. Episodes run on the same worker pool and in the
same policy sandbox as test_policy; a worker collects each episode's arrays as it runs (with cameras, from a replay
of a kept one), replays a kept one from its saved initial state to check its states unless `verify` is "none", and
sends back the arrays (sim/worker/recording.py). Here they are ordered by seed (so the dataset does not
depend on the number of workers) and written to `.partial-<name>` beside the target, flushed after every demo, and
renamed onto the target at the end: an interrupted, crashed or failed recording never leaves a file under the target
name, and `resume` continues from the partial file (or appends to a finished one) once its env_args match.
"""

from __future__ import annotations

import errno
import json
import os
import queue
import shutil
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from roboscribe_mcp import __version__
from roboscribe_mcp.errors import (BadRequest, NextStep, NothingRecorded, RecordingCancelled, RecordingExists,
                                   RecordingWriteFailed, ResumeMismatch, WorkerFailed)
from roboscribe_mcp.models.eval import EpisodeResult, EvalRequest, PhaseSpan, PolicySource
from roboscribe_mcp.sim import report as reports
from roboscribe_mcp.sim.pool import WorkerHandle, WorkerPool
from roboscribe_mcp.sim.registry import get_card
from roboscribe_mcp.sim.runs import new_run_id
from roboscribe_mcp.sim.sandbox.handle import SandboxLimits
from roboscribe_mcp.sim.worker.episode import EpisodeRun, EpisodeTask
from roboscribe_mcp.sim.worker.recording import STATE_TOLERANCE, RecordSpec

COMPRESSION = dict(chunks=True, compression="gzip", compression_opts=4)
# Room kept free beyond a demo's uncompressed size (HDF5 metadata, the masks, the file system's own needs).
DISK_MARGIN = 8 * 1024**2
# The recording's own bookkeeping on `data` (robomimic ignores it): what --resume continues from.
STATE_ATTR = "roboscribe_record"
# How a file's demos were verified (data attribute "verify"), by RecordSpec.verify.
VERIFY_MODES = {"all": "every demo replayed from its initial state, its states compared (max abs <= {tol:g})",
                "none": "not verified: no demo was replayed"}
# How often a recording waiting for its next episode checks whether it was cancelled.
_CANCEL_POLL_S = 0.2


@dataclass(frozen=True)
class RecordOptions:
    """How many demos, where to, and how: everything of `record` but the policy and the env."""

    out: Path
    demos: int = 100
    max_attempts: int | None = None  # attempts this run may make; default 3 per demo wanted plus 10
    seed_start: int = 0
    spec: RecordSpec = field(default_factory=RecordSpec)
    workers: int | None = None
    resume: bool = False
    valid_fraction: float = 0.1
    subtasks: list[tuple[str, str]] | None = None  # (signal name, the phase whose start ends that subtask)
    ray: str | None = None  # a Ray cluster's address, or "local" for a Ray instance started here (sim/record_ray.py)


@dataclass(frozen=True)
class RecordProgress:
    kept: int
    wanted: int
    tried: int
    seconds: float
    demos_per_s: float
    eta_s: float | None


@dataclass
class RecordSummary:
    """What a recording did: the file, demos kept and tried, and why each failure failed."""

    path: Path
    kept: int
    total_demos: int
    tried: int
    seconds: float
    failures: dict[str, list[tuple[int, str]]] = field(default_factory=dict)

    def count(self, seed: int, failure: tuple[str, str] | None) -> None:
        """One more attempt: a kept demo, or a failure of its diagnosis class."""
        if failure is None:
            self.kept += 1
            self.total_demos += 1
        else:
            self.failures.setdefault(failure[0], []).append((seed, failure[1]))
        self.tried += 1

    def progress(self, wanted: int, started: float) -> RecordProgress:
        self.seconds = time.perf_counter() - started
        rate = self.kept / self.seconds if self.seconds > 0 else 0.0
        left = wanted - self.total_demos
        return RecordProgress(self.total_demos, wanted, self.tried, self.seconds, rate, left / rate if rate > 0 else None)

    def failure_lines(self) -> list[str]:
        lines = []
        for cls, items in sorted(self.failures.items(), key=lambda kv: -len(kv[1])):
            seeds = ", ".join(str(s) for s, _ in items[:8]) + (" ..." if len(items) > 8 else "")
            lines.append(f"{cls}: {len(items)} (seeds {seeds}); e.g. {items[0][1][:160]}")
        return lines


def _nbytes(value) -> int:
    if isinstance(value, dict):
        return sum(_nbytes(v) for v in value.values())
    return value.nbytes if isinstance(value, np.ndarray) else len(value) if isinstance(value, str) else 0


def partial_path(out: Path) -> Path:
    """Where a recording into `out` is written until it is finished."""
    return out.with_name(f".partial-{out.name}")


def parse_subtasks(text: str | None) -> list[tuple[str, str]] | None:
    """'grasp:lift,place:release' -> [("grasp", "lift"), ("place", "release")]."""
    if not text:
        return None
    pairs = []
    for part in text.split(","):
        name, sep, phase = part.strip().partition(":")
        if not sep or not name or not phase:
            raise BadRequest(f"subtasks (--subtasks) takes SIGNAL:PHASE pairs separated by commas, e.g. 'grasp:lift,place:release'; "
                             f"got {part.strip()!r}")
        pairs.append((name, phase))
    return pairs


def subtask_signals(spans: list[PhaseSpan], steps: int, subtasks: list[tuple[str, str]] | None) -> dict[str, np.ndarray]:
    """MimicGen's subtask_term_signals from the phase timeline: 0 until the subtask is over, 1 from then on.

    With `subtasks`, signal NAME turns 1 where PHASE first begins; by default each phase (but the last) gives a
    signal of its own name, turning 1 where that phase is first left.
    """
    named = [s for s in spans if s.name != "-"]
    ends: dict[str, int | None] = {}
    if subtasks:
        for name, phase in subtasks:
            ends[name] = next((s.start for s in named if s.name == phase), None)
    else:
        for span in named:
            if span.name not in ends and span.end < steps:
                ends[span.name] = span.end
    signals = {}
    for name, end in ends.items():
        signal = np.zeros(steps, dtype=np.int64)
        if end is not None:
            signal[end:] = 1
        signals[name] = signal
    return signals


def env_args(env_name: str, kwargs: dict) -> dict:
    """robomimic's env_args: the env's name, type 1 (robosuite), and the robosuite.make keyword arguments."""
    return {"env_name": env_name, "type": 1, "env_kwargs": {k: v for k, v in kwargs.items() if k != "env_name"}}


def _check_resumable(path: Path, args: dict, target: Path) -> None:
    """Refuse to resume `path` (the partial file or the finished target) unless it was recorded with `args`."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            found = json.loads(f["data"].attrs["env_args"])
    except (OSError, KeyError, ValueError) as exc:
        raise ResumeMismatch(f"cannot resume {target}: {path} is not a readable recording ({exc})",
                             NextStep("delete it or record into another -o file", "")) from None
    problem = _mismatch(found, args)
    if problem:
        raise ResumeMismatch(f"cannot resume {target}: {problem}", NextStep("record into another -o file", ""))


def _mismatch(found: dict, wanted: dict) -> str | None:
    if found == wanted:
        return None
    if found.get("env_name") != wanted.get("env_name"):
        return f"it holds {found.get('env_name')} demos and this recording is of {wanted.get('env_name')}"
    a, b = found.get("env_kwargs", {}), wanted.get("env_kwargs", {})
    keys = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
    return f"its env_kwargs differ in {', '.join(keys)} (file: {', '.join(repr(a.get(k))[:60] for k in keys)})"


class _Writer:
    """The partial HDF5 file: demos appended in seed order, bookkeeping flushed after each seed."""

    def __init__(self, path: Path, args: dict, resume: bool, verify: str = "all") -> None:
        import h5py

        self.path = path
        self.file = h5py.File(path, "a" if resume else "w-")
        data = self.file.require_group("data")
        data.attrs["env_args"] = json.dumps(args)
        # A demo is complete once its num_samples is set (written last): a crash mid-demo leaves one to drop.
        for name in [n for n in data if "num_samples" not in data[n].attrs]:
            del data[name]
        self.data = data
        mode = VERIFY_MODES[verify].format(tol=STATE_TOLERANCE)
        before = data.attrs.get("verify")
        if before is not None and before != mode:
            mode = "mixed: each demo's attribute verified says whether it was replayed"
        data.attrs["verify"] = mode
        self.state = json.loads(data.attrs.get(STATE_ATTR, "{}")) or {"tried": 0, "next_seed": None, "failures": {}}

    @property
    def demos(self) -> int:
        return sum(1 for n in self.data if n.startswith("demo_"))

    def check_room(self, rec: dict) -> None:
        """Refuse a demo the disk may not hold: HDF5 can crash the process when a write fails mid-flush."""
        need = DISK_MARGIN + sum(_nbytes(v) for v in rec.values())
        free = shutil.disk_usage(self.path.parent).free
        if free < need:
            raise OSError(errno.ENOSPC, f"{free / 1e6:.1f} MB free, and the next demo needs up to {need / 1e6:.1f} MB "
                                        "before compression")

    def add_demo(self, run: EpisodeRun, phases: list[PhaseSpan], spec: RecordSpec,
                 subtasks: list[tuple[str, str]] | None) -> str:
        rec = run.recording
        self.check_room(rec)
        actions = run.trace.actions
        steps = len(actions)
        demo = f"demo_{self.demos}"
        group = self.data.create_group(demo)

        def put(parent, name: str, value: np.ndarray) -> None:
            parent.create_dataset(name, data=value, **COMPRESSION)

        put(group, "states", rec["states"])
        put(group, "actions", actions)
        put(group, "rewards", rec["rewards"])
        put(group, "dones", rec["dones"])
        for part in ("obs", "next_obs"):
            sub = group.create_group(part)
            for key, value in rec[part].items():
                put(sub, key, value)
        info = group.create_group("datagen_info")
        for key, value in rec["datagen_info"].items():
            if isinstance(value, dict):
                sub = info.create_group(key)
                for name, array in value.items():
                    put(sub, name, array)
            else:
                put(info, key, value)
        signals = info.create_group("subtask_term_signals")
        for name, signal in subtask_signals(phases, steps, subtasks).items():
            put(signals, name, signal)
        group.attrs["model_file"] = rec["model_file"]
        group.attrs["seed"] = run.result.seed
        group.attrs["success"] = bool(run.result.success)
        group.attrs["phases"] = json.dumps([[p.name, p.start, p.end] for p in phases])
        group.attrs["action_noise"] = json.dumps({"kind": spec.noise.kind, "scale": spec.noise.scale,
                                                  "entries": list(spec.noise.entries) if spec.noise.entries is not None else "all but the gripper",
                                                  "seeded_by": "the demo's seed"})
        group.attrs["verified"] = bool(rec["verified"])
        if rec["verified"]:
            group.attrs["replay_max_state_error"] = rec["max_state_error"]
        group.attrs["num_samples"] = steps
        return demo

    def copy_demo(self, source) -> None:
        """Append a finished demo group of another recording (a Ray shard), datasets and attributes as they are."""
        name = f"demo_{self.demos}"
        self.file.copy(source, self.data, name=name)

    def note_seed(self, seed: int, failure: tuple[str, str] | None, policy_sha256: str) -> None:
        state = self.state
        state.update(tried=state["tried"] + 1, next_seed=seed + 1, policy_sha256=policy_sha256, version=__version__)
        if failure is not None:
            state["failures"][failure[0]] = state["failures"].get(failure[0], 0) + 1
        self.data.attrs[STATE_ATTR] = json.dumps(state)
        self.file.flush()

    def finish(self, valid_fraction: float) -> None:
        """Write `total` and the train/valid filter keys over every demo (deterministic) and close."""
        names = sorted((n for n in self.data if n.startswith("demo_")), key=lambda n: int(n.split("_")[1]))
        self.data.attrs["total"] = sum(int(self.data[n].attrs["num_samples"]) for n in names)
        order = np.random.default_rng(0).permutation(len(names))
        n_valid = 0
        if valid_fraction > 0 and len(names) > 1:
            n_valid = min(len(names) - 1, max(1, int(round(valid_fraction * len(names)))))
        valid = sorted(names[i] for i in order[:n_valid])
        train = [n for n in names if n not in set(valid)]
        if "mask" in self.file:
            del self.file["mask"]
        mask = self.file.create_group("mask")
        mask.create_dataset("train", data=np.array(train, dtype="S"))
        mask.create_dataset("valid", data=np.array(valid, dtype="S"))
        self.close()

    def close(self) -> None:
        if self.file.id.valid:
            self.file.flush()
            self.file.close()


def check_target(out: Path, resume: bool) -> None:
    """Refuse to start over a finished or interrupted recording unless resuming it (RecordingExists)."""
    target = Path(out).resolve()
    if resume:
        return
    for path, what in ((partial_path(target), "an interrupted recording into it"), (target, "the output file")):
        if path.exists():
            raise RecordingExists(f"{what} exists at {path}",
                                  NextStep("resume_recording", "to continue it, or choose another output file (or delete it)"))


def check_recordable(request: EvalRequest) -> None:
    """Refuse a two-arm task: the recorded replay and the dataset's eef poses are built for one arm so far."""
    if request.config.configuration is not None:
        raise BadRequest(f"recording is built for single-arm tasks so far, and {request.config.env} is a two-arm task; "
                         "test_policy runs it", NextStep("list_envs", "for the single-arm tasks to record"))


def record(policy: PolicySource, request: EvalRequest, options: RecordOptions,
           on_progress: Callable[[RecordProgress], None] | None = None, limits: SandboxLimits | None = None,
           pool: WorkerPool | None = None, cancel: threading.Event | None = None, job_id: str | None = None) -> RecordSummary:
    """Record `options.demos` demos of `policy` in `request.config`'s env into `options.out` (see the module doc).

    With `pool` (a server's warm workers) its episodes share that pool fairly with other jobs and the pool stays
    open; without, a pool of `options.workers` is started and closed. Setting `cancel` stops it like Ctrl-C.
    Raises RecordingExists, ResumeMismatch, RecordingCancelled, or NothingRecorded when every attempt up to the
    cap failed.
    """
    target = Path(options.out).resolve()
    partial = partial_path(target)
    check_target(target, options.resume)
    cfg, spec = request.config, options.spec
    limits = limits or SandboxLimits()
    results: queue.Queue[EpisodeRun] = queue.Queue()
    job_id = job_id or new_run_id()

    if options.ray:
        from roboscribe_mcp.sim.record_ray import record_on_ray

        return record_on_ray(policy, request, options, on_progress, limits, cancel or threading.Event(), job_id)

    def run_one(handle: WorkerHandle, _job: str, item: tuple[int, int]) -> Callable[[], None]:
        run = run_attempt(handle, job_id, item[1], policy, request, spec, limits, index=item[0])
        return lambda: results.put(run)

    os.environ.setdefault("MUJOCO_GL", "egl")
    own_pool = pool is None
    if pool is None:
        pool = WorkerPool(max(1, options.workers or os.cpu_count() or 1), limits)
    else:
        limits = pool.limits
    cancel = cancel or threading.Event()
    writer = None
    started = time.perf_counter()
    try:
        args = env_args(cfg.env, pool.call(env_kwargs_message(cfg, spec))["kwargs"])
        writer = open_partial(target, args, options.resume, spec.verify)
        summary = _collect(writer, pool, run_one, results, job_id, policy, request, options, on_progress, started,
                           target, cancel)
    except BaseException as exc:
        # Ctrl-C, a crash, a full disk: stop the episodes in flight; the partial file stays for --resume.
        pool.drop(job_id)
        pool.interrupt(job_id)
        if writer is not None:
            try:
                writer.close()
            except OSError:
                pass  # the disk that just failed may fail the close too
        if own_pool:
            pool.close()
        if isinstance(exc, OSError):
            raise RecordingWriteFailed(
                f"could not write {partial} ({exc}); {target} was not written or changed. The demos flushed before "
                "the failure stay in the partial file", NextStep("free_space_resume", "")
            ) from exc
        raise
    if own_pool:
        pool.close()
    finish_recording(writer, summary, target, options.valid_fraction)
    return summary


def run_attempt(handle: WorkerHandle, job_id: str, seed: int, policy: PolicySource, request: EvalRequest,
                spec: RecordSpec, limits: SandboxLimits, index: int = 0) -> EpisodeRun:
    """One recorded attempt on a worker: the episode and, if kept, its verified replay (a crash is a failed run)."""
    task = EpisodeTask(eval_id=job_id, index=index, seed=seed, config=request.config, code=policy.code,
                       filename=policy.filename, success_hold=request.success_hold,
                       step_timeout_s=request.step_timeout_s, import_timeout_s=request.import_timeout_s,
                       episode_timeout_s=request.episode_timeout_s, limits=limits, record=spec)
    try:
        return handle.call({"op": "episode", "task": task})["run"]
    except WorkerFailed as exc:
        return EpisodeRun(EpisodeResult(index=index, seed=seed, success=False, outcome="crash", steps=0,
                                        error=f"{exc}: the simulator itself crashed on this episode"))


def judge(run: EpisodeRun, horizon: int, card) -> tuple[EpisodeResult, tuple[str, str] | None]:
    """The annotated result of an attempt and, unless it is kept, its failure (diagnosis class, evidence)."""
    result = reports.annotate_episode(run.result, run.trace, horizon, card)
    rec = run.recording
    if rec is None:
        return result, (result.failure_class or result.outcome, result.evidence or result.error or result.outcome)
    if rec["verified"] and rec["max_state_error"] > STATE_TOLERANCE:
        return result, ("replay_mismatch", f"replaying its actions strayed {rec['max_state_error']:.2g} from its states")
    return result, None


def env_kwargs_message(cfg, spec: RecordSpec) -> dict:
    """The worker request for the robosuite.make keyword arguments of a recording's env."""
    return {"op": "env_kwargs", "args": dict(cfg=cfg, cameras=spec.cameras, size=spec.size, depth=spec.depth)}


def open_partial(target: Path, args: dict, resume: bool, verify: str = "all") -> _Writer:
    """The partial file of a recording into `target`: new, or (resuming) the partial or finished file once its env_args match."""
    partial = partial_path(target)
    source = partial if partial.exists() else target if target.exists() else None
    if resume and source is not None:
        _check_resumable(source, args, target)
        if source == target:
            shutil.copyfile(target, partial)
    return _Writer(partial, args, resume and source is not None, verify)


def attempt_plan(writer: _Writer, options: RecordOptions) -> list[int]:
    """The seeds this run may try: from the resumed file's next seed (or seed_start), up to the attempt cap."""
    have, wanted = writer.demos, options.demos
    if have >= wanted:
        return []
    cap = options.max_attempts if options.max_attempts is not None else 3 * max(0, wanted - have) + 10
    first = writer.state["next_seed"] if options.resume and writer.state["next_seed"] is not None else options.seed_start
    return list(range(first, first + cap))


def cancelled(summary: RecordSummary, target: Path) -> RecordingCancelled:
    return RecordingCancelled(
        f"the recording was cancelled after {summary.tried} attempts ({summary.kept} demos kept); "
        f"{target} was not written or changed, and the demos so far are in {partial_path(target)}",
        NextStep("resume_recording", "to continue it"))


def finish_recording(writer: _Writer, summary: RecordSummary, target: Path, valid_fraction: float) -> None:
    """Masks and total written, then the partial file renamed onto the target; NothingRecorded when it holds no demo."""
    partial = partial_path(target)
    if summary.total_demos == 0:
        writer.close()
        partial.unlink()
        attempts = f"{summary.tried} attempt{'s' if summary.tried != 1 else ''}"
        raise NothingRecorded(f"no demo recorded: all {attempts} (the cap) failed, so no file was written. Why: "
                              + "; ".join(summary.failure_lines()))
    try:
        writer.finish(valid_fraction)
    except OSError as exc:
        raise RecordingWriteFailed(f"could not finish {partial} ({exc}); {target} was not written or changed",
                                   NextStep("free_space_resume", "")) from exc
    os.replace(partial, target)


def _collect(writer: _Writer, pool: WorkerPool, run_one, results: queue.Queue, job_id: str, policy: PolicySource,
             request: EvalRequest, options: RecordOptions, on_progress, started: float, target: Path,
             cancel: threading.Event) -> RecordSummary:
    """Run attempts until the file holds `options.demos` demos or the attempt cap is reached."""
    cfg = request.config
    card = get_card(cfg.env)
    wanted = options.demos
    summary = RecordSummary(path=target, kept=0, total_demos=writer.demos, tried=0, seconds=0.0)
    seeds = attempt_plan(writer, options)
    if not seeds:
        return summary
    pool.add(job_id, list(enumerate(seeds)), runner=run_one)
    arrived: dict[int, EpisodeRun] = {}
    for seed in seeds:
        while seed not in arrived:
            if cancel.is_set():
                raise cancelled(summary, target)
            try:
                run = results.get(timeout=_CANCEL_POLL_S)
            except queue.Empty:
                continue
            arrived[run.result.seed] = run
        run = arrived.pop(seed)
        result, failure = judge(run, cfg.horizon, card)
        if failure is None:
            writer.add_demo(run, result.phases, options.spec, options.subtasks)
        summary.count(seed, failure)
        writer.note_seed(seed, failure, policy.sha256)
        progress = summary.progress(wanted, started)
        if on_progress is not None:
            on_progress(progress)
        if summary.total_demos >= wanted:
            break
    pool.drop(job_id)
    pool.interrupt(job_id)
    return summary
