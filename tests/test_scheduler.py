"""The fair scheduler as plain bookkeeping: whose episode a free worker runs next, and each queued job's place."""

from __future__ import annotations

import heapq

from roboscribe_mcp.sim.pool import HEAD_START_ROUNDS, FairScheduler


def _take(scheduler: FairScheduler, n: int, affinity: str | None = None) -> list[str]:
    return [scheduler.take(affinity)[0] for _ in range(n)]


def test_jobs_that_arrive_together_take_turns_episode_by_episode() -> None:
    scheduler = FairScheduler(head_start=0)
    scheduler.add("a", range(3))
    scheduler.add("b", range(3))
    assert _take(scheduler, 6) == ["a", "b", "a", "b", "a", "b"]
    assert scheduler.take() is None


def test_a_late_short_job_runs_its_head_start_before_the_long_jobs_queue() -> None:
    scheduler = FairScheduler(head_start=4)
    scheduler.add("long", range(40))
    _take(scheduler, 10)
    scheduler.add("check", range(4))
    assert _take(scheduler, 5) == ["check"] * 4 + ["long"]


def test_a_late_long_job_gets_only_the_head_start_then_takes_turns() -> None:
    scheduler = FairScheduler(head_start=2)
    scheduler.add("first", range(40))
    _take(scheduler, 10)
    scheduler.add("second", range(100))
    assert _take(scheduler, 6) == ["second", "second", "first", "second", "first", "second"]


def test_a_tie_goes_to_the_workers_previous_job_whose_sandbox_is_loaded() -> None:
    scheduler = FairScheduler(head_start=0)
    scheduler.add("a", range(4))
    scheduler.add("b", range(4))
    assert scheduler.take(affinity="b")[0] == "b"
    assert scheduler.take(affinity="b")[0] == "a"  # b is ahead now: fairness beats affinity


def test_queued_jobs_get_places_in_the_order_they_will_start() -> None:
    scheduler = FairScheduler(head_start=1)
    scheduler.add("running", range(10))
    _take(scheduler, 3)
    scheduler.add("next", range(2))
    scheduler.add("after", range(2))
    assert scheduler.places() == {"next": 1, "after": 2}
    assert scheduler.take()[0] == "next"
    assert scheduler.places() == {"after": 1}


def test_a_dropped_job_hands_back_its_queued_episodes() -> None:
    scheduler = FairScheduler(head_start=0)
    scheduler.add("a", [(0, 10), (1, 11), (2, 12)])
    scheduler.take()
    assert scheduler.drop("a") == [(1, 11), (2, 12)]
    assert scheduler.pending("a") == 0 and scheduler.take() is None


def _finish_time(workers: int, jobs: list[tuple[str, float, int]], watched: str) -> float:
    """When `watched` finishes, every episode taking one time unit, jobs (name, arrival, episodes) as given."""
    scheduler = FairScheduler(head_start=HEAD_START_ROUNDS * workers)
    arrivals = sorted(jobs, key=lambda j: j[1])
    free = [(0.0, w) for w in range(workers)]
    last: dict[int, str | None] = {w: None for w in range(workers)}
    left = {name: n for name, _, n in jobs}
    while True:
        now, worker = heapq.heappop(free)
        while arrivals and arrivals[0][1] <= now:
            name, _, n = arrivals.pop(0)
            scheduler.add(name, range(n))
        taken = scheduler.take(last[worker])
        if taken is None:
            heapq.heappush(free, (arrivals[0][1], worker))
            continue
        last[worker] = taken[0]
        left[taken[0]] -= 1
        if taken[0] == watched and left[watched] == 0:
            return now + 1
        heapq.heappush(free, (now + 1, worker))


def test_a_four_episode_check_behind_a_forty_episode_run_finishes_in_under_twice_its_time_alone() -> None:
    alone = _finish_time(2, [("check", 0.0, 4)], "check")
    shared = _finish_time(2, [("run", 0.0, 40), ("check", 0.5, 4)], "check") - 0.5
    assert alone == 2.0
    assert shared / alone < 2.0, (shared, alone)


def test_the_head_start_holds_even_when_the_long_job_has_only_just_begun() -> None:
    scheduler = FairScheduler(head_start=4)
    scheduler.add("long", range(40))
    _take(scheduler, 2)
    scheduler.add("check", range(4))
    assert _take(scheduler, 5) == ["check"] * 4 + ["long"]
