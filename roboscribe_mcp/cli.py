"""The `roboscribe-mcp` command: argument parsing and terminal output for every command.

Exit codes: 0 when a command did what was asked (for `test`: every episode succeeded), 1 when it ran but found
nothing or some episodes failed, 2 when it was refused (bad arguments, an unknown env, an unreadable policy file).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Any, Optional

import typer
from pydantic import ValidationError
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table
from typer.core import TyperGroup

from roboscribe_mcp import __version__
from roboscribe_mcp.errors import BadRequest, ConfigError, RoboscribeError
from roboscribe_mcp.models.common import DEFAULT_CONTROLLER, DEFAULT_ROBOT, AnyRobotName, ConfigurationName, ControllerName, RobotName
from roboscribe_mcp.models.eval import EvalReport, EvalRequest

DEFAULT_HTTP_PORT = 8765
DEFAULT_SERVE_PORT = 8780
REFUSED = 2

out = Console()
err = Console(stderr=True)


class _Commands(TyperGroup):
    """Every command runs through here: a deliberate error is printed for the terminal, never as a traceback."""

    def invoke(self, ctx: typer.Context) -> Any:
        try:
            return super().invoke(ctx)
        except RoboscribeError as exc:
            # soft_wrap: the terminal wraps the line, so a path or command in it stays copyable.
            err.print("[red]error:[/red]", escape(exc.describe("cli")), highlight=False, soft_wrap=True)
            raise typer.Exit(REFUSED) from exc


app = typer.Typer(
    name="roboscribe-mcp",
    cls=_Commands,
    help="Turn plain-language manipulation tasks into tested robosuite scripted policies.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

Workers = Annotated[Optional[int], typer.Option(min=1, max=64, help="Simulation workers (default: one per core).")]
Robot = Annotated[AnyRobotName, typer.Option(help="Robot model (a two-arm task gets two of it, or one bimanual Baxter).")]
Configuration = Annotated[Optional[ConfigurationName], typer.Option(
    "--configuration", help="Two-arm tasks: opposed (default), parallel, or single-robot (one bimanual robot).")]
Controller = Annotated[ControllerName, typer.Option(help="Arm controller inside robosuite's BASIC composite controller.")]
Horizon = Annotated[Optional[int], typer.Option(help="Episode length (default: the env card's).")]


def _version_callback(value: bool) -> None:
    if value:
        out.print(f"roboscribe-mcp {__version__}")
        raise typer.Exit()


@app.callback()
def main(
    version: Annotated[bool, typer.Option("--version", callback=_version_callback, is_eager=True, help="Print the version.")] = False,
) -> None:
    """Turn plain-language manipulation tasks into tested robosuite scripted policies."""


@app.command()
def envs(as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False) -> None:
    """List the supported robosuite environments."""
    from roboscribe_mcp.sim.registry import list_envs

    items = list_envs()
    if as_json:
        print(json.dumps([e.model_dump() for e in items], indent=1))
        return
    table = Table("env", "arms", "task")
    for e in items:
        table.add_row(e.name, "two" if e.two_arm else "one", e.description)
    out.print(table)


@app.command()
def detect(description: Annotated[str, typer.Argument(help="The task in plain language.")],
           as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False) -> None:
    """Rank environments against a plain-language task description."""
    from roboscribe_mcp.sim.registry import detect_env

    found = detect_env(description)
    if as_json:
        print(json.dumps([c.model_dump() for c in found], indent=1))
        return
    if not found:
        err.print("no environment matches that description; run `roboscribe-mcp envs` to see them all", soft_wrap=True)
        raise typer.Exit(1)
    table = Table("env", "score", "why")
    for c in found:
        table.add_row(c.name, f"{c.score:.2f}", "; ".join(c.reasons))
    out.print(table)


@app.command()
def inspect(
    env: Annotated[str, typer.Argument(help="Environment name, e.g. Lift.")],
    robot: Robot = DEFAULT_ROBOT,
    controller: Controller = DEFAULT_CONTROLLER,
    horizon: Horizon = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
    configuration: Configuration = None,
) -> None:
    """Introspect an environment: observation keys, action meaning, success source, scene facts."""
    from roboscribe_mcp.sim.introspect import introspect

    with err.status(f"introspecting {env} ..."):
        info = introspect(env, robot=robot, controller=controller, horizon=horizon, configuration=configuration)
    if as_json:
        print(info.model_dump_json(indent=1))
        return
    _print_introspection(info)


def _print_introspection(info) -> None:
    data = info.model_dump()
    out.print(f"[bold]{data['env']}[/bold]  robot {data['robot']}  controller {data.get('controller')}  "
              f"control_freq {data.get('control_freq')}  horizon {data.get('horizon')}")
    table = Table(expand=True)
    table.add_column("obs key", no_wrap=True)
    table.add_column("shape", no_wrap=True)
    table.add_column("sample", no_wrap=True, max_width=28, overflow="ellipsis")
    table.add_column("meaning", ratio=1, overflow="fold")
    for o in data.get("observations", []):
        shape = "scalar" if o["scalar"] else str(tuple(o["shape"]))
        table.add_row(o["key"], shape, json.dumps(o["sample"]), o.get("meaning") or "")
    out.print(table)
    action = data.get("action") or {}
    table = Table("action", "name", "range", "meaning")
    for c in action.get("components", []):
        table.add_row(str(c["index"]), c["name"], f"[{c['low']:g}, {c['high']:g}]", c["meaning"][:90])
    out.print(table)
    arms = data.get("arms") or []
    if arms:
        table = Table(f"arm ({data.get('configuration')})", "robot", "action", "obs prefix", "base", "base yaw")
        for a in arms:
            table.add_row(a["name"], a["robot"], a["action_layout"], a["obs_prefix"], json.dumps(a["base_pos"]),
                          f"{a['base_yaw_deg']:g} deg")
        out.print(table)
    facts = data.get("scene_facts") or []
    if facts:
        table = Table("scene fact (EXTRA_OBS)", "unit", "value at seed 0", "meaning")
        for f in facts:
            table.add_row(f["name"], f["unit"], json.dumps(f["value"])[:40], f["description"][:60])
        out.print(table)
    for snippet in data.get("source", []):
        out.print(f"[bold]{snippet['name']}[/bold] ({snippet['defined_in']})")
        out.print(snippet["source"], highlight=False, markup=False)


@app.command()
def source(
    target: Annotated[Optional[str], typer.Argument(help="Dotted name or path inside robosuite (a folder with --list).")] = None,
    start_line: Annotated[Optional[int], typer.Option("--start", min=1, help="First line (with --list, first entry) to show.")] = None,
    max_lines: Annotated[int, typer.Option("--lines", min=1, help="How many lines (with --list, entries).")] = 200,
    search: Annotated[Optional[str], typer.Option("--search", help="Search the robosuite tree for this text instead.")] = None,
    regex: Annotated[bool, typer.Option("--regex", help="Treat --search as a regular expression.")] = False,
    path_glob: Annotated[Optional[str], typer.Option("--glob", "--path-glob", help="Search only files matching this glob, e.g. 'models/assets/**/*.xml'.")] = None,
    context: Annotated[int, typer.Option("--context", "-C", min=0, help="Lines of context around each search hit.")] = 0,
    list_folder: Annotated[bool, typer.Option("--list", help="List the folder TARGET (default the package root) with file sizes.")] = False,
    recursive: Annotated[bool, typer.Option("--recursive", "-r", help="With --list, every file below the folder.")] = False,
) -> None:
    """Read robosuite's source by dotted name or path, list a folder with --list, or search it with --search."""
    from roboscribe_mcp.sim.source import hit_block, list_source, read_source, search_source

    if search is not None:
        found = search_source(search, regex=regex, path_glob=path_glob, context=context, surface="cli")
        for hit in found.hits:
            out.print(hit_block(hit), highlight=False, markup=False, soft_wrap=True)
        err.print(found.message, highlight=False, markup=False)
        return
    if list_folder:
        listing = list_source(target or "", recursive=recursive, start=start_line or 1, max_entries=max_lines,
                              surface="cli")
        for entry in listing.entries:
            size = f"{entry.size_bytes:>10}" if entry.size_bytes is not None else f"{'folder':>10}"
            out.print(f"{size}  {entry.path}", highlight=False, markup=False)
        err.print(listing.message, highlight=False, markup=False)
        return
    if not target:
        raise BadRequest("give a dotted name or a path, --list [FOLDER], or --search PATTERN")
    chunk = read_source(target, start_line=start_line, max_lines=max_lines, surface="cli")
    out.print(chunk.text.rstrip("\n"), highlight=False, markup=False, soft_wrap=True)
    if chunk.message:
        err.print(chunk.message, highlight=False, markup=False, soft_wrap=True)


