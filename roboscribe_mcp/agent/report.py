"""What a run leaves behind and shows: summary.json, a self-contained report.html, and the live terminal view."""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path

from rich.console import Console
from rich.live import Live
from rich.table import Table

from roboscribe_mcp.agent.config import AgentConfig
from roboscribe_mcp.agent.edits import unified_diff
from roboscribe_mcp.agent.transcript import RunState


def summary(cfg: AgentConfig, st: RunState, wall_s: float) -> dict:
    sub = st.submission or {}
    return {
        "task": cfg.task, "model": cfg.model, "env": st.env, "finished": st.finished,
        "iterations": len(st.iterations),
        "success_per_iteration": [it.success_rate for it in st.iterations],
        "seconds_per_iteration": [it.seconds for it in st.iterations],
        "best": None if st.best is None else {"iteration": st.best.number, "success_rate": st.best.success_rate},
        "submission": sub.get("path"), "verified_success": sub.get("success_rate"),
        "turns": st.turns, "tokens_in": st.tokens_in, "tokens_out": st.tokens_out,
        "cost_usd": round(st.cost_usd, 6) if st.cost_known else None,
        "wall_seconds": round(st.active_s or wall_s, 2),
    }


def _sheets(run_dir: Path, run_id: str) -> list[str]:
    """The contact sheets stored with a run (show_episode writes each beside the run's report), base64."""
    return [base64.b64encode(path.read_bytes()).decode("ascii")
            for path in sorted((run_dir / "runs" / run_id).glob("episode_*_*.png"))]


def report_html(cfg: AgentConfig, st: RunState, wall_s: float, run_dir: Path) -> str:
    e = html.escape
    s = summary(cfg, st, wall_s)
    rows = "".join(f"<tr><th>{e(k.replace('_', ' '))}</th><td>{e(json.dumps(v))}</td></tr>" for k, v in s.items())
    parts = [f"<h1>{e(cfg.task)}</h1>", f"<table>{rows}</table>"]
    if st.plan is not None:
        parts.append(f"<h2>Phase plan</h2><pre>{e(st.plan.as_text())}</pre>")
    previous = None
    for it in st.iterations:
        parts.append(f"<h2>Iteration {it.number}: success {it.success_rate:.2f}</h2><p>run {e(it.run_id)}, "
                     f"{it.seconds:.1f} s</p><h3>Diagnosis</h3><pre>{e(it.diagnosis)}</pre>")
        parts += [f'<img alt="contact sheet" src="data:image/png;base64,{data}">' for data in _sheets(run_dir, it.run_id)]
        videos = sorted((run_dir / "runs" / it.run_id).glob("*.mp4"))
        parts += [f'<p><a href="{e(str(v.relative_to(run_dir)))}">video {e(v.name)}</a></p>' for v in videos]
        if previous is not None:
            diff = unified_diff(previous.code, it.code, f"iteration {previous.number}", f"iteration {it.number}")
            parts.append(f"<h3>Change from iteration {previous.number}</h3><pre>{e(diff) or '(no change)'}</pre>")
        else:
            parts.append(f"<h3>Policy</h3><pre>{e(it.code)}</pre>")
        previous = it
    style = ("body{font-family:sans-serif;max-width:1100px;margin:auto}pre{background:#f4f4f4;padding:8px;overflow:auto}"
             "table{border-collapse:collapse}th,td{text-align:left;padding:2px 12px 2px 0;vertical-align:top}")
    return f"<!doctype html><html><head><meta charset='utf-8'><title>roboscribe run</title><style>{style}</style></head><body>{''.join(parts)}</body></html>"


def write_outputs(run_dir: Path, cfg: AgentConfig, st: RunState, wall_s: float) -> None:
    (run_dir / "summary.json").write_text(json.dumps(summary(cfg, st, wall_s), indent=1), encoding="utf-8")
    (run_dir / "report.html").write_text(report_html(cfg, st, wall_s, run_dir), encoding="utf-8")


class LiveView:
    """A one-row table on the terminal: stage, iteration, last success, best, tokens, cost."""

    def __init__(self, console: Console) -> None:
        self.live = Live(self._table(None), console=console, transient=False, auto_refresh=False)

    def _table(self, st: RunState | None) -> Table:
        table = Table("stage", "iteration", "last success", "best", "turns", "tokens", "cost")
        if st is not None:
            last = f"{st.iterations[-1].success_rate:.2f}" if st.iterations else "-"
            best = f"{st.best.success_rate:.2f} (#{st.best.number})" if st.best else "-"
            cost = f"${st.cost_usd:.4f}" if st.cost_known else "unknown"
            table.add_row(st.finished and "finished" or st.stage, str(len(st.iterations)), last, best, str(st.turns),
                          str(st.tokens), cost)
        return table

    def update(self, st: RunState) -> None:
        self.live.update(self._table(st), refresh=True)

    def __enter__(self) -> LiveView:
        self.live.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        self.live.__exit__(*exc)
