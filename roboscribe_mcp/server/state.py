"""What one running server holds: its settings, the engine and the job handles (built by the lifespan)."""

from __future__ import annotations

from collections.abc import AsyncIterator, Callable
from contextlib import AbstractAsyncContextManager, asynccontextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import anyio
import anyio.to_thread
from mcp.server.mcpserver import Context

from roboscribe_mcp.server.jobs import JobTable
from roboscribe_mcp.server.settings import ServerSettings
from roboscribe_mcp.sim.engine import Engine


@dataclass
class ServerState:
    """The lifespan context: everything tools, resources and prompts share."""

    settings: ServerSettings
    engine: Engine
    jobs: JobTable

    @property
    def submissions_dir(self) -> Path:
        return self.settings.submissions_dir

    @property
    def path_root(self) -> Path | None:
        """The tree `path` arguments must lie in, or None when they are refused."""
        return self.settings.path_root if self.settings.allow_paths else None

    def wait_budget(self, wait_s: float | None) -> float:
        budget = self.settings.wait_budget_s
        return budget if wait_s is None else max(0.0, min(wait_s, budget))


def state(ctx: Context) -> ServerState:
    return ctx.request_context.lifespan_context


def make_lifespan(settings: ServerSettings) -> Callable[[Any], AbstractAsyncContextManager[ServerState]]:
    @asynccontextmanager
    async def lifespan(_server: Any) -> AsyncIterator[ServerState]:
        engine = Engine(workers=settings.workers, runs_dir=settings.runs_dir,
                        runs_max_bytes=int(settings.runs_max_gb * 1024**3),
                        runs_max_age_s=settings.runs_max_age_days * 86400)
        if settings.warm_start:
            # Workers import robosuite in the background, so the first test_policy finds them warm.
            engine.start()
        jobs = JobTable(engine, ttl_s=settings.job_ttl_s, max_active=settings.max_active_jobs)
        try:
            yield ServerState(settings=settings, engine=engine, jobs=jobs)
        finally:
            with anyio.CancelScope(shield=True):
                jobs.cancel_all()
                await anyio.to_thread.run_sync(engine.close)

    return lifespan
