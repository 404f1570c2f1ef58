"""The evaluation engine on real robosuite: success, diagnosis, determinism across worker counts, frames."""

from __future__ import annotations

import numpy as np
import pytest

from roboscribe_mcp.models import EnvConfig
from roboscribe_mcp.models.eval import EvalRequest, PolicySource
from roboscribe_mcp.errors import RunStillRunning, UnknownEpisode, UnknownRun
from roboscribe_mcp.sim.engine import Engine
from tests.conftest import policy_code


@pytest.fixture(scope="module")
def engine(tmp_path_factory):
    with Engine(workers=1, runs_dir=tmp_path_factory.mktemp("runs")) as eng:
        yield eng


def _lift(episodes: int = 2, horizon: int = 120, **kw) -> EvalRequest:
    return EvalRequest(config=EnvConfig(env="Lift", horizon=horizon), episodes=episodes, **kw)


def test_a_correct_lift_policy_succeeds_with_exact_accounting(engine):
    report = engine.evaluate(PolicySource(code=policy_code("lift_basic.py")), _lift(episodes=3))
    assert report.succeeded == report.requested == 3
    assert report.failed == 0 and report.outcomes == {"success": 3}
    assert report.wilson_low > 0.3 and report.wilson_high == 1.0
    assert report.mean_steps_to_success and report.mean_steps_to_success < 120
    assert [p.name for p in report.episodes[0].phases] == ["reach", "descend", "grasp", "lift"]


def test_a_policy_that_does_nothing_fails_as_never_reached(engine):
    report = engine.evaluate(PolicySource(code=policy_code("idle.py")), _lift(episodes=2, horizon=40))
    assert report.succeeded == 0
    assert {e.failure_class for e in report.episodes} == {"never_reached"}
    assert report.failure_clusters[0].count == 2 and report.failure_clusters[0].seeds == [0, 1]
    assert "never_reached x2" in report.diagnosis
    assert len(report.diagnosis) < 6000


@pytest.mark.slow
def test_contact_sheet_and_video_are_rendered_from_a_replay(engine, tmp_path):
    report = engine.evaluate(PolicySource(code=policy_code("lift_basic.py")), _lift(episodes=1, frames=True))
    png, caption, path = engine.render_contact_sheet(report.run_id, 0)
    assert png.startswith(b"\x89PNG") and path.is_file()
    assert "success" in caption
    video = engine.render_video(report.run_id, 0, tmp_path)
    assert video.suffix == ".mp4" and video.stat().st_size > 1000
    assert not list(tmp_path.glob(".partial-*"))


def test_unknown_run_and_episode_errors_say_what_to_do(engine):
    with pytest.raises(UnknownRun, match=r"no run '20990101-000000-abcdef' is stored \(never run here, or pruned after 14 days\)\. Call test_policy"):
        engine.render_contact_sheet("20990101-000000-abcdef", 0)
    with pytest.raises(UnknownRun, match="not a run id"):
        engine.render_contact_sheet("../../etc", 0)
    report = engine.evaluate(PolicySource(code=policy_code("idle.py")), _lift(episodes=1, horizon=5))
    with pytest.raises(UnknownEpisode, match="episodes 0-0"):
        engine.render_contact_sheet(report.run_id, 7)


def test_a_run_still_going_says_how_far_it_is_and_progress_counts_steps_inside_episodes(engine):
    seen = []
    job = engine.submit(PolicySource(code=policy_code("idle.py")), _lift(episodes=1, horizon=200), on_progress=seen.append)
    try:
        with pytest.raises(RunStillRunning) as raised:
            engine.load_report(job.id)
        text = str(raised.value)
        assert text.startswith(f"run {job.id} has no report yet: it is still "), text
        assert "of its 1 episodes started" in text or "0/1 episodes done" in text
        assert text.endswith("Call get_test_result to wait for it.")
        report = engine.wait(job, 300)
    finally:
        engine.release(job)
    assert engine.load_report(job.id).run_id == report.run_id
    inside = [e for p in seen for e in p.running if 0 < e.steps < 200]
    assert inside and inside[0].horizon == 200 and inside[0].index == 0
    assert seen[-1].state == "finished" and seen[-1].done == 1 and not seen[-1].running


