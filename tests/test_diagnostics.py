"""Diagnostics are pure functions over traces: tested here without a simulator."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from roboscribe_mcp.models.common import EnvConfig
from roboscribe_mcp.models.eval import EpisodeResult, EvalRequest, PhaseSpan
from roboscribe_mcp.sim import diagnostics
from roboscribe_mcp.sim.registry import get_card, list_envs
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


def test_a_stuck_phase_says_where_the_object_ended_so_one_phase_does_not_hide_different_causes():
    """Trial 3: six episodes stuck in 'retreat' held three causes (bread in the hand, on a divider, pushed)."""
    n = 100
    obj = np.tile([0.0, 0, 0.8], (n, 1))
    obj[40:, :] = [0.01, 0.1, 0.9]  # set down 10 cm up, on something
    eef = obj.copy()
    eef[60:, 2] += 0.2
    trace = _trace(eef, obj, ["reach"] * 10 + ["retreat"] * 90)
    cls, evidence, _ = diagnostics.classify(_failed(trace), trace, horizon=100)
    assert cls == "stuck_in_phase"
    assert "ended at [0.010, 0.100, 0.900], 0.142 m from where it rested, +0.100 m in height" in evidence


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


def test_a_diagnosis_cut_to_its_bound_says_where_the_rest_is():
    results = [EpisodeResult(index=0, seed=0, success=True, outcome="success", steps=1)]
    text = diagnostics.diagnosis_text(env="Lift", run_id="r", results=results, succeeded=1, interval=(0.2, 1),
                                      stats=[], clusters=[], sandbox_note="s" * 7000)
    assert len(text) == diagnostics.MAX_DIAGNOSIS_CHARS
    assert text.endswith("[diagnosis cut; every episode's evidence is in roboscribe://runs/r/report]")


def _multi_trace(eef, objects: dict, phases, probes: dict | None = None, gripper=None) -> Trace:
    eef = np.asarray(eef, float)
    names = list(dict.fromkeys(phases))
    n = len(eef)
    return Trace(
        actions=np.zeros((n, 7)), eef_pos=eef, eef_quat=np.zeros((n, 4)),
        gripper=np.asarray(gripper if gripper is not None else np.full(n, 0.08), float), reward=np.zeros(n),
        phase_ids=np.array([names.index(p) for p in phases], dtype=np.int16), phase_names=names,
        objects={k: np.asarray(v, float) for k, v in objects.items()},
        probes={k: np.asarray(v, float) for k, v in (probes or {}).items()},
    )


def _pick_place_four(n: int = 600):
    """Milk carried to its bin and done by step 200; then the bread's descent stalls 13 cm above the bread."""
    milk = np.tile([0.0, -0.2, 0.88], (n, 1))
    milk[100:200] = np.linspace([0.0, -0.2, 0.95], [0.0, 0.16, 0.88], 100)
    milk[200:] = [0.0, 0.16, 0.88]
    bread = np.tile([0.15, -0.3, 0.845], (n, 1))
    cereal = np.tile([0.05, -0.35, 0.9], (n, 1))
    can = np.tile([0.2, -0.1, 0.86], (n, 1))
    eef = milk + [0, 0, 0.06]
    eef[200:260] = np.linspace(milk[200] + [0, 0, 0.1], bread[0] + [0, 0, 0.16], 60)
    eef[260:] = bread[0] + [0, 0, 0.16]
    probes = {f"{o}_{p}": np.zeros(n) for o in ("Milk", "Bread", "Cereal", "Can") for p in ("to_target_xy", "in_bin", "grasped")}
    probes["Milk_in_bin"][200:] = 1
    probes["Milk_grasped"][60:200] = 1
    phases = ["reach"] * 50 + ["grasp"] * 20 + ["carry"] * 130 + ["reach"] * 60 + ["descend"] * (n - 260)
    return _multi_trace(eef, {"Milk": milk, "Bread": bread, "Cereal": cereal, "Can": can}, phases, probes)


def test_a_four_object_failure_names_the_object_not_yet_placed_not_the_first_one():
    trace = _pick_place_four()
    cls, evidence, _ = diagnostics.classify(_failed(trace), trace, horizon=1500, card=get_card("PickPlace"))
    assert cls == "never_reached"
    assert "where Bread can be held" in evidence and "working on Bread (the first object not yet done; Milk done from step 200)" in evidence
    assert "came no closer than 0.135 m" in evidence


def test_the_approach_is_measured_to_the_grasp_height_not_the_centre():
    milk = next(o for o in get_card("PickPlace").trace_objects if o.name == "Milk")
    carton = np.array([[0.0, 0.0, 0.88]] * 2)
    eef = carton + [[0, 0, 0.06], [0, 0, 0.15]]
    gaps = diagnostics.grasp_gaps(eef, carton, milk)
    assert gaps[0] == 0.0 and gaps[1] == pytest.approx(0.15 - milk.grasp_z[1])


