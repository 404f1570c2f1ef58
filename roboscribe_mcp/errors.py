"""Every error roboscribe-mcp raises on purpose: one tree, one root.

A surface (the MCP server, the CLI) catches `RoboscribeError` once and words it for its audience with
`describe`: the message says what went wrong, and `next_step` names what to do about it as an action,
which the server words as a tool call and the CLI as a command. Anything else that escapes is a bug.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

Surface = Literal["mcp", "cli"]


@dataclass(frozen=True)
class Action:
    """Something a user can do next, as each surface names it."""

    tool: str
    command: str


ACTIONS: dict[str, Action] = {
    "list_envs": Action("call list_envs", "run `roboscribe-mcp envs`"),
    "detect_env": Action("call detect_env", "run `roboscribe-mcp detect`"),
    "inspect_env": Action("call inspect_env", "run `roboscribe-mcp inspect ENV`"),
    "test_policy": Action("call test_policy", "run `roboscribe-mcp test POLICY.py --env ENV`"),
    "get_test_result": Action("call get_test_result", "wait for `roboscribe-mcp test` to finish"),
    "read_source": Action("call read_robosuite_source", "run `roboscribe-mcp source TARGET`"),
    "search_source": Action("call search_robosuite_source", "run `roboscribe-mcp source --search PATTERN`"),
    "list_source": Action("call list_robosuite_source", "run `roboscribe-mcp source FOLDER --list`"),
    "list_submissions": Action("list the server's resources", "look in the submissions folder"),
    "resume_recording": Action("call record_demos again with resume=true", "pass --resume"),
    "free_space_resume": Action("free disk space and call record_demos again with resume=true (or delete the partial file)",
                                "free disk space and pass --resume (or delete the partial file)"),
    "install": Action("ask the user to reinstall", "reinstall"),
}


@dataclass(frozen=True)
class NextStep:
    """What to do about an error: an action key of ACTIONS and what it is for ("for the list")."""

    action: str
    purpose: str = ""

    def render(self, surface: Surface) -> str:
        known = ACTIONS.get(self.action)
        verb = (known.tool if surface == "mcp" else known.command) if known else self.action
        text = f"{verb} {self.purpose}".strip()
        return text[0].upper() + text[1:] + "."


class RoboscribeError(Exception):
    """Root of every error raised on purpose; its message is for the user, `next_step` says what to do."""

    next_step: NextStep | None = None

    def __init__(self, message: str = "", next_step: NextStep | None = None) -> None:
        super().__init__(message)
        self.message = message
        if next_step is not None:
            self.next_step = next_step

    def describe(self, surface: Surface) -> str:
        """The message with the next step worded for `surface`."""
        if self.next_step is None:
            return self.message
        message = self.message.rstrip()
        if message and message[-1] not in ".?!":
            message += "."
        return f"{message} {self.next_step.render(surface)}".lstrip()

    def __str__(self) -> str:
        return self.describe("mcp")


# configuration ---------------------------------------------------------------------------------------------------
class ConfigError(RoboscribeError):
    """Raised when an env, robot, controller or evaluation setting is unknown or cannot be combined."""


class UnknownEnv(ConfigError):
    """Raised when an env name matches no supported env."""

    next_step = NextStep("list_envs", "for all")


class EnvCardError(ConfigError):
    """Raised when a shipped env card is missing or does not parse (a broken install)."""

    next_step = NextStep("install")


class UnknownRobot(ConfigError):
    """Raised when a robot name matches none of SUPPORTED_ROBOTS (the message lists them)."""


class RobotNotInEnv(ConfigError):
    """Raised when a robot or env_configuration cannot be put in an env (a bimanual robot in a single-arm task, a
    configuration a task does not take); the message names what works."""


class UnknownConstraintSection(ConfigError):
    """Raised when a constraints section is not one of the shipped sections (the message lists them)."""


class RobotCardError(ConfigError):
    """Raised when a shipped robot card is missing or does not parse (a broken install or an ungenerated card)."""

    next_step = NextStep("install")


class IntrospectionError(RoboscribeError):
    """Raised when building an env to describe it failed."""


# robosuite source ------------------------------------------------------------------------------------------------
class SourceAccessError(RoboscribeError):
    """Raised when robosuite source cannot be read or searched as asked."""


class RobosuiteNotFound(SourceAccessError):
    """Raised when the robosuite package cannot be located in this Python environment."""


class InvalidTarget(SourceAccessError):
    """Raised when a target is malformed: empty, too long, control characters, backslashes, a URL, a drive letter or a bad identifier."""


class PathOutsidePackage(SourceAccessError):
    """Raised when a path is absolute outside the package, uses '..' or '~', or resolves (through a symlink) outside it."""


class PathNotFound(SourceAccessError):
    """Raised when a relative path names nothing inside the robosuite package."""


class NotAFile(SourceAccessError):
    """Raised when a path is a directory, device, FIFO or socket instead of a regular file."""


class NotAFolder(SourceAccessError):
    """Raised when a folder listing is asked for a path that is a file or other non-directory."""


class UnsupportedFileType(SourceAccessError):
    """Raised when a file's suffix is not one of the text formats served (.py, .xml, .json, ...)."""


