"""The run store without a simulator: run ids, atomic writes, loading, and pruning by size and age."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest

from roboscribe_mcp.errors import UnknownEpisode, UnknownRun
from roboscribe_mcp.models import EnvConfig
from roboscribe_mcp.models.eval import EpisodeResult, EvalReport
from roboscribe_mcp.sim.runs import RECENT_S, RunStore, StoredRun, new_run_id, prune_order, write_atomic
from roboscribe_mcp.sim.trace import Trace

DAY = 86400.0
MB = 1024**2


def _report(run_id: str, steps: int = 3) -> EvalReport:
    episode = EpisodeResult(index=0, seed=0, success=False, outcome="horizon", steps=steps)
    return EvalReport(run_id=run_id, config=EnvConfig(env="Lift"), policy_sha256="0" * 64, policy_filename="p.py",
                      seeds=[0], requested=1, succeeded=0, failed=1, success_rate=0.0, wilson_low=0.0,
                      wilson_high=0.8, mean_steps_to_success=None, outcomes={"horizon": 1}, episodes=[episode])


def _trace(steps: int) -> Trace:
    return Trace(actions=np.zeros((steps, 7)), eef_pos=np.zeros((steps, 3)), eef_quat=np.zeros((steps, 4)),
                 gripper=np.zeros(steps), reward=np.zeros(steps), phase_ids=np.zeros(steps, dtype=np.int16),
                 phase_names=["-"], objects={"cube": np.ones((steps, 3))}, probes={})


def _fake_run(store: RunStore, run_id: str, size: int, age_s: float) -> None:
    folder = store.folder(run_id)
    folder.mkdir(parents=True)
    (folder / "report.json").write_bytes(b"x" * size)
    written = time.time() - age_s
    for path in (folder / "report.json", folder):
        os.utime(path, (written, written))


def test_a_saved_run_loads_back_with_its_trace(tmp_path: Path) -> None:
    store = RunStore(tmp_path)
    run_id = new_run_id()
    store.save(_report(run_id), "def get_action(obs): ...\n", {0: _trace(3)}, {0: np.arange(5.0)})
    assert store.load_report(run_id).run_id == run_id
    report, trace = store.load_episode(run_id, 0)
    assert trace.actions.shape == (3, 7) and trace.objects["cube"].sum() == 9
    assert store.policy_path(run_id).read_text(encoding="utf-8").startswith("def get_action")
    assert not [p for p in store.folder(run_id).iterdir() if p.name.startswith(".partial-")]


def test_missing_runs_and_episodes_say_what_exists(tmp_path: Path) -> None:
    store = RunStore(tmp_path)
    with pytest.raises(UnknownRun, match="'../etc' is not a run id"):
        store.load_report("../etc")
    with pytest.raises(UnknownRun, match="no run '20990101-000000-abcdef' is stored .* Call test_policy"):
        store.load_report("20990101-000000-abcdef")
    run_id = new_run_id()
    store.save(_report(run_id), "", {0: _trace(3)}, {})
    with pytest.raises(UnknownEpisode, match="episodes 0-0; episode 4 does not exist"):
        store.load_episode(run_id, 4)


def test_an_episode_without_steps_has_no_frames_to_show(tmp_path: Path) -> None:
    store = RunStore(tmp_path)
    run_id = new_run_id()
    store.save(_report(run_id, steps=0), "", {}, {})
    with pytest.raises(UnknownEpisode, match="ran no simulation steps .* fix that error first"):
        store.load_episode(run_id, 0)


def test_a_failed_write_leaves_the_old_file_and_no_partial(tmp_path: Path) -> None:
    target = tmp_path / "report.json"
    write_atomic(target, "old")

    def breaks(handle) -> None:
        handle.write(b"half")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        write_atomic(target, breaks)
    assert target.read_text(encoding="utf-8") == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["report.json"]


def test_a_write_that_must_not_replace_refuses_an_existing_file(tmp_path: Path) -> None:
    target = tmp_path / "mine.py"
    write_atomic(target, "first", replace=False)
    with pytest.raises(FileExistsError):
        write_atomic(target, "second", replace=False)
    assert target.read_text(encoding="utf-8") == "first"


def test_runs_past_the_age_cap_go_first_then_the_oldest_beyond_the_size_cap() -> None:
    now = 1e9
    runs = [StoredRun(f"r{i}", Path(f"r{i}"), 100 * MB, now - age) for i, age in
            enumerate([20 * DAY, 3 * DAY, 2 * DAY, 1 * DAY, 2 * 3600])]
    assert prune_order(runs, (), max_bytes=10**12, max_age_s=14 * DAY, now=now) == ["r0"]
    assert prune_order(runs, (), max_bytes=250 * MB, max_age_s=14 * DAY, now=now) == ["r0", "r1", "r2"]


def test_live_and_freshly_written_runs_are_never_pruned() -> None:
    now = 1e9
    runs = [StoredRun("held", Path("held"), 900 * MB, now - 30 * DAY),
            StoredRun("other", Path("other"), 100 * MB, now - 2 * DAY),
            StoredRun("fresh", Path("fresh"), 900 * MB, now - RECENT_S / 2)]
    # Over both caps, yet the held run and the one written half an hour ago stay; only "other" may go.
    assert prune_order(runs, {"held"}, max_bytes=100 * MB, max_age_s=14 * DAY, now=now) == ["other"]


def test_prune_deletes_run_folders_on_disk_and_keeps_the_live_one(tmp_path: Path) -> None:
    store = RunStore(tmp_path, max_bytes=5 * MB, max_age_s=14 * DAY)
    _fake_run(store, "20260101-000000-aaaaaa", 2 * MB, 30 * DAY)
    _fake_run(store, "20260102-000000-bbbbbb", 2 * MB, 3 * DAY)
    _fake_run(store, "20260103-000000-cccccc", 2 * MB, 2 * DAY)
    _fake_run(store, "20260104-000000-dddddd", 2 * MB, 1 * DAY)
    removed = store.prune(keep={"20260102-000000-bbbbbb"})
    assert removed == ["20260101-000000-aaaaaa", "20260103-000000-cccccc"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["20260102-000000-bbbbbb", "20260104-000000-dddddd"]
