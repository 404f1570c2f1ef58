"""The MCP resources (env cards, robot cards, constraints, reference policies, templates, submissions, runs) and prompts."""

from __future__ import annotations

import functools
import inspect
import re
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import anyio.to_thread
from mcp.server.mcpserver import Context, MCPServer
from mcp.server.mcpserver.exceptions import ResourceError, ResourceNotFoundError
from mcp.server.mcpserver.prompts import Prompt
from mcp.shared.exceptions import MCPError
from mcp.types import INVALID_PARAMS
from mcp.types import Resource as MCPResource
from pydantic import Field, ValidationError

from roboscribe_mcp.errors import (
    PolicyFileError,
    RoboscribeError,
    UnknownConstraintSection,
    UnknownEnv,
    UnknownEpisode,
    UnknownRobot,
    UnknownRun,
)
from roboscribe_mcp.models.common import DEFAULT_CONTROLLER, DEFAULT_ROBOT, SUPPORTED_ROBOTS, ControllerName, RobotName
from roboscribe_mcp.models.env import EnvCard
from roboscribe_mcp.models.server import EnvList
from roboscribe_mcp.server import prompting
from roboscribe_mcp.server.files import list_submissions, read_submission
from roboscribe_mcp.server.settings import ServerSettings
from roboscribe_mcp.server.state import state
from roboscribe_mcp.sim import registry, robot_cards
from roboscribe_mcp.sim.requests import explain

PYTHON = "text/x-python"
_RUN_ID_RE = re.compile(r"^\d{8}-\d{6}-[0-9a-f]{6}$")
# Errors that mean "no such resource" (-32602); any other deliberate error is a resource error (-32603).
_NOT_FOUND = (UnknownEnv, UnknownRobot, UnknownConstraintSection, UnknownRun, UnknownEpisode, PolicyFileError)


def _resource(fn: Callable[..., Any]) -> Callable[..., Any]:
    """`fn` as a resource handler whose deliberate errors reach the client as the SDK's resource errors, worded."""

    @functools.wraps(fn)
    async def read(*args: Any, **kwargs: Any) -> Any:
        try:
            if inspect.iscoroutinefunction(fn):
                return await fn(*args, **kwargs)
            return await anyio.to_thread.run_sync(functools.partial(fn, *args, **kwargs))
        except RoboscribeError as exc:
            kind = ResourceNotFoundError if isinstance(exc, _NOT_FOUND) else ResourceError
            raise kind(exc.describe("mcp")) from exc

    return read


def envs() -> str:
    """Every env the server supports, with its one-line description (JSON)."""
    return EnvList(envs=registry.list_envs()).model_dump_json(indent=1)


def env_card(env: str) -> str:
    """The env card for the default robot: goal, success criterion, observation keys with units, fixed geometry and
    pitfalls (JSON). roboscribe://envs/{env}/{robot} words it for another robot."""
    return registry.get_card(env).model_dump_json(indent=1)


def env_card_for_robot(env: str, robot: str) -> str:
    """The env card worded for one robot: its gripper's keys, command signs and timing (JSON)."""
    return registry.get_card(env, robot).model_dump_json(indent=1)


def robot_card(robot: str) -> str:
    """The robot card: joints, gripper sign, gap and timing, hand geometry, achieved speeds, reachable workspace (JSON)."""
    return robot_cards.load_robot_card(robot).model_dump_json(indent=1)


def constraints() -> str:
    """Domain constraints for policy writers, all sections, for the default robot: action format and frame, delta
    scaling, gripper sign and timing, each env family's geometry. One section for one robot:
    roboscribe://constraints/{section}/{robot}."""
    return _constraints(prompting.ALL_SECTIONS, DEFAULT_ROBOT)


def constraints_section(section: str) -> str:
    """One section of the domain constraints (general, robot, lift, stack, pick_place, nut, door, wipe, tool_hang,
    two_arm, or all), worded for the default robot."""
    return _constraints(section, DEFAULT_ROBOT)


def constraints_section_for_robot(section: str, robot: str) -> str:
    """One section of the domain constraints worded for one robot: its gripper, hand, wrist and measured figures."""
    return _constraints(section, robot)


def _constraints(section: str, robot: str) -> str:
    text = prompting.constraint_section(section, robot_cards.resolve_robot(robot))
    if text is None:
        raise ResourceNotFoundError("the constraints are not installed with this server; use inspect_env for the action format")
    return text


def _shipped(kind: str, name: str, what: str) -> str:
    files = prompting.py_files(kind)
    path = files.get(name.removesuffix(".py"))
    if path is None:
        listing = ", ".join(files) or "none"
        raise ResourceNotFoundError(f"no {what} named {name!r}; available: {listing}")
    return path.read_text(encoding="utf-8")


