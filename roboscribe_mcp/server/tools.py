"""The MCP tools: each validates its arguments, calls sim, and shapes the result with a short text beside it."""

from __future__ import annotations

import base64
import inspect
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Annotated, Literal

import anyio.to_thread
from mcp.server.mcpserver import Context, MCPServer
from mcp.server.mcpserver.exceptions import ToolError
from mcp.types import CallToolResult, ImageContent, TextContent, ToolAnnotations
from pydantic import BaseModel, Field

from roboscribe_mcp.errors import BadRequest, PathNotAllowed, RoboscribeError
from roboscribe_mcp.models.common import DEFAULT_CONTROLLER, DEFAULT_ROBOT, AnyRobotName, ConfigurationName, ControllerName
from roboscribe_mcp.models.env import Introspection
from roboscribe_mcp.models.eval import OUTPUT_LIMIT_DEFAULT, OUTPUT_LIMIT_MAX, EvalReport, PolicySource
from roboscribe_mcp.models.server import EnvDetection, EnvList, JobStatus
from roboscribe_mcp.models.source import SourceChunk, SourceListing, SourceSearch
from roboscribe_mcp.models.trace import EpisodeTrace, ProbeResult
from roboscribe_mcp.server import text
from roboscribe_mcp.server.files import check_free, check_submission_name, recording_target, write_submission
from roboscribe_mcp.server.jobs import Job, wait_for
from roboscribe_mcp.server.settings import ServerSettings
from roboscribe_mcp.server.state import ServerState, state
from roboscribe_mcp.sim import registry, source
from roboscribe_mcp.sim.engine import MAX_PROBE_STEPS
from roboscribe_mcp.sim.introspect import introspect
from roboscribe_mcp.sim.media import MAX_FRAMES, MAX_SHEET_PIXELS, MAX_SIZE, MIN_SIZE
from roboscribe_mcp.sim.policy_files import load_policy_file
from roboscribe_mcp.sim.record import RecordOptions, check_recordable, check_target, parse_subtasks
from roboscribe_mcp.sim.worker.recording import ActionNoise, RecordSpec
from roboscribe_mcp.sim.worker.render import FOCUS_MIN_DOWN_DEG
from roboscribe_mcp.sim.trace import MAX_TRACE_VALUES
from roboscribe_mcp.sim.requests import build_request

CANCEL_WAIT_S = 15.0

EnvName = Annotated[str, Field(description="robosuite env name as list_envs shows it, e.g. 'Lift' (case is forgiven)")]
Robot = Annotated[AnyRobotName, Field(description=(
    "robot model; a two-arm task (TwoArm*) gets two of a single-arm model, or one bimanual robot (Baxter)"))]
Configuration = Annotated[ConfigurationName | None, Field(description=(
    "two-arm tasks only: 'opposed' (default: two robots facing each other across the table), 'parallel' (side by "
    "side) or 'single-robot' (one bimanual robot, the default for one); leave out for single-arm tasks"))]
Controller = Annotated[
    ControllerName,
    Field(description="arm controller inside robosuite's BASIC composite controller; OSC_POSE takes eef deltas"),
]
PolicyCode = Annotated[
    str | None,
    Field(description="the policy file's full Python source: a module with reset() and get_action(obs) returning the "
                      "action as a numpy array, ideally updating a module-level PHASE string. Give code or path."),
]
PolicyPath = Annotated[
    str | None,
    Field(description="stdio only: path of a .py policy file inside the server's working directory, instead of code"),
]
Seeds = Annotated[
    list[int] | None,
    Field(description="explicit episode seeds (then episodes is their count); default seed_start, seed_start+1, ..."),
]
SeedStart = Annotated[int, Field(ge=0, le=2**31 - 1, description="first seed when seeds is not given")]
Horizon = Annotated[
    int | None, Field(ge=1, le=10_000, description="maximum steps per episode; default the env card's default_horizon")
]
SuccessHold = Annotated[
    int, Field(ge=1, le=200, description="count success only once the success check has held this many steps in a row")
]
OutputLimit = Annotated[
    int, Field(ge=0, le=OUTPUT_LIMIT_MAX, description=(
        f"characters of what the policy prints kept per episode (default {OUTPUT_LIMIT_DEFAULT}, at most "
        f"{OUTPUT_LIMIT_MAX}); the rest is counted and cut"))
]
WaitS = Annotated[
    float | None,
    Field(ge=0, description="seconds to wait for the job to finish before answering with its status as it is; "
                            "default and maximum the server's wait budget"),
]
JobId = Annotated[str, Field(max_length=64, description="job_id returned by test_policy, submit_policy or record_demos")]
RunId = Annotated[str, Field(max_length=64, description="run_id of a test_policy report (the same as its job_id)")]

