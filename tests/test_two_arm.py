"""The two-arm tasks: action layout and the wrong-size error, both end effectors traced, the cards, live runs."""

from __future__ import annotations

import numpy as np
import pytest

from roboscribe_mcp.models.eval import EvalRequest, PolicySource
from roboscribe_mcp.sim import scene
from roboscribe_mcp.sim.engine import Engine
from roboscribe_mcp.sim.registry import get_card
from roboscribe_mcp.sim.requests import build_request, env_config
from roboscribe_mcp.sim.trace import Trace, trace_fields, trace_page
from roboscribe_mcp.sim.two_arm_cards import TWO_ARM_ENVS, measure
from roboscribe_mcp.sim.worker.episode import action_problem
from roboscribe_mcp.sim.worker.robot_signals import ArmSlot, action_layout

PANDA_PAIR = [ArmSlot("robot0", "robot0_", "Panda", (("right", 0, 6), ("right_gripper", 6, 7))),
              ArmSlot("robot1", "robot1_", "Panda", (("right", 7, 13), ("right_gripper", 13, 14)))]
BAXTER = [ArmSlot("robot0 right arm", "robot0_right_", "Baxter", (("right", 0, 6), ("right_gripper", 12, 13))),
          ArmSlot("robot0 left arm", "robot0_left_", "Baxter", (("left", 6, 12), ("left_gripper", 13, 14)))]


def test_the_layout_names_each_arms_entries_in_action_order() -> None:
    assert action_layout(PANDA_PAIR) == "robot0 (Panda): 0-5 arm, 6 gripper; robot1 (Panda): 7-12 arm, 13 gripper"
    assert action_layout(BAXTER) == ("robot0 right arm (Baxter): 0-5 arm, 12 gripper; robot0 left arm (Baxter): 6-11 "
                                     "arm, 13 gripper")


def test_a_single_arm_action_in_a_two_arm_scene_is_named_with_the_expected_size_and_layout() -> None:
    problem = action_problem(np.zeros(7), 14, PANDA_PAIR)
    assert problem == ("get_action returned 7 values (one arm's action); this two-arm scene expects 14, every arm's "
                       "action in one vector: robot0 (Panda): 0-5 arm, 6 gripper; robot1 (Panda): 7-12 arm, 13 gripper. "
                       "Return np.concatenate([action_robot0, action_robot1])")
    assert action_problem(np.zeros(14), 14, PANDA_PAIR) is None


def test_a_single_arm_scene_keeps_its_short_size_message() -> None:
    assert action_problem(np.zeros(6), 7, PANDA_PAIR[:1]) == "get_action returned 6 values; this controller expects 7"


def test_the_second_end_effector_is_a_trace_series_that_survives_storage() -> None:
    steps = 5
    trace = Trace(actions=np.zeros((steps, 14)), eef_pos=np.zeros((steps, 3)), eef_quat=np.zeros((steps, 4)),
                  gripper=np.zeros(steps), reward=np.zeros(steps), phase_ids=np.zeros(steps, dtype=np.int16),
                  phase_names=["-"], objects={}, probes={}, eef1_pos=np.arange(15.0).reshape(steps, 3),
                  eef1_quat=np.ones((steps, 4)))
    back = Trace.from_arrays(trace.to_arrays("e0/"), "e0/")
    assert np.array_equal(back.eef1_pos, trace.eef1_pos)
    assert {"eef1_pos", "eef1_quat"} <= set(trace_fields(back))
    page = trace_page(back, "run", 0, fields=["eef1_pos"], start=2, end=3)
    assert page.columns[0].values == [[6.0, 7.0, 8.0]]


@pytest.mark.parametrize("env", TWO_ARM_ENVS)
def test_each_two_arm_card_lists_the_probes_recorded_for_both_arms(env: str) -> None:
    card = get_card(env)
    assert card.two_arm and card.probes == [p.name for p in scene.probes(env)]
    assert {"opposed_robot0_base_yaw", "opposed_robot1_base_yaw"} <= {g.name for g in card.geometry}