def reference_policy(name: str) -> str:
    """A reference policy shipped with the server (for the robot in its ROBOT constant, the Panda), its measured
    success rate in its header. The robot-generic ones (marked so in the resource list) are also served for any
    supported robot as roboscribe://reference/{name}/{robot}; the others are the Panda's only."""
    return _shipped("policies", name, "reference policy")


def reference_policy_for_robot(name: str, robot: str) -> str:
    """A robot-generic reference policy (the resource list marks which are) for one robot: its robot-constants
    block (gripper sign, close timing, gap, pad and palm offsets, wrist limits) rendered from that robot's card. A
    Panda-only reference answers with an error: adapt its gripper and hand figures from roboscribe://robots/{robot}."""
    return robot_cards.with_robot_constants(reference_policy(name), robot_cards.load_robot_card(robot))


def policy_template(name: str) -> str:
    """A policy template shipped with the server, with the critical math filled in."""
    return _shipped("templates", name, "template")


async def submitted_policy(name: str, ctx: Context) -> str:
    """A policy saved by submit_policy: its header states the measured success, seeds and hash."""
    return read_submission(state(ctx).submissions_dir, name)


async def run_report(run_id: str, ctx: Context) -> str:
    """The full evaluation report of a run (JSON): every episode with its evidence, phases, probes and output."""
    report = await anyio.to_thread.run_sync(state(ctx).engine.load_report, run_id)
    return report.model_dump_json(indent=1)


async def episode_video(run_id: str, episode: str, ctx: Context) -> bytes:
    """An mp4 of one whole episode of a run, rendered on first read (a few seconds per hundred steps).

    For the scene at a given step, another camera or a close-up, call show_episode with steps=[N] instead: it
    renders just those frames, with no need to decode the video.
    """
    engine = state(ctx).engine
    if not episode.isdigit():
        raise ResourceNotFoundError(f"episode must be an index such as 0, not {episode!r}")
    index = int(episode)
    await anyio.to_thread.run_sync(engine.load_report, run_id)  # validates the run id before any path is built
    cached = engine.runs_dir / run_id / f"{run_id}_episode_{index}.mp4"
    path = cached if cached.is_file() else await anyio.to_thread.run_sync(engine.render_video, run_id, index)
    return await anyio.to_thread.run_sync(Path(path).read_bytes)


_RESOURCES = (
    ("roboscribe://envs", envs, "application/json"),
    ("roboscribe://envs/{env}", env_card, "application/json"),
    ("roboscribe://envs/{env}/{robot}", env_card_for_robot, "application/json"),
    ("roboscribe://robots/{robot}", robot_card, "application/json"),
    ("roboscribe://constraints", constraints, "text/markdown"),
    ("roboscribe://constraints/{section}", constraints_section, "text/markdown"),
    ("roboscribe://constraints/{section}/{robot}", constraints_section_for_robot, "text/markdown"),
    ("roboscribe://reference/{name}", reference_policy, PYTHON),
    ("roboscribe://reference/{name}/{robot}", reference_policy_for_robot, PYTHON),
    ("roboscribe://templates/{name}", policy_template, PYTHON),
    ("roboscribe://policies/{name}", submitted_policy, PYTHON),
    ("roboscribe://runs/{run_id}/report", run_report, "application/json"),
    ("roboscribe://runs/{run_id}/videos/{episode}", episode_video, "video/mp4"),
)


def register_resources(server: MCPServer) -> None:
    for uri, fn, mime in _RESOURCES:
        # A docstring wrapped for the source reads as one paragraph.
        server.resource(uri, name=fn.__name__, description=" ".join((fn.__doc__ or "").split()), mime_type=mime)(_resource(fn))


def concrete_resources(settings: ServerSettings) -> list[MCPResource]:
    """The files behind the templates as they are now, so a client can list them (they change while the server runs)."""
    out = [
        MCPResource(uri=f"roboscribe://envs/{e.name}", name=f"env card {e.name}", description=e.description,
                    mime_type="application/json")
        for e in registry.list_envs()
    ]
    for robot in SUPPORTED_ROBOTS:
        out.append(MCPResource(uri=f"roboscribe://robots/{robot}", name=f"robot card {robot}",
                               description=f"{robot}: measured joints, gripper, hand geometry, speeds and reach "
                                           f"({robot_cards.CARD_CONVENTIONS})",
                               mime_type="application/json"))
    for stem, path in prompting.py_files("policies").items():
        generic = robot_cards.ROBOT_BLOCK_START in path.read_text(encoding="utf-8")
        scope = (f"robot-generic: roboscribe://reference/{stem}/<robot> renders it for any robot" if generic
                 else "Panda only: take its gripper and hand figures from roboscribe://robots/<robot> for another robot")
        out.append(MCPResource(uri=f"roboscribe://reference/{stem}", name=f"reference policy {stem}",
                               description=f"{_first_line(path) or stem} ({scope})", mime_type=PYTHON))
    for stem, path in prompting.py_files("templates").items():
        out.append(MCPResource(uri=f"roboscribe://templates/{stem}", name=f"template {stem}",
                               description=_first_line(path), mime_type=PYTHON))
    for name in list_submissions(settings.submissions_dir):
        out.append(MCPResource(uri=f"roboscribe://policies/{name}", name=f"submitted policy {name}", mime_type=PYTHON))
    return out


