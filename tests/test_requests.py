"""The one request builder the CLI and the server share, the checks in the models, and the error tree's wording."""

from __future__ import annotations

import inspect

import pytest
from pydantic import ValidationError

from roboscribe_mcp import errors
from roboscribe_mcp.errors import ACTIONS, BadRequest, ConfigError, NextStep, RoboscribeError, UnknownEnv
from roboscribe_mcp.models.common import EnvConfig
from roboscribe_mcp.models.eval import EvalRequest
from roboscribe_mcp.sim.requests import build_request, env_config


def test_every_error_class_is_under_the_root_and_says_when_it_is_raised() -> None:
    classes = [c for _, c in inspect.getmembers(errors, inspect.isclass)
               if issubclass(c, Exception) and c.__module__ == errors.__name__]
    assert len(classes) > 20
    for cls in classes:
        assert issubclass(cls, RoboscribeError), cls
        assert (cls.__doc__ or "").strip(), cls


def test_every_next_step_names_an_action_each_surface_can_word() -> None:
    defaults = [c.next_step for _, c in inspect.getmembers(errors, inspect.isclass)
                if issubclass(c, RoboscribeError) and c.next_step is not None]
    assert all(step.action in ACTIONS for step in defaults)


def test_a_next_step_is_a_tool_call_for_mcp_and_a_command_for_the_cli() -> None:
    error = ConfigError("no such thing", NextStep("list_envs", "for all"))
    assert error.describe("mcp") == "no such thing. Call list_envs for all."
    assert error.describe("cli") == "no such thing. Run `roboscribe-mcp envs` for all."
    assert str(error) == error.describe("mcp")
    assert ConfigError("plain").describe("cli") == "plain"


def test_env_config_resolves_the_name_and_takes_the_cards_horizon() -> None:
    config = env_config("lift")
    assert config.env == "Lift" and config.horizon > 1
    assert env_config("Lift", horizon=33).horizon == 33


def test_an_unsupported_robot_or_controller_is_a_config_error_naming_the_choices() -> None:
    with pytest.raises(ConfigError) as robot:
        env_config("Lift", robot="Fetch")
    assert str(robot.value) == ("unsupported robot 'Fetch'; use one of 'Panda', 'Sawyer', 'IIWA', 'UR5e', 'Kinova3', "
                                "'Jaco' or 'Baxter'")
    with pytest.raises(ConfigError, match="unsupported controller 'OSC'; use one of 'OSC_POSE'"):
        env_config("Lift", controller="OSC")
    assert isinstance(robot.value.__cause__, ValidationError)


def test_env_config_refuses_names_the_model_does_not_know() -> None:
    with pytest.raises(ValidationError):
        EnvConfig(env="Lift", robot="Fetch")
    with pytest.raises(ValidationError):
        EnvConfig(env="TwoArmLift", configuration="sideways")


def test_seeds_set_the_number_of_episodes() -> None:
    request = build_request("Lift", episodes=10, seeds=[7, 3, 9])
    assert request.episodes == 3 and request.seed_list() == [7, 3, 9]
    assert build_request("Lift", episodes=4, seed_start=5).seed_list() == [5, 6, 7, 8]


@pytest.mark.parametrize(("seeds", "expected"), [
    ([], "seeds is empty; leave it out to use seed_start, seed_start+1, ..."),
    ([1, 2, 1], "seeds must be distinct; repeated: 1"),
    ([-3], "seeds=-3: input should be greater than or equal to 0"),
])
def test_bad_seeds_are_refused_with_what_to_change(seeds: list[int], expected: str) -> None:
    with pytest.raises(ConfigError) as caught:
        build_request("Lift", seeds=seeds)
    assert str(caught.value) == expected


def test_the_model_refuses_episodes_that_disagree_with_the_seeds() -> None:
    with pytest.raises(ValidationError, match="episodes is 3 but 1 seeds were given"):
        EvalRequest(config=EnvConfig(env="Lift"), seeds=[4], episodes=3)


def test_a_two_arm_env_takes_two_of_the_robot_opposed_by_default() -> None:
    config = build_request("TwoArmLift").config
    assert (config.configuration, config.robots) == ("opposed", ["Panda", "Panda"])
    config = env_config("twoarmhandover", robot="Sawyer", configuration="parallel")
    assert (config.configuration, config.robots) == ("parallel", ["Sawyer", "Sawyer"])


def test_a_bimanual_robot_takes_the_single_robot_configuration() -> None:
    config = env_config("TwoArmLift", robot="Baxter")
    assert (config.configuration, config.robots) == ("single-robot", "Baxter")


def test_a_single_arm_request_is_unchanged() -> None:
    config = build_request("Lift", robot="UR5e").config
    assert (config.configuration, config.robots) == (None, "UR5e")


@pytest.mark.parametrize(("env", "robot", "configuration", "expected"), [
    ("Lift", "Baxter", None, "Baxter is a bimanual robot, which robosuite puts only in the two-arm tasks; Lift takes "
                             "one single-arm robot: Panda, Sawyer, IIWA, UR5e, Kinova3, Jaco"),
    ("Lift", "Panda", "parallel", "Lift is a single-arm task and takes no configuration (got 'parallel'); leave it out, "
                                  "or pick a two-arm task (TwoArm*) for 'opposed', 'parallel' or 'single-robot'. Call "
                                  "list_envs for the two-arm tasks."),
    ("TwoArmPegInHole", "Baxter", "opposed", "Baxter is one bimanual robot, so TwoArmPegInHole takes it only in "
                                             "configuration 'single-robot', not 'opposed'; for 'opposed' use a "
                                             "single-arm robot (Panda, Sawyer, IIWA, UR5e, Kinova3, Jaco), two of which "
                                             "robosuite places"),
    ("TwoArmHandover", "Jaco", "single-robot", "configuration 'single-robot' needs one bimanual robot (Baxter); Jaco has "
                                               "one arm, so TwoArmHandover takes two of it in 'opposed' (the default) "
                                               "or 'parallel'"),
    ("TwoArmLift", "Panda", "sideways", "unsupported configuration 'sideways'; use one of 'opposed', 'parallel' or "
                                        "'single-robot'"),
])
def test_a_robot_or_configuration_the_env_does_not_take_names_what_works(env: str, robot: str, configuration: str,
                                                                         expected: str) -> None:
    with pytest.raises(ConfigError) as caught:
        build_request(env, robot=robot, configuration=configuration)
    assert caught.value.describe("mcp") == expected


def test_the_episode_cap_is_the_callers_and_counts_seeds() -> None:
    assert build_request("Lift", episodes=50).episodes == 50
    with pytest.raises(BadRequest, match=r"51 episodes is more than this server runs in one call \(50\)"):
        build_request("Lift", episodes=51, max_episodes=50)
    with pytest.raises(BadRequest, match="3 episodes"):
        build_request("Lift", seeds=[1, 2, 3], max_episodes=2)


def test_an_unknown_env_is_refused_before_any_other_check() -> None:
    with pytest.raises(UnknownEnv, match="did you mean 'Lift'"):
        build_request("Lfit", robot="Baxter")


def test_further_request_options_are_validated_too() -> None:
    assert build_request("Lift", frames=True, step_timeout_s=0.5).step_timeout_s == 0.5
    with pytest.raises(ConfigError, match="step_timeout_s=0: input should be greater than 0"):
        build_request("Lift", step_timeout_s=0)