def test_a_phase_that_names_an_object_picks_that_object():
    trace = _pick_place_four()
    trace.phase_names = [p.replace("descend", "descend_to_cereal") for p in trace.phase_names]
    picked, why = diagnostics.target_object(trace, get_card("PickPlace"), "descend_to_cereal", 260)
    assert picked.name == "Cereal" and why == "named by phase 'descend_to_cereal'"


def test_a_phase_named_after_its_destination_works_on_the_object_held():
    trace = _tool_hang_insert_stall()
    trace.phase_names = [p.replace("insert", "hang_on_hook") for p in trace.phase_names]
    trace.probes["frame_grasped"][:] = 0
    trace.probes["tool_grasped"][100:] = 1
    picked, why = diagnostics.target_object(trace, get_card("ToolHang"), "hang_on_hook", 150)
    assert picked.name == "tool" and why == "held at step 150: tool_grasped=1"
    trace.probes["tool_grasped"][:] = 0
    picked, why = diagnostics.target_object(trace, get_card("ToolHang"), "hang_on_hook", 150)
    assert picked.name == "frame" and why == "named by phase 'hang_on_hook'"


def test_placing_objects_one_after_another_is_not_a_cycle():
    trace = _pick_place_four()
    cls, _, _ = diagnostics.classify(_failed(trace), trace, horizon=1500, card=get_card("PickPlace"))
    assert cls != "cycled"


def test_failed_grasps_that_loop_back_to_reach_are_a_cycle_and_say_where_the_object_went():
    n = 300
    cube = np.tile([0.0, 0.0, 0.82], (n, 1))
    cube[250:] = [0.4, 0.5, 0.02]
    eef = cube.copy()
    eef[:250] = [0.0, 0.0, 0.82]
    eef[250:] = [0.0, 0.0, 1.0]
    phases = (["reach"] * 40 + ["grasp"] * 20 + ["lift"] * 20) * 3 + ["reach"] * 60
    probes = {"cube_height": cube[:, 2] - 0.8, "cube_grasped": np.zeros(n), "gripper_to_cube": np.zeros(n)}
    trace = _multi_trace(eef, {"cube": cube}, phases, probes)
    cls, evidence, step = diagnostics.classify(_failed(trace), trace, horizon=300, card=get_card("Lift"))
    assert cls == "cycled" and step == 80
    assert "went round reach -> grasp -> lift and entered 'reach' 4 times (steps 0-40, 80-120, 160-200, 240-300)" in evidence
    assert "'grasp' visits lasted 20, 20, 20 steps" in evidence
    assert "held (cube_grasped=1) during 0 of the 4 rounds" in evidence
    assert "0.80 m below its start: it fell" in evidence


def test_a_cycle_counts_the_rounds_the_object_was_held_in_from_one_reach_to_the_next():
    n = 300
    cube = np.tile([0.0, 0.0, 0.82], (n, 1))
    phases = (["reach"] * 40 + ["grasp"] * 20 + ["lift"] * 20) * 3 + ["reach"] * 20 + ["grasp"] * 40
    grasped = np.zeros(n)
    grasped[60:75] = 1  # held in the first round's lift, then slipped
    grasped[270:] = 1  # and in the last round's grasp
    probes = {"cube_height": cube[:, 2] - 0.8, "cube_grasped": grasped, "gripper_to_cube": np.zeros(n)}
    trace = _multi_trace(cube.copy(), {"cube": cube}, phases, probes)
    cls, evidence, _ = diagnostics.classify(_failed(trace), trace, horizon=300, card=get_card("Lift"))
    assert cls == "cycled"
    assert "held (cube_grasped=1) during 2 of the 4 rounds" in evidence


def test_phase_statistics_give_visits_and_the_length_of_each():
    phases = ["reach"] * 40 + (["grasp"] * 20 + ["lift"] * 10) * 5
    trace = _trace(np.zeros((len(phases), 3)), np.zeros((len(phases), 3)), phases)
    stats = {s.name: s for s in diagnostics.phase_statistics([_failed(trace)])}
    assert (stats["grasp"].mean_visits, stats["grasp"].mean_visit_steps, stats["grasp"].mean_steps) == (5, 20, 100)
    text = diagnostics.diagnosis_text(env="Lift", run_id="r", results=[_failed(trace)], succeeded=0, interval=(0, 0.8),
                                      stats=list(stats.values()), clusters=[], sandbox_note="")
    assert "reach 40, grasp 5.0 visits of 20 (100 in all), lift 5.0 visits of 10 (50 in all)" in text