READ_ONLY = ToolAnnotations(read_only_hint=True, destructive_hint=False, idempotent_hint=True, open_world_hint=False)
SEEDED_RUN = ToolAnnotations(read_only_hint=False, destructive_hint=False, idempotent_hint=True, open_world_hint=False)
CONTROL = ToolAnnotations(read_only_hint=False, destructive_hint=False, idempotent_hint=True, open_world_hint=False)
WRITES_FILE = ToolAnnotations(read_only_hint=False, destructive_hint=True, idempotent_hint=False, open_world_hint=False)


@contextmanager
def _tool_errors() -> Iterator[None]:
    try:
        yield
    except RoboscribeError as exc:
        raise ToolError(exc.describe("mcp")) from exc


def _result(model: BaseModel, summary: str) -> CallToolResult:
    return CallToolResult(content=[TextContent(type="text", text=summary)], structured_content=model.model_dump(mode="json"))


def _policy(st: ServerState, code: str | None, path: str | None) -> PolicySource:
    if (code is None) == (path is None):
        raise BadRequest("give exactly one of code (the policy source) or path (a .py file, stdio only)")
    if path is not None:
        if st.path_root is None:
            raise PathNotAllowed("path arguments are not accepted by this server (HTTP); pass the file's contents as code")
        return load_policy_file(path, st.path_root, st.settings.max_policy_bytes)
    if len(code.encode("utf-8")) > st.settings.max_policy_bytes:
        raise BadRequest(f"code is over the {st.settings.max_policy_bytes}-byte limit for a policy; shorten it")
    if not code.strip():
        raise BadRequest("code is empty; pass the policy module's source with reset() and get_action(obs)")
    return PolicySource(code=code)


def _reporter(ctx: Context, record: Job):
    async def report(progress) -> None:
        await ctx.report_progress(*record.progress_note(progress))

    return report


async def _status(ctx: Context, record: Job, wait_s: float) -> CallToolResult:
    await wait_for(record, wait_s, _reporter(ctx, record))
    status = record.status(state(ctx).settings.job_ttl_s)
    return _result(status, text.job_status(status))


async def list_envs() -> Annotated[CallToolResult, EnvList]:
    """List every robosuite task env this server supports, with a one-line description each.

    Call it when detect_env finds nothing or to choose an env yourself; then call inspect_env on your choice.
    """
    result = EnvList(envs=registry.list_envs())
    return _result(result, text.env_list(result))


async def detect_env(
    description: Annotated[str, Field(min_length=1, max_length=2000, description="the task in plain language")],
    top_k: Annotated[int, Field(ge=1, le=17, description="how many candidates to return")] = 5,
) -> Annotated[CallToolResult, EnvDetection]:
    """Match a plain-language task ('stack the red cube on the green one') to robosuite envs, best first.

    Each candidate carries the words that matched. Call this first for a new task, then inspect_env on the best
    candidate; when two score alike, ask the user which task they mean.
    """
    result = EnvDetection(description=description, candidates=registry.detect_env(description, top_k))
    return _result(result, text.detection(result))