@app.command()
def test(
    policy: Annotated[Path, typer.Argument(help="Policy file with reset() and get_action(obs).")],
    env: Annotated[str, typer.Option("--env", "-e", help="Environment name.")],
    episodes: Annotated[int, typer.Option("-n", "--episodes", help="Number of episodes.")] = 20,
    seed_start: Annotated[int, typer.Option("--seed-start", help="Seed of the first episode.")] = 0,
    horizon: Horizon = None,
    robot: Robot = DEFAULT_ROBOT,
    controller: Controller = DEFAULT_CONTROLLER,
    workers: Workers = None,
    video: Annotated[Optional[Path], typer.Option(help="Write an mp4 of the first episode (and first failure) here.")] = None,
    frames: Annotated[bool, typer.Option(help="Render a PNG contact sheet of the first failure.")] = False,
    step_timeout: Annotated[float, typer.Option(help="Seconds get_action may take per step.")] = 2.0,
    as_json: Annotated[bool, typer.Option("--json", help="Print the EvalReport as JSON on stdout.")] = False,
    configuration: Configuration = None,
) -> None:
    """Test a policy file over randomized episodes and print a diagnosis (exit code 0 only if every episode succeeded)."""
    from roboscribe_mcp.sim.engine import Engine
    from roboscribe_mcp.sim.policy_files import load_policy_file
    from roboscribe_mcp.sim.requests import build_request

    from roboscribe_mcp.sim.robot_cards import rendered_for_robot

    request = build_request(env, robot, controller, horizon, episodes, seed_start=seed_start, frames=frames,
                            step_timeout_s=step_timeout, configuration=configuration)
    source = load_policy_file(policy)
    code, note = rendered_for_robot(source.code, robot)
    if note is not None:
        err.print(f"{policy.name}: {note}.", highlight=False, markup=False)
        source = source.model_copy(update={"code": code})
    with Engine(workers=workers) as engine:
        report = _run_with_progress(engine, source, request)
        if video is not None:
            chosen = {0}
            first_failure = next((e.index for e in report.episodes if not e.success and e.steps), None)
            if first_failure is not None:
                chosen.add(first_failure)
            with err.status("rendering video ..."):
                for index in sorted(chosen):
                    if report.episodes[index].steps:
                        report.videos.append(str(engine.render_video(report.run_id, index, video)))
    if as_json:
        print(report.model_dump_json(indent=1))
    else:
        _print_report(report)
    raise typer.Exit(0 if report.succeeded == report.requested else 1)