class FileTooLarge(SourceAccessError):
    """Raised when a file is bigger than MAX_FILE_BYTES."""


class NotTextFile(SourceAccessError):
    """Raised when a file contains NUL bytes or is not valid UTF-8."""


class NameNotFound(SourceAccessError):
    """Raised when a dotted name does not resolve to a module, class, function or assignment in robosuite."""


class LineOutOfRange(SourceAccessError):
    """Raised when start_line lies outside the file or object being read."""


class InvalidPattern(SourceAccessError):
    """Raised when a search pattern or path_glob is empty, too long, an invalid regex, or a regex that timed out backtracking."""


# policy files and submissions ------------------------------------------------------------------------------------
class PolicyFileError(RoboscribeError):
    """Raised when a policy file or submission cannot be read or written as asked."""


class PathNotAllowed(PolicyFileError):
    """Raised when a policy path is outside the allowed root, or paths are not accepted at all (HTTP)."""


class BadPolicyFile(PolicyFileError):
    """Raised when a policy file is missing, not a .py file, too large, or not UTF-8 text."""


class BadSubmissionName(PolicyFileError):
    """Raised when a submission name is not 1-64 of a-z, 0-9, '_' and '-'."""


class SubmissionExists(PolicyFileError):
    """Raised when a submission of that name exists and overwrite was not asked for."""


class NoRobotConstants(PolicyFileError):
    """Raised when a policy is asked for another robot but has no robot-constants block to render from the card."""


class UnknownSceneFact(RoboscribeError):
    """Raised when a policy's EXTRA_OBS names a scene fact the env does not provide."""


# runs and jobs ---------------------------------------------------------------------------------------------------
class EngineError(RoboscribeError):
    """Raised when the evaluation engine cannot do what was asked (closed, or its workers failed)."""


class UnknownRun(EngineError):
    """Raised when a run id names no stored run."""

    next_step = NextStep("test_policy", "and use the run_id of its report")


class RunStillRunning(EngineError):
    """Raised when a run's stored results are asked for while its evaluation is still going."""

    next_step = NextStep("get_test_result", "to wait for it")


class UnknownEpisode(EngineError):
    """Raised when a run has no episode with the given index, or the episode has nothing to show."""


class BadFrameRequest(EngineError):
    """Raised when the steps, camera, size or focus asked of show_episode are not among the valid choices."""


class BadTraceRequest(EngineError):
    """Raised when the fields, steps or page asked of get_episode_trace are not among the valid choices."""


class BadProbeRequest(EngineError):
    """Raised when a probe_env request cannot run as given (unknown observation key, wrong action shape, over a bound)."""


class WorkerFailed(EngineError):
    """Raised when a simulation worker could not start or failed a request."""


class UnknownJob(RoboscribeError):
    """Raised when a job id names no live job (never started, or its handle expired)."""


