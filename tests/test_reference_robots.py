"""Reference policies across robots: the robot-constants block rendered from each card, the per-robot resource."""

from __future__ import annotations

from pathlib import Path

import pytest
from mcp import Client, MCPError

from roboscribe_mcp.errors import NoRobotConstants
from roboscribe_mcp.models import EnvConfig
from roboscribe_mcp.models.common import SUPPORTED_ROBOTS
from roboscribe_mcp.models.eval import EvalRequest, PolicySource
from roboscribe_mcp.paths import resources_dir
from roboscribe_mcp.server import ServerSettings, create_server
from roboscribe_mcp.sim.engine import Engine
from roboscribe_mcp.sim.policy_files import policy_constants
from roboscribe_mcp.sim.robot_cards import (
    ROBOT_BLOCK_START,
    load_robot_card,
    policy_constants_block,
    rendered_for_robot,
    with_robot_constants,
)

GENERIC = [p for p in sorted((resources_dir() / "policies").glob("*.py"))
           if ROBOT_BLOCK_START in p.read_text(encoding="utf-8")]


@pytest.fixture
def anyio_backend() -> str:
    return "asyncio"


@pytest.mark.parametrize("robot", SUPPORTED_ROBOTS)
def test_robot_constants_block_states_the_cards_gripper_and_hand_facts(robot: str) -> None:
    card = load_robot_card(robot)
    g = card.gripper
    consts = policy_constants(policy_constants_block(card))
    assert consts == {
        "ROBOT": robot, "GRIPPER": g.model, "GRIPPER_OPEN": g.open_command, "GRIPPER_CLOSE": g.close_command,
        "CLOSE_STEPS": g.steps_to_close, "OPEN_STEPS": g.steps_to_open,
        "CLOSE_LIMIT_STEPS": g.leaves_joint_range_after_steps, "GAP_OPEN_M": g.gap_open_m,
        "GAP_CLOSED_M": g.gap_closed_m, "PAD_CENTRE_BELOW_SITE_M": g.pad_centre_below_grip_site_m,
        "PAD_SPAN_BELOW_SITE_M": tuple(g.pad_span_below_grip_site_m),
        "FINGERTIP_BELOW_SITE_M": g.fingertip_below_grip_site_m,
        "PALM_ABOVE_SITE_M": g.hand_underside_above_grip_site_m,
        "FINGER_AXIS_IN_HAND": tuple(g.finger_axis_in_hand), "ARM_DOF": card.arm_dof,
        "JAMMED_JOINTS": consts["JAMMED_JOINTS"], "LAST_JOINT_RANGE_RAD": tuple(card.joints[-1].range_rad) if card.joints[-1].range_rad else None,
        "LAST_JOINT_YAW_SIGN": 1 if card.speeds.osc_pose_last_joint_per_yaw > 0 else -1,
        "PAD_SPAN_ACROSS_M": tuple(g.pad_span_across_grip_site_m),
    }
    # measured: the Kinova3's and the Jaco's last joint turns with the hand's yaw, the others' against it
    assert consts["LAST_JOINT_YAW_SIGN"] == (1 if robot in ("Kinova3", "Jaco") else -1)
    assert consts["JAMMED_JOINTS"] == ((0,) if robot == "Sawyer" else ())  # the Sawyer's base joint is jammed


def test_matrix_policies_are_robot_generic() -> None:
    assert {p.stem for p in GENERIC} >= {"lift", "stack", "pick_place_can", "nut_assembly_square", "door"}


@pytest.mark.parametrize("robot", SUPPORTED_ROBOTS)
@pytest.mark.parametrize("path", GENERIC, ids=lambda p: p.stem)
def test_a_generic_policy_rendered_for_a_robot_compiles_and_names_no_other_robot(path: Path, robot: str) -> None:
    code = with_robot_constants(path.read_text(encoding="utf-8"), load_robot_card(robot))
    compile(code, path.name, "exec")
    assert policy_constants(code)["ROBOT"] == robot
    assert code.count(policy_constants_block(load_robot_card(robot))) == 1
    for other in set(SUPPORTED_ROBOTS) - {robot}:
        assert other not in code, f"{path.stem} for {robot} names {other}"


def test_a_policy_without_a_constants_block_cannot_be_rendered_for_another_robot() -> None:
    with pytest.raises(NoRobotConstants, match="this file has no robot-constants block"):
        with_robot_constants('ENV = "Lift"\nROBOT = "Panda"\n', load_robot_card("UR5e"))


@pytest.mark.anyio
async def test_reference_resource_for_a_robot_serves_the_file_with_that_robots_block(tmp_path: Path) -> None:
    settings = ServerSettings(workers=1, runs_dir=tmp_path / "runs", submissions_dir=tmp_path / "submissions")
    async with Client(create_server(settings)) as client:
        templates = {t.uri_template for t in (await client.list_resource_templates()).resource_templates}
        assert "roboscribe://reference/{name}/{robot}" in templates
        read = await client.read_resource("roboscribe://reference/lift/ur5e")
        text = read.contents[0].text
        assert read.contents[0].mime_type == "text/x-python"
        limit = load_robot_card("UR5e").gripper.leaves_joint_range_after_steps
        assert 'ROBOT = "UR5e"' in text and f"CLOSE_LIMIT_STEPS = {limit}" in text and "Panda" not in text.split("ROBOT =")[1]
        with pytest.raises(MCPError, match="unknown robot 'Baxter'; supported robots: Panda, Sawyer"):
            await client.read_resource("roboscribe://reference/lift/Baxter")
        with pytest.raises(MCPError, match="no reference policy named 'lfit'; available: door, lift"):
            await client.read_resource("roboscribe://reference/lfit/UR5e")
        # The list says which references take a robot, and a Panda-only one says where to adapt it from.
        listed = {str(r.uri): r.description for r in (await client.list_resources()).resources}
        assert "robot-generic: roboscribe://reference/lift/<robot>" in listed["roboscribe://reference/lift"]
        assert "Panda only" in listed["roboscribe://reference/pick_place_milk"]
        with pytest.raises(MCPError, match="no robot-constants block.*roboscribe://robots/<robot>"):
            await client.read_resource("roboscribe://reference/pick_place_milk/IIWA")


@pytest.mark.slow
def test_lift_reference_rendered_for_the_ur5e_lifts_the_cube(tmp_path: Path) -> None:
    code = with_robot_constants((resources_dir() / "policies" / "lift.py").read_text(encoding="utf-8"),
                                load_robot_card("UR5e"))
    cfg = EnvConfig(env="Lift", robot="UR5e", horizon=300)
    with Engine(workers=1, runs_dir=tmp_path / "runs") as engine:
        report = engine.evaluate(PolicySource(code=code, filename="lift_UR5e.py"),
                                 EvalRequest(config=cfg, seeds=[3, 7], episodes=2))
    assert report.succeeded == 2, report.diagnosis


def test_testing_a_shipped_reference_on_another_robot_renders_its_constants_and_says_so() -> None:
    code = (resources_dir() / "policies" / "lift.py").read_text(encoding="utf-8")
    rendered, note = rendered_for_robot(code, "ur5e")
    assert note == "the file's robot constants are for the Panda; testing it with them rendered from the UR5e's card"
    assert rendered == with_robot_constants(code, load_robot_card("UR5e"))
    assert rendered_for_robot(code, "Panda") == (code, None)
    wipe = (resources_dir() / "policies" / "wipe.py").read_text(encoding="utf-8")
    assert rendered_for_robot(wipe, "UR5e") == (wipe, None)  # not robot-generic: run as written