@app.command()
def probe(
    env: Annotated[str, typer.Argument(help="Environment name, e.g. Lift.")],
    actions: Annotated[Optional[str], typer.Option(help="JSON list of action vectors, e.g. '[[0,0,0,0,0,0,1]]'.")] = None,
    repeat: Annotated[int, typer.Option(min=1, help="Apply the --actions list this many times over.")] = 1,
    policy: Annotated[Optional[Path], typer.Option(help="Run this policy file (in the sandbox) instead of --actions.")] = None,
    steps: Annotated[Optional[int], typer.Option(min=1, help="Steps to run the --policy (default 200).")] = None,
    seed: Annotated[int, typer.Option(min=0, help="Scene seed.")] = 0,
    fields: Annotated[Optional[list[str]], typer.Option("--field", help="Observation key to show (repeat for more).")] = None,
    jacobian: Annotated[bool, typer.Option(help="Also give the eef Jacobian at each step.")] = False,
    joint_limits: Annotated[bool, typer.Option(help="Also give the arm joints' limits.")] = False,
    robot: Robot = DEFAULT_ROBOT,
    controller: Controller = DEFAULT_CONTROLLER,
    as_json: Annotated[bool, typer.Option("--json", help="Print the ProbeResult as JSON on stdout.")] = False,
    configuration: Configuration = None,
) -> None:
    """Run a few steps from a seed (an action list or a policy) and show the observations, finger gap and contacts."""
    from roboscribe_mcp.server.text import probe as probe_text
    from roboscribe_mcp.sim.engine import Engine
    from roboscribe_mcp.sim.policy_files import load_policy_file

    listed = None
    if actions is not None:
        try:
            listed = json.loads(actions) * repeat
        except (json.JSONDecodeError, TypeError):
            raise BadRequest(f"--actions must be a JSON list of action vectors, e.g. '[[0,0,0,0,0,0,1]]'; got {actions!r}") from None
    code = load_policy_file(policy).code if policy is not None else None
    with Engine(workers=1) as engine, err.status(f"probing {env} ..."):
        result = engine.probe(env, seed, robot=robot, controller=controller, configuration=configuration, actions=listed, code=code, steps=steps,
                              fields=fields, jacobian=jacobian, joint_limits=joint_limits)
    if as_json:
        print(result.model_dump_json(indent=1))
    else:
        out.print(probe_text(result), highlight=False, markup=False, soft_wrap=True)