async def inspect_env(
    ctx: Context,
    env: EnvName,
    robot: Robot = DEFAULT_ROBOT,
    controller: Controller = DEFAULT_CONTROLLER,
    horizon: Horizon = None,
    configuration: Configuration = None,
) -> Annotated[CallToolResult, Introspection]:
    """Build the env once and report what a policy sees and sends.

    Returns every observation key with its shape, unit and meaning; the action vector entry by entry (frame,
    scaling, gripper sign); the source of the success check and reward; fixed scene geometry; and the scene facts a
    policy may request through EXTRA_OBS. Call it before writing a policy for an env. Results are cached: the first
    call for an env, robot and controller takes a few seconds, later ones are instant.
    """
    with _tool_errors():
        pool = state(ctx).engine.pool
        info = await anyio.to_thread.run_sync(lambda: introspect(env, robot, controller, horizon, pool=pool,
                                                                            configuration=configuration))
    return _result(info, text.introspection(info))


async def read_robosuite_source(
    target: Annotated[str, Field(max_length=source.MAX_TARGET_CHARS, description=(
        "a file path relative to the robosuite package ('environments/manipulation/lift.py', "
        "'models/assets/grippers/panda_gripper.xml') or a dotted name "
        "('robosuite.environments.manipulation.lift.Lift._check_success')"))],
    start_line: Annotated[int | None, Field(ge=1, description="first line to show; pass next_start_line to page on")] = None,
    max_lines: Annotated[int, Field(ge=1, le=source.MAX_LINES, description="most lines to show")] = 200,
) -> Annotated[CallToolResult, SourceChunk]:
    """Read robosuite's installed source, with line numbers: a whole file page by page, or one class or function.

    Use it to check how success, rewards or observations are computed when the env card leaves a question open,
    and to read the MJCF of a gripper or robot (finger axes, sites, actuator ranges). Long objects come in pages:
    when truncated is true, call again with start_line=next_start_line. For a folder, call list_robosuite_source.
    """
    with _tool_errors():
        chunk = await anyio.to_thread.run_sync(lambda: source.read_source(target, start_line, max_lines))
    return _result(chunk, text.source_chunk(chunk))


async def search_robosuite_source(
    pattern: Annotated[str, Field(max_length=source.MAX_PATTERN_CHARS, description="text to find (a regex when regex is true)")],
    regex: Annotated[bool, Field(description="treat pattern as a Python regular expression")] = False,
    path_glob: Annotated[str | None, Field(max_length=source.MAX_GLOB_CHARS, description=(
        "only search files whose path relative to the package matches; '**' spans folders, '*' does not, and a "
        "glob without '/' matches file names anywhere: 'environments/**/*.py', 'models/assets/grippers/**/*.xml', "
        "'*.xml'"))] = None,
    max_hits: Annotated[int, Field(ge=1, le=source.MAX_HITS, description="most matching lines to return")] = 50,
    context: Annotated[int, Field(ge=0, le=source.MAX_CONTEXT, description="lines of context around each hit")] = 1,
) -> Annotated[CallToolResult, SourceSearch]:
    """Search robosuite's code and asset files for a string, or a regex with regex=true, with context around each hit.

    Searches every text file: Python, the MJCF models (.xml) of robots, grippers, objects and arenas, and configs.
    Use it to find where something is defined or used ('def _check_success', 'cube_pos', 'grip_site'); then
    read_robosuite_source on a hit's path and line.
    """
    with _tool_errors():
        result = await anyio.to_thread.run_sync(
            lambda: source.search_source(pattern, regex=regex, path_glob=path_glob, max_hits=max_hits, context=context)
        )
    return _result(result, text.source_search(result))


async def list_robosuite_source(
    folder: Annotated[str, Field(max_length=source.MAX_TARGET_CHARS, description=(
        "a folder relative to the robosuite package, e.g. 'models/assets/grippers'; '' for the package root"))] = "",
    recursive: Annotated[bool, Field(description="list every file below the folder instead of its direct entries")] = False,
    start: Annotated[int, Field(ge=1, description="1-based first entry to show; pass next_start to page on")] = 1,
    max_entries: Annotated[int, Field(ge=1, le=source.MAX_ENTRIES, description="most entries to show")] = 200,
) -> Annotated[CallToolResult, SourceListing]:
    """List the files and folders in a robosuite folder, with sizes, so you can read a file without guessing its path.

    Use it to find a robot's or gripper's MJCF ('models/assets/robots/panda', 'models/assets/grippers') or an env's
    module ('environments/manipulation'); then read_robosuite_source on a file's path.
    """
    with _tool_errors():
        listing = await anyio.to_thread.run_sync(lambda: source.list_source(folder, recursive, start, max_entries))
    return _result(listing, text.source_listing(listing))


