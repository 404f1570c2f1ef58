"""Contracts of policy evaluation: what is asked, what each episode did, what the report says."""

from __future__ import annotations

import hashlib
from typing import Annotated, Any, Literal

from pydantic import BaseModel, Field, computed_field, field_validator, model_validator

from roboscribe_mcp.models.common import MAX_SEED, EnvConfig

MAX_EPISODES = 1000
Seed = Annotated[int, Field(ge=0, le=MAX_SEED)]

Outcome = Literal[
    "success",
    "horizon",
    "exception",
    "invalid_action",
    "step_timeout",
    "episode_timeout",
    "crash",
    "memory_limit",
    "unstable",
    "cancelled",
]

FailureClass = Literal[
    "never_reached",
    "grasp_missed",
    "dropped",
    "placed_off_target",
    "stuck_in_phase",
    "cycled",
    "timed_out",
    "exception",
    "invalid_action",
    "step_timeout",
    "crash",
    "memory_limit",
    "unstable",
    "cancelled",
]


class PolicySource(BaseModel):
    """A policy file's text and the name it is reported under."""

    code: str = Field(max_length=1_000_000, description="the policy file's Python source")
    filename: str = Field("policy.py", max_length=200)

    @computed_field
    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.code.encode("utf-8")).hexdigest()


OUTPUT_LIMIT_DEFAULT = 8192
OUTPUT_LIMIT_MAX = 65536


class EvalSettings(BaseModel):
    """The evaluation settings besides the env and the seeds that decide an outcome: reported with every run."""

    success_hold: int = Field(1, ge=1, le=200, description="success counts once held this many consecutive steps")
    step_timeout_s: float = Field(2.0, gt=0, le=60, description="seconds get_action may take for one step")
    import_timeout_s: float = Field(30.0, gt=0, le=300, description="seconds the policy module may take to import")
    episode_timeout_s: float = Field(300.0, gt=0, le=3600, description="wall-clock budget of one episode")
    output_limit: int = Field(
        OUTPUT_LIMIT_DEFAULT, ge=0, le=OUTPUT_LIMIT_MAX,
        description=f"characters of the policy's printed output kept per episode (at most {OUTPUT_LIMIT_MAX}); "
                    "the rest is counted, not kept",
    )


class EvalRequest(EvalSettings):
    """How to evaluate a policy: where, over which seeds, with which limits and media."""

    config: EnvConfig
    episodes: int = Field(10, ge=1, le=MAX_EPISODES, description="episodes to run; the number of seeds when seeds is given")
    seeds: list[Seed] | None = Field(
        None, max_length=MAX_EPISODES, description="explicit seeds; default seed_start .. seed_start+episodes-1"
    )
    seed_start: Seed = 0
    frames: bool = Field(False, description="render a contact sheet of key frames of one episode after the run")
    frames_episode: int | None = Field(None, description="episode index for the contact sheet; default the first failure, else 0")
    video_episodes: list[int] = Field(default_factory=list, description="episode indices to render as mp4")
    video_dir: str | None = None

    @model_validator(mode="before")
    @classmethod
    def _episodes_from_seeds(cls, data: Any) -> Any:
        if isinstance(data, dict) and data.get("seeds") and "episodes" not in data:
            return {**data, "episodes": len(data["seeds"])}
        return data

    @field_validator("seeds")
    @classmethod
    def _seeds_distinct(cls, seeds: list[int] | None) -> list[int] | None:
        if seeds is not None and not seeds:
            raise ValueError("seeds is empty; leave it out to use seed_start, seed_start+1, ...")
        if seeds is not None and len(set(seeds)) != len(seeds):
            repeated = sorted({s for s in seeds if seeds.count(s) > 1})
            raise ValueError(f"seeds must be distinct; repeated: {', '.join(map(str, repeated[:10]))}")
        return seeds

    @model_validator(mode="after")
    def _episodes_match_seeds(self) -> EvalRequest:
        if self.seeds is not None and self.episodes != len(self.seeds):
            raise ValueError(f"episodes is {self.episodes} but {len(self.seeds)} seeds were given; give one or the other")
        return self

    def seed_list(self) -> list[int]:
        if self.seeds:
            return list(self.seeds)
        return list(range(self.seed_start, self.seed_start + self.episodes))

    def settings(self) -> EvalSettings:
        """The request's evaluation settings, for the report."""
        return EvalSettings.model_validate(self.model_dump(include=set(EvalSettings.model_fields)))