@app.command()
def record(
    policy: Annotated[Path, typer.Argument(help="Policy file with reset() and get_action(obs).")],
    env: Annotated[str, typer.Option("--env", "-e", help="Environment name.")],
    output: Annotated[Path, typer.Option("-o", "--out", help="The HDF5 file to write (robomimic layout).")],
    demos: Annotated[int, typer.Option("-n", "--demos", min=1, help="Demos the file should hold.")] = 100,
    robot: Robot = DEFAULT_ROBOT,
    controller: Controller = DEFAULT_CONTROLLER,
    horizon: Horizon = None,
    cameras: Annotated[Optional[str], typer.Option(help="Cameras to record, e.g. agentview,robot0_eye_in_hand.")] = None,
    size: Annotated[int, typer.Option(min=8, max=1024, help="Image height and width in pixels.")] = 84,
    depth: Annotated[bool, typer.Option(help="Record each camera's depth too.")] = False,
    action_noise: Annotated[float, typer.Option(min=0, help="Noise scale added to the actions (0: none).")] = 0.0,
    noise_kind: Annotated[str, typer.Option(help="gaussian (scale = std) or uniform (scale = half width).")] = "gaussian",
    noise_entries: Annotated[Optional[str], typer.Option(help="Action entries to perturb, e.g. 0,1,2 (default: all but the gripper).")] = None,
    keep_all: Annotated[bool, typer.Option("--all", help="Keep failed episodes too (attribute success=false).")] = False,
    max_attempts: Annotated[Optional[int], typer.Option(min=1, help="Most episodes to try (default 3 per demo + 10).")] = None,
    seed_start: Annotated[int, typer.Option(help="Seed of the first attempt.")] = 0,
    valid_fraction: Annotated[float, typer.Option(min=0, max=0.9, help="Share of demos in mask/valid.")] = 0.1,
    subtasks: Annotated[Optional[str], typer.Option(help="MimicGen signals as SIGNAL:PHASE pairs, e.g. grasp:lift,place:release (default: one per phase).")] = None,
    verify: Annotated[str, typer.Option(help=(
        "all: replay every kept demo from its initial state and compare its states; none: no replay (faster; "
        "demos marked verified=false)."))] = "all",
    workers: Workers = None,
    resume: Annotated[bool, typer.Option(help="Continue an interrupted recording, or append to the file (env_args must match).")] = False,
    ray: Annotated[Optional[str], typer.Option("--ray", metavar="ADDRESS|local", help=(
        "Run the workers as Ray actors on the cluster at ADDRESS, or on a Ray instance started here (local); "
        "needs pip install 'roboscribe-mcp[ray]'."))] = None,
    configuration: Configuration = None,
) -> None:
    """Record a policy's successful episodes as a robomimic/MimicGen HDF5 dataset (exit code 1 if fewer than -n)."""
    from roboscribe_mcp.sim.policy_files import load_policy_file
    from roboscribe_mcp.sim.record import RecordOptions, check_recordable, parse_subtasks, partial_path
    from roboscribe_mcp.sim.record import record as record_demos
    from roboscribe_mcp.sim.requests import build_request
    from roboscribe_mcp.sim.worker.recording import ActionNoise, RecordSpec

    if noise_kind not in ("gaussian", "uniform"):
        raise BadRequest(f"--noise-kind is gaussian or uniform; got {noise_kind!r}")
    if verify not in ("all", "none"):
        raise BadRequest(f"--verify is all or none; got {verify!r}")
    try:
        entries = tuple(int(x) for x in noise_entries.split(",")) if noise_entries else None
    except ValueError:
        raise BadRequest(f"--noise-entries takes action indices separated by commas, e.g. 0,1,2; got {noise_entries!r}") from None
    request = build_request(env, robot, controller, horizon, 1, configuration=configuration)
    check_recordable(request)
    spec = RecordSpec(cameras=tuple(c.strip() for c in cameras.split(",") if c.strip()) if cameras else (), size=size,
                      depth=depth, noise=ActionNoise(noise_kind, action_noise, entries), keep_failures=keep_all,
                      verify=verify)
    options = RecordOptions(out=output, demos=demos, max_attempts=max_attempts, seed_start=seed_start, spec=spec,
                            workers=workers, resume=resume, valid_fraction=valid_fraction,
                            subtasks=parse_subtasks(subtasks), ray=ray)
    source = load_policy_file(policy)
    columns = (TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("kept, {task.fields[tried]} tried"),
               TextColumn("{task.fields[rate]}"), TimeElapsedColumn(), TextColumn("left {task.fields[left]}"))
    try:
        with Progress(*columns, console=err, transient=True) as bar:
            task = bar.add_task(f"{request.config.env} demos", total=demos, tried=0, rate="", left="?")

            def on_progress(p) -> None:
                left = f"{p.eta_s:.0f} s" if p.eta_s is not None else "?"
                bar.update(task, completed=p.kept, tried=p.tried, rate=f"{p.demos_per_s:.2f} demos/s", left=left)

            summary = record_demos(source, request, options, on_progress)
    except KeyboardInterrupt:
        err.print(f"interrupted; {output} was not written. The demos so far are in {partial_path(output.resolve())}: "
                  "continue with the same command and --resume", highlight=False, soft_wrap=True)
        raise typer.Exit(130) from None
    out.print(f"{summary.path}: {summary.total_demos} demos ({summary.kept} new, {summary.tried} tried, "
              f"{summary.seconds:.1f} s)", highlight=False, soft_wrap=True)
    for line in summary.failure_lines():
        out.print(f"  failed {line}", highlight=False, markup=False, soft_wrap=True)
    raise typer.Exit(0 if summary.total_demos >= demos else 1)