async def test_policy(
    ctx: Context,
    env: EnvName,
    code: PolicyCode = None,
    path: PolicyPath = None,
    episodes: Annotated[int, Field(ge=1, le=1000, description="episodes to run (each a seeded random scene)")] = 10,
    seeds: Seeds = None,
    seed_start: SeedStart = 0,
    horizon: Horizon = None,
    robot: Robot = DEFAULT_ROBOT,
    controller: Controller = DEFAULT_CONTROLLER,
    success_hold: SuccessHold = 1,
    output_limit: OutputLimit = OUTPUT_LIMIT_DEFAULT,
    wait_s: WaitS = None,
    configuration: Configuration = None,
) -> Annotated[CallToolResult, JobStatus]:
    """Run a policy in the simulator over seeded randomized episodes and return its report.

    The report gives the success rate with its 95% interval, a diagnosis of where and why episodes failed, failure
    clusters and one line per episode. Pass the policy's full source as code, or over stdio the path of a .py file
    in the working directory. The same code, env and seeds always give the same result. The call waits up to
    {budget} s; a longer run returns status 'running' with a job_id: call get_test_result(job_id) to wait more (the
    handle stays valid {ttl} s after the job ends). Progress notifications count episodes done and successes.
    What the policy prints is kept up to output_limit characters per episode (default {output_default}, at most
    {output_max}) and cut beyond; this reply quotes its start, the report resource roboscribe://runs/<run_id>/report
    holds all that was kept. Next: read the diagnosis, call show_episode on a failed episode, revise the policy, and test again on the same
    seeds.
    """
    st = state(ctx)
    with _tool_errors():
        policy = _policy(st, code, path)
        request = build_request(env, robot, controller, horizon, episodes, seeds, seed_start, success_hold,
                                st.settings.max_episodes, configuration, output_limit=output_limit)
        record = st.jobs.submit(policy, request, "test")
        return await _status(ctx, record, st.wait_budget(wait_s))


async def get_test_result(ctx: Context, job_id: JobId, wait_s: WaitS = None) -> Annotated[CallToolResult, JobStatus]:
    """Wait for a job (test_policy, submit_policy or record_demos) and return its status, with its result once done.

    Waits up to wait_s (at most {budget} s) and returns as soon as the job ends; call again while status is
    'running'. Progress notifications count episodes (or, for a recording, demos kept and tried). For a
    submission, 'submission' says where the file went; for a recording, 'recording' gives the file, the demos kept
    and tried and the failures by class. Handles expire {ttl} s after the job ends.
    """
    st = state(ctx)
    with _tool_errors():
        record = st.jobs.get(job_id)
        return await _status(ctx, record, st.wait_budget(wait_s))


async def cancel_test(ctx: Context, job_id: JobId) -> Annotated[CallToolResult, JobStatus]:
    """Stop a running job (test_policy, submit_policy or record_demos) and return its status so far.

    Queued episodes are skipped and running ones stop at their next step; a test's report counts them as
    'cancelled'. A cancelled recording leaves its target file unwritten and its demos so far in a partial file that
    record_demos with resume=true continues. Use it when a run is clearly failing or was started with the wrong
    arguments. Cancelling a finished job does nothing.
    """
    st = state(ctx)
    with _tool_errors():
        record = st.jobs.get(job_id)
        if not record.finished.is_set():
            st.jobs.cancel(record)
        return await _status(ctx, record, min(CANCEL_WAIT_S, max(st.settings.wait_budget_s, 1.0)))


