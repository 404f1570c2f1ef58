"""Turning what a user typed (env, robot, seeds, ...) into an EnvConfig or an EvalRequest: one builder for every surface.

The models hold the checks (Literal robot and controller, seed validators); this module resolves the env name, fills
the card's defaults, refuses what the engine cannot run, and turns a pydantic ValidationError into a ConfigError
whose message names the setting and the values it accepts.
"""

from __future__ import annotations

from typing import Any

from pydantic import ValidationError

from roboscribe_mcp.errors import BadRequest, ConfigError, NextStep
from roboscribe_mcp.models.common import DEFAULT_CONTROLLER, DEFAULT_ROBOT, EnvConfig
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


def env_config(env: str, robot: str = DEFAULT_ROBOT, controller: str = DEFAULT_CONTROLLER, horizon: int | None = None,
               control_freq: int = 20) -> EnvConfig:
    """The EnvConfig for a user's env name (any case) and settings; the horizon defaults to the env card's."""
    card = get_card(env)
    try:
        return EnvConfig(env=card.name, robot=robot, controller=controller,
                         horizon=card.default_horizon if horizon is None else horizon, control_freq=control_freq)
    except ValidationError as exc:
        raise ConfigError(explain(exc)) from exc


def build_request(env: str, robot: str = DEFAULT_ROBOT, controller: str = DEFAULT_CONTROLLER, horizon: int | None = None,
                  episodes: int = 10, seeds: list[int] | None = None, seed_start: int = 0, success_hold: int = 1,
                  max_episodes: int | None = None, **options: Any) -> EvalRequest:
    """The EvalRequest for a test or a submission; `options` are further EvalRequest fields (frames, step_timeout_s).

    When seeds are given, episodes is their count. Raises UnknownEnv, ConfigError (a two-arm env, a bad setting) or
    BadRequest (more episodes than `max_episodes`).
    """
    config = env_config(env, robot, controller, horizon)
    if get_card(config.env).two_arm:
        # The engine builds one single-arm robot per env (EnvConfig has one robot), so these would only crash.
        raise ConfigError(f"{config.env} is a two-arm task, and the evaluation engine runs single-arm envs only for now",
                          NextStep("list_envs", "and pick an env that is not two-arm"))
    if seeds:
        episodes = len(seeds)
    if max_episodes is not None and episodes > max_episodes:
        raise BadRequest(f"{episodes} episodes is more than this server runs in one call ({max_episodes}); ask for fewer")
    try:
        return EvalRequest(config=config, episodes=episodes, seeds=seeds, seed_start=seed_start,
                           success_hold=success_hold, **options)
    except ValidationError as exc:
        raise ConfigError(explain(exc)) from exc
