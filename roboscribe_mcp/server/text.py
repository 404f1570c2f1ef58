"""The short text that accompanies each structured tool result, for clients that show only text to the model."""

from __future__ import annotations

from roboscribe_mcp.errors import RobotCardError
from roboscribe_mcp.models.env import Introspection
from roboscribe_mcp.models.server import EnvDetection, EnvList, JobStatus
from roboscribe_mcp.models.source import SourceChunk, SourceListing, SourceSearch
from roboscribe_mcp.sim import robot_cards
from roboscribe_mcp.sim.source import hit_block

# A search's text shows whole hits with the context asked for, up to this many lines.
MAX_SOURCE_LINES_IN_TEXT = 150


def env_list(result: EnvList) -> str:
    lines = [f"{len(result.envs)} envs:"]
    for env in result.envs:
        lines.append(f"- {env.name}{' (two-arm)' if env.two_arm else ''}: {env.description}")
    lines.append("Next: inspect_env(env=...) for one of them, or detect_env(description=...) to match a task.")
    return "\n".join(lines)


def detection(result: EnvDetection) -> str:
    if not result.candidates:
        return f"No env matched {result.description!r}. Call list_envs and pick one by its description."
    lines = [f"Envs matching {result.description!r}, best first:"]
    for c in result.candidates:
        lines.append(f"- {c.name} (score {c.score:g}): {'; '.join(c.reasons)}")
    lines.append(f"Next: inspect_env(env={result.candidates[0].name!r}) to see its observations, actions and success check.")
    return "\n".join(lines)


def introspection(info: Introspection) -> str:
    lines = [
        f"{info.env} with {info.robot} / {info.controller}, horizon {info.horizon}, {info.control_freq} Hz "
        f"(robosuite {info.robosuite_version}, mujoco {info.mujoco_version}).",
        f"Action ({info.action.dim} values):",
    ]
    for c in info.action.components:
        lines.append(f"  [{c.index}] {c.name} in [{c.low:g}, {c.high:g}]: {c.meaning}")
    lines.append("Observations (after reset with seed 0):")
    for o in info.observations:
        shape = "scalar" if o.scalar else "x".join(map(str, o.shape))
        meaning = f" {o.unit}: {o.meaning}" if o.meaning else ""
        lines.append(f"  {o.key} ({shape}){meaning}")
    if info.geometry:
        lines.append("Fixed geometry: " + "; ".join(f"{g.name} = {g.value} {g.unit}" for g in info.geometry))
    if info.scene_facts:
        lines.append("Scene facts a policy may request via EXTRA_OBS: " + ", ".join(f.name for f in info.scene_facts))
    lines.append(robot_summary(info.robot, info.env))
    if info.source:
        lines.append("Success and reward source (in the structured result): " + ", ".join(s.name for s in info.source))
    lines.append("Next: write the policy (the write_policy prompt helps), then test_policy(code=..., env=...).")
    return "\n".join(lines)


def robot_summary(robot: str, env: str | None = None) -> str:
    """The robot card in a few lines (gripper sign and gap, hand geometry, speeds, reach in `env`)."""
    try:
        return "Robot: " + robot_cards.summary(robot_cards.load_robot_card(robot), env)
    except RobotCardError as exc:
        return f"Robot: no card for {robot} ({exc.message})"


def source_chunk(chunk: SourceChunk) -> str:
    return f"{chunk.message}\n{chunk.text}"


def source_search(result: SourceSearch) -> str:
    lines = [result.message]
    for index, hit in enumerate(result.hits):
        block = hit_block(hit).split("\n")
        if index and len(lines) + len(block) > MAX_SOURCE_LINES_IN_TEXT:
            lines.append(f"... {len(result.hits) - index} more hits in the structured result")
            break
        lines += block
    return "\n".join(lines)


def source_listing(listing: SourceListing) -> str:
    lines = [listing.message]
    for entry in listing.entries:
        if entry.kind == "directory":
            size = "folder"
            note = f" ({entry.entries} entries)" if entry.entries is not None else ""
        else:
            size = f"{entry.size_bytes / 1024:.1f} KB" if entry.size_bytes >= 1024 else f"{entry.size_bytes} B"
            note = "" if entry.readable else " (not served: binary or too large)"
        lines.append(f"{size:>10}  {entry.path}{note}")
    return "\n".join(lines)


def job_status(status: JobStatus) -> str:
    lines = [status.message]
    report = status.report
    if report is not None:
        lines.append(report.diagnosis)
        failed = [ep.summary for ep in report.episodes if not ep.success]
        if failed:
            lines.append("Failed episodes:")
            lines += [f"- {line}" for line in failed[:10]]
            if len(failed) > 10:
                lines.append(f"- ... and {len(failed) - 10} more, listed in the full report")
        lines.append(
            f"Full report (every episode's evidence, probes at the end, and the policy's printed output as kept): "
            f"roboscribe://runs/{report.run_id}/report; video of an episode: roboscribe://runs/{report.run_id}/videos/<episode>."
        )
    if status.submission is not None:
        s = status.submission
        lines.append(
            f"Saved {s.path} ({s.succeeded}/{s.episodes} = {s.success_rate:.0%} on fresh seeds "
            f"{s.seeds[0]}..{s.seeds[-1]}), report beside it; readable as {s.resource_uri}."
        )
    if status.expires_in_s is not None:
        lines.append(f"This job handle expires in {status.expires_in_s:.0f} s; the run stays on disk.")
    return "\n".join(lines)
