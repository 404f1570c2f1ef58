"""Robot cards: every supported robot has a parseable, measured card; the text and resource built from it; drift."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from mcp import Client, MCPError

from roboscribe_mcp.errors import UnknownRobot
from roboscribe_mcp.models.common import SUPPORTED_ROBOTS
from roboscribe_mcp.models.robot import EnvFamilyCard, RobotCard, TaskPointReach
from roboscribe_mcp.server import ServerSettings, create_server
from roboscribe_mcp.models.env import ActionInfo, Introspection
from roboscribe_mcp.server.text import introspection, robot_summary
from roboscribe_mcp.sim import robot_cards
from roboscribe_mcp.sim.robot_cards import FAMILIES, card_json, check_card, counted_drift, drifted_fields, load_robot_card, resolve_robot

CARDS = Path(__file__).resolve().parents[1] / "resources" / "robots"


@pytest.fixture
def anyio_backend() -> str:
    return "asyncio"


def test_every_supported_robot_has_a_card_and_there_are_no_others() -> None:
    assert sorted(p.stem for p in CARDS.glob("*.json")) == sorted(SUPPORTED_ROBOTS)


@pytest.mark.parametrize("robot", SUPPORTED_ROBOTS)
def test_each_card_parses_and_describes_its_robot_in_every_env_family(robot: str) -> None:
    card = RobotCard.model_validate_json((CARDS / f"{robot}.json").read_text(encoding="utf-8"))
    assert card.robot == robot
    assert card.arm_dof == len(card.joints) == len(card.speeds.joint_position_rad_per_s)
    assert [f.family for f in card.workspace] == [f.name for f in FAMILIES]
    assert {card.gripper.open_command, card.gripper.close_command} == {-1.0, 1.0}
    assert card.gripper.gap_open_m > card.gripper.gap_closed_m
    # a card is what the generator writes, byte for byte (no hand edits, no reformatting)
    assert card_json(card) == (CARDS / f"{robot}.json").read_text(encoding="utf-8")


def test_cards_keep_the_measured_facts_agents_rely_on() -> None:
    panda, sawyer, ur5e, jaco = (load_robot_card(r) for r in ("Panda", "Sawyer", "UR5e", "Jaco"))
    assert panda.gripper.open_command == -1.0 and 0.07 < panda.gripper.gap_open_m < 0.085
    assert sawyer.gripper.actuator_range_reversed and sawyer.gripper.gap_open_m < sawyer.gripper.gap_at_reset_m
    assert sawyer.speeds.joint_position_step_ratio[0] < 0.05 < min(sawyer.speeds.joint_position_step_ratio[1:])
    assert sawyer.self_contacts_at_reset == ["robot0_base_col / robot0_link0_collision"]  # what jams its base joint
    assert ur5e.gripper.qpos_dim == 6 and ur5e.gripper.leaves_joint_range_after_steps is not None
    assert not ur5e.gripper.reopens_after_close
    assert jaco.gripper.joint_kind == "hinge" and jaco.gripper.steps_to_close > 50


def test_unknown_robot_error_names_the_closest_and_every_supported_robot() -> None:
    with pytest.raises(UnknownRobot) as caught:
        resolve_robot("Pnada")
    message = str(caught.value)
    assert "unknown robot 'Pnada'; did you mean 'Panda'?" in message
    assert "supported robots: " + ", ".join(SUPPORTED_ROBOTS) in message


def test_robot_names_resolve_in_any_case() -> None:
    assert resolve_robot("ur5E") == "UR5e"
    assert load_robot_card("kinova3").robot == "Kinova3"


def test_sawyer_summary_warns_that_its_open_command_narrows_the_pads() -> None:
    card = load_robot_card("Sawyer")
    text = robot_summary("Sawyer", "Lift")
    assert f"holding -1 narrows the pads from {card.gripper.gap_at_reset_m * 100:.1f} cm (reset)" in text
    assert ("Note: robot0_right_j0 barely moves when commanded (in contact at reset: "
            "robot0_base_col / robot0_link0_collision)") in text
    assert "Lift/Stack: base at [-0.56, 0.0, 0.912]" in text
    assert "PickPlace:" not in text  # only the family of the env being inspected


def test_ur5e_summary_warns_that_holding_close_breaks_the_gripper() -> None:
    steps = load_robot_card("UR5e").gripper.leaves_joint_range_after_steps
    text = robot_summary("UR5e")
    assert f"the finger joints leave their range after {steps} steps" in text
    assert "-1 does not open the gripper again" in text


def test_panda_summary_names_the_finger_axis_and_sign() -> None:
    text = robot_summary("Panda", "Door")
    assert "Gripper: -1 opens (pads 7.9 cm apart; 4.1 cm at reset), +1 closes" in text
    assert "fingers close along the eef's local y axis" in text
    assert "Door: base at" in text


def test_inspect_env_text_carries_the_robot_summary() -> None:
    info = Introspection(env="Lift", robot="Sawyer", controller="OSC_POSE", horizon=300, control_freq=20,
                         robosuite_version="1.5.2", mujoco_version="3.9.0", robots=[], observations=[],
                         action=ActionInfo(dim=7, low=[], high=[], components=[]), source=[], geometry=[],
                         scene_facts=[], probes=[])
    text = introspection(info)
    assert "Robot: Sawyer with RethinkGripper (7 arm joints; robot card: roboscribe://robots/Sawyer)." in text
    assert text.rstrip().endswith("then test_policy(code=..., env=...).")


def test_drifted_fields_name_each_changed_value_by_its_path() -> None:
    old = {"gripper": {"gap_open_m": 0.078, "steps_to_close": 12}, "joints": [{"armature": 5.0}]}
    new = {"gripper": {"gap_open_m": 0.079, "steps_to_close": 12}, "joints": [{"armature": 2.5}]}
    assert drifted_fields(old, new) == ["gripper.gap_open_m: 0.078 -> 0.079", "joints[0].armature: 5.0 -> 2.5"]
    assert drifted_fields(old, old) == []


@pytest.mark.anyio
async def test_robot_card_resource_serves_the_card_and_names_valid_robots_when_unknown(tmp_path: Path) -> None:
    settings = ServerSettings(workers=1, runs_dir=tmp_path / "runs", submissions_dir=tmp_path / "submissions")
    async with Client(create_server(settings)) as client:
        listed = {str(r.uri) for r in (await client.list_resources()).resources}
        assert {f"roboscribe://robots/{r}" for r in SUPPORTED_ROBOTS} <= listed
        read = await client.read_resource("roboscribe://robots/Sawyer")
        assert json.loads(read.contents[0].text)["gripper"]["model"] == "RethinkGripper"
        with pytest.raises(MCPError, match="unknown robot 'Baxter'; supported robots: Panda, Sawyer"):
            await client.read_resource("roboscribe://robots/Baxter")


@pytest.mark.anyio
async def test_write_policy_prompt_carries_the_chosen_robots_card(tmp_path: Path) -> None:
    settings = ServerSettings(workers=1, runs_dir=tmp_path / "runs", submissions_dir=tmp_path / "submissions")
    async with Client(create_server(settings)) as client:
        prompt = await client.get_prompt("write_policy", {"task": "lift the cube", "env": "Lift", "robot": "Sawyer"})
        text = prompt.messages[0].content.text
        assert "Robot card (roboscribe://robots/Sawyer, measured in the simulator):" in text
        assert "Sawyer with RethinkGripper" in text and "holding -1 narrows the pads" in text
        with pytest.raises(MCPError, match="write_policy: unsupported robot 'R2D2'; use one of 'Panda', 'Sawyer'"):
            await client.get_prompt("write_policy", {"task": "lift the cube", "env": "Lift", "robot": "R2D2"})


def test_drift_leaves_out_only_where_an_unreachable_target_left_the_eef() -> None:
    drift = ["workspace[4].levels[0].failures[3].error_m[1]: -0.028 -> 0.054",
             "workspace[1].levels[2].failures[0].tilted_error_m: null -> [0.01, 0.0, 0.02]",
             "workspace[1].levels[2].failures[0].tilt_deg: 21.0 -> 23.0",
             "workspace[1].task_points[4].error_m[0]: 0.03 -> 0.04",
             "workspace[1].task_points[4].joints_at_limit: [] -> [\"robot0_joint_6\"]",
             "workspace[4].levels[0].failures[3].target_m[1]: 0.1 -> 0.2",
             "gripper.gap_open_m: 0.079 -> 0.08"]
    assert counted_drift(drift) == drift[5:]


def _point(name: str, target: list[float], reached: bool, tilted: bool, short: float = 0.0, tilt: float | None = None,
           limits: tuple[str, ...] = ()) -> TaskPointReach:
    return TaskPointReach(name=name, target_m=target, reached=reached, error_m=None if reached else [short, 0.0, 0.0],
                          reached_tilted=reached or tilted, tilted_error_m=None if reached or tilted else [short, 0.0, 0.0],
                          tilt_deg=None if reached else tilt, joints_at_limit=list(limits))


def test_task_points_say_which_the_hand_reaches_only_tilted_and_keep_the_envs_own_object() -> None:
    fam = EnvFamilyCard(
        family="PickPlace", env="PickPlace", envs=["PickPlace", "PickPlaceCan"], base_pos_m=[-0.56, 0, 0.9],
        base_yaw_rad=0.0, reset_eef_pos_m=[0, 0, 1], surface="two bins", surface_z_m=0.82, grid_x_m=[], grid_y_m=[],
        levels=[], task_points=[
            _point("Milk's bin2 quadrant centre, 0.10 m above the floor (place)", [0.003, 0.158, 0.92], True, True),
            _point("Can's bin2 quadrant centre, 0.10 m above the floor (place)", [0.198, 0.403, 0.92], False, True, 0.09, 44.0),
            _point("bin1's far right spawn corner, 0.05 m above the floor (grasp)", [0.215, -0.415, 0.87], False, False,
                   0.027, 21.0, ("robot0_joint_6",)),
        ])
    text = robot_cards._task_points_text(fam, "PickPlaceCan")
    assert "Milk" not in text  # PickPlaceCan places only the can
    assert "Can's bin2 quadrant centre (0.198, 0.403): place z 0.92 reached only tilted 44 deg (9.0 cm short held down)" in text
    assert ("bin1's far right spawn corner (0.215, -0.415): grasp z 0.87 not reached (2.7 cm short even tilted, "
            "robot0_joint_6 at a limit)") in text
    assert "Milk's bin2 quadrant centre (0.003, 0.158): place z 0.92 reached" in robot_cards._task_points_text(fam, "PickPlace")


def test_jaco_card_says_the_cans_quadrant_is_reached_only_with_the_hand_tilted() -> None:
    """What an agent needs before it writes a PickPlaceCan carry for the Jaco (README note [b])."""
    family = next(f for f in load_robot_card("Jaco").workspace if f.family == "PickPlace")
    can = [p for p in family.task_points if p.name.startswith("Can's")]
    assert can and all(p.reached_tilted and not p.reached for p in can)
    text = robot_summary("Jaco", "PickPlaceCan")
    assert "PickPlace task points, reached from the reset pose with the hand held as at reset" in text
    assert "Can's bin2 quadrant centre" in text and "reached only tilted" in text and "Milk" not in text


def _assert_card_has_not_drifted(robot: str) -> None:
    assert check_card(robot, workers=2) == [], f"{robot}'s card drifted; rerun python -m {robot_cards.__name__} --robot {robot}"


# One class per robot: `--dist loadscope` keeps a module's functions on one worker but gives each class its own
# scope, so the two longest tests of the suite run on different workers instead of one after the other.
@pytest.mark.slow
class TestPandaCardDrift:
    def test_regenerated_card_matches_the_shipped_one(self) -> None:
        """About 4 minutes in CI (248 s measured) with the tilted retries; the workspace sweeps run in two processes."""
        _assert_card_has_not_drifted("Panda")


@pytest.mark.slow
class TestSawyerCardDrift:
    def test_regenerated_card_matches_the_shipped_one(self) -> None:
        """About 6.5 minutes in CI (397 s measured): its jammed base joint fails most targets held, and each such
        column is tried again tilted."""
        _assert_card_has_not_drifted("Sawyer")


# The other four robots' cards are checked without their workspace sweeps (the gripper, joints and speeds, in under
# a minute each): the Robotiq85's close and reopen timings, which the PickPlaceCan and Stack files key on, drifted
# unseen while only the Panda's and the Sawyer's cards were regenerated.
@pytest.mark.slow
@pytest.mark.parametrize("robot", [r for r in SUPPORTED_ROBOTS if r not in ("Panda", "Sawyer")])
def test_regenerated_card_but_its_workspace_matches_the_shipped_one(robot: str) -> None:
    drift = check_card(robot, workspace=False)
    assert drift == [], f"{robot}'s card drifted; rerun python -m {robot_cards.__name__} --robot {robot} --keep-workspace"
