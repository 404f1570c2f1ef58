"""What a user of one robot reads names that robot and its measured figures, never another robot's."""

from __future__ import annotations

import functools
import re

import pytest

from roboscribe_mcp.errors import EnvCardError
from roboscribe_mcp.models.common import SUPPORTED_ROBOTS
from roboscribe_mcp.models.robot import RobotCard
from roboscribe_mcp.server import prompting
from roboscribe_mcp.sim import registry, robot_cards, robot_text
from roboscribe_mcp.sim.robot_cards import load_robot_card

# Two-arm cards are another part of the issue (their robot configurations are not single robot cards yet).
SINGLE_ARM_ENVS = [e.name for e in registry.list_envs() if not e.two_arm]


def tokens(card: RobotCard) -> set[str]:
    """Names and figures of this robot, in the phrases the texts state them with (a bare "6.0 cm" is also a nut's size)."""
    g = card.gripper
    f = robot_text.facts(card)
    found = {card.robot, g.model, card.joints[-1].name, f["wrist_range"],
             f"takes {g.steps_to_close} steps", f"in {g.steps_to_close} steps",
             f"{f['gap_reset']} apart at reset", f"{f['gap_reset']} at reset", f"{f['gap_open']} when held open",
             f"{f['gap_open']} after holding", f"opens to {f['gap_open']}", f"pads {f['gap_open']} apart",
             f"underside is {f['palm']}", f"palm {f['palm']} above", f"{f['hand_length']} long", f"hand {f['hand_length']}"}
    if card.robot == "Panda":
        # How the texts used to state Panda figures for every robot.
        found |= {"joint 7", "q7", "0.0208 at", "0.04 (open)", "open to 8 cm", "0.2 of their range", "20 cm long",
                  "3.1 cm above"}
    return found


def forbidden_for(robot: str) -> set[str]:
    own = tokens(load_robot_card(robot))
    return {t for other in SUPPORTED_ROBOTS if other != robot for t in tokens(load_robot_card(other))} - own


def finder(forbidden: set[str]) -> re.Pattern[str]:
    # A figure must stand alone: "8 cm" is not in "0.8 cm", "13 steps" is not in "113 steps".
    alternatives = "|".join(re.escape(t) for t in sorted(forbidden, key=len, reverse=True))
    return re.compile(rf"(?<![\w.])(?:{alternatives})(?!\w)")


@functools.cache
def what_a_user_reads(robot: str) -> dict[str, str]:
    """Every text a user of `robot` reads: env cards, inspect_env's descriptions, the constraints, every prompt."""
    card = load_robot_card(robot)
    texts = {"constraints": prompting.constraints_text(robot),
             "inspect_env gripper entry": robot_text.gripper_command(card) + robot_text.close_timing(card)}
    for env in SINGLE_ARM_ENVS:
        env_card = registry.get_card(env, robot)
        texts[f"env card {env}"] = env_card.model_dump_json()
        texts[f"design_phases {env}"] = prompting.design_phases("do the task", env_card, robot)
        # write_policy inlines the env's templates with their robot-constants block rendered for this robot.
        texts[f"write_policy {env}"] = prompting.write_policy("do the task", env_card, robot, "OSC_POSE", "1. reach")
        texts[f"revise_policy {env}"] = prompting.revise_policy("0/1 succeeded", "def get_action(obs): ...", env_card, robot)
    texts["design_phases without env"] = prompting.design_phases("do the task", None, robot)
    return texts


@pytest.mark.parametrize("robot", SUPPORTED_ROBOTS)
def test_no_other_robots_name_or_figures_reach_a_user_of_this_robot(robot: str) -> None:
    find = finder(forbidden_for(robot))
    leaks = [f"{where}: {token!r}" for where, text in what_a_user_reads(robot).items()
             for token in sorted(set(find.findall(text)))]
    assert leaks == []


@pytest.mark.parametrize("robot", SUPPORTED_ROBOTS)
def test_every_placeholder_is_filled_for_every_robot(robot: str) -> None:
    unfilled = [where for where, text in what_a_user_reads(robot).items() if "{{" in text]
    assert unfilled == []


def test_gripper_qpos_is_described_in_the_grippers_own_units() -> None:
    jaco = {k.key: k for k in registry.get_card("Lift", "Jaco").obs_keys}["robot0_gripper_qpos"]
    panda = {k.key: k for k in registry.get_card("Lift", "Panda").obs_keys}["robot0_gripper_qpos"]
    assert (jaco.unit, jaco.shape, panda.unit, panda.shape) == ("rad", [6], "m", [2])
    assert jaco.meaning.startswith("finger joint positions of the Jaco's JacoThreeFingerGripper: 6 values (hinge joints, radians)")