class PhaseSpan(BaseModel):
    name: str
    start: int
    end: int

    @property
    def steps(self) -> int:
        return self.end - self.start


class EpisodeResult(BaseModel):
    """One episode: its outcome with exactly one reason, and the evidence for it."""

    index: int
    seed: int
    success: bool
    outcome: Outcome
    steps: int
    steps_to_success: int | None = None
    total_reward: float = 0.0
    max_reward: float = 0.0
    clipped_actions: int = 0
    error: str | None = None
    error_type: str | None = None
    error_line: int | None = Field(None, description="line in the policy file the error came from")
    signal: str | None = None
    failure_class: FailureClass | None = None
    evidence: str | None = None
    failure_step: int | None = None
    object_end: str | None = Field(None, description="how the failing phase's object ended, without figures "
                                   "('Bread still in the hand', 'Can fell off its support'): the clusters' third key")
    phases: list[PhaseSpan] = Field(default_factory=list)
    final_phase: str | None = None
    probes_final: dict[str, float] = Field(default_factory=dict)
    output: str = Field("", description="the start of what the policy printed, up to the request's output_limit characters")
    output_chars: int = Field(0, description="characters the policy printed in all; more than len(output) when cut")
    sim_seconds: float = 0.0


class EpisodeProgress(BaseModel):
    """An episode a worker is running now: how far it got and in which phase."""

    index: int
    seed: int
    steps: int = Field(description="simulation steps done so far")
    horizon: int
    phase: str | None = Field(None, description="the policy's PHASE at its last report")


class PhaseStat(BaseModel):
    """One phase over all episodes: how often it was entered and how long each visit lasted."""

    name: str
    episodes_entered: int
    mean_steps: float = Field(description="mean steps per entering episode, all visits together")
    mean_visits: float = Field(1.0, description="mean visits per entering episode (entering the phase again counts anew)")
    mean_visit_steps: float = Field(0.0, description="mean length of one visit, in steps")
    success_mean_steps: float | None = None
    failed_stuck_here: int = Field(0, description="failed episodes that ended in this phase")


class FailureCluster(BaseModel):
    """Failed episodes with the same failure class, final phase and object ending; the evidence is the first one's."""

    failure_class: FailureClass
    phase: str | None
    object_end: str | None = None
    count: int
    seeds: list[int]
    episodes: list[int]
    evidence: str


class SandboxLevel(BaseModel):
    """The isolation the policy process found in force when it checked its own state after confining itself."""

    separate_process: bool = Field(False, description="the policy ran in a process other than the simulation worker")
    rlimits: list[str] = Field(default_factory=list, description="resource limits the kernel reads back as set")
    namespaces: list[str] = Field(default_factory=list, description="kernel namespaces entered: user, network, pid")
    pid_one: bool = Field(False, description="the policy is PID 1 of its own PID namespace: its processes die with it")
    network: Literal["none", "open", "unknown"] = Field("unknown", description="'none' when no route leads off the machine")
    filesystem: str = Field("none", description="'landlock-abiN' when a write outside the sandbox folder was refused")
    env_scrubbed: bool = Field(False, description="the environment held only the variables the sandbox passes on")
    process_cap: int | None = Field(None, description="the most processes and threads the sandbox may hold, or None")
    process_cap_by: list[str] = Field(default_factory=list, description="what enforces it: pids-cgroup, rlimit-nproc")


class EvalReport(BaseModel):
    """The result of evaluating one policy over a set of seeds."""

    run_id: str
    config: EnvConfig
    settings: EvalSettings | None = Field(None, description="success_hold, timeouts and output_limit of the run")
    policy_sha256: str
    policy_filename: str
    seeds: list[int]
    requested: int
    succeeded: int
    failed: int
    success_rate: float
    wilson_low: float
    wilson_high: float
    mean_steps_to_success: float | None
    outcomes: dict[str, int]
    episodes: list[EpisodeResult]
    phase_stats: list[PhaseStat] = Field(default_factory=list)
    failure_clusters: list[FailureCluster] = Field(default_factory=list)
    diagnosis: str = ""
    sandbox: SandboxLevel = Field(default_factory=SandboxLevel)
    extra_obs: list[str] = Field(default_factory=list)
    wall_seconds: float = 0.0
    sim_steps: int = 0
    workers: int = 1
    contact_sheet: str | None = Field(None, description="path of the PNG contact sheet, when frames were asked for")
    videos: list[str] = Field(default_factory=list)
    package_version: str = ""
    robosuite_version: str = ""
