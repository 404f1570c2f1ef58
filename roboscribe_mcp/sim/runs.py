"""Stored evaluation runs: run ids, run folders, the package's one atomic file writer, and bounded storage.

A run folder holds `report.json`, `policy.py`, `traces.npz` and the frames and videos rendered from it.
The store keeps the folder under a size cap and an age cap, pruning oldest first each time a run is
written; a run the caller names as live (an evaluation in flight, a job handle still held) is never
pruned, nor is one written within the last hour (another server process sharing the folder may still
hold a handle to it).
"""

from __future__ import annotations

import os
import re
import secrets
import shutil
import tempfile
import time
from collections.abc import Callable, Collection, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import BinaryIO

import numpy as np

from roboscribe_mcp.errors import UnknownEpisode, UnknownRun
from roboscribe_mcp.models.eval import EvalReport
from roboscribe_mcp.sim.trace import Trace

DEFAULT_MAX_BYTES = 2 * 1024**3
DEFAULT_MAX_AGE_S = 14 * 86400.0
# Runs written this recently are kept whatever the caps say: a job handle lives an hour by default.
RECENT_S = 3600.0
_RUN_ID_RE = re.compile(r"^[A-Za-z0-9-]{1,64}$")


@contextmanager
def atomic_target(path: Path, replace: bool = True) -> Iterator[Path]:
    """A temporary path beside `path` to write into, moved onto `path` only if the block succeeds.

    The temporary name keeps the suffix, so writers that pick a format by extension (imageio) still work.
    With `replace=False` an existing `path` is kept and FileExistsError raised: of two writers racing
    for one new name, exactly one wins.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".partial-{path.stem}.", suffix=path.suffix)
    os.close(fd)
    try:
        yield Path(tmp)
        with open(tmp, "rb") as handle:
            os.fsync(handle.fileno())
        if replace:
            os.replace(tmp, path)
        else:
            os.link(tmp, path)  # fails if the target exists, unlike rename
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_atomic(path: Path, data: bytes | str | Callable[[BinaryIO], None], replace: bool = True) -> None:
    """Write `data` (bytes, UTF-8 text, or a function writing to a binary file) so readers never see half of it."""
    with atomic_target(path, replace) as tmp, open(tmp, "wb") as handle:
        if callable(data):
            data(handle)
        else:
            handle.write(data.encode("utf-8") if isinstance(data, str) else data)


def new_run_id() -> str:
    """A run id that sorts by creation time: '20261213-101500-a1b2c3'."""
    return f"{datetime.now(timezone.utc):%Y%m%d-%H%M%S}-{secrets.token_hex(3)}"


@dataclass(frozen=True)
class StoredRun:
    """A run folder as the pruner sees it."""

    run_id: str
    path: Path
    bytes: int
    written: float


def prune_order(runs: list[StoredRun], keep: Collection[str], max_bytes: int, max_age_s: float, now: float) -> list[str]:
    """The run ids to delete: those older than `max_age_s`, then the oldest until the rest fit in `max_bytes`.

    Runs in `keep` and runs written within RECENT_S are never chosen (they still count towards the size).
    """
    removable = [r for r in runs if r.run_id not in keep and now - r.written > RECENT_S]
    removable.sort(key=lambda r: (r.written, r.run_id))
    chosen = [r for r in removable if now - r.written > max_age_s]
    total = sum(r.bytes for r in runs) - sum(r.bytes for r in chosen)
    for run in removable:
        if total <= max_bytes:
            break
        if run not in chosen:
            chosen.append(run)
            total -= run.bytes
    return [r.run_id for r in chosen]


class RunStore:
    """The runs folder: where each run's report, policy and traces are written and read back."""

    def __init__(self, root: Path, max_bytes: int = DEFAULT_MAX_BYTES, max_age_s: float = DEFAULT_MAX_AGE_S) -> None:
        self.root = Path(root).resolve()
        self.max_bytes = max_bytes
        self.max_age_s = max_age_s

    def folder(self, run_id: str) -> Path:
        """The folder of a run id (which need not exist yet); refuses anything that is not a run id."""
        if not _RUN_ID_RE.fullmatch(run_id or ""):
            raise UnknownRun(f"{run_id!r} is not a run id; run ids look like '20261213-101500-a1b2c3'.")
        return self.root / run_id

    def stored(self, run_id: str) -> Path:
        """The folder of a stored run."""
        path = self.folder(run_id)
        if not (path / "report.json").is_file():
            raise UnknownRun(f"no run {run_id!r} is stored (never run here, or pruned after {self.max_age_s / 86400:g} days).")
        return path

    def frames_path(self, run_id: str, episode: int, default_view: bool = True) -> Path:
        """The default key-frame sheet, or the sheet of a chosen view (steps, camera, focus)."""
        return self.folder(run_id) / f"episode_{episode}_{'frames' if default_view else 'view'}.png"

    def video_path(self, run_id: str, episode: int) -> Path:
        return self.folder(run_id) / f"{run_id}_episode_{episode}.mp4"

    def policy_path(self, run_id: str) -> Path:
        return self.folder(run_id) / "policy.py"

    # writing
    def save(self, report: EvalReport, code: str, traces: dict[int, Trace], init_states: dict[int, np.ndarray]) -> None:
        """Write a finished run: traces and policy first, the report last (its presence marks a complete run)."""
        folder = self.folder(report.run_id)
        arrays: dict[str, np.ndarray] = {}
        for index, trace in traces.items():
            arrays.update(trace.to_arrays(f"ep{index}/"))
        for index, state in init_states.items():
            arrays[f"ep{index}/init_state"] = state
        write_atomic(folder / "traces.npz", lambda handle: np.savez_compressed(handle, **arrays))
        write_atomic(folder / "policy.py", code)
        self.save_report(report)

    def save_report(self, report: EvalReport) -> None:
        write_atomic(self.folder(report.run_id) / "report.json", report.model_dump_json(indent=1))

    # reading
    def load_report(self, run_id: str) -> EvalReport:
        return EvalReport.model_validate_json((self.stored(run_id) / "report.json").read_text(encoding="utf-8"))

    def load_episode(self, run_id: str, episode: int) -> tuple[EvalReport, Trace]:
        """A stored episode's report and trace; refuses episodes that ran no simulation step."""
        report = self.load_report(run_id)
        if not 0 <= episode < len(report.episodes):
            raise UnknownEpisode(f"run {run_id} has episodes 0-{len(report.episodes) - 1}; episode {episode} does not exist")
        prefix = f"ep{episode}/"
        with np.load(self.stored(run_id) / "traces.npz", allow_pickle=False) as arrays:
            found = {k: arrays[k] for k in arrays.files if k.startswith(prefix)}
        if f"{prefix}actions" not in found:
            result = report.episodes[episode]
            raise UnknownEpisode(f"episode {episode} of run {run_id} ran no simulation steps ({result.outcome}: {result.error}); "
                                 "nothing was recorded (no frames, no trace): fix that error first")
        return report, Trace.from_arrays(found, prefix)

    # bounding
    def runs(self) -> list[StoredRun]:
        """Every run folder with its size and last write time."""
        if not self.root.is_dir():
            return []
        out = []
        for entry in os.scandir(self.root):
            if not entry.is_dir(follow_symlinks=False) or not _RUN_ID_RE.fullmatch(entry.name):
                continue
            size, written = 0, entry.stat(follow_symlinks=False).st_mtime
            try:
                for item in os.scandir(entry.path):
                    stat = item.stat(follow_symlinks=False)
                    size += stat.st_size
                    written = max(written, stat.st_mtime)
            except FileNotFoundError:
                continue  # pruned by another process meanwhile
            out.append(StoredRun(entry.name, Path(entry.path), size, written))
        return out

    def prune(self, keep: Collection[str] = ()) -> list[str]:
        """Delete runs past the age cap, then the oldest beyond the size cap; never those in `keep`."""
        doomed = prune_order(self.runs(), keep, self.max_bytes, self.max_age_s, time.time())
        for run_id in doomed:
            shutil.rmtree(self.root / run_id, ignore_errors=True)
        return doomed
