"""The page's runs: one live run at a time in its own thread, a Human fed by the page, and the view of any run folder.

The run thread owns the agent (its own event loop, its in-memory server); the web server's loop only reads
snapshots. The browser can come and go: the run never depends on a connection, and its folder is the record.
"""

from __future__ import annotations

import asyncio
import functools
import json
import queue
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from collections.abc import Callable

import anyio
from mcp import MCPError
from pydantic import ValidationError

from roboscribe_mcp.agent.config import AgentConfig
from roboscribe_mcp.agent.edits import unified_diff
from roboscribe_mcp.agent.plan import Human, Verdict
from roboscribe_mcp.agent.run import RUN_JSON, Prepared, execute, load_run, prepare, render_episode
from roboscribe_mcp.agent.transcript import TRANSCRIPT, RunState, Transcript
from roboscribe_mcp.errors import BadRequest, NextStep, PlanEditError, RoboscribeError
from roboscribe_mcp.models.plan import PhasePlan
from roboscribe_mcp.server import ServerSettings

LOG_ENTRIES = 80
LOG_TEXT = 600


def field_errors(exc: ValidationError) -> list[dict]:
    """Pydantic's errors as {field, message}, the field a dotted path the page maps to its input."""
    out = []
    for e in exc.errors():
        where = ".".join(map(str, e["loc"]))
        message = "must not be empty" if e["type"] == "string_too_short" and e.get("ctx", {}).get("min_length") == 1 else e["msg"]
        out.append({"field": where, "message": message})
    return out


class WebHuman(Human):
    """The person at the page: plan verdicts and answers arrive on queues, feedback whenever they send it."""

    def __init__(self, changed: Callable[[], None]) -> None:
        super().__init__(stdin=None, say=self._note, editor=None)
        self._changed = changed
        self.verdicts: queue.Queue[Verdict] = queue.Queue()
        self.answers: queue.Queue[str] = queue.Queue()
        self.question: str | None = None
        self.reviewing = False
        self.notes: list[str] = []
        self._feedback: list[str] = []
        self._lock = threading.Lock()

    def _note(self, text: str) -> None:
        self.notes.append(text)
        self._changed()

    def ask(self, question: str) -> str:
        self.question = question
        self._changed()
        try:
            return self.answers.get()
        finally:
            self.question = None

    def review(self, plan: PhasePlan) -> Verdict:
        self.reviewing = True
        self._changed()
        try:
            return self.verdicts.get()
        finally:
            self.reviewing = False

    def send_feedback(self, text: str) -> None:
        with self._lock:
            self._feedback.append(text)
        self._changed()

    def queued_feedback(self) -> list[str]:
        with self._lock:
            return list(self._feedback)

    def pending_feedback(self) -> list[str]:
        with self._lock:
            taken, self._feedback = self._feedback, []
        return taken


def _sheets(run_dir: Path, run_id: str) -> list[str]:
    return sorted(p.name for p in (run_dir / "runs" / run_id).glob("episode_*_*.png"))