def _first_line(path: Path) -> str | None:
    try:
        with path.open(encoding="utf-8") as handle:
            for line in handle:
                line = line.strip().strip('"').strip("#").strip()
                if line:
                    return line[:200]
    except (OSError, UnicodeDecodeError):
        return None
    return None


# --- prompts ---

class _Prompt(Prompt):
    """A prompt whose wrong arguments and deliberate errors reach the client as clear invalid-params errors.

    The SDK turns both into a bare "Internal server error" (it wraps whatever the function raised in a ValueError),
    so the arguments are checked against the prompt's own list first, and the wrapped cause is worded here.
    """

    async def render(self, arguments: dict[str, Any] | None, context: Context) -> Any:
        takes = {a.name: a.required for a in self.arguments or []}
        given = set(arguments or {})
        unexpected = sorted(given - set(takes))
        missing = sorted(name for name, required in takes.items() if required and name not in given)
        if unexpected or missing:
            problem = (f"{self.name} takes no argument {', '.join(map(repr, unexpected))}" if unexpected
                       else f"{self.name} needs {', '.join(map(repr, missing))}")
            listing = ", ".join(f"{name} (required)" if required else name for name, required in takes.items())
            raise MCPError(code=INVALID_PARAMS, message=f"{problem}; its arguments are: {listing}")
        try:
            return await super().render(arguments, context)
        except ValueError as exc:
            cause = exc.__cause__
            if isinstance(cause, RoboscribeError):
                raise MCPError(code=INVALID_PARAMS, message=cause.describe("mcp")) from cause
            if isinstance(cause, ValidationError):
                raise MCPError(code=INVALID_PARAMS, message=f"{self.name}: {explain(cause)}") from cause
            raise


def design_phases(
    task: Annotated[str, Field(description="the manipulation task in plain language")],
    env: Annotated[str | None, Field(description="robosuite env name, when already chosen (detect_env finds it)")] = None,
    robot: Annotated[RobotName, Field(description="robot model")] = DEFAULT_ROBOT,
) -> str:
    """Draft a phase plan for a task (name, goal, control strategy and exit condition per phase) for a human to review."""
    return prompting.design_phases(task, registry.get_card(env, robot) if env else None, robot)


def write_policy(
    task: Annotated[str, Field(description="the manipulation task in plain language")],
    env: Annotated[str, Field(description="robosuite env name, e.g. 'Lift'")],
    plan: Annotated[str | None, Field(description="the approved phase plan (from design_phases), if there is one")] = None,
    robot: Annotated[RobotName, Field(description="robot model")] = DEFAULT_ROBOT,
    controller: Annotated[ControllerName, Field(description="arm controller")] = DEFAULT_CONTROLLER,
) -> str:
    """Write a policy file for a task and env, following a phase plan, with the env card and constraints attached."""
    return prompting.write_policy(task, registry.get_card(env, robot), robot, controller, plan)


async def revise_policy(
    report: Annotated[str, Field(description=(
        "the run_id of a test_policy report (its diagnosis and tested code are attached), or the diagnosis text"))],
    ctx: Context,
    code: Annotated[str | None, Field(description="the policy as tested, when report is text")] = None,
) -> str:
    """Revise a policy from its evaluation report with minimal patch-style edits that keep the working phases."""
    card: EnvCard | None = None
    robot = DEFAULT_ROBOT
    diagnosis = report
    if _RUN_ID_RE.fullmatch(report.strip()):
        engine = state(ctx).engine
        run_id = report.strip()
        loaded = await anyio.to_thread.run_sync(engine.load_report, run_id)
        diagnosis = loaded.diagnosis
        robot = loaded.config.robot
        card = registry.get_card(loaded.config.env, robot)
        if code is None:
            tested = engine.runs_dir / run_id / "policy.py"
            code = tested.read_text(encoding="utf-8") if tested.is_file() else None
    return prompting.revise_policy(diagnosis, code, card, robot)


def register_prompts(server: MCPServer) -> None:
    for fn, title in ((design_phases, "Design a phase plan"), (write_policy, "Write a policy"),
                      (revise_policy, "Revise a policy from its report")):
        server.add_prompt(_Prompt.from_function(fn, title=title))