@pytest.mark.slow
@pytest.mark.parametrize("env", TWO_ARM_ENVS)
def test_the_two_arm_cards_geometry_is_what_the_live_model_measures(env: str) -> None:
    # `python -m roboscribe_mcp.sim.two_arm_cards --write` regenerates it.
    assert [g.model_dump() for g in get_card(env).geometry] == [g.model_dump() for g in measure(env)]


@pytest.fixture(scope="module")
def engine(tmp_path_factory):
    with Engine(workers=1, runs_dir=tmp_path_factory.mktemp("runs")) as eng:
        yield eng


SINGLE_ARM = "import numpy as np\n\ndef reset():\n    pass\n\ndef get_action(obs):\n    return np.zeros(7)\n"
STILL = "import numpy as np\n\ndef reset():\n    pass\n\ndef get_action(obs):\n    return np.zeros(14)\n"


@pytest.mark.slow
def test_a_two_arm_run_with_a_single_arm_policy_ends_invalid_naming_the_layout(engine) -> None:
    report = engine.evaluate(PolicySource(code=SINGLE_ARM), build_request("TwoArmLift", episodes=1, horizon=5))
    episode = report.episodes[0]
    assert episode.outcome == "invalid_action"
    assert episode.error.startswith("step 0: get_action returned 7 values (one arm's action); this two-arm scene "
                                    "expects 14, every arm's action in one vector: robot0 (Panda): 0-5 arm, 6 gripper; "
                                    "robot1 (Panda): 7-12 arm, 13 gripper")


@pytest.mark.slow
def test_a_bimanual_robot_runs_and_both_of_its_hands_are_traced(engine) -> None:
    request = EvalRequest(config=env_config("TwoArmLift", robot="Baxter", horizon=5), episodes=1)
    report = engine.evaluate(PolicySource(code=STILL), request)
    assert report.episodes[0].outcome == "horizon"
    assert set(report.episodes[0].probes_final) == {p.name for p in scene.probes("TwoArmLift")}
    trace = engine.episode_trace(report.run_id, 0, fields=["eef_pos", "eef1_pos"])
    right, left = (np.array(c.values[0]) for c in trace.columns)
    # Baxter's two hands start on either side of the pot, apart in world y
    assert abs(right[1] - left[1]) > 0.2


@pytest.mark.slow
def test_inspect_describes_both_arms_action_entries_prefixes_and_base_frames(tmp_path, monkeypatch) -> None:
    from roboscribe_mcp.server import text
    from roboscribe_mcp.sim.introspect import introspect

    monkeypatch.setenv("ROBOSCRIBE_CACHE_DIR", str(tmp_path))
    info = introspect("TwoArmLift")
    assert info.configuration == "opposed" and len(info.robots) == 2
    assert [(a.name, a.obs_prefix, a.action_indices, a.base_yaw_deg) for a in info.arms] == [
        ("robot0", "robot0_", list(range(7)), 90.0), ("robot1", "robot1_", list(range(7, 14)), -90.0)]
    assert [c.name for c in info.action.components][6:8] == ["robot0_gripper", "robot1_dx"]
    assert "robot1 (Panda): action 7-12 arm, 13 gripper, observations robot1_*" in text.introspection(info)
    baxter = introspect("TwoArmLift", robot="Baxter")
    assert [(a.obs_prefix, a.action_layout) for a in baxter.arms] == [("robot0_right_", "0-5 arm, 12 gripper"),
                                                                      ("robot0_left_", "6-11 arm, 13 gripper")]
    assert [c.name for c in baxter.action.components][12:] == ["right_gripper", "left_gripper"]


@pytest.mark.slow
@pytest.mark.parametrize("env", TWO_ARM_ENVS)
def test_two_arm_card_keys_exist_live_and_probes_are_finite_for_a_pair_and_for_baxter(env: str) -> None:
    from roboscribe_mcp.sim.worker.envs import make_env, reset_with_seed

    for robot in ("Panda", "Baxter"):
        made = make_env(env_config(env, robot=robot))
        try:
            obs = reset_with_seed(made, 0)
            if robot == "Panda":
                for spec in get_card(env).obs_keys:
                    assert list(np.shape(obs[spec.key])) == spec.shape, spec.key
            for probe in scene.probes(env):
                assert np.isfinite(probe.compute(made)), (robot, probe.name)
        finally:
            made.close()