class TooManyJobs(RoboscribeError):
    """Raised when max_active_jobs evaluations are already queued or running."""


class BadRequest(RoboscribeError):
    """Raised when a request's arguments do not fit together (code and path both, empty seeds, over a limit)."""


# recording datasets (`roboscribe-mcp record`) ---------------------------------------------------------------------
class RecordingError(RoboscribeError):
    """Raised when a recording cannot start, cannot resume, or kept no demo."""


class RecordingExists(RecordingError):
    """Raised when the output file (or an interrupted recording of it) exists and --resume was not given."""


class ResumeMismatch(RecordingError):
    """Raised when --resume names a file recorded with other env_args (env, robot, controller, cameras, ...)."""


class RecordingWriteFailed(RecordingError):
    """Raised when the dataset cannot be written (a full disk, a file size limit); the target is left untouched."""


class BadRecordingPath(RecordingError):
    """Raised when a record_demos output is not a plain relative .hdf5 path inside the server's recordings folder."""


class RayNotInstalled(RecordingError):
    """Raised when --ray is given but the optional ray package is not installed."""


class RecordingCancelled(RecordingError):
    """Raised when a recording job is cancelled; the demos so far stay in its partial file for resume."""


class NothingRecorded(RecordingError):
    """Raised when every attempt up to the cap failed, so no dataset was written."""

    next_step = NextStep("test_policy", "to see why its episodes fail")


# the standalone agent (`roboscribe-mcp run`) ----------------------------------------------------------------------
class AgentError(RoboscribeError):
    """Raised when the standalone agent cannot start or cannot go on."""


class UnknownModel(AgentError):
    """Raised when --model is not provider:name, names an unknown provider, or needs a --base-url it lacks."""


class MissingApiKey(AgentError):
    """Raised when the environment variable holding the provider's API key is unset or empty."""


class ProviderUnreachable(AgentError):
    """Raised when the provider's base URL cannot be connected to, or a request timed out on every retry."""


class ProviderFailed(AgentError):
    """Raised when the provider answered with an error status after every retry, or refused the key."""


class BadPlanFile(AgentError):
    """Raised when a phase plan file (--plan, or the one the human edited) does not parse as a PhasePlan."""


class BadAgentSetting(AgentError):
    """Raised when a run setting (budget, threshold, run folder) is malformed or cannot be honoured."""


class CannotResume(AgentError):
    """Raised when --resume names a folder with no run.json and transcript.jsonl of an earlier run."""


class NoHumanAnswer(AgentError):
    """Raised when the input closes while the run waits for the human (a plan review, an env choice, feedback)."""


class PlanEditError(AgentError):
    """Raised when a plan edited in the `serve` page does not fit the phase plan schema; `fields` names each field."""

    def __init__(self, fields: list[dict]) -> None:
        super().__init__("the edited plan is not a phase plan: " + "; ".join(f"{f['field']}: {f['message']}" for f in fields))
        self.fields = fields


class EditDoesNotApply(AgentError):
    """Raised when an edit_policy block's search text is not found exactly once in the current policy."""


# the policy sandbox (worker-internal: each becomes an episode outcome, never reaches a user as an exception) -------
class SandboxError(RoboscribeError):
    """Raised inside a worker when the policy sandbox fails; the worker turns it into an episode outcome."""


class SandboxDied(SandboxError):
    """Raised when the sandbox process exits or is killed (signal_name says which signal)."""

    def __init__(self, message: str = "", signal_name: str | None = None, exit_code: int | None = None) -> None:
        super().__init__(message)
        self.signal_name = signal_name
        self.exit_code = exit_code


class SandboxTimeout(SandboxError):
    """Raised when the sandbox does not answer within its deadline (it has been killed)."""


class PolicyFailed(SandboxError):
    """Raised when the policy raised inside the sandbox; info carries the type, message and policy line."""

    def __init__(self, info: dict) -> None:
        super().__init__(str(info.get("message", "")))
        self.info = info
