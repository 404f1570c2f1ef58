"""Diagnostics are pure functions over traces: tested here without a simulator."""

from __future__ import annotations

import numpy as np
import pytest

from roboscribe_mcp.models.eval import EpisodeResult
from roboscribe_mcp.sim import diagnostics
from roboscribe_mcp.sim.trace import Trace


def _trace(eef, obj, phases, gripper=None) -> Trace:
    eef, obj = np.asarray(eef, float), np.asarray(obj, float)
    names = list(dict.fromkeys(phases))
    n = len(eef)
    return Trace(
        actions=np.zeros((n, 7)), eef_pos=eef, eef_quat=np.zeros((n, 4)),
        gripper=np.asarray(gripper if gripper is not None else np.full(n, 0.08), float), reward=np.zeros(n),
        phase_ids=np.array([names.index(p) for p in phases], dtype=np.int16), phase_names=names,
        objects={"cube": obj}, probes={},
    )


def _failed(trace: Trace, **kw) -> EpisodeResult:
    return EpisodeResult(index=0, seed=0, success=False, outcome="horizon", steps=len(trace.actions),
                         phases=diagnostics.phase_spans(trace), **kw)


def test_wilson_interval_matches_the_textbook_values():
    low, high = diagnostics.wilson_interval(50, 50)
    assert low == pytest.approx(0.9287, abs=1e-3) and high == 1.0
    low, high = diagnostics.wilson_interval(0, 10)
    assert low == 0.0 and high == pytest.approx(0.2775, abs=1e-3)


def test_phase_spans_cover_the_episode_in_order():
    trace = _trace(np.zeros((6, 3)), np.zeros((6, 3)), ["a", "a", "b", "b", "b", "a"])
    spans = diagnostics.phase_spans(trace)
    assert [(s.name, s.start, s.end) for s in spans] == [("a", 0, 2), ("b", 2, 5), ("a", 5, 6)]


def test_a_gripper_that_stays_far_away_is_never_reached():
    n = 50
    trace = _trace(np.tile([0, 0, 1.0], (n, 1)), np.tile([0.3, 0, 0.8], (n, 1)), ["reach"] * n)
    cls, evidence, _ = diagnostics.classify(_failed(trace), trace, horizon=n)
    assert cls == "never_reached" and "cube" in evidence


def test_an_object_that_rises_then_falls_far_from_the_gripper_is_dropped():
    n = 100
    obj = np.tile([0.0, 0, 0.8], (n, 1))
    obj[30:60, 2] = 0.9
    eef = obj.copy()
    eef[60:, 2] = 1.0
    phases = ["reach"] * 20 + ["lift"] * 80
    trace = _trace(eef, obj, phases)
    cls, evidence, step = diagnostics.classify(_failed(trace), trace, horizon=400)
    assert cls == "dropped" and step == 60


def test_reaching_without_moving_the_object_is_a_missed_grasp():
    n = 60
    obj = np.tile([0.0, 0, 0.8], (n, 1))
    eef = np.linspace([0, 0, 1.0], [0, 0, 0.8], n)
    phases = ["reach"] * 20 + ["grasp"] * 10 + ["lift"] * 30
    trace = _trace(eef, obj, phases)
    cls, _, _ = diagnostics.classify(_failed(trace), trace, horizon=400)
    assert cls == "grasp_missed"


def test_a_long_final_phase_is_reported_as_stuck():
    n = 100
    obj = np.tile([0.0, 0, 0.8], (n, 1))
    eef = obj.copy()
    phases = ["reach"] * 10 + ["grasp"] * 90
    trace = _trace(eef, obj, phases)
    cls, evidence, step = diagnostics.classify(_failed(trace), trace, horizon=100)
    assert cls == "stuck_in_phase" and "'grasp'" in evidence and step == 10


def test_runtime_outcomes_map_to_their_own_failure_class():
    result = EpisodeResult(index=0, seed=1, success=False, outcome="crash", steps=3, error="boom", signal="SIGSEGV")
    cls, evidence, _ = diagnostics.classify(result, None, horizon=10)
    assert cls == "crash" and "SIGSEGV" in evidence


def test_key_frames_include_start_phase_changes_failure_and_end():
    n = 100
    trace = _trace(np.zeros((n, 3)), np.zeros((n, 3)), ["a"] * 30 + ["b"] * 70)
    result = _failed(trace, failure_class="stuck_in_phase", failure_step=30)
    steps = [s for s, _ in diagnostics.key_frame_steps(result)]
    assert steps == [0, 30, 100]


def test_diagnosis_stays_bounded_with_many_failures():
    results = [EpisodeResult(index=i, seed=i, success=False, outcome="exception", steps=1, error="x" * 3000,
                             failure_class="exception", evidence="e" * 3000) for i in range(200)]
    clusters = diagnostics.failure_clusters(results)
    text = diagnostics.diagnosis_text(env="Lift", run_id="r", results=results, succeeded=0, interval=(0, 0.02),
                                      stats=[], clusters=clusters, sandbox_note="Sandbox: test")
    assert len(text) <= diagnostics.MAX_DIAGNOSIS_CHARS
    assert "exception x200" in text
