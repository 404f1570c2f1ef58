"""Job handles without a simulator: what a queued or running job says, and when a handle lets its run go."""

from __future__ import annotations

import time
from types import SimpleNamespace

from roboscribe_mcp.models.eval import EpisodeProgress
from roboscribe_mcp.server.jobs import JobRecord, JobTable
from roboscribe_mcp.sim.engine import JobProgress


class _StubEngine:
    workers = 2

    def __init__(self, progress: JobProgress | None = None) -> None:
        self._progress = progress
        self.released: list[str] = []

    def progress(self, job) -> JobProgress:
        return self._progress

    def release(self, job) -> None:
        self.released.append(job.id)


def _record(engine: _StubEngine, job_id: str = "20261215-120000-abcdef") -> JobRecord:
    record = JobRecord(kind="test", engine=engine)
    record.job = SimpleNamespace(id=job_id)
    return record


def test_a_queued_job_says_it_is_queued_and_its_place_in_line() -> None:
    status = _record(_StubEngine(JobProgress("queued", 2, 0, 4, 0))).status(ttl_s=60)
    assert status.status == "queued" and status.queue_place == 2 and status.running_episodes == []
    assert status.message.startswith(
        "job 20261215-120000-abcdef is queued: all 2 simulation workers are busy with other jobs' episodes, "
        "and 1 queued job starts before it; none of its 4 episodes has started."
    )


def test_a_running_job_shows_the_steps_and_phase_of_its_running_episodes() -> None:
    running = (EpisodeProgress(index=3, seed=3, steps=240, horizon=500, phase="lift"),)
    status = _record(_StubEngine(JobProgress("running", None, 3, 20, 2, running))).status(ttl_s=60)
    assert status.status == "running" and status.queue_place is None
    assert status.running_episodes[0].steps == 240
    assert ("is running: 3/20 episodes done, 2 succeeded; now episode 3 at step 240/500 in phase 'lift'. "
            "Call get_test_result(job_id=") in status.message


def test_an_expired_handle_lets_its_run_be_pruned_and_a_live_one_does_not() -> None:
    engine = _StubEngine()
    table = JobTable(engine, ttl_s=60, max_active=4)
    expired, live = _record(engine, "expired"), _record(engine, "live")
    expired.finished_at = time.monotonic() - 61
    live.finished_at = time.monotonic() - 1
    table._records = {"expired": expired, "live": live}
    table.prune()
    assert engine.released == ["expired"] and list(table._records) == ["live"]