async def show_episode(
    ctx: Context,
    run_id: RunId,
    episode: Annotated[int, Field(ge=0, description="episode index within the run, as in the report's episodes list")],
    steps: Annotated[list[int] | None, Field(max_length=MAX_FRAMES, description=(
        f"steps to show, 0 (the start) to the episode's step count (the final state), at most {MAX_FRAMES}; the "
        "frame at step t is the scene the policy saw before its action t. Default: the key frames"))] = None,
    camera: Annotated[str, Field(max_length=64, description=(
        "camera to look through: frontview, agentview, birdview or robot0_eye_in_hand (on the gripper) in every "
        "scene, sideview in the table scenes (not the bins), or any other camera of the scene; a name the scene "
        "lacks is answered with its list"))] = "frontview",
    size: Annotated[int, Field(ge=MIN_SIZE, le=MAX_SIZE, description=(
        f"side of each square frame in pixels; a sheet holds at most {MAX_SHEET_PIXELS} pixels (4 frames at 512)"))] = 192,
    focus: Annotated[str | None, Field(max_length=64, description=(
        "'gripper' or an object the env card traces (e.g. 'cube'): a close-up that follows it, heading the way the "
        f"camera looks and looking down at least {FOCUS_MIN_DOWN_DEG:.0f} deg, over a bin's walls"))] = None,
) -> list[TextContent | ImageContent]:
    """Show frames of one episode of a finished run as an image, with a one-line caption.

    By default a contact sheet of the key frames: the start, each phase change, the failure point and the end, from
    the front camera. Choose steps to see the scene at any step (a frame at step N, with no need to decode the mp4),
    camera for another view, size for more detail, and focus='gripper' or an object name for a close-up of the
    grasp. Call it on a failed episode named in a test_policy report to see what went wrong. The episode is replayed
    from its seed and actions, which takes a few seconds. For the whole episode as an mp4, read the resource
    roboscribe://runs/<run_id>/videos/<episode>.
    """
    st = state(ctx)
    with _tool_errors():
        png, caption, _ = await anyio.to_thread.run_sync(
            lambda: st.engine.render_contact_sheet(run_id, episode, steps, camera, size, focus))
    image = ImageContent(type="image", data=base64.b64encode(png).decode("ascii"), mime_type="image/png")
    return [image, TextContent(type="text", text=caption)]


async def get_episode_trace(
    ctx: Context,
    run_id: RunId,
    episode: Annotated[int, Field(ge=0, description="episode index within the run, as in the report's episodes list")],
    fields: Annotated[list[str] | None, Field(max_length=64, description=(
        "series to return, default all: eef_pos, eef_quat, finger_gap, gripper_cmd, eef_cmd, eef_achieved, joint_pos, "
        "joint_vel, contact_count, contacts, action, reward, phase, object.<name>, object_quat.<name>, "
        "object_tilt.<name>, probe.<name>; an unknown name "
        "gets the list this episode has"))] = None,
    start: Annotated[int, Field(ge=0, description="first step; pass next_start to page on")] = 0,
    end: Annotated[int | None, Field(ge=1, description="one past the last step; default the episode's end")] = None,
    every: Annotated[int, Field(ge=1, le=1000, description="take every n-th step, to see a long episode at a glance")] = 1,
) -> Annotated[CallToolResult, EpisodeTrace]:
    """Return the per-step series a finished episode recorded, as columns: row i is step steps_shown[i].

    Robot side: joint_pos against the joint limits listed in joints, joint_vel, eef_cmd (the position change the
    action commanded, in m) against eef_achieved (how far the eef really moved that step), gripper_cmd against
    finger_gap (m between the finger pads), contact_count and contacts (robot geom, scene geom). Task side:
    eef_pos, object.<name> (position), object_quat.<name> (xyzw) and object_tilt.<name> (degrees its up axis turned
    from how it started: a knocked-over object reads about 90), probe.<name>, reward, phase, action. Use it when a test_policy diagnosis names an
    episode and you want the numbers: where a joint hit its limit, whether the fingers closed, when the eef stopped.
    A page holds at most {trace_values} numbers; when next_start is set, call again with start=next_start, or ask
    for fewer fields or a larger every.
    """
    st = state(ctx)
    with _tool_errors():
        page = await anyio.to_thread.run_sync(lambda: st.engine.episode_trace(run_id, episode, fields, start, end, every))
    return _result(page, text.episode_trace(page))