def _tool_hang_insert_stall(n: int = 500):
    """The frame is held and lowered toward the mount; the insertion stops 17 cm short with the arm still pushing."""
    base = np.tile([-0.08, 0.0, 0.806], (n, 1))
    eef = np.tile([0.05, -0.2, 0.81], (n, 1))
    eef[100:150] = np.linspace([0.05, -0.2, 0.81], [-0.03, 0.0, 1.2], 50)
    eef[150:200] = np.linspace([-0.03, 0.0, 1.2], [-0.03, 0.0, 1.07], 50)
    eef[200:] = [-0.03, 0.0, 1.07]
    frame = eef - [0.05, 0.0, 0.0]
    tool = np.tile([0.1, -0.1, 0.81], (n, 1))
    tip = np.full(n, 0.3)
    tip[150:200] = np.linspace(0.3, 0.17, 50)
    tip[200:] = 0.17
    probes = {"frame_tip_to_base": tip, "frame_assembled": np.zeros(n), "tool_hole_to_hook_end": np.full(n, 0.3),
              "frame_grasped": np.r_[np.zeros(90), np.ones(n - 90)], "tool_grasped": np.zeros(n)}
    phases = ["reach"] * 80 + ["grasp"] * 20 + ["carry"] * 50 + ["insert"] * (n - 150)
    trace = _multi_trace(eef, {"base": base, "frame": frame, "tool": tool}, phases, probes)
    trace.actions[150:, 2] = -0.5
    return trace


def test_a_stalled_insertion_reports_the_failing_phases_own_target_and_where_its_probe_stalled():
    trace = _tool_hang_insert_stall()
    cls, evidence, step = diagnostics.classify(_failed(trace), trace, horizon=500, card=get_card("ToolHang"))
    assert cls == "stuck_in_phase" and step == 150
    assert "working on frame (held at step 150: frame_grasped=1)" in evidence
    assert "frame_tip_to_base 0.300 at step 150, then stuck at 0.170 from step 198 to the end" in evidence
    assert "the gripper stopped moving at step 198 at [-0.030, 0.000, 1.073]" in evidence and "something blocks it" in evidence
    assert "m from base" not in evidence and "working on base" not in evidence


def test_joints_at_their_limits_show_up_once_the_trace_records_them():
    trace = _tool_hang_insert_stall()
    trace.joint_pos = np.zeros((500, 2))
    trace.joint_pos[:, 1] = 2.89
    trace.joint_range = np.array([[-2.9, 2.9], [-2.9, 2.9]])
    trace.joint_names = ["robot0_joint1", "robot0_joint7"]
    _, evidence, _ = diagnostics.classify(_failed(trace), trace, horizon=500, card=get_card("ToolHang"))
    assert "at its limit there: robot0_joint7 2.89 rad in [-2.90, 2.90]" in evidence


def test_every_card_names_only_probes_the_card_records():
    for name in [e.name for e in list_envs()]:
        card = get_card(name)
        for obj in card.trace_objects:
            named = obj.probes + [p for p in (obj.grasped_probe, obj.done_probe) if p]
            assert set(named) <= set(card.probes), (name, obj.name)
            assert obj.grasp_z is None or obj.grasp_z[0] <= obj.grasp_z[1]


def test_printed_output_that_was_cut_says_so_and_where_the_kept_part_is():
    ep = EpisodeResult(index=2, seed=2, success=False, outcome="horizon", steps=5, output="x" * 8192, output_chars=20000)
    text = diagnostics.printed_output_note(ep, "run1")
    assert text.startswith("The policy printed 20000 characters in episode 2; only the first 8192 were kept (the rest "
                           "is lost: pass output_limit, up to 65536, to keep more); the first 300 follow, and all 8192 "
                           "kept are in the report resource roboscribe://runs/run1/report under episodes[2].output: xxx")


def test_output_limit_is_bounded_and_reported_with_the_other_settings():
    with pytest.raises(ValidationError, match="less than or equal to 65536"):
        EvalRequest(config=EnvConfig(env="Lift"), output_limit=65537)
    request = EvalRequest(config=EnvConfig(env="Lift"), success_hold=5, output_limit=20000)
    assert request.settings().model_dump() == {"success_hold": 5, "step_timeout_s": 2.0, "import_timeout_s": 30.0,
                                               "episode_timeout_s": 300.0, "output_limit": 20000}


def _robot_trace(n: int = 200) -> Trace:
    """A reach that never gets there, with the robot-side series the worker records."""
    trace = _trace(np.tile([0, 0, 1.0], (n, 1)), np.tile([0.3, 0, 0.8], (n, 1)), ["reach"] * n)
    trace.joint_names = ["robot0_joint1", "robot0_joint4"]
    trace.joint_range = np.array([[-2.9, 2.9], [-3.07, -0.07]])
    trace.joint_pos = np.zeros((n, 2))
    trace.joint_pos[:, 0] = np.linspace(0.0, 0.5, n)
    trace.joint_pos[:, 1] = -1.5
    trace.eef_cmd = np.zeros((n, 3))
    trace.eef_achieved = np.tile([0.002, 0.0, 0.0], (n, 1))
    trace.gripper_cmd = np.full(n, -1.0)
    return trace


