"""Contracts of the MCP tool results: env lists, trimmed evaluation reports, job status and submissions."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field

from roboscribe_mcp.models.env import EnvCandidate, EnvSummary
from roboscribe_mcp.models.eval import EpisodeProgress, EvalReport, EpisodeResult, FailureCluster, PhaseStat, SandboxLevel

JobKind = Literal["test", "submit", "record"]
JobState = Literal["queued", "running", "done", "cancelled", "failed"]

EPISODE_NOTE_CHARS = 200


class EnvList(BaseModel):
    """Every env the server knows, single-arm tasks first."""

    envs: list[EnvSummary]


class EnvDetection(BaseModel):
    """Envs ranked by how well they match a plain-language task."""

    description: str
    candidates: list[EnvCandidate] = Field(description="best first; empty when nothing matched")


class EpisodeLine(BaseModel):
    """One episode of a report in one line, with the fields a model filters on."""

    index: int
    seed: int
    success: bool
    outcome: str
    steps: int
    final_phase: str | None = None
    failure_class: str | None = None
    summary: str = Field(description="the episode in one line: outcome, steps, phase and the evidence or error")

    @classmethod
    def from_result(cls, ep: EpisodeResult) -> EpisodeLine:
        text = f"episode {ep.index} (seed {ep.seed}): {ep.outcome} after {ep.steps} steps"
        if ep.final_phase:
            text += f", phase {ep.final_phase!r}"
        note = ep.evidence or ep.error
        if note and not ep.success:
            text += f": {note}"
        if ep.error_line is not None:
            text += f" (policy line {ep.error_line})"
        if len(text) > EPISODE_NOTE_CHARS:
            text = text[: EPISODE_NOTE_CHARS - 3] + "..."
        return cls(
            index=ep.index,
            seed=ep.seed,
            success=ep.success,
            outcome=ep.outcome,
            steps=ep.steps,
            final_phase=ep.final_phase,
            failure_class=ep.failure_class,
            summary=text,
        )


class PolicyReport(BaseModel):
    """An evaluation report trimmed for a tool result: counts, interval, diagnosis, clusters, one line per episode.

    The full report (traces summary, printed output, probes) is stored with the run and is what
    show_episode and the video resource replay.
    """

    run_id: str
    env: str
    robot: str
    controller: str
    horizon: int
    policy_sha256: str
    seeds: list[int]
    requested: int
    succeeded: int
    failed: int
    success_rate: float
    wilson_low: float = Field(description="lower end of the 95% Wilson interval of the success rate")
    wilson_high: float
    mean_steps_to_success: float | None
    outcomes: dict[str, int]
    diagnosis: str = Field(description="what went wrong and where, written for a model: read this first")
    failure_clusters: list[FailureCluster]
    phase_stats: list[PhaseStat]
    episodes: list[EpisodeLine]
    sandbox: SandboxLevel
    wall_seconds: float

    @classmethod
    def from_report(cls, report: EvalReport) -> PolicyReport:
        cfg = report.config
        return cls(
            run_id=report.run_id,
            env=cfg.env,
            robot=cfg.robot,
            controller=cfg.controller,
            horizon=cfg.horizon,
            policy_sha256=report.policy_sha256,
            seeds=report.seeds,
            requested=report.requested,
            succeeded=report.succeeded,
            failed=report.failed,
            success_rate=report.success_rate,
            wilson_low=report.wilson_low,
            wilson_high=report.wilson_high,
            mean_steps_to_success=report.mean_steps_to_success,
            outcomes=report.outcomes,
            diagnosis=report.diagnosis,
            failure_clusters=report.failure_clusters,
            phase_stats=report.phase_stats,
            episodes=[EpisodeLine.from_result(ep) for ep in report.episodes],
            sandbox=report.sandbox,
            wall_seconds=round(report.wall_seconds, 2),
        )


class Submission(BaseModel):
    """A verified policy written to the submissions folder."""

    name: str
    path: str = Field(description="absolute path of the standalone policy file")
    report_path: str = Field(description="absolute path of its full evaluation report (JSON)")
    resource_uri: str = Field(description="where an MCP client can read the file")
    task: str
    env: str
    robot: str
    controller: str
    horizon: int
    succeeded: int
    episodes: int
    success_rate: float
    wilson_low: float
    wilson_high: float
    seeds: list[int]
    policy_sha256: str = Field(description="sha256 of the policy code below the file's header")
    run_id: str
    written_at: str = Field(description="UTC time the file was written, ISO 8601")


class FailureCount(BaseModel):
    """One diagnosis class of a recording's failed attempts."""

    failure_class: str = Field(description="the engine's diagnosis class (grasp_missed, timed_out, replay_mismatch, ...)")
    count: int
    seeds: list[int] = Field(description="the seeds that failed this way (the first 20)")
    example: str = Field(description="the evidence of the first of them")


class RecordingResult(BaseModel):
    """A recording job's dataset so far: demos kept and tried, the file, and why attempts failed."""

    path: str = Field(description="absolute path of the HDF5 file (robomimic layout); it exists once the job is done")
    demos_wanted: int
    demos_in_file: int = Field(description="demos the file holds (with resume, those it had before too)")
    demos_kept: int = Field(description="demos this job added")
    tried: int = Field(description="episodes this job attempted")
    seconds: float
    demos_per_s: float
    eta_s: float | None = Field(None, description="while running: estimated seconds left")
    failures: list[FailureCount] = Field(default_factory=list, description="failed attempts by diagnosis class, most first")


class JobStatus(BaseModel):
    """An evaluation job: queued with its place in line, running with its progress, or finished with its report."""

    job_id: str = Field(description="the job's id; it is also the run_id of its report")
    kind: JobKind = Field(description="'test' for test_policy, 'submit' for submit_policy's verification, 'record' for "
                                      "record_demos")
    status: JobState = Field(description="'queued' until a worker starts its first episode, then 'running' until it ends")
    queue_place: int | None = Field(
        None, description="when queued: 1 if it starts at the next free worker, 2 if one other queued job goes first, ..."
    )
    running_episodes: list[EpisodeProgress] = Field(
        default_factory=list, description="when running: the episodes on a worker now, with steps done and phase"
    )
    episodes_done: int = Field(description="episodes finished; for a record job, episodes attempted")
    episodes_total: int = Field(description="episodes asked for; for a record job, demos wanted")
    successes: int = Field(description="successful episodes so far; for a record job, demos kept")
    elapsed_s: float
    expires_in_s: float | None = Field(
        None, description="seconds this job handle stays valid after it finished; the run itself stays on disk"
    )
    message: str = Field(description="one line: what happened and what to call next")
    report: PolicyReport | None = Field(None, description="present once the job has finished")
    submission: Submission | None = Field(None, description="for a finished submit job: where the policy was written")
    recording: RecordingResult | None = Field(None, description="for a record job: the dataset's progress, then its result")
    error: str | None = Field(None, description="why the job failed, when status is 'failed'")
