"""Turning what a user typed (env, robot, seeds, ...) into an EnvConfig or an EvalRequest: one builder for every surface.

The models hold the checks (Literal robot and controller, seed validators); this module resolves the env name, fills
the card's defaults, refuses what the engine cannot run, and turns a pydantic ValidationError into a ConfigError
whose message names the setting and the values it accepts.
"""

from __future__ import annotations

from typing import Any

from pydantic import ValidationError

from roboscribe_mcp.errors import BadRequest, ConfigError, NextStep, RobotNotInEnv
from roboscribe_mcp.models.common import (BIMANUAL_ROBOTS, DEFAULT_CONTROLLER, DEFAULT_ROBOT, SUPPORTED_ROBOTS,
                                          TWO_ARM_CONFIGURATIONS, EnvConfig)
from roboscribe_mcp.models.env import EnvCard
from roboscribe_mcp.models.eval import EvalRequest
from roboscribe_mcp.sim.registry import get_card


def explain(exc: ValidationError) -> str:
    """One sentence per invalid setting: 'unsupported robot 'Baxter'; use one of ...', 'horizon=0: ...'."""
    parts = []
    for error in exc.errors(include_url=False):
        field = ".".join(str(p) for p in error["loc"] if not isinstance(p, int))
        if error["type"] == "literal_error":
            parts.append(f"unsupported {field} {error['input']!r}; use one of {error['ctx']['expected']}")
        elif error["type"] == "value_error":
            parts.append(str(error["ctx"]["error"]))
        else:
            parts.append(f"{field}={error['input']!r}: {error['msg'][0].lower()}{error['msg'][1:]}")
    return "; ".join(parts)


def placement(card: EnvCard, robot: str, configuration: str | None) -> str | None:
    """The env_configuration for `robot` in the card's env (None for a single-arm env), or RobotNotInEnv naming what works.

    A two-arm task takes two single-arm robots of the same model ('opposed', the default, or 'parallel') or one
    bimanual robot ('single-robot', the default for it); a single-arm task takes a single-arm robot and no
    configuration. Names that are no robot or no configuration at all are left to EnvConfig's own check.
    """
    if robot not in SUPPORTED_ROBOTS + BIMANUAL_ROBOTS or (configuration is not None
                                                          and configuration not in TWO_ARM_CONFIGURATIONS):
        return configuration
    singles, bimanual = ", ".join(SUPPORTED_ROBOTS), ", ".join(BIMANUAL_ROBOTS)
    if not card.two_arm:
        if configuration is not None:
            raise RobotNotInEnv(f"{card.name} is a single-arm task and takes no configuration (got {configuration!r}); "
                                "leave it out, or pick a two-arm task (TwoArm*) for 'opposed', 'parallel' or 'single-robot'",
                                NextStep("list_envs", "for the two-arm tasks"))
        if robot in BIMANUAL_ROBOTS:
            raise RobotNotInEnv(f"{robot} is a bimanual robot, which robosuite puts only in the two-arm tasks; {card.name} "
                                f"takes one single-arm robot: {singles}")
        return None
    if robot in BIMANUAL_ROBOTS:
        if configuration in (None, "single-robot"):
            return "single-robot"
        raise RobotNotInEnv(f"{robot} is one bimanual robot, so {card.name} takes it only in configuration "
                            f"'single-robot', not {configuration!r}; for {configuration!r} use a single-arm robot "
                            f"({singles}), two of which robosuite places")
    if configuration == "single-robot":
        raise RobotNotInEnv(f"configuration 'single-robot' needs one bimanual robot ({bimanual}); {robot} has one arm, "
                            f"so {card.name} takes two of it in 'opposed' (the default) or 'parallel'")
    return configuration or "opposed"


def env_config(env: str, robot: str = DEFAULT_ROBOT, controller: str = DEFAULT_CONTROLLER, horizon: int | None = None,
               control_freq: int = 20, configuration: str | None = None) -> EnvConfig:
    """The EnvConfig for a user's env name (any case) and settings; the horizon defaults to the env card's.

    For a two-arm task the configuration defaults to 'opposed' (two robots of the model `robot`) or, for a
    bimanual robot, 'single-robot'. Raises UnknownEnv, RobotNotInEnv or ConfigError.
    """
    card = get_card(env)
    try:
        return EnvConfig(env=card.name, robot=robot, controller=controller,
                         horizon=card.default_horizon if horizon is None else horizon, control_freq=control_freq,
                         configuration=placement(card, robot, configuration))
    except ValidationError as exc:
        raise ConfigError(explain(exc)) from exc


def build_request(env: str, robot: str = DEFAULT_ROBOT, controller: str = DEFAULT_CONTROLLER, horizon: int | None = None,
                  episodes: int = 10, seeds: list[int] | None = None, seed_start: int = 0, success_hold: int = 1,
                  max_episodes: int | None = None, configuration: str | None = None, **options: Any) -> EvalRequest:
    """The EvalRequest for a test or a submission; `options` are further EvalRequest fields (frames, step_timeout_s).

    When seeds are given, episodes is their count. Raises UnknownEnv, ConfigError (a bad setting; RobotNotInEnv for a
    robot or configuration the env does not take) or BadRequest (more episodes than `max_episodes`).
    """
    config = env_config(env, robot, controller, horizon, configuration=configuration)
    if seeds:
        episodes = len(seeds)
    if max_episodes is not None and episodes > max_episodes:
        raise BadRequest(f"{episodes} episodes is more than this server runs in one call ({max_episodes}); ask for fewer")
    try:
        return EvalRequest(config=config, episodes=episodes, seeds=seeds, seed_start=seed_start,
                           success_hold=success_hold, **options)
    except ValidationError as exc:
        raise ConfigError(explain(exc)) from exc
