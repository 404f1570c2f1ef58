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
        env_config("Lift", robot="Baxter")
    assert str(robot.value) == ("unsupported robot 'Baxter'; use one of 'Panda', 'Sawyer', 'IIWA', 'UR5e', 'Kinova3' "
                                "or 'Jaco'")
    with pytest.raises(ConfigError, match="unsupported controller 'OSC'; use one of 'OSC_POSE'"):
        env_config("Lift", controller="OSC")
    assert isinstance(robot.value.__cause__, ValidationError)


def test_env_config_refuses_names_the_model_does_not_know() -> None:
    with pytest.raises(ValidationError):
        EnvConfig(env="Lift", robot="Baxter")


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


def test_a_two_arm_env_is_refused_with_the_next_step() -> None:
    with pytest.raises(ConfigError) as caught:
        build_request("TwoArmLift")
    assert caught.value.describe("mcp").endswith("single-arm envs only for now. Call list_envs and pick an env that "
                                                 "is not two-arm.")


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