def _run_with_progress(engine, source, request: EvalRequest) -> EvalReport:
    columns = (TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[ok]} ok"), TimeElapsedColumn())
    with Progress(*columns, console=err, transient=True) as bar:
        task = bar.add_task(f"{request.config.env} episodes", total=request.episodes, ok=0)

        def on_progress(progress) -> None:
            bar.update(task, completed=progress.done, ok=progress.successes)

        return engine.evaluate(source, request, on_progress=on_progress)


def _print_report(report: EvalReport) -> None:
    table = Table("ep", "seed", "outcome", "steps", "final phase", "evidence")
    for e in report.episodes:
        style = "green" if e.success else "red"
        evidence = e.evidence or (f"success at step {e.steps_to_success}" if e.success else e.error or "")
        table.add_row(str(e.index), str(e.seed), f"[{style}]{e.outcome}[/{style}]", str(e.steps), e.final_phase or "-", evidence[:110])
    out.print(table)
    out.print(report.diagnosis, highlight=False, markup=False, soft_wrap=True)
    out.print(f"{report.sim_steps} steps in {report.wall_seconds:.1f} s on {report.workers} worker(s); policy sha256 {report.policy_sha256[:12]}",
              highlight=False)
    if report.contact_sheet:
        out.print(f"frames: {report.contact_sheet}", highlight=False)
    for path in report.videos:
        out.print(f"video: {path}", highlight=False)


RunsDir = Annotated[Optional[Path], typer.Option(help="Where evaluation runs are stored (default: the user cache).")]
SubmissionsDir = Annotated[Path, typer.Option(help="Where submit_policy writes its files.")]
WaitBudget = Annotated[float, typer.Option(help="Seconds a tool call waits for an evaluation before returning a job handle.")]
Warm = Annotated[bool, typer.Option(help="Start the simulation workers with the server (--no-warm: at the first test).")]
RunsMaxGb = Annotated[float, typer.Option(help="Prune stored runs, oldest first, beyond this many GB.")]
RunsMaxDays = Annotated[float, typer.Option(help="Prune stored runs older than this many days.")]