def test_a_joint_held_at_its_limit_is_named_with_how_long_and_from_when():
    trace = _robot_trace()
    trace.joint_pos[80:, 1] = -0.075
    cls, evidence, _ = diagnostics.classify(_failed(trace), trace, horizon=200)
    assert cls == "never_reached"
    assert "robot: robot0_joint4 at its upper limit (-0.070 rad) for 120 steps from step 80 to the end" in evidence


def test_a_joint_that_never_moved_while_others_did_is_named():
    trace = _robot_trace()
    trace.joint_pos[:, 1] = -1.5 + 1e-4 * np.sin(np.arange(200))
    text = [t for _, t in diagnostics.robot_findings(trace)]
    assert text == ["robot0_joint4 never moved (within 0.0002 rad over 200 steps) while other joints did"]


def test_an_eef_that_stalls_while_commanded_gives_the_motion_and_the_command():
    trace = _robot_trace()
    trace.eef_cmd[100:180] = [0.05, 0.0, 0.0]
    trace.eef_achieved[100:180] = [0.000005, 0.0, 0.0]
    findings = diagnostics.eef_stall_findings(trace)
    assert findings == [(100, "from step 100 the eef moved 0.4 mm in 80 steps while commanded 5.0 cm per step (mean "
                              "of the action's dx, dy, dz times the controller's output_max)")]
    trace.contact_steps, trace.contact_geoms = np.array([0, 150]), ["gripper0_finger1_collision", "table_collision"]
    trace.contact_pairs = np.array([[[-1, -1]], [[0, 1]]], dtype=np.int16)
    assert diagnostics.eef_stall_findings(trace)[0][1].endswith(", touching gripper0_finger1_collision-table_collision")


def test_a_close_command_the_fingers_do_not_follow_is_reported_in_metres():
    trace = _robot_trace()
    trace.gripper_cmd[50:] = 1.0
    trace.gripper[:] = 0.08
    trace.gripper[50:] = np.linspace(0.08, 0.079, 150)
    findings = diagnostics.gripper_close_findings(trace)
    assert findings and findings[0][0] == 50
    assert "commanded closed from step 50 for 150 steps but the finger gap went from 0.080 m to 0.080 m" in findings[0][1]


def test_a_close_held_apart_by_the_object_between_the_fingers_says_so_instead_of_did_not_close():
    trace = _robot_trace()
    trace.gripper_cmd[50:] = 1.0
    trace.gripper[:] = 0.106
    trace.gripper[50:] = 0.111
    trace.gripper[50:61] = np.linspace(0.106, 0.111, 11)  # fingertips that splay as they wedge on a wide box
    trace.contact_steps, trace.contact_geoms = np.array([0, 52]), ["gripper0_right_pad_collision", "Cereal_g0"]
    trace.contact_pairs = np.array([[[-1, -1]], [[0, 1]]], dtype=np.int16)
    text = diagnostics.gripper_close_findings(trace)[0][1]
    assert "went from 0.106 m to 0.111 m" in text and "did not close" not in text
    assert "the fingers were on Cereal_g0 from step 52, which held them apart (a gap that grows" in text


def test_a_close_command_on_an_object_already_held_is_not_a_finding():
    trace = _robot_trace()
    trace.gripper_cmd[50:] = 1.0
    trace.gripper[:50] = 0.08
    trace.gripper[50:60] = np.linspace(0.08, 0.04, 10)
    trace.gripper[60:] = 0.04  # closed on the cube, and kept closed while carrying it
    assert diagnostics.gripper_close_findings(trace) == []


def test_evidence_gives_the_finger_gap_with_its_unit():
    n = 60
    obj = np.tile([0.0, 0, 0.8], (n, 1))
    trace = _trace(np.linspace([0, 0, 1.0], [0, 0, 0.8], n), obj, ["reach"] * 20 + ["grasp"] * 10 + ["lift"] * 30,
                   gripper=np.full(n, 0.041))
    _, evidence, _ = diagnostics.classify(_failed(trace), trace, horizon=400)
    assert "(finger gap 0.041 m)" in evidence and "opening" not in evidence
    trace.gripper_unit = "fraction open"
    _, evidence, _ = diagnostics.classify(_failed(trace), trace, horizon=400)
    assert "(finger gap 0.041 (fraction open))" in evidence


def test_a_diagnosis_with_failures_points_to_the_episode_trace():
    results = [EpisodeResult(index=0, seed=0, success=False, outcome="horizon", steps=5, failure_class="timed_out",
                             evidence="e")]
    text = diagnostics.diagnosis_text(env="Lift", run_id="r1", results=results, succeeded=0, interval=(0, 0.8),
                                      stats=[], clusters=diagnostics.failure_clusters(results), sandbox_note="s")
    assert "call get_episode_trace(run_id='r1', episode=0)" in text


