"""From episode traces to a report a model can act on: phases, failure classes, clusters, a text diagnosis.

Pure functions over numpy arrays: nothing here touches the simulator, so all of it is testable without one.
"""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np

from roboscribe_mcp.models.eval import EpisodeResult, FailureCluster, PhaseSpan, PhaseStat
from roboscribe_mcp.sim.trace import Trace

REACH_M = 0.05
MOVED_M = 0.01
LIFTED_M = 0.03
STUCK_FRACTION = 0.4
MAX_DIAGNOSIS_CHARS = 6000

_OUTCOME_CLASS = {
    "exception": "exception",
    "invalid_action": "invalid_action",
    "step_timeout": "step_timeout",
    "episode_timeout": "timed_out",
    "crash": "crash",
    "memory_limit": "memory_limit",
    "unstable": "unstable",
    "cancelled": "cancelled",
}


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a success rate."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def phase_spans(trace: Trace) -> list[PhaseSpan]:
    """Consecutive runs of the policy's PHASE over the episode."""
    ids = trace.phase_ids
    if ids.size == 0:
        return []
    change = np.flatnonzero(np.diff(ids)) + 1
    starts = np.concatenate(([0], change))
    ends = np.concatenate((change, [ids.size]))
    return [PhaseSpan(name=trace.phase_names[ids[s]], start=int(s), end=int(e)) for s, e in zip(starts, ends)]


def _declares_phases(spans: list[PhaseSpan]) -> bool:
    return any(span.name != "-" for span in spans)


def classify(result: EpisodeResult, trace: Trace | None, horizon: int) -> tuple[str | None, str | None, int | None]:
    """(failure class, evidence, step) of a failed episode; (None, None, None) for a success."""
    if result.success:
        return None, None, None
    if result.outcome in _OUTCOME_CLASS:
        evidence = result.error or result.outcome
        if result.signal:
            evidence += f" [signal {result.signal}]"
        return _OUTCOME_CLASS[result.outcome], evidence, result.failure_step
    if trace is None or trace.actions.shape[0] == 0:
        return "timed_out", "the episode ran no steps", 0
    spans = phase_spans(trace)
    phase_note = ""
    if _declares_phases(spans):
        last = spans[-1]
        phase_note = f"; final phase {last.name!r} from step {last.start} ({last.steps} steps)"
    if trace.objects:
        name, positions = next(iter(trace.objects.items()))
        gaps = np.linalg.norm(trace.eef_pos - positions, axis=1)
        closest = int(np.argmin(gaps))
        moved = np.linalg.norm(positions - positions[0], axis=1)
        rise = positions[:, 2] - positions[0, 2]
        peak = int(np.argmax(rise))
        if gaps[closest] > REACH_M:
            return ("never_reached",
                    f"the gripper came no closer than {gaps[closest]:.3f} m to {name} (step {closest}, "
                    f"eef {_fmt(trace.eef_pos[closest])}, {name} {_fmt(positions[closest])}){phase_note}", closest)
        if _declares_phases(spans) and spans[-1].steps > STUCK_FRACTION * horizon:
            last = spans[-1]
            return ("stuck_in_phase",
                    f"stuck in phase {last.name!r} for {last.steps} steps from step {last.start}; there the gripper was "
                    f"{gaps[last.start]:.3f} m from {name} and at the end {gaps[-1]:.3f} m, gripper opening {trace.gripper[-1]:.3f}",
                    last.start)
        if rise[peak] > LIFTED_M and rise[-1] < rise[peak] - LIFTED_M and gaps[-1] > REACH_M:
            fall = peak + int(np.argmax(rise[peak:] < rise[peak] - LIFTED_M))
            return ("dropped",
                    f"{name} rose {rise[peak]:.3f} m by step {peak}, then fell from step {fall} "
                    f"(gripper opening {trace.gripper[fall]:.3f}); it ended {gaps[-1]:.3f} m from the gripper{phase_note}", fall)
        if moved.max() < MOVED_M:
            return ("grasp_missed",
                    f"the gripper reached {gaps[closest]:.3f} m from {name} at step {closest} (opening {trace.gripper[closest]:.3f}) "
                    f"but {name} never moved more than {moved.max():.3f} m{phase_note}", closest)
        if moved[-1] > LIFTED_M:
            return ("placed_off_target",
                    f"{name} was moved {moved[-1]:.3f} m and ended at {_fmt(positions[-1])} without meeting the success "
                    f"criterion{_probe_note(result)}{phase_note}", len(positions) - 1)
    if _declares_phases(spans) and spans[-1].steps > STUCK_FRACTION * horizon:
        last = spans[-1]
        return "stuck_in_phase", f"stuck in phase {last.name!r} for {last.steps} steps from step {last.start}{_probe_note(result)}", last.start
    return "timed_out", f"reached the horizon ({horizon} steps) without success{_probe_note(result)}{phase_note}", horizon - 1


def _fmt(vec: np.ndarray) -> str:
    return "[" + ", ".join(f"{x:.3f}" for x in vec) + "]"


def _probe_note(result: EpisodeResult) -> str:
    if not result.probes_final:
        return ""
    return "; at the end " + ", ".join(f"{k}={v:.3f}" for k, v in result.probes_final.items())