def _settings(workers: int | None, runs_dir: Path | None, submissions_dir: Path, wait_budget: float, warm: bool,
              runs_max_gb: float, runs_max_days: float):
    from roboscribe_mcp.server import ServerSettings
    from roboscribe_mcp.sim.requests import explain

    try:
        return ServerSettings(workers=workers, runs_dir=runs_dir, submissions_dir=submissions_dir,
                              wait_budget_s=wait_budget, warm_start=warm, runs_max_gb=runs_max_gb,
                              runs_max_age_days=runs_max_days)
    except ValidationError as exc:
        raise ConfigError(explain(exc)) from exc


@app.command()
def stdio(
    workers: Workers = None,
    runs_dir: RunsDir = None,
    submissions_dir: SubmissionsDir = Path("policies"),
    wait_budget: WaitBudget = 40.0,
    warm: Warm = True,
    runs_max_gb: RunsMaxGb = 2.0,
    runs_max_days: RunsMaxDays = 14.0,
) -> None:
    """Serve MCP over stdio (for Claude Desktop, Claude Code, Cursor, VS Code)."""
    from roboscribe_mcp.server import run_stdio

    run_stdio(_settings(workers, runs_dir, submissions_dir, wait_budget, warm, runs_max_gb, runs_max_days))


@app.command()
def http(
    host: Annotated[str, typer.Option(help="Address to bind; loopback by default.")] = "127.0.0.1",
    port: Annotated[int, typer.Option(min=1, max=65535, help="TCP port.")] = DEFAULT_HTTP_PORT,
    token: Annotated[Optional[str], typer.Option(help="Bearer token clients must send (generated and printed if not given).", envvar="ROBOSCRIBE_TOKEN")] = None,
    workers: Workers = None,
    runs_dir: RunsDir = None,
    submissions_dir: SubmissionsDir = Path("policies"),
    wait_budget: WaitBudget = 40.0,
    warm: Warm = True,
    runs_max_gb: RunsMaxGb = 2.0,
    runs_max_days: RunsMaxDays = 14.0,
) -> None:
    """Serve MCP over streamable HTTP, with a bearer token and Host/Origin checks."""
    from roboscribe_mcp.server import run_http

    run_http(_settings(workers, runs_dir, submissions_dir, wait_budget, warm, runs_max_gb, runs_max_days), host=host, port=port, token=token)