async def probe_env(
    ctx: Context,
    env: EnvName,
    seed: Annotated[int, Field(ge=0, le=2**31 - 1, description="scene seed, as in test_policy: the same seed, the same start")] = 0,
    actions: Annotated[list[list[float]] | None, Field(max_length=MAX_PROBE_STEPS, description=(
        f"action vectors to apply in order, at most {MAX_PROBE_STEPS}, each as long as inspect_env's action layout "
        "(OSC_POSE with a gripper: dx, dy, dz, dax, day, daz, gripper); give actions or code"))] = None,
    code: PolicyCode = None,
    steps: Annotated[int | None, Field(ge=1, le=MAX_PROBE_STEPS, description=(
        f"steps to run the policy given as code (default {MAX_PROBE_STEPS}); with actions, their count"))] = None,
    fields: Annotated[list[str] | None, Field(max_length=32, description=(
        "observation keys to return at each step (default robot0_eef_pos and robot0_gripper_qpos); an unknown key "
        "gets the list of valid ones"))] = None,
    jacobian: Annotated[bool, Field(description="also return the 6×n eef Jacobian over the arm joints at each step")] = False,
    joint_limits: Annotated[bool, Field(description="also return the arm joints' names and limits")] = False,
    robot: Robot = DEFAULT_ROBOT,
    controller: Controller = DEFAULT_CONTROLLER,
    configuration: Configuration = None,
) -> Annotated[CallToolResult, ProbeResult]:
    """Run a few steps from a seed, an action list or a policy, and return what each step showed.

    Each step gives the chosen observations, the finger gap (m between the finger pads), the arm's joint positions
    and the robot-scene contacts, and on request the eef Jacobian and the joint limits. Use it to answer a question
    about the robot in one call instead of a test: how far does the gripper close in the air (14 steps of
    gripper +1), which way does +dx move the eef, where does the elbow meet its limit. A policy given as code runs in
    the same sandbox as test_policy. Step 0 is the state after reset; step t the state after t actions.
    """
    st = state(ctx)
    with _tool_errors():
        if code is not None:
            code = _policy(st, code, None).code
        result = await anyio.to_thread.run_sync(lambda: st.engine.probe(
            env, seed, robot=robot, controller=controller, configuration=configuration, actions=actions, code=code, steps=steps, fields=fields,
            jacobian=jacobian, joint_limits=joint_limits))
    return _result(result, text.probe(result))