def phase_statistics(results: list[EpisodeResult]) -> list[PhaseStat]:
    """How long each phase took, overall and in successful episodes, and where failures ended."""
    durations: dict[str, list[int]] = defaultdict(list)
    success_durations: dict[str, list[int]] = defaultdict(list)
    entered: dict[str, set[int]] = defaultdict(set)
    stuck: dict[str, int] = defaultdict(int)
    order: list[str] = []
    for ep in results:
        per_phase: dict[str, int] = defaultdict(int)
        for span in ep.phases:
            if span.name not in order:
                order.append(span.name)
            per_phase[span.name] += span.steps
            entered[span.name].add(ep.index)
        for name, steps in per_phase.items():
            durations[name].append(steps)
            if ep.success:
                success_durations[name].append(steps)
        if not ep.success and ep.phases:
            stuck[ep.phases[-1].name] += 1
    return [
        PhaseStat(
            name=name,
            episodes_entered=len(entered[name]),
            mean_steps=float(np.mean(durations[name])),
            success_mean_steps=float(np.mean(success_durations[name])) if success_durations[name] else None,
            failed_stuck_here=stuck[name],
        )
        for name in order
    ]


def failure_clusters(results: list[EpisodeResult]) -> list[FailureCluster]:
    """Failed episodes grouped by (failure class, final phase), largest first."""
    groups: dict[tuple[str, str | None], list[EpisodeResult]] = defaultdict(list)
    for ep in results:
        if not ep.success and ep.failure_class:
            groups[(ep.failure_class, ep.phases[-1].name if ep.phases else ep.final_phase)].append(ep)
    clusters = [
        FailureCluster(
            failure_class=cls,
            phase=phase,
            count=len(eps),
            seeds=[e.seed for e in eps],
            episodes=[e.index for e in eps],
            evidence=eps[0].evidence or "",
        )
        for (cls, phase), eps in groups.items()
    ]
    return sorted(clusters, key=lambda c: -c.count)


def success_sequence(results: list[EpisodeResult]) -> list[str]:
    """The phase order of the first successful episode, if any."""
    for ep in results:
        if ep.success and ep.phases:
            return [span.name for span in ep.phases]
    return []


def diagnosis_text(
    *,
    env: str,
    run_id: str,
    results: list[EpisodeResult],
    succeeded: int,
    interval: tuple[float, float],
    stats: list[PhaseStat],
    clusters: list[FailureCluster],
    sandbox_note: str,
) -> str:
    """A compact diagnosis for a model to act on, bounded to MAX_DIAGNOSIS_CHARS."""
    n = len(results)
    lines = [f"{env}: {succeeded}/{n} succeeded ({succeeded / n:.0%}, 95% CI {interval[0]:.0%}-{interval[1]:.0%}). run_id={run_id}"]
    steps = [ep.steps_to_success for ep in results if ep.success and ep.steps_to_success]
    if steps:
        lines.append(f"Steps to success: mean {np.mean(steps):.0f}, min {min(steps)}, max {max(steps)}.")
    sequence = success_sequence(results)
    if stats:
        parts = []
        for s in stats:
            text = f"{s.name} {s.mean_steps:.0f}"
            if s.failed_stuck_here:
                text += f" (ended {s.failed_stuck_here} failures)"
            parts.append(text)
        lines.append("Phases (mean steps): " + ", ".join(parts) + ".")
    if clusters:
        lines.append("Failures:")
        for c in clusters[:6]:
            seeds = ", ".join(map(str, c.seeds[:10])) + (" ..." if len(c.seeds) > 10 else "")
            transition = ""
            if sequence and c.phase in sequence and sequence.index(c.phase) + 1 < len(sequence):
                transition = f"; never made the transition {c.phase!r} -> {sequence[sequence.index(c.phase) + 1]!r}"
            lines.append(f"- {c.failure_class} x{c.count} (phase {c.phase!r}, seeds {seeds}){transition}: {c.evidence[:500]}")
        first = next(ep for ep in results if not ep.success)
        lines.append(f"Frames of a failure: call show_episode(run_id={run_id!r}, episode={first.index}).")
    clipped = sum(ep.clipped_actions for ep in results)
    if clipped:
        lines.append(f"{clipped} actions were outside the action limits and were clipped to [-1, 1]; scale the command down.")
    printed = next((ep for ep in results if ep.output), None)
    if printed is not None:
        excerpt = printed.output[:300].replace("\n", " | ")
        lines.append(f"The policy printed {printed.output_chars} characters in episode {printed.index}, starting: {excerpt}")
    lines.append(sandbox_note)
    text = "\n".join(lines)
    if len(text) > MAX_DIAGNOSIS_CHARS:
        text = text[: MAX_DIAGNOSIS_CHARS - 20] + "\n[diagnosis cut]"
    return text


def key_frame_steps(result: EpisodeResult, max_frames: int = 9) -> list[tuple[int, str]]:
    """(step, caption) of the moments worth seeing: start, each phase change, the failure point, the end."""
    moments: list[tuple[int, str]] = [(0, "start")]
    for span in result.phases[1:]:
        moments.append((span.start, f"-> {span.name}"))
    if result.failure_step is not None and not result.success:
        moments.append((result.failure_step, f"failure: {result.failure_class or result.outcome}"))
    moments.append((result.steps, "success" if result.success else f"end: {result.outcome}"))
    seen: dict[int, str] = {}
    for step, caption in moments:
        step = max(0, min(int(step), result.steps))
        seen[step] = f"{seen[step]} / {caption}" if step in seen else caption
    ordered = sorted(seen.items())
    if len(ordered) > max_frames:
        keep = {0, len(ordered) - 1}
        failure = [i for i, (_, c) in enumerate(ordered) if "failure" in c]
        keep.update(failure)
        for i in np.linspace(0, len(ordered) - 1, max_frames).round().astype(int):
            if len(keep) >= max_frames:
                break
            keep.add(int(i))
        ordered = [ordered[i] for i in sorted(keep)]
    return ordered