@functools.lru_cache(maxsize=256)
def _episodes(run_dir: Path, run_id: str) -> list[dict]:
    """Each stored episode's index, seed and outcome, for the page's video picker (a stored report never changes)."""
    try:
        report = json.loads((run_dir / "runs" / run_id / "report.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return []
    return [{"index": e["index"], "seed": e.get("seed"), "success": e["success"], "outcome": e.get("outcome")}
            for e in report.get("episodes", [])]


def _log(st: RunState) -> list[dict]:
    """The conversation, shortened for the page: who said what, which tools ran, what the human said."""
    entries: list[dict] = []
    for stage in ("plan", "code"):
        for m in st.messages[stage]:
            if m["role"] == "assistant":
                calls = ", ".join(c["name"] for c in m.get("tool_calls", []))
                entries.append({"who": "model", "stage": stage, "text": (m.get("text") or "")[:LOG_TEXT], "calls": calls})
            elif m["role"] == "tool":
                for r in m["results"]:
                    said = " ".join(b["text"] for b in r["content"] if b.get("type") == "text")
                    entries.append({"who": "tool", "stage": stage, "text": said[:LOG_TEXT], "calls": r["name"],
                                    "error": r["is_error"]})
            else:
                said = " ".join(b["text"] for b in m["content"] if b.get("type") == "text")
                who = "human" if said.startswith("The human says: ") else "prompt"
                entries.append({"who": who, "stage": stage, "text": said[:LOG_TEXT], "calls": ""})
    return entries[-LOG_ENTRIES:]


def view(name: str, run_dir: Path, config: AgentConfig, st: RunState, status: str, human: WebHuman | None = None,
         error: str | None = None) -> dict:
    """Everything the page shows of one run, as JSON; the same for a live run and one read from its transcript."""
    iterations, previous = [], None
    for it in st.iterations:
        diff = unified_diff(previous.code, it.code, f"iteration {previous.number}", f"iteration {it.number}") if previous else ""
        iterations.append({"number": it.number, "run_id": it.run_id, "success_rate": it.success_rate,
                           "diagnosis": it.diagnosis, "seconds": it.seconds, "code": it.code, "diff": diff,
                           "sheets": _sheets(run_dir, it.run_id), "episodes": _episodes(run_dir, it.run_id)})
        previous = it
    return {
        "name": name, "status": status, "error": error, "task": config.task, "model": config.model,
        "robot": config.robot, "threshold": config.threshold, "stage": st.stage, "env": st.env,
        "finished": st.finished, "plan": st.plan.model_dump() if st.plan else None, "plan_approved": st.plan_approved,
        "reviewing": bool(human and human.reviewing), "question": human.question if human else None,
        "notes": human.notes[-5:] if human else [], "queued_feedback": human.queued_feedback() if human else [],
        "iterations": iterations, "code": st.code, "submission": st.submission,
        "tokens_in": st.tokens_in, "tokens_out": st.tokens_out, "turns": st.turns,
        "cost_usd": round(st.cost_usd, 6) if st.cost_known else None, "log": _log(st),
    }


@dataclass
class LiveRun:
    """The run going now: its thread, its human, and the latest snapshot for every open page."""

    name: str
    run_dir: Path
    config: AgentConfig
    loop: asyncio.AbstractEventLoop
    human: WebHuman = field(init=False)
    status: str = "starting"
    error: str | None = None
    snapshot: dict = field(default_factory=dict)
    version: int = 0
    _state: RunState = field(default_factory=RunState)
    _wake: asyncio.Event = field(default_factory=asyncio.Event)
    # The run thread publishes on every event, the web loop when feedback arrives: one snapshot at a time.
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def __post_init__(self) -> None:
        self.human = WebHuman(self._publish)

    def _publish(self, st: RunState | None = None) -> None:
        """Called from the run thread: a new snapshot, and every waiting page woken on the web loop."""
        with self._lock:
            if st is not None:
                self._state = st
            self.snapshot = view(self.name, self.run_dir, self.config, self._state, self.status, self.human, self.error)
            self.version += 1
        try:
            self.loop.call_soon_threadsafe(self._wake_all)
        except RuntimeError:
            pass  # the page's server has stopped: the run goes on, its transcript the record, unwatched

    def _wake_all(self) -> None:
        self._wake.set()
        self._wake = asyncio.Event()

    async def changed(self, seen: int) -> None:
        """Return once the snapshot is newer than version `seen`."""
        while self.version <= seen:
            await self._wake.wait()

    def run(self, prep: Prepared) -> None:
        self.status = "running"
        self._publish()
        try:
            anyio.run(execute, prep, self.human, self._publish, False)
            self.status = "finished"
        except RoboscribeError as exc:
            self.status, self.error = "failed", exc.describe("cli")
        except Exception as exc:  # a bug still ends the run visibly, not silently in a dead thread
            self.status, self.error = "failed", f"{exc.__class__.__name__}: {exc}"
            raise
        finally:
            self._publish()


class Runs:
    """The run folders under `root`, and the one live run (a second is refused while it goes)."""

    def __init__(self, root: Path, settings: ServerSettings, defaults: dict | None = None) -> None:
        self.root = root
        self.settings = settings
        self.defaults = defaults or {}  # AgentConfig values the page's form does not set (episodes, horizon, limits)
        self.live: LiveRun | None = None
        self._media_lock = asyncio.Lock()

    def busy(self) -> LiveRun | None:
        return self.live if self.live is not None and self.live.status in ("starting", "running") else None

    async def start(self, form: dict) -> LiveRun:
        going = self.busy()
        if going is not None:
            raise BadRequest(f"run {going.name} is still going (stage {going.snapshot.get('stage', 'plan')}); one run "
                             "at a time shares this machine's simulation workers",
                             NextStep(f"open {going.name} and wait for it to finish"))
        values = {k: v for k, v in form.items() if v not in (None, "")}
        config = AgentConfig(**{**self.defaults, **values})
        name = time.strftime("agent-%Y%m%d-%H%M%S")
        run_dir = self.root / name
        # prepare() connects to the model's endpoint: off the web loop.
        prep = await anyio.to_thread.run_sync(prepare, config, self.settings, run_dir)
        live = LiveRun(name, run_dir, config, asyncio.get_running_loop())
        self.live = live
        live._publish()
        threading.Thread(target=live.run, args=(prep,), name=f"run {name}", daemon=True).start()
        return live

    def folder(self, name: str) -> Path:
        path = self.root / name
        if Path(name).name != name or name.startswith(".") or not (path / RUN_JSON).is_file():
            raise BadRequest(f"there is no run {name!r} in {self.root}", NextStep("pick one from the list of runs"))
        return path

    def listing(self) -> list[dict]:
        out = []
        for path in sorted(self.root.glob(f"*/{RUN_JSON}"), reverse=True):
            folder = path.parent
            live = self.live if self.live is not None and self.live.name == folder.name else None
            summary = folder / "summary.json"
            try:
                data = json.loads(summary.read_text(encoding="utf-8")) if summary.is_file() else {}
                task = data.get("task") or json.loads(path.read_text(encoding="utf-8"))["config"]["task"]
            except (OSError, ValueError, KeyError):
                continue
            going = live is not None and live.status in ("starting", "running")
            outcome = "running" if going else data.get("finished") or ("failed" if live and live.error else "stopped")
            out.append({"name": folder.name, "task": task, "outcome": outcome, "live": live is not None,
                        "iterations": data.get("iterations"), "verified_success": data.get("verified_success")})
        return out

    def snapshot(self, name: str) -> dict:
        if self.live is not None and self.live.name == name:
            return self.live.snapshot
        run_dir = self.folder(name)
        config, _ = load_run(run_dir)
        transcript = Transcript(run_dir, [])
        if (run_dir / TRANSCRIPT).is_file():
            transcript.load()
        return view(name, run_dir, config, transcript.state, "finished" if transcript.state.finished else "stopped")

    def plan_verdict(self, name: str, body: dict) -> None:
        """Approve (the table as it stands, edited or not) or regenerate with a comment; a bad edit says which field."""
        live = self._reviewing(name)
        if body.get("action") == "regenerate":
            comment = str(body.get("comment") or "").strip()
            if not comment:
                raise PlanEditError([{"field": "comment", "message": "say what should change in the plan"}])
            live.human.verdicts.put(Verdict(feedback=comment))
            return
        try:
            plan = PhasePlan.model_validate(body.get("plan"))
        except ValidationError as exc:
            raise PlanEditError(field_errors(exc)) from exc
        live.human.verdicts.put(Verdict(plan=plan))

    def _reviewing(self, name: str) -> LiveRun:
        live = self.live
        if live is None or live.name != name or not live.human.reviewing:
            raise BadRequest(f"run {name} is not waiting for a plan review")
        return live

    def feedback(self, name: str, text: str) -> None:
        live = self.busy()
        if live is None or live.name != name:
            raise BadRequest(f"run {name} is not going; feedback reaches only a live run")
        if not text.strip():
            raise BadRequest("the feedback is empty")
        live.human.send_feedback(text.strip())

    def answer(self, name: str, text: str) -> None:
        live = self.busy()
        if live is None or live.name != name or live.human.question is None:
            raise BadRequest(f"run {name} is asking nothing now")
        live.human.answers.put(text.strip())

    async def media(self, name: str, run_id: str, kind: str, episode: int) -> Path:
        """A stored iteration's video or contact sheet, rendered on first request by a server over its run folder."""
        if kind not in ("video", "sheet"):
            raise BadRequest(f"{kind!r} is not a kind of media; ask for a video or a sheet")
        run_dir = self.folder(name)
        live_ids = {it["run_id"] for it in self.snapshot(name)["iterations"]}
        if run_id not in live_ids:
            raise BadRequest(f"run {name} has no iteration with run id {run_id!r}")
        folder = run_dir / "runs" / run_id
        path = folder / (f"{run_id}_episode_{episode}.mp4" if kind == "video" else f"episode_{episode}_frames.png")
        if path.is_file():
            return path
        # One render at a time: each starts its own simulation worker next to the live run's.
        async with self._media_lock:
            if not path.is_file():
                try:
                    await render_episode(self.settings, run_dir, run_id, episode, video=kind == "video")
                except MCPError as exc:
                    raise BadRequest(f"episode {episode} of {run_id} cannot be rendered: {exc}") from exc
        if not path.is_file():
            raise BadRequest(f"episode {episode} of {run_id} has nothing to show (it ran no simulation step)")
        return path