async def submit_policy(
    ctx: Context,
    env: EnvName,
    name: Annotated[str, Field(max_length=64, description=(
        "file name without .py: 1-64 of a-z, 0-9, '_' and '-', starting with a letter or digit, e.g. 'lift_topdown'"))],
    code: PolicyCode = None,
    path: PolicyPath = None,
    task: Annotated[str | None, Field(max_length=500, description=(
        "the task in plain language, for the file's header; default the env card's description"))] = None,
    episodes: Annotated[int | None, Field(ge=1, le=1000, description=(
        "verification episodes; default the server's submit_episodes setting (20 unless configured)"))] = None,
    seed_start: Annotated[int | None, Field(ge=0, le=2**31 - 1, description=(
        "first verification seed; default the server's submit_seed_start (10000 unless configured), away from the "
        "test seeds 0, 1, ..."))] = None,
    horizon: Horizon = None,
    robot: Robot = DEFAULT_ROBOT,
    controller: Controller = DEFAULT_CONTROLLER,
    success_hold: SuccessHold = 1,
    overwrite: Annotated[bool, Field(description="replace an existing submission of the same name")] = False,
    wait_s: WaitS = None,
    configuration: Configuration = None,
) -> Annotated[CallToolResult, JobStatus]:
    """Verify a policy on fresh seeds and save it as a standalone file with its measured success.

    Runs the policy on {submit_episodes} episodes (by default) with seeds from {submit_seed} on, never the test
    seeds, then writes <name>.py into the submissions folder with a header stating the task, env, robot,
    controller, measured success with its seeds, date, package version and policy hash, and <name>.report.json
    beside it. It never replaces an existing submission unless overwrite is true. Waits up to {budget} s; if
    verification takes longer it returns a job_id: call get_test_result(job_id) until status is 'done' and read
    'submission' for where the file went. Call it once test_policy shows a success rate you are happy with.
    """
    st = state(ctx)
    folder = st.submissions_dir
    with _tool_errors():
        check_free(folder, check_submission_name(name), overwrite)
        policy = _policy(st, code, path)
        request = build_request(env, robot, controller, horizon, episodes or st.settings.submit_episodes, None,
                                st.settings.submit_seed_start if seed_start is None else seed_start, success_hold,
                                st.settings.max_episodes, configuration)
        task_text = task or registry.get_card(env).description

        def finish(report: EvalReport):
            return write_submission(folder, name, task_text, policy, report, overwrite)

        record = st.jobs.submit(policy, request, "submit", on_finish=finish)
        return await _status(ctx, record, st.wait_budget(wait_s))


async def record_demos(
    ctx: Context,
    env: EnvName,
    output: Annotated[str, Field(max_length=300, description=(
        "the HDF5 file to write, a relative path inside the server's recordings folder, e.g. 'lift_demos.hdf5' or "
        "'lift/panda_100.hdf5'"))],
    code: PolicyCode = None,
    path: PolicyPath = None,
    demos: Annotated[int, Field(ge=1, description="demos the file should hold")] = 10,
    robot: Robot = DEFAULT_ROBOT,
    controller: Controller = DEFAULT_CONTROLLER,
    horizon: Horizon = None,
    cameras: Annotated[list[str] | None, Field(max_length=8, description=(
        "cameras whose images (uint8 H×W×3) are recorded as obs/<camera>_image, e.g. ['agentview', "
        "'robot0_eye_in_hand']; default none (low-dimensional observations only)"))] = None,
    size: Annotated[int, Field(ge=8, le=1024, description="image height and width in pixels")] = 84,
    depth: Annotated[bool, Field(description="also record each camera's depth in metres")] = False,
    keep_all: Annotated[bool, Field(description="keep failed episodes too (attribute success=false)")] = False,
    action_noise: Annotated[float, Field(ge=0, le=1, description="noise scale added to the actions (0: none)")] = 0.0,
    noise_kind: Annotated[Literal["gaussian", "uniform"], Field(description=(
        "gaussian (scale = standard deviation) or uniform (scale = half width)"))] = "gaussian",
    noise_entries: Annotated[list[int] | None, Field(max_length=64, description=(
        "action entries to perturb; default all but the gripper"))] = None,
    valid_fraction: Annotated[float, Field(ge=0, le=0.9, description="share of demos listed in mask/valid")] = 0.1,
    subtasks: Annotated[str | None, Field(max_length=500, description=(
        "MimicGen subtask signals as SIGNAL:PHASE pairs, e.g. 'grasp:lift,place:release' (SIGNAL turns 1 where the "
        "policy's PHASE first begins); default one signal per phase"))] = None,
    max_attempts: Annotated[int | None, Field(ge=1, description="most episodes to try (default 3 per demo wanted plus 10)")] = None,
    seed_start: SeedStart = 0,
    verify: Annotated[Literal["all", "none"], Field(description=(
        "all: replay every kept demo from its initial state and compare its states; none: skip that replay (about "
        "twice as fast without cameras; demos get verified=false)"))] = "all",
    resume: Annotated[bool, Field(description=(
        "continue an interrupted or cancelled recording into output, or append to the finished file (its env_args "
        "must match)"))] = False,
) -> Annotated[CallToolResult, JobStatus]:
    """Record a policy's successful episodes as a robomimic/MimicGen HDF5 dataset, as a job.

    Each kept demo is replayed from its saved initial state and its states checked (verify='none' skips it); the file has data/demo_N with
    states, actions, rewards, dones, obs, next_obs and MimicGen's datagen_info, plus mask/train and mask/valid. It is
    written under a temporary name and renamed at the end, so a cancelled or failed recording never leaves a half
    file under output. Files go into {recordings}; one call records at most {max_record_demos} demos. The call returns at once with a job_id: poll it with get_test_result(job_id) (it waits up to
    {budget} s a call, with progress notifications of demos kept and tried) and stop it with cancel_test(job_id);
    the same pair serves every kind of job. The finished status's 'recording' names the file, the demos kept and
    tried, and the failed attempts by diagnosis class. Test the policy with test_policy first: a policy that
    rarely succeeds spends most of the attempts.
    """
    st = state(ctx)
    with _tool_errors():
        if demos > st.settings.max_record_demos:
            raise BadRequest(f"{demos} demos is more than this server records in one call "
                             f"({st.settings.max_record_demos}); ask for fewer and add more later with resume=true")
        target = recording_target(st.settings.recordings_dir, output)
        request = build_request(env, robot, controller, horizon, 1)
        check_recordable(request)
        policy = _policy(st, code, path)
        check_target(target, resume)
        spec = RecordSpec(cameras=tuple(cameras or ()), size=size, depth=depth,
                          noise=ActionNoise(noise_kind, action_noise, tuple(noise_entries) if noise_entries else None),
                          keep_failures=keep_all, verify=verify)
        options = RecordOptions(out=target, demos=demos, max_attempts=max_attempts, seed_start=seed_start, spec=spec,
                                resume=resume, valid_fraction=valid_fraction, subtasks=parse_subtasks(subtasks))
        record = st.jobs.submit_recording(policy, request, options)
        return await _status(ctx, record, 0.0)