def test_long_evidence_cut_for_the_diagnosis_keeps_the_robot_side_cause():
    evidence = "x" * 2000 + "; robot: robot0_joint4 at its lower limit (-3.072 rad) for 138 steps from step 12 to the end"
    results = [EpisodeResult(index=0, seed=0, success=False, outcome="horizon", steps=5, failure_class="cycled",
                             evidence=evidence)]
    text = diagnostics.diagnosis_text(env="Lift", run_id="r1", results=results, succeeded=0, interval=(0, 0.8),
                                      stats=[], clusters=diagnostics.failure_clusters(results), sandbox_note="s")
    line = next(line for line in text.splitlines() if line.startswith("- cycled"))
    assert line.endswith("xx" + diagnostics.EVIDENCE_CUT + "; robot: robot0_joint4 at its lower limit (-3.072 rad) for 138 "
                         "steps from step 12 to the end")
    assert len(line) < 900
    scene = "; scene: Milk tipped over from step 37 while not held (phase 'approach')"
    results[0].evidence = "x" * 2000 + scene + evidence[2000:]
    text = diagnostics.diagnosis_text(env="Lift", run_id="r1", results=results, succeeded=0, interval=(0, 0.8),
                                      stats=[], clusters=diagnostics.failure_clusters(results), sandbox_note="s")
    line = next(line for line in text.splitlines() if line.startswith("- cycled"))
    assert line.endswith("xx" + diagnostics.EVIDENCE_CUT + scene + "; robot: robot0_joint4 at its lower limit (-3.072 rad) "
                         "for 138 steps from step 12 to the end")


def test_long_evidence_is_cut_at_a_clause_and_a_cycled_failure_is_not_said_to_miss_its_transition():
    """Trial 6 read evidence cut mid-word ('...fingerpad') and 'never made the transition 'reach' -> 'descend'' for a
    policy that went round reach -> descend -> grasp -> lift."""
    clauses = [f"clause {i} says something about gripper0_right_fingerpad_collision" for i in range(40)]
    results = [EpisodeResult(index=0, seed=0, success=False, outcome="horizon", steps=5, failure_class="cycled",
                             final_phase="reach", evidence="; ".join(clauses)),
               EpisodeResult(index=1, seed=1, success=True, outcome="success", steps=5,
                             phases=[PhaseSpan(name="reach", start=0, end=2), PhaseSpan(name="descend", start=2, end=5)])]
    text = diagnostics.diagnosis_text(env="Lift", run_id="r1", results=results, succeeded=1, interval=(0, 0.8),
                                      stats=[], clusters=diagnostics.failure_clusters(results), sandbox_note="s")
    line = next(line for line in text.splitlines() if line.startswith("- cycled"))
    assert line.endswith("_collision" + diagnostics.EVIDENCE_CUT) and "never made the transition" not in line


def _tilted_quats(n: int, tip_from: int, tip_steps: int, degrees: float) -> np.ndarray:
    """xyzw quaternions of an object upright until tip_from, rotating about x to `degrees` over tip_steps."""
    angles = np.zeros(n)
    angles[tip_from:tip_from + tip_steps] = np.linspace(0, np.radians(degrees), tip_steps)
    angles[tip_from + tip_steps:] = np.radians(degrees)
    return np.stack([np.sin(angles / 2), np.zeros(n), np.zeros(n), np.cos(angles / 2)], axis=1)


def test_object_tilt_is_measured_from_how_the_object_started():
    from roboscribe_mcp.sim.trace import object_tilt

    tilt = object_tilt(_tilted_quats(30, 10, 10, 90.0))
    assert tilt[:10] == pytest.approx(0.0, abs=1e-6) and tilt[-1] == pytest.approx(90.0, abs=1e-4)
    # A start on its side counts as its own upright: only turning away from it is a tilt.
    lying = np.array([[np.sin(np.pi / 4), 0, 0, np.cos(np.pi / 4)]] * 30)
    assert object_tilt(lying) == pytest.approx(np.zeros(30), abs=1e-4)
    yawed = np.array([[0, 0, np.sin(0.7), np.cos(0.7)]] * 5)
    assert object_tilt(yawed) == pytest.approx(np.zeros(5), abs=1e-6)


def test_an_object_knocked_over_before_it_is_held_is_named_with_when_and_what_touched_it():
    n = 120
    milk = np.tile([0.0, -0.2, 0.88], (n, 1))
    eef = np.tile([0.0, -0.2, 1.1], (n, 1))
    eef[30:] = milk[30:] + [0.03, 0, 0.02]
    probes = {"Milk_grasped": np.zeros(n)}
    trace = _multi_trace(eef, {"Milk": milk}, ["approach"] * 40 + ["grasp"] * (n - 40), probes)
    trace.object_quats = {"Milk": _tilted_quats(n, 35, 10, 88.0)}
    trace.contact_steps = np.array([0, 35], dtype=np.int32)
    trace.contact_pairs = np.array([[[-1, -1]] * 4, [[0, 1]] + [[-1, -1]] * 3], dtype=np.int16)
    trace.contact_geoms = ["gripper0_finger1_collision", "Milk_g0"]
    findings = diagnostics.tipped_findings(trace)
    # Tilted 0, 9.8, 19.6, ... degrees from step 35: more than 10 from step 37, past 45 at step 40.
    assert findings == [(37, "Milk tipped over from step 37 while not held (phase 'approach', eef 0.036 m from it, "
                             "touching gripper0_finger1_collision-Milk_g0), past 45 deg at step 40; 88 deg from how "
                             "it started at the end")]
    cls, evidence, _ = diagnostics.classify(_failed(trace), trace, horizon=n)
    assert diagnostics.SCENE_SEPARATOR + "Milk tipped over from step 37" in evidence


