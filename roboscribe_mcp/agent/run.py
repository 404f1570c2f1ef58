"""One standalone run from start (or resume) to its outputs: the run folder, the in-memory server, the two stages.

RUN_DIR holds run.json (the settings), transcript.jsonl, summary.json, report.html and runs/ (the server's stored
evaluations, so the report's videos live beside it).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from mcp import Client, MCPError
from pydantic import ValidationError

from roboscribe_mcp.agent.config import AgentConfig
from roboscribe_mcp.agent.loop import LimitReached, Session
from roboscribe_mcp.agent.plan import Human
from roboscribe_mcp.agent.providers import Provider, check_reachable, make_provider, parse_model
from roboscribe_mcp.agent.report import write_outputs
from roboscribe_mcp.agent.tools import Toolbox
from roboscribe_mcp.agent.transcript import TRANSCRIPT, RunState, Transcript
from roboscribe_mcp.errors import AgentError, BadAgentSetting, CannotResume, NextStep
from roboscribe_mcp.models.plan import PhasePlan
from roboscribe_mcp.server import ServerSettings, create_server
from roboscribe_mcp.server.prompting import snake

RUN_JSON = "run.json"


@dataclass
class Prepared:
    """A run checked and ready: everything that could be refused has been, before any work starts."""

    config: AgentConfig
    settings: ServerSettings
    run_dir: Path
    provider: Provider
    plan: PhasePlan | None = None


def prepare(config: AgentConfig, settings: ServerSettings, run_dir: Path, plan: PhasePlan | None = None,
            provider: Provider | None = None, resume: bool = False) -> Prepared:
    """Check the model, key, endpoint and run folder; write run.json for a new run."""
    spec = parse_model(config.model, config.base_url)
    if config.budget_usd is not None and spec.price is None:
        raise BadAgentSetting(f"no list price is known for {spec.name!r}, so a money budget cannot be kept",
                              NextStep("give --budget as a token count"))
    provider = provider or make_provider(spec, config.request_timeout_s, config.max_retries, config.max_output_tokens)
    check_reachable(spec)
    if not resume:
        if (run_dir / TRANSCRIPT).exists():
            raise BadAgentSetting(f"{run_dir} already holds a run", NextStep(f"continue it with --resume {run_dir}"))
        run_dir.mkdir(parents=True, exist_ok=True)
        data = {"config": config.model_dump(mode="json"), "settings": settings.model_dump(mode="json")}
        (run_dir / RUN_JSON).write_text(json.dumps(data, indent=1), encoding="utf-8")
    return Prepared(config, settings, run_dir, provider, plan)


def load_run(run_dir: Path) -> tuple[AgentConfig, ServerSettings]:
    """The settings an earlier run started with."""
    try:
        data = json.loads((run_dir / RUN_JSON).read_text(encoding="utf-8"))
        return AgentConfig.model_validate(data["config"]), ServerSettings.model_validate(data["settings"])
    except (OSError, ValueError, KeyError, ValidationError) as exc:
        raise CannotResume(f"{run_dir} holds no readable {RUN_JSON} of an earlier run ({exc.__class__.__name__})",
                           NextStep("give the folder an earlier run printed")) from exc


async def execute(prep: Prepared, human: Human | None, on_event: Callable[[RunState], None] | None = None,
                  resume: bool = False) -> RunState:
    """Run (or continue) both stages, submit the best policy, and write the summary and the HTML report."""
    cfg = prep.config
    secrets = [prep.provider.spec.api_key()]
    transcript = Transcript(prep.run_dir, secrets, on_event)
    if resume:
        transcript.load()
    st = transcript.state
    transcript.record({"type": "session", "resumed": resume})
    if prep.plan is not None and not st.plan_approved:
        transcript.record({"type": "env", "env": prep.plan.env})
        transcript.record({"type": "plan", "plan": prep.plan.model_dump(), "approved": True})
    settings = prep.settings.model_copy(update={"runs_dir": prep.run_dir / "runs"})
    started = time.monotonic()
    failure: AgentError | None = None
    async with Client(create_server(settings)) as client:
        toolbox = Toolbox(client, cfg, transcript, human, submit_name="")
        await toolbox.load()
        session = Session(cfg, prep.provider, client, transcript, toolbox, human)
        try:
            if st.finished is None:
                if not st.plan_approved:
                    await session.plan_stage()
                toolbox.submit_name = _safe_name(cfg.submit_name or f"{snake(st.env)}_{prep.run_dir.name}")
                if not _verified(st, cfg):
                    await session.code_stage()
                transcript.record({"type": "finished", "reason": "verified"})
        except LimitReached as exc:
            await _submit_best(toolbox, st)
            transcript.record({"type": "finished", "reason": str(exc)})
        except AgentError as exc:
            # Raised outside the client's task group, which would wrap it in an ExceptionGroup.
            failure = exc
            transcript.record({"type": "error", "message": exc.describe("cli")})
        await _contact_sheets(client, st, prep.run_dir)
        if cfg.report_video and st.best is not None and failure is None:
            # Reading the video resource renders the mp4 into the run's folder, where report.html links it.
            try:
                await client.read_resource(f"roboscribe://runs/{st.best.run_id}/videos/0")
            except MCPError as exc:
                transcript.record({"type": "note", "message": f"the video was not rendered: {exc}"})
    write_outputs(prep.run_dir, cfg, st, time.monotonic() - started)
    if failure is not None:
        raise failure
    return st


async def _contact_sheets(client, st: RunState, run_dir: Path) -> None:
    """A contact sheet for every tested iteration that has none yet (of its first failed episode), for the report."""
    for it in st.iterations:
        if any((run_dir / "runs" / it.run_id).glob("episode_*_*.png")):
            continue
        try:
            report = json.loads((await client.read_resource(f"roboscribe://runs/{it.run_id}/report")).contents[0].text)
            episode = next((e["index"] for e in report["episodes"] if not e["success"]), 0)
            await client.call_tool("show_episode", {"run_id": it.run_id, "episode": episode})
        except MCPError:
            continue  # a run that stored no frames (no steps ran) simply has no sheet


async def render_episode(settings: ServerSettings, run_dir: Path, run_id: str, episode: int, video: bool) -> None:
    """Render a stored iteration's mp4 (or its key-frame sheet) into the run folder, with a server of its own.

    For `serve`: it works on a finished run as on a live one, whose own server is busy in another thread.
    """
    settings = settings.model_copy(update={"runs_dir": run_dir / "runs", "warm_start": False, "workers": 1})
    async with Client(create_server(settings)) as client:
        if video:
            await client.read_resource(f"roboscribe://runs/{run_id}/videos/{episode}")
        else:
            await client.call_tool("show_episode", {"run_id": run_id, "episode": episode})


def _verified(st: RunState, cfg: AgentConfig) -> bool:
    return st.submission is not None and st.submission["success_rate"] >= cfg.threshold


async def _submit_best(toolbox: Toolbox, st: RunState) -> None:
    """At a limit: the run's output is the best tested policy, verified, unless that one is already submitted."""
    if st.best is None or st.submitted_code == st.best.code:
        return
    if st.code != st.best.code:
        toolbox.transcript.record({"type": "policy", "code": st.best.code, "how": "revert"})
    await toolbox.submit({"task": toolbox.config.task[:500]})


def _safe_name(name: str) -> str:
    cleaned = "".join(ch if ch.isalnum() or ch in "_-" else "_" for ch in name.lower()).strip("_-")
    return (cleaned or "policy")[:64]