_TOOLS = (
    (list_envs, "List envs", READ_ONLY),
    (detect_env, "Detect the env for a task", READ_ONLY),
    (inspect_env, "Inspect an env", READ_ONLY),
    (read_robosuite_source, "Read robosuite source", READ_ONLY),
    (search_robosuite_source, "Search robosuite source", READ_ONLY),
    (list_robosuite_source, "List robosuite source files", READ_ONLY),
    (test_policy, "Test a policy", SEEDED_RUN),
    (get_test_result, "Get a test result", READ_ONLY),
    (cancel_test, "Cancel a test", CONTROL),
    (show_episode, "Show an episode's key frames", READ_ONLY),
    (get_episode_trace, "Get an episode's per-step trace", READ_ONLY),
    (probe_env, "Probe an env with a few steps", SEEDED_RUN),
    (submit_policy, "Verify and save a policy", WRITES_FILE),
    (record_demos, "Record demos as a dataset", WRITES_FILE),
)


def _describe(doc: str, settings: ServerSettings) -> str:
    values = {
        "budget": f"{settings.wait_budget_s:g}",
        "ttl": f"{settings.job_ttl_s:g}",
        "submit_episodes": str(settings.submit_episodes),
        "submit_seed": str(settings.submit_seed_start),
        "output_default": str(OUTPUT_LIMIT_DEFAULT),
        "output_max": str(OUTPUT_LIMIT_MAX),
        "trace_values": str(MAX_TRACE_VALUES),
        "recordings": str(settings.recordings_dir),
        "max_record_demos": str(settings.max_record_demos),
    }
    # Docstrings are wrapped for the source; the description unwraps each paragraph into one line.
    paragraphs = [" ".join(p.split()) for p in inspect.cleandoc(doc).split("\n\n")]
    doc = "\n\n".join(p for p in paragraphs if p)
    for key, value in values.items():
        doc = doc.replace("{" + key + "}", value)
    return doc


def register_tools(server: MCPServer, settings: ServerSettings) -> None:
    for fn, title, hints in _TOOLS:
        server.add_tool(fn, title=title, description=_describe(fn.__doc__ or "", settings), annotations=hints)