def test_the_close_time_comes_from_the_robot_card() -> None:
    pitfalls = " ".join(registry.get_card("Lift", "Jaco").pitfalls)
    assert "A close on nothing takes 135 steps from fully open; keep sending +1 and hold still 137 steps before lifting" in pitfalls
    assert "a hand opened only part way closes in fewer" in pitfalls


def test_an_open_command_that_narrows_the_pads_is_said() -> None:
    text = robot_text.gripper_command(load_robot_card("Sawyer"), with_reset=False)
    assert text == ("The gripper action is -1 open, +1 close for the RethinkGripper (holding -1 narrows the pads from "
                    "7.9 cm at reset to 6.0 cm, as its actuator range runs opposite to its joint range: they are widest "
                    "right after reset)")


def test_where_action_0_takes_the_fingers_from_reset_is_said_where_it_moves_them() -> None:
    # robosuite's integrated finger command starts at 0: the Robotiq140 half closes by itself, the Jaco half opens.
    iiwa = robot_text.gripper_command(load_robot_card("IIWA"))
    assert iiwa.endswith("with action 0 the pads close from 12.6 cm to 5.8 cm by themselves: send -1 from the first "
                         "step to keep the hand open, though even with -1 from the first step the pads swing from 12.6 cm "
                         "to 6.5 cm in the first steps, as robosuite's finger command starts mid-range, and come within "
                         "5 mm of open (12.5 cm) by step 5: an object standing within about 3.0 cm of a pad at reset can "
                         "be knocked, whatever the policy sends")
    # Measured by the card generator (IIWA PickPlaceMilk, seed 12: the swing laid the carton down at step 1).
    assert load_robot_card("IIWA").gripper.gap_min_opening_from_reset_m == 0.065
    assert robot_text.reset_swing(load_robot_card("Jaco").gripper) == ""
    assert robot_text.reset_drift(load_robot_card("Jaco")).endswith("send -1 from the first step to open it fully (9.5 cm)")
    assert robot_text.reset_drift(load_robot_card("Panda")) == ""
    summary = robot_cards.summary(load_robot_card("Panda"))
    assert ("Gripper action: only its sign counts; each step moves robosuite's finger command 0.2 toward it (10 steps "
            "end to end), and 0 holds the command where it stands.") in summary


def test_the_arm_joint_keys_have_the_robots_own_length() -> None:
    keys = {k.key: k.shape for k in registry.get_card("Lift", "UR5e").obs_keys}
    assert keys["robot0_joint_pos"] == [6]


def test_a_block_keeps_its_text_only_for_the_robots_it_names() -> None:
    text = "a{{?Panda,Jaco}} b{{/}}{{!Panda}} c{{/}} {{robot}}"
    assert [robot_text.fill(text, r) for r in ("Panda", "Jaco", "UR5e")] == ["a b Panda", "a b c Jaco", "a c UR5e"]


def test_an_unknown_placeholder_is_an_error_naming_the_known_ones() -> None:
    with pytest.raises(EnvCardError, match=r"unknown placeholder \{\{gap\}\} in a shipped text; known: arm_dof, "):
        robot_text.fill("{{gap}}", "Panda")


def test_prompts_inline_only_their_env_familys_constraints() -> None:
    card = registry.get_card("Lift", "Panda")
    body = prompting.write_policy("lift the cube", card, "Panda", "OSC_POSE", None)
    assert "## Lift" in body and "## The Panda with its PandaGripper" in body
    assert "## Door" not in body and "## Nut assembly" not in body and "## Wipe" not in body
    assert "roboscribe://constraints/door/Panda" in body
    # 34 KB when it inlined every section; about 27 KB with the robot-generic template, its constants block (two
    # more constants for the wrist's yaw sign and the pads' spread) and the card's tilted reach
    assert len(body.encode("utf-8")) < 27_500


def test_a_gripper_whose_linkage_breaks_under_a_held_close_is_told_to_ease_not_to_keep_closing() -> None:
    """Trial 6 (Kinova3 PickPlaceMilk) read 'keep sending it while carrying' where the reference policies ease."""
    card = load_robot_card("Kinova3")
    limit = card.gripper.leaves_joint_range_after_steps
    text = robot_text.close_timing(card)
    assert "keep sending it while carrying" not in text
    assert (f"send it for at most {limit - 5} steps, then one -1 step and 0 from then on, which holds robosuite's "
            "integrated finger command where it is") in text
    assert "keep sending it while carrying" in robot_text.close_timing(load_robot_card("Panda"))