def test_the_grasp_band_of_an_object_lying_down_says_it_is_for_the_object_standing():
    """Trial 4: 'the gripper came within 0.001 m of where Milk can be held' for a carton knocked onto its side."""
    n = 120
    milk = np.tile([0.0, -0.2, 0.88], (n, 1))
    eef = np.tile([0.0, -0.2, 1.1], (n, 1))
    eef[30:] = milk[30:] + [0.03, 0, 0.02]
    trace = _multi_trace(eef, {"Milk": milk}, ["approach"] * 40 + ["grasp"] * (n - 40), {"Milk_grasped": np.zeros(n)})
    trace.object_quats = {"Milk": _tilted_quats(n, 35, 10, 88.0)}
    _, evidence, _ = diagnostics.classify(_failed(trace), trace, horizon=n, card=get_card("PickPlaceMilk"))
    assert ("where Milk can be held standing as it started (tilted 49 deg from that at step 40, its sides were "
            "elsewhere)") in evidence
    trace.object_quats = {"Milk": _tilted_quats(n, 35, 10, 0.0)}
    _, upright, _ = diagnostics.classify(_failed(trace), trace, horizon=n, card=get_card("PickPlaceMilk"))
    assert "standing as it started" not in upright


def test_an_object_knocked_inside_a_step_is_named_with_the_fingers_swing():
    """IIWA PickPlaceMilk, seed 12 (trial 4): the Robotiq140 swung from 12.6 to 6.6 cm at step 1 and laid the
    carton down, and no contact was left at any step's end."""
    n = 60
    milk = np.tile([0.06, -0.06, 0.87], (n, 1))
    gripper = np.full(n, 0.125)
    gripper[:6] = [0.126, 0.066, 0.083, 0.097, 0.111, 0.122]
    trace = _multi_trace(milk + [0.0, 0.0, 0.05], {"Milk": milk}, ["reach"] * n, {"Milk_grasped": np.zeros(n)},
                         gripper=gripper)
    trace.object_quats = {"Milk": _tilted_quats(n, 0, 3, 90.0)}
    (step, text), = diagnostics.tipped_findings(trace)
    assert step == 1 and ("touching nothing at the step's end while the finger gap closed 0.126 -> 0.066 m (in the "
                          "first steps: robosuite's finger command starts mid-range") in text


def test_an_object_turned_while_held_is_not_knocked_over():
    n = 80
    frame = np.tile([0.0, 0.0, 0.85], (n, 1))
    held = np.zeros(n)
    held[20:] = 1
    trace = _multi_trace(frame + [0, 0, 0.01], {"frame": frame}, ["stand_up"] * n, {"frame_grasped": held})
    trace.object_quats = {"frame": _tilted_quats(n, 25, 20, 90.0)}
    card = get_card("ToolHang")
    frame_spec = next(o for o in card.trace_objects if o.name == "frame")
    trace.probes = {frame_spec.grasped_probe: held} if frame_spec.grasped_probe else trace.probes
    assert diagnostics.tipped_findings(trace, card) == []