@app.command()
def run(
    task: Annotated[Optional[str], typer.Argument(help="The task in plain language (not with --resume).")] = None,
    model: Annotated[Optional[str], typer.Option(help="provider:name, e.g. anthropic:claude-sonnet-4-5, openai:gpt-4o, qwen:qwen-max, deepseek:deepseek-chat, openai-compatible:NAME.", envvar="ROBOSCRIBE_MODEL")] = None,
    base_url: Annotated[Optional[str], typer.Option(help="Endpoint of an OpenAI-compatible server.")] = None,
    threshold: Annotated[float, typer.Option(min=0, max=1, help="Verified success rate that ends the run.")] = 0.8,
    max_turns: Annotated[int, typer.Option(min=1, help="Most model replies.")] = 40,
    budget: Annotated[Optional[str], typer.Option(help="Tokens (200000, 200k) or money ($2) the run may spend.")] = None,
    yes: Annotated[bool, typer.Option("--yes", "-y", help="Approve the plan and pick the best env without asking.")] = False,
    plan: Annotated[Optional[Path], typer.Option(help="A phase plan (YAML) to use instead of drafting one.")] = None,
    feedback: Annotated[bool, typer.Option(help="Ask for feedback after every test.")] = False,
    resume: Annotated[Optional[Path], typer.Option(help="Continue the run in this folder.")] = None,
    run_dir: Annotated[Optional[Path], typer.Option(help="Folder for the transcript and report (default runs/agent-<time>).")] = None,
    episodes: Annotated[int, typer.Option(min=1, help="Episodes per test.")] = 10,
    verify_episodes: Annotated[int, typer.Option(min=1, help="Episodes submit_policy verifies on.")] = 20,
    horizon: Horizon = None,
    robot: Annotated[RobotName, typer.Option(help="Robot model.")] = DEFAULT_ROBOT,
    controller: Controller = DEFAULT_CONTROLLER,
    name: Annotated[Optional[str], typer.Option(help="Submission file name without .py.")] = None,
    workers: Workers = None,
    submissions_dir: SubmissionsDir = Path("policies"),
    warm: Warm = True,
) -> None:
    """Turn a task into a submitted, verified policy with a model: plan, review, write, test, edit, submit."""
    import logging
    import time

    import anyio

    from roboscribe_mcp.agent.config import AgentConfig, parse_budget
    from roboscribe_mcp.agent.plan import Human, load_plan_file
    from roboscribe_mcp.agent.report import LiveView
    from roboscribe_mcp.agent.run import execute, load_run, prepare
    from roboscribe_mcp.server import ServerSettings
    from roboscribe_mcp.sim.requests import explain

    if resume is not None:
        if task:
            raise BadRequest("give either a task (a new run) or --resume RUN_DIR (an earlier one), not both")
        config, settings = load_run(resume)
        folder, phase_plan = resume, None
    else:
        if not task or not model:
            raise BadRequest("give the task and --model provider:name (or --resume RUN_DIR)")
        tokens, usd = parse_budget(budget)
        try:
            config = AgentConfig(task=task, model=model, base_url=base_url, threshold=threshold, max_turns=max_turns,
                                 budget_tokens=tokens, budget_usd=usd, robot=robot, controller=controller,
                                 test_episodes=episodes, horizon=horizon, submit_name=name, feedback=feedback)
            settings = ServerSettings(workers=workers, submissions_dir=submissions_dir, submit_episodes=verify_episodes,
                                      warm_start=warm)
        except ValidationError as exc:
            raise ConfigError(explain(exc)) from exc
        phase_plan = load_plan_file(plan) if plan is not None else None
        folder = run_dir or Path("runs") / time.strftime("agent-%Y%m%d-%H%M%S")
    prep = prepare(config, settings, folder, phase_plan, resume=resume is not None)
    # The in-memory server would set up INFO logging (one line per model request): keep the live view readable.
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    human = None if yes else Human(say=lambda text: err.print(text, highlight=False, markup=False, soft_wrap=True))
    try:
        with LiveView(err) as view:
            state = anyio.run(execute, prep, human, view.update, resume is not None)
    except KeyboardInterrupt:
        # Every event is on disk already: the transcript is whole up to the interrupted step.
        err.print(f"interrupted; continue with `roboscribe-mcp run --resume {folder}`", highlight=False, soft_wrap=True)
        raise typer.Exit(130) from None
    sub = state.submission or {}
    out.print(f"{state.finished}; submitted {sub.get('path', 'nothing')} (verified success "
              f"{sub.get('success_rate', 0):.2f}); transcript, summary.json and report.html in {folder}", highlight=False, soft_wrap=True)
    raise typer.Exit(0 if sub.get("success_rate", -1) >= config.threshold else 1)


@app.command()
def serve(
    port: Annotated[int, typer.Option(min=1, max=65535, help="TCP port.")] = DEFAULT_SERVE_PORT,
    host: Annotated[str, typer.Option(help="Address to bind; loopback by default.")] = "127.0.0.1",
    token: Annotated[Optional[str], typer.Option(help="Token the page's URL carries (generated and printed if not given).", envvar="ROBOSCRIBE_TOKEN")] = None,
    runs_root: Annotated[Path, typer.Option(help="Folder of the run folders the page lists and starts runs in.")] = Path("runs"),
    max_turns: Annotated[int, typer.Option(min=1, help="Most model replies per run.")] = 40,
    episodes: Annotated[int, typer.Option(min=1, help="Episodes per test.")] = 10,
    verify_episodes: Annotated[int, typer.Option(min=1, help="Episodes submit_policy verifies on.")] = 20,
    horizon: Horizon = None,
    workers: Workers = None,
    submissions_dir: SubmissionsDir = Path("policies"),
    warm: Warm = True,
) -> None:
    """Serve a local page to start runs, review plans, watch iterations and videos, and steer the model."""
    from roboscribe_mcp.server import ServerSettings
    from roboscribe_mcp.sim.requests import explain
    from roboscribe_mcp.web.app import serve as serve_page
    from roboscribe_mcp.web.runs import Runs

    try:
        settings = ServerSettings(workers=workers, submissions_dir=submissions_dir, submit_episodes=verify_episodes,
                                  warm_start=warm).resolved()
    except ValidationError as exc:
        raise ConfigError(explain(exc)) from exc
    defaults = {"max_turns": max_turns, "test_episodes": episodes, "horizon": horizon}
    serve_page(Runs(runs_root.resolve(), settings, defaults), host=host, port=port, token=token)


if __name__ == "__main__":
    sys.exit(app())
