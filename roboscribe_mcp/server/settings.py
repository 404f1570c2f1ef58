"""The MCP server's configuration: one pydantic model, one docstring per field."""

from __future__ import annotations

from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field

DEFAULT_SUBMIT_SEED_START = 10_000


class ServerSettings(BaseModel):
    """How the MCP server runs. Every field has a default that is safe for a local stdio client."""

    model_config = ConfigDict(extra="forbid")

    workers: int | None = Field(None, ge=1, le=64, description="simulation worker processes; default one per core")
    runs_dir: Path | None = Field(None, description="where evaluation runs are stored; default <user cache>/runs")
    runs_max_gb: float = Field(
        2.0, gt=0, description="stored runs are pruned, oldest first, to stay under this many GB (runs a job handle "
        "still names, and runs written in the last hour, are kept)"
    )
    runs_max_age_days: float = Field(14.0, gt=0, description="stored runs older than this many days are pruned")
    submissions_dir: Path = Field(
        Path("policies"), description="where submit_policy writes; a relative path is taken from the working directory"
    )
    recordings_dir: Path = Field(
        Path("recordings"), description="where record_demos writes its datasets; a relative path is taken from the "
        "working directory"
    )
    max_record_demos: int = Field(1000, ge=1, le=100_000, description="most demos one record_demos call may ask for")
    wait_budget_s: float = Field(
        40.0,
        ge=0,
        le=600,
        description="longest a tool call waits for an evaluation before returning a job handle; keep it under the "
        "client's tool-call timeout (Claude Desktop cuts calls off at 60 s)",
    )
    job_ttl_s: float = Field(
        3600.0, gt=0, description="how long a finished job's handle stays valid; its run stays on disk for show_episode"
    )
    max_active_jobs: int = Field(8, ge=1, le=256, description="evaluations that may be queued or running at once")
    allow_paths: bool | None = Field(
        None,
        description="accept `path` arguments: None lets the transport decide (on for stdio, off in memory); "
        "run_http always turns it off",
    )
    path_root: Path | None = Field(
        None, description="the tree `path` arguments must lie in; default the working directory"
    )
    max_policy_bytes: int = Field(1_000_000, ge=1, le=1_000_000, description="largest policy file or code accepted")
    max_episodes: int = Field(200, ge=1, le=1000, description="most episodes one test_policy call may ask for")
    submit_episodes: int = Field(20, ge=1, le=1000, description="episodes submit_policy verifies on by default")
    submit_seed_start: int = Field(
        DEFAULT_SUBMIT_SEED_START, ge=0, description="first verification seed; far from the test seeds (0, 1, ...)"
    )
    warm_start: bool = Field(True, description="start the simulation workers with the server, not at the first test")
    max_request_bytes: int = Field(2 * 1024 * 1024, ge=1024, description="HTTP: larger request bodies get 413")
    http_allowed_hosts: list[str] = Field(
        default_factory=list, description="HTTP: Host values accepted besides loopback, e.g. 'myhost:8000'"
    )
    http_allowed_origins: list[str] = Field(
        default_factory=list, description="HTTP: Origin values accepted besides loopback, e.g. 'http://myhost:8000'"
    )

    def resolved(self, cwd: Path | None = None) -> ServerSettings:
        """A copy with relative folders made absolute against `cwd` (default the working directory)."""
        base = (cwd or Path.cwd()).resolve()
        return self.model_copy(
            update={
                "submissions_dir": (base / self.submissions_dir).resolve(),
                "recordings_dir": (base / self.recordings_dir).resolve(),
                "path_root": (base / (self.path_root or Path("."))).resolve(),
                "runs_dir": (base / self.runs_dir).resolve() if self.runs_dir is not None else None,
            }
        )