def test_an_object_stood_up_in_the_hand_and_let_go_is_measured_from_where_it_was_let_go():
    # ToolHang's frame: its grasped probe can read 0 while the fingers hold it, so touching it raised is holding it.
    n = 160
    frame = np.tile([0.0, 0.0, 0.82], (n, 1))
    frame[20:] += [0, 0, 0.3]
    trace = _multi_trace(frame + [0, 0, 0.01], {"frame": frame}, ["turn"] * 60 + ["insert"] * 20 + ["back"] * (n - 80),
                         {"frame_grasped": np.zeros(n)})
    quats = _tilted_quats(n, 25, 20, 90.0)
    trace.object_quats = {"frame": quats}
    trace.contact_steps = np.array([0, 15, 70], dtype=np.int32)
    trace.contact_pairs = np.array([[[-1, -1]] * 2, [[0, 1], [2, 1]], [[-1, -1]] * 2], dtype=np.int16)
    trace.contact_geoms = ["gripper0_right_finger1_pad_collision", "frame_grip_frame", "gripper0_right_finger2_pad_collision"]
    assert diagnostics.tipped_findings(trace) == []
    # Knocked over after it was let go (held until step 69): measured from how it stood then.
    knocked = _tilted_quats(n, 100, 10, 80.0)
    trace.object_quats = {"frame": np.array([_quat_mul(k, q) for k, q in zip(knocked, quats)])}
    [(step, text)] = diagnostics.tipped_findings(trace)
    assert 100 <= step <= 103 and "from how it was let go at step 69 at the end" in text and "phase 'back'" in text


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """xyzw product a * b."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz])


def _lift_slip(n: int = 150) -> Trace:
    """Lift's cube placed 1 cm above the table at step 0, resting from step 1; held in steps 60-89 and raised
    2.5 cm, then out of the hand at step 90, landing on its side while the hand rises away."""
    cube = np.tile([0.0, 0.0, 0.82], (n, 1))
    cube[0, 2] = 0.83
    cube[60:90, 2] = np.linspace(0.82, 0.845, 30)
    cube[90:95, 2] = np.linspace(0.845, 0.82, 5)
    eef = cube + [0, 0, 0.005]
    eef[:40] = [0.0, 0.0, 1.0]
    eef[90:] = np.linspace([0, 0, 0.85], [0, 0, 1.0], n - 90)
    held = np.zeros(n)
    held[60:90] = 1.0
    trace = _multi_trace(eef, {"cube": cube}, ["reach"] * 40 + ["close"] * 20 + ["lift"] * (n - 60),
                         {"cube_grasped": held})
    trace.object_quats = {"cube": _tilted_quats(n, 90, 5, 90.0)}
    return trace


def test_an_object_resting_below_where_robosuite_placed_it_is_measured_from_where_it_rests():
    trace = _lift_slip()
    assert diagnostics.rest_index(trace, "cube") == 1
    cls, evidence, step = diagnostics.classify(_failed(trace), trace, horizon=300, card=get_card("Lift"))
    assert cls == "dropped" and step == 93
    assert evidence.startswith("cube rose 0.025 m (from where it rested) by step 89, then fell from step 93")
    assert "it ended 90 deg from how it rested (turned onto another face or side)" in evidence


def test_a_pushed_lift_cube_is_not_placed_off_target_and_says_when_it_was_held():
    n = 150
    cube = np.tile([0.0, 0.0, 0.82], (n, 1))
    cube[50:80] = np.linspace([0, 0, 0.82], [0.06, 0, 0.82], 30)
    cube[80:] = [0.06, 0, 0.82]
    eef = np.tile([0.0, 0.0, 1.0], (n, 1))
    eef[40:100] = cube[40:100] + [-0.02, 0, 0.0]
    held = np.zeros(n)
    held[60:63] = 1.0
    gripper = np.full(n, 0.08)
    gripper[100:] = 0.04
    phases = ["reach"] * 40 + ["push"] * 60 + ["lift"] * 50
    trace = _multi_trace(eef, {"cube": cube}, phases, {"cube_grasped": held}, gripper=gripper)
    cls, evidence, _ = diagnostics.classify(_failed(trace), trace, horizon=n, card=get_card("Lift"))
    assert cls == "timed_out"
    assert "cube was moved 0.060 m from where it rested, to [0.060, 0.000, 0.820], +0.000 m in height" in evidence
    assert ("cube_grasped read 1 only in steps 60-62 (3 steps; finger gap 0.040 m when phase 'lift' began at step "
            "100)") in evidence
    # An object the task places somewhere (Stack's cubeA) pushed as far along the table was never placed either;
    # carried there (raised on the way) and left, it was.
    stack = _multi_trace(eef, {"cubeA": cube}, phases, {"cubeA_grasped": held}, gripper=gripper)
    cls, _, _ = diagnostics.classify(_failed(stack), stack, horizon=n, card=get_card("Stack"))
    assert cls == "timed_out"
    assert diagnostics.object_ending(_failed(stack), stack, get_card("Stack")) == "cubeA left elsewhere at its resting height"
    carried = cube.copy()
    carried[50:80, 2] += np.linspace(0.0, 0.05, 30)
    carried[80:, 2] += 0.045  # set down on something else (cubeB's top)
    stack = _multi_trace(eef, {"cubeA": carried}, phases, {"cubeA_grasped": held}, gripper=gripper)
    cls, _, _ = diagnostics.classify(_failed(stack), stack, horizon=n, card=get_card("Stack"))
    assert cls == "placed_off_target"


def _ended(positions, held=None, gripper_gap=0.08, n=120) -> str | None:
    cube = np.asarray(positions, float)
    eef = cube + [0.0, 0.0, 0.2] if gripper_gap > 0.05 else cube.copy()
    probes = {"cube_grasped": np.asarray(held if held is not None else np.zeros(n), float)}
    trace = _multi_trace(eef, {"cube": cube}, ["reach"] * 20 + ["lift"] * (n - 20), probes)
    return diagnostics.object_ending(_failed(trace), trace, get_card("Lift"))


def test_how_the_object_ended_is_named_without_figures():
    n = 120
    rest = np.tile([0.0, 0.0, 0.82], (n, 1))
    assert _ended(rest) == "cube still where it rested"
    nudged = rest.copy()
    nudged[60:] = [0.014, 0.0, 0.82]  # trial 5: 0.014 and 0.006 m were one failure in two clusters
    assert _ended(nudged) == "cube still where it rested"
    held = np.zeros(n)
    held[60:] = 1
    raised = rest.copy()
    raised[60:, 2] = 0.9
    assert _ended(raised, held) == "cube still in the hand"
    fell = rest.copy()
    fell[60:, 2] = 0.1
    assert _ended(fell) == "cube fell off its support"
    flung = rest.copy()
    flung[60:] = [10.9, -9.1, 0.02]  # trial 6: a carton thrown 13.8 m by a finger linkage that broke
    assert _ended(flung) == "cube flung far off"
    shelf = rest.copy()
    shelf[60:] = [0.1, 0.1, 0.9]
    assert _ended(shelf) == "cube left higher than it rested"
    slid = rest.copy()
    slid[60:] = [0.1, 0.0, 0.82]
    assert _ended(slid) == "cube left elsewhere at its resting height"
    back = rest.copy()
    back[50:70] = [0.0, 0.0, 0.85]
    assert _ended(back) == "cube back where it rested"


def test_an_object_knocked_over_before_it_came_to_rest_ended_turned_over():
    """IIWA PickPlaceMilk, seed 12 (trial 4): the fingers' swing at reset laid the carton down in steps 1-3; it
    came to rest lying, so measured from its rest alone it ended 'back where it rested'."""
    n = 120
    milk = np.tile([0.06, -0.06, 0.87], (n, 1))
    milk[:4] = np.linspace([0.01, -0.11, 0.885], [0.06, -0.06, 0.87], 4)
    quats = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))  # robosuite's (x, y, z, w)
    quats[3:] = [np.sin(np.pi / 4), 0.0, 0.0, np.cos(np.pi / 4)]  # 90 deg about x
    trace = _multi_trace(milk + [0, 0, 0.2], {"Milk": milk}, ["reach"] * n, {"Milk_grasped": np.zeros(n)})
    trace.object_quats["Milk"] = quats
    assert diagnostics.rest_index(trace, "Milk") > 0
    assert diagnostics.object_ending(_failed(trace), trace, get_card("PickPlaceMilk")) == "Milk turned over"


def test_one_stuck_phase_with_the_object_ending_two_ways_makes_two_clusters():
    def ep(i: int, end: str) -> EpisodeResult:
        return EpisodeResult(index=i, seed=i, success=False, outcome="horizon", steps=500, failure_class="stuck_in_phase",
                             evidence=f"evidence {i}", phases=[PhaseSpan(name="retreat", start=0, end=500)],
                             object_end=end)
    results = [ep(0, "Bread left higher than it rested"), ep(1, "Bread fell off its support"),
               ep(2, "Bread left higher than it rested"),
               EpisodeResult(index=3, seed=3, success=False, outcome="exception", steps=1, failure_class="exception",
                             evidence="ValueError")]
    clusters = diagnostics.failure_clusters(results)
    assert [(c.count, c.object_end, c.seeds) for c in clusters] == [
        (2, "Bread left higher than it rested", [0, 2]), (1, "Bread fell off its support", [1]), (1, None, [3])]
    text = diagnostics.diagnosis_text(env="PickPlaceBread", run_id="r", results=results, succeeded=0, interval=(0, 0.5),
                                      stats=[], clusters=clusters, sandbox_note="s")
    assert "- stuck_in_phase x2 (phase 'retreat', Bread left higher than it rested, seeds 0, 2): evidence 0" in text
    assert "- exception x1 (phase None, seeds 3): ValueError" in text
    crashed = EpisodeResult(index=3, seed=3, success=False, outcome="exception", steps=1)
    assert diagnostics.object_ending(crashed, None) is None


def test_fingers_pressed_on_the_table_are_a_robot_finding_and_a_brush_is_not():
    n = 100
    trace = _multi_trace(np.zeros((n, 3)), {"cube": np.zeros((n, 3))}, ["reach"] * 50 + ["close"] * 50)
    trace.contact_geoms = ["gripper0_right_thumb_tip_collision", "table_collision"]
    none, touch = [[-1, -1]] * 2, [[0, 1]] + [[-1, -1]]
    # A brush for 2 steps in the reach, then pressed from step 60 to 89, and again from 95.
    trace.contact_steps = np.array([0, 20, 22, 60, 90, 95], dtype=np.int32)
    trace.contact_pairs = np.array([none, touch, none, touch, none, touch], dtype=np.int16)
    assert diagnostics.table_contact_findings(trace) == [
        (60, "the gripper touched the table from step 60 for 30 steps (phase 'close'; gripper0_right_thumb_tip_collision)"
             ", and 1 time more")]
    assert (60, diagnostics.table_contact_findings(trace)[0][1]) in diagnostics.robot_findings(trace)