@pytest.mark.slow
def test_same_seeds_give_the_same_initial_states_and_outcomes_with_one_and_two_workers(tmp_path):
    request = _lift(episodes=4, seeds=[3, 11, 5, 42])
    policy = PolicySource(code=policy_code("lift_basic.py"))
    runs = {}
    for workers in (1, 2):
        with Engine(workers=workers, runs_dir=tmp_path / str(workers)) as eng:
            report = eng.evaluate(policy, request)
            with np.load(eng.runs_dir / report.run_id / "traces.npz") as arrays:
                states = [arrays[f"ep{i}/init_state"] for i in range(4)]
                eef = [arrays[f"ep{i}/eef_pos"] for i in range(4)]
            runs[workers] = (report, states, eef)
    (one, states1, eef1), (two, states2, eef2) = runs[1], runs[2]
    assert [e.seed for e in one.episodes] == [e.seed for e in two.episodes] == [3, 11, 5, 42]
    assert [(e.outcome, e.steps) for e in one.episodes] == [(e.outcome, e.steps) for e in two.episodes]
    for a, b in zip(states1, states2):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(eef1, eef2):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(states1[0], states1[1])


@pytest.mark.slow
def test_a_simulation_that_blows_up_is_unstable_and_never_a_success(monkeypatch, tmp_path):
    import os

    from roboscribe_mcp.sim.worker import envs
    from roboscribe_mcp.sim.worker.episode import EpisodeTask
    from roboscribe_mcp.sim.worker.process import PipeFlag, Worker

    real_reset = envs.reset_with_seed

    def exploding_reset(env, seed):
        obs = real_reset(env, seed)
        env.sim.data.qvel[3] = 1e12  # what a diverging joint does to the state, a step early: the Panda's elbow
        return obs

    monkeypatch.setattr(envs, "reset_with_seed", exploding_reset)
    monkeypatch.chdir(tmp_path)  # MuJoCo logs the warning to MUJOCO_LOG.TXT in the cwd
    read_fd, write_fd = os.pipe()
    worker = Worker(PipeFlag(read_fd))
    try:
        task = EpisodeTask(eval_id="unstable", index=0, seed=0, config=EnvConfig(env="Lift", horizon=20),
                           code=policy_code("idle.py"), filename="idle.py", success_hold=1, step_timeout_s=2.0,
                           import_timeout_s=20.0, episode_timeout_s=60.0)
        result = worker.run_episode(task).result
    finally:
        worker.end_eval(None)
        worker.close_spare()
        os.close(read_fd)
        os.close(write_fd)
    assert result.outcome == "unstable" and not result.success
    assert "unstable" in result.error and result.failure_step == 0
    assert "joint 'robot0_joint4' (body 'robot0_link4') was running away" in result.error, result.error


@pytest.mark.slow
def test_a_roboscribe_style_policy_class_that_imports_robosuite_utils_runs_unchanged(engine):
    report = engine.evaluate(PolicySource(code=policy_code("roboscribe_style_lift.py")), _lift(episodes=1))
    episode = report.episodes[0]
    assert episode.success, report.diagnosis
    assert [p.name for p in episode.phases] == ["approach", "lower", "close", "lift"]


def test_a_cancel_names_its_job_so_an_early_one_is_kept_and_a_late_one_stops_no_other_job():
    import os

    from roboscribe_mcp.sim.worker.process import PipeFlag

    read_fd, write_fd = os.pipe()
    try:
        flag = PipeFlag(read_fd)
        # Written while the worker was still loading job a's episode: the episode stops at its first step.
        os.write(write_fd, b"job-a\n")
        flag.begin("job-a")
        assert flag.is_set()
        # Landing after job a's episode ended, it does not stop job b's.
        flag.begin("job-b")
        assert not flag.is_set()
        os.write(write_fd, b"job-")
        os.write(write_fd, b"b\n")  # a cancel split across two reads
        assert flag.is_set()
        flag.begin(None)  # a probe or a render: nothing cancels it
        assert not flag.is_set()
        flag.forget("job-a")
        flag.begin("job-a")
        assert not flag.is_set()
    finally:
        os.close(read_fd)
        os.close(write_fd)
