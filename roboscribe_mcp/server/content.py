"""The MCP resources (env cards, robot cards, constraints, reference policies, templates, submissions, runs) and prompts."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated

import anyio.to_thread
from mcp.server.mcpserver import Context, MCPServer
from mcp.server.mcpserver.exceptions import ResourceNotFoundError
from mcp.shared.exceptions import MCPError
from mcp.types import INVALID_PARAMS
from mcp.types import Resource as MCPResource
from pydantic import Field

from roboscribe_mcp.models.common import SUPPORTED_ROBOTS
from roboscribe_mcp.models.env import EnvCard
from roboscribe_mcp.errors import ConfigError, EngineError, PolicyFileError, UnknownEnv
from roboscribe_mcp.models.server import EnvList
from roboscribe_mcp.server import prompting
from roboscribe_mcp.server.files import list_submissions, read_submission
from roboscribe_mcp.server.settings import ServerSettings
from roboscribe_mcp.server.state import state
from roboscribe_mcp.sim import registry, robot_cards

PYTHON = "text/x-python"
_RUN_ID_RE = re.compile(r"^\d{8}-\d{6}-[0-9a-f]{6}$")


def envs() -> str:
    """Every env the server supports, with its one-line description (JSON)."""
    return EnvList(envs=registry.list_envs()).model_dump_json(indent=1)


def env_card(env: str) -> str:
    """The env card: goal, success criterion, observation keys with units, fixed geometry and pitfalls (JSON)."""
    try:
        return registry.get_card(env).model_dump_json(indent=1)
    except UnknownEnv as exc:
        raise ResourceNotFoundError(f"{exc} Read roboscribe://envs for the list.") from exc


def robot_card(robot: str) -> str:
    """The robot card: joints, gripper sign, gap and timing, hand geometry, achieved speeds, reachable workspace (JSON)."""
    try:
        return robot_cards.load_robot_card(robot).model_dump_json(indent=1)
    except ConfigError as exc:
        raise ResourceNotFoundError(str(exc)) from exc


def constraints() -> str:
    """Domain constraints for policy writers: action format and frame, delta scaling, gripper sign and timing."""
    text = prompting.constraints_text()
    if text is None:
        raise ResourceNotFoundError("constraints.md is not installed with this server; use inspect_env for the action format")
    return text


def _shipped(kind: str, name: str, what: str) -> str:
    files = prompting.py_files(kind)
    path = files.get(name.removesuffix(".py"))
    if path is None:
        listing = ", ".join(files) or "none"
        raise ResourceNotFoundError(f"no {what} named {name!r}; available: {listing}")
    return path.read_text(encoding="utf-8")


def reference_policy(name: str) -> str:
    """A reference policy shipped with the server, its measured success rate in its header."""
    return _shipped("policies", name, "reference policy")


def policy_template(name: str) -> str:
    """A policy template shipped with the server, with the critical math filled in."""
    return _shipped("templates", name, "template")


async def submitted_policy(name: str, ctx: Context) -> str:
    """A policy saved by submit_policy: its header states the measured success, seeds and hash."""
    try:
        return read_submission(state(ctx).submissions_dir, name)
    except PolicyFileError as exc:
        raise ResourceNotFoundError(str(exc)) from exc


async def run_report(run_id: str, ctx: Context) -> str:
    """The full evaluation report of a run (JSON): every episode with its evidence, phases, probes and output."""
    try:
        report = await anyio.to_thread.run_sync(state(ctx).engine.load_report, run_id)
    except EngineError as exc:
        raise ResourceNotFoundError(str(exc)) from exc
    return report.model_dump_json(indent=1)


async def episode_video(run_id: str, episode: str, ctx: Context) -> bytes:
    """An mp4 of one whole episode of a run, rendered on first read (a few seconds per hundred steps)."""
    engine = state(ctx).engine
    if not episode.isdigit():
        raise ResourceNotFoundError(f"episode must be an index such as 0, not {episode!r}")
    index = int(episode)
    try:
        await anyio.to_thread.run_sync(engine.load_report, run_id)  # validates the run id before any path is built
        cached = engine.runs_dir / run_id / f"{run_id}_episode_{index}.mp4"
        path = cached if cached.is_file() else await anyio.to_thread.run_sync(engine.render_video, run_id, index)
    except EngineError as exc:
        raise ResourceNotFoundError(str(exc)) from exc
    return await anyio.to_thread.run_sync(Path(path).read_bytes)


_RESOURCES = (
    ("roboscribe://envs", envs, "application/json"),
    ("roboscribe://envs/{env}", env_card, "application/json"),
    ("roboscribe://robots/{robot}", robot_card, "application/json"),
    ("roboscribe://constraints", constraints, "text/markdown"),
    ("roboscribe://reference/{name}", reference_policy, PYTHON),
    ("roboscribe://templates/{name}", policy_template, PYTHON),
    ("roboscribe://policies/{name}", submitted_policy, PYTHON),
    ("roboscribe://runs/{run_id}/report", run_report, "application/json"),
    ("roboscribe://runs/{run_id}/videos/{episode}", episode_video, "video/mp4"),
)


def register_resources(server: MCPServer) -> None:
    for uri, fn, mime in _RESOURCES:
        server.resource(uri, name=fn.__name__, description=fn.__doc__, mime_type=mime)(fn)


def concrete_resources(settings: ServerSettings) -> list[MCPResource]:
    """The files behind the templates as they are now, so a client can list them (they change while the server runs)."""
    out = [
        MCPResource(uri=f"roboscribe://envs/{e.name}", name=f"env card {e.name}", description=e.description,
                    mime_type="application/json")
        for e in registry.list_envs()
    ]
    for robot in SUPPORTED_ROBOTS:
        out.append(MCPResource(uri=f"roboscribe://robots/{robot}", name=f"robot card {robot}",
                               description=f"{robot}: measured joints, gripper, hand geometry, speeds and reach",
                               mime_type="application/json"))
    for stem, path in prompting.py_files("policies").items():
        out.append(MCPResource(uri=f"roboscribe://reference/{stem}", name=f"reference policy {stem}",
                               description=_first_line(path), mime_type=PYTHON))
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

def _card(env: str | None) -> EnvCard | None:
    if not env:
        return None
    try:
        return registry.get_card(env)
    except UnknownEnv as exc:
        raise MCPError(code=INVALID_PARAMS, message=str(exc)) from exc


def design_phases(
    task: Annotated[str, Field(description="the manipulation task in plain language")],
    env: Annotated[str | None, Field(description="robosuite env name, when already chosen (detect_env finds it)")] = None,
) -> str:
    """Draft a phase plan for a task (name, goal, control strategy and exit condition per phase) for a human to review."""
    return prompting.design_phases(task, _card(env))


def write_policy(
    task: Annotated[str, Field(description="the manipulation task in plain language")],
    env: Annotated[str, Field(description="robosuite env name, e.g. 'Lift'")],
    plan: Annotated[str | None, Field(description="the approved phase plan (from design_phases), if there is one")] = None,
    robot: Annotated[str, Field(description="robot model")] = "Panda",
    controller: Annotated[str, Field(description="arm controller")] = "OSC_POSE",
) -> str:
    """Write a policy file for a task and env, following a phase plan, with the env card and constraints attached."""
    card = _card(env)
    assert card is not None
    try:
        return prompting.write_policy(task, card, robot, controller, plan)
    except ConfigError as exc:  # an unknown robot, or its card missing
        raise MCPError(code=INVALID_PARAMS, message=str(exc)) from exc


async def revise_policy(
    report: Annotated[str, Field(description=(
        "the run_id of a test_policy report (its diagnosis and tested code are attached), or the diagnosis text"))],
    ctx: Context,
    code: Annotated[str | None, Field(description="the policy as tested, when report is text")] = None,
) -> str:
    """Revise a policy from its evaluation report with minimal patch-style edits that keep the working phases."""
    card = None
    diagnosis = report
    if _RUN_ID_RE.fullmatch(report.strip()):
        engine = state(ctx).engine
        run_id = report.strip()
        try:
            loaded = await anyio.to_thread.run_sync(engine.load_report, run_id)
        except EngineError as exc:
            raise MCPError(code=INVALID_PARAMS, message=str(exc)) from exc
        diagnosis = loaded.diagnosis
        card = _card(loaded.config.env)
        if code is None:
            tested = engine.runs_dir / run_id / "policy.py"
            code = tested.read_text(encoding="utf-8") if tested.is_file() else None
    return prompting.revise_policy(diagnosis, code, card)


def register_prompts(server: MCPServer) -> None:
    for fn, title in ((design_phases, "Design a phase plan"), (write_policy, "Write a policy"),
                      (revise_policy, "Revise a policy from its report")):
        server.prompt(title=title)(fn)
