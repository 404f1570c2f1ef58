"""The short text that accompanies each structured tool result, for clients that show only text to the model."""

from __future__ import annotations

from roboscribe_mcp.errors import RobotCardError, UnknownRobot
from roboscribe_mcp.models.env import Introspection
from roboscribe_mcp.models.server import EnvDetection, EnvList, JobStatus
from roboscribe_mcp.models.source import SourceChunk, SourceListing, SourceSearch
from roboscribe_mcp.sim import robot_cards
from roboscribe_mcp.models.trace import EpisodeTrace, ProbeResult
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
        f"{info.env} with {info.robot}{' x2' if len(info.robots) > 1 else ''} / {info.controller}, horizon {info.horizon}, "
        f"{info.control_freq} Hz "
        f"(robosuite {info.robosuite_version}, mujoco {info.mujoco_version}).",
        f"Action ({info.action.dim} values):",
    ]
    for c in info.action.components:
        lines.append(f"  [{c.index}] {c.name} in [{c.low:g}, {c.high:g}]: {c.meaning}")
    if info.arms:
        lines.append(f"Arms ({info.configuration} configuration): get_action returns every arm's entries in one vector, "
                     "in this order:")
        for arm in info.arms:
            lines.append(f"  {arm.name} ({arm.robot}): action {arm.action_layout}, observations {arm.obs_prefix}*, base at "
                         f"{arm.base_pos} turned {arm.base_yaw_deg:g} deg about world z (its deltas are in that frame)")
    lines.append("Observations (after reset with seed 0):")
    for o in info.observations:
        shape = "scalar" if o.scalar else "x".join(map(str, o.shape))
        meaning = f" {o.unit}: {o.meaning}" if o.meaning else ""
        lines.append(f"  {o.key} ({shape}){meaning}")
    rested = [f"{o.key} {o.sample_at_rest}" for o in info.observations if o.sample_at_rest is not None]
    rested += [f"{p.name} {p.value} -> {p.at_rest} {p.unit}".rstrip() for p in [*info.scene_facts, *info.probes]
               if p.at_rest is not None]
    if rested:
        lines.append("At rest (the objects drop to their support in the first steps; values above are at reset): "
                     + "; ".join(rested))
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
    except (RobotCardError, UnknownRobot) as exc:  # UnknownRobot: a bimanual robot (Baxter) has no card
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
    rec = status.recording
    if rec is not None and status.status != "running" and status.status != "queued":
        for failure in rec.failures:
            seeds = ", ".join(map(str, failure.seeds[:8])) + (" ..." if failure.count > 8 else "")
            lines.append(f"- failed {failure.failure_class}: {failure.count} (seeds {seeds}); e.g. {failure.example[:160]}")
    if status.expires_in_s is not None:
        lines.append(f"This job handle expires in {status.expires_in_s:.0f} s; the run stays on disk.")
    return "\n".join(lines)


# Each column's line in the text beside a trace page is cut to this length; the structured result has it all.
TRACE_LINE_CHARS = 400


def _number(x) -> str:
    if x is None:
        return "nan"
    return x if isinstance(x, str) else f"{x:.4g}"


def _cut(line: str, limit: int) -> str:
    return line if len(line) <= limit else line[: limit - 4] + " ..."


def episode_trace(page: EpisodeTrace) -> str:
    shown = page.steps_shown
    lines = [f"Run {page.run_id} episode {page.episode}: {page.steps} steps; {len(shown)} shown "
             f"(steps {shown[0]}-{shown[-1]}{f', every {shown[1] - shown[0]}' if len(shown) > 1 and shown[1] - shown[0] > 1 else ''}), "
             f"fields {', '.join(page.fields)}. Every value is in the structured result; the start of each column:"]
    for column in page.columns:
        unit = f" ({column.unit})" if column.unit else ""
        parts = [(" ".join(_number(x) for x in v) if isinstance(v, list) else _number(v)) for v in column.values]
        lines.append(_cut(f"- {column.name}{unit}{' [' + ', '.join(column.components) + ']' if column.components else ''}: "
                          + " | ".join(parts), TRACE_LINE_CHARS))
    if page.contacts is not None:
        changes = "; ".join(f"step {c.step}: {', '.join(f'{a}-{b}' for a, b in c.pairs) or 'none'}" for c in page.contacts)
        lines.append(_cut(f"- contacts (robot geom-scene geom, from each step on): {changes}", TRACE_LINE_CHARS))
    if page.joints:
        lines.append("Joint limits (rad): " + ", ".join(f"{j.name} [{j.low}, {j.high}]" for j in page.joints))
    if page.note:
        lines.append(page.note[0].upper() + page.note[1:] + ".")
    return "\n".join(lines)


def probe(result: ProbeResult) -> str:
    lines = [f"Probe of {result.env} ({result.robot} / {result.controller}) from seed {result.seed}: {len(result.steps)} "
             f"states, ended {result.ended}; success check {'held' if result.success else 'not met'} at the end. "
             f"finger_gap in {result.gripper_unit}. Every value is in the structured result; per step:"]
    for step in result.steps[:: max(1, len(result.steps) // 20)]:
        obs = "; ".join(f"{k} {' '.join(_number(x) for x in v)}" for k, v in step.obs.items())
        touching = ", ".join(f"{a}-{b}" for a, b in step.contacts) or "none"
        lines.append(_cut(f"- step {step.step}: {obs}; finger_gap {step.finger_gap:.4f}; contacts {touching}", TRACE_LINE_CHARS))
    if result.joints:
        lines.append("Joint limits (rad): " + ", ".join(f"{j.name} [{j.low}, {j.high}]" for j in result.joints))
    return "\n".join(lines)
