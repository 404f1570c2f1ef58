"""From episode traces to a report a model can act on: phases, failure classes, clusters, a text diagnosis.

Pure functions over numpy arrays: nothing here touches the simulator, so all of it is testable without one.
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass

import numpy as np

from roboscribe_mcp.models.env import EnvCard, TraceObject
from roboscribe_mcp.models.eval import OUTPUT_LIMIT_MAX, EpisodeResult, FailureCluster, PhaseSpan, PhaseStat
from roboscribe_mcp.sim.trace import LEGACY_GRIPPER_UNIT, Trace, object_tilt

REACH_M = 0.05
MOVED_M = 0.01
LIFTED_M = 0.03
STUCK_FRACTION = 0.4
# An object that ends this far below its start fell off the table or out of its bin.
FELL_M = 0.1
# An object that ends further than this from where it rested, horizontally, was thrown, not dropped (one that falls
# off a table or out of a bin lands within half a metre of its edge): a finger linkage that broke (the
# Robotiq85's, held closed too long) or a blow-up in the contact flings it metres away.
FLUNG_M = 1.0
# A series "stalls" once it stays within this band (or this share of its range) of its last value for the rest of the phase.
STALL_BAND = 0.003
STALL_FRACTION = 0.02
STALL_MIN_STEPS = 20
COMMANDED_MOTION = 0.05
JOINT_LIMIT_FRACTION = 0.02
# Robot-side findings: a joint at a limit (or a stall) this long is a cause worth naming.
ROBOT_MIN_STEPS = 20
# A joint whose whole-episode range stays below this never moved (encoder noise is far smaller), said only when
# another joint moved more than OTHERS_MOVED_RAD.
NEVER_MOVED_RAD = 0.002
OTHERS_MOVED_RAD = 0.05
# The eef "stalls while commanded" when it achieves under this share of a commanded step at least this long.
EEF_CMD_MIN_M = 0.005
EEF_STALL_SHARE = 0.1
# After a close command starts, the finger gap should shrink this much within this many steps.
GRIP_WINDOW = 10
GRIP_SHRINK_M = 0.002
GRIP_SHRINK_FRACTION = 0.05
MAX_ROBOT_FINDINGS = 3
ROBOT_SEPARATOR = "; robot: "
# An object not held whose start-up axis turns this far from how it started, for this many steps, tipped over.
TIPPED_DEG = 45.0
TIPPED_MIN_STEPS = 5
# The tip began where the object last stood within this many degrees of how it started.
UPRIGHT_DEG = 10.0
# The gripper touching an object raised this far above where it rested holds it.
HELD_RAISE_M = 0.01
# An object placed above its support by robosuite lies still (moving less than REST_SPEED_M a step) within this
# many steps; where it then lies is where it "started" for the evidence.
SETTLE_STEPS = 10
REST_SPEED_M = 0.0005
SCENE_SEPARATOR = "; scene: "
SWING_M = 0.01  # the finger gap closing this much in a step or two as an object tipped, with no contact left
SWING_EARLY_STEPS = 10
# The gripper on the table this many steps running is a finding (a brush in passing is not).
TABLE_CONTACT_MIN_STEPS = 5
MAX_DIAGNOSIS_CHARS = 6000
OUTPUT_EXCERPT_CHARS = 300
CLUSTER_EVIDENCE_CHARS = 800
EVIDENCE_CUT = " ... (cut: the report's failure_clusters carry the whole evidence)"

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


def _objects(trace: Trace, card: EnvCard | None) -> list[TraceObject]:
    """The traced objects with what the card says about them, in card order; bare entries without a card."""
    declared = {o.name: o for o in card.trace_objects} if card is not None else {}
    ordered = [declared[name] for name in declared if name in trace.objects]
    ordered += [TraceObject(name=name, pos_key=f"{name}_pos") for name in trace.objects if name not in declared]
    return ordered


def grasp_gaps(eef: np.ndarray, positions: np.ndarray, spec: TraceObject) -> np.ndarray:
    """Per step, how far the eef is from where the object can be held: its grasp_z span and grasp_radius disc."""
    low, high = spec.grasp_z if spec.grasp_z else (0.0, 0.0)
    rel = eef - positions
    vertical = np.maximum(0.0, np.maximum(low - rel[:, 2], rel[:, 2] - high))
    horizontal = np.maximum(0.0, np.linalg.norm(rel[:, :2], axis=1) - spec.grasp_radius)
    return np.hypot(vertical, horizontal)


def _where(spec: TraceObject, trace: Trace | None = None, t: int | None = None) -> str:
    """'where Milk can be held', saying so when the object was not standing at step t: the card's grasp band
    (grasp_z, grasp_radius) is for the object as it started, and a carton lying down has its sides elsewhere."""
    if not (spec.grasp_z or spec.grasp_radius):
        return spec.name
    quats = trace.object_quats.get(spec.name) if trace is not None and t is not None else None
    if quats is not None and quats.shape[0] > t:
        tilt = float(object_tilt(quats[: t + 1])[t])
        if tilt > TIPPED_DEG:
            return (f"where {spec.name} can be held standing as it started (tilted {tilt:.0f} deg from that at "
                    f"step {t}, its sides were elsewhere)")
    return f"where {spec.name} can be held"


def _probe(trace: Trace, name: str | None, t: int) -> float | None:
    values = trace.probes.get(name) if name else None
    if values is None or values.size == 0:
        return None
    return float(values[min(max(t, 0), values.size - 1)])


def _done_steps(trace: Trace, objects: list[TraceObject]) -> dict[str, int]:
    """Object name -> the step its done probe last turned on, for the objects done at the end."""
    out = {}
    for spec in objects:
        values = trace.probes.get(spec.done_probe) if spec.done_probe else None
        if values is not None and values.size and values[-1] > 0.5:
            off = np.flatnonzero(values <= 0.5)
            out[spec.name] = int(off[-1]) + 1 if off.size else 0
    return out


def _named_in(phase: str, spec: TraceObject, card: EnvCard | None) -> int:
    """Length of the longest name or alias of the object found in the phase name (0 when none is)."""
    words = [spec.name]
    if card is not None:
        words += next((o.aliases for o in card.objects if o.name == spec.name), [])
    phase = phase.lower()
    return max((len(w) for w in words if w and w.lower() in phase), default=0)


def target_object(trace: Trace, card: EnvCard | None, phase: str | None, step: int) -> tuple[TraceObject, str] | None:
    """The object the failing phase works on, and why that one.

    The object held at the phase's start (its grasped probe) comes first: carrying, inserting and hanging phases
    name their destination ("hang_on_hook"), not what they move. Then an object the phase names, one not yet done
    first; then the first object not yet done (its done probe).
    """
    objects = _objects(trace, card)
    if not objects:
        return None
    graspable = [o for o in objects if o.graspable] or objects
    held = [o for o in graspable if (_probe(trace, o.grasped_probe, step) or 0.0) > 0.5]
    if held:
        return held[0], f"held at step {step}: {held[0].grasped_probe}=1"
    done = _done_steps(trace, objects)
    if phase and phase != "-":
        named = [o for o in graspable if _named_in(phase, o, card)]
        if named:
            best = max(named, key=lambda o: (o.name not in done, _named_in(phase, o, card)))
            return best, f"named by phase {phase!r}"
    pending = [o for o in graspable if o.name not in done]
    if done and pending:
        return pending[0], "the first object not yet done; " + ", ".join(f"{n} done from step {t}" for n, t in done.items())
    return (pending or graspable)[0], ""


def phase_visits(spans: list[PhaseSpan]) -> dict[str, list[PhaseSpan]]:
    """Each phase's visits in order: entering a phase again counts as a new visit."""
    visits: dict[str, list[PhaseSpan]] = defaultdict(list)
    for span in spans:
        visits[span.name].append(span)
    return visits


def _cycle(spans: list[PhaseSpan], since: int) -> tuple[list[str], list[PhaseSpan]] | None:
    """(the phases of a repeated loop, the visits of the phase that opens it) among the spans from step `since`."""
    recent = [s for s in spans if s.start >= since and s.name != "-"]
    visits = phase_visits(recent)
    repeated = [s for s in recent if len(visits[s.name]) > 1]
    if not repeated:
        return None
    opener = visits[repeated[0].name]
    loop = [s.name for s in recent if opener[0].start <= s.start < opener[1].start]
    return loop, opener


def rest_index(trace: Trace, name: str, settle_steps: int = SETTLE_STEPS) -> int:
    """The step at which object `name` first lies still (under REST_SPEED_M a step) before the gripper touches it,
    within its first `settle_steps`: robosuite places some objects above their support (Lift's cube 1 cm up), so
    step 0 is not where it rests. 0 when it never lies still that early."""
    positions = trace.objects.get(name)
    if positions is None or positions.shape[0] < 2:
        return 0
    touched = np.flatnonzero(trace.gripper_touching(name)[: positions.shape[0]])
    end = min(settle_steps, int(touched[0]) if touched.size else positions.shape[0] - 1, positions.shape[0] - 1)
    speeds = np.linalg.norm(np.diff(positions[: end + 1], axis=0), axis=1)
    still = np.flatnonzero(speeds < REST_SPEED_M)
    return int(still[0]) if still.size else 0


def _flung(positions: np.ndarray, rest: int) -> bool:
    return float(np.linalg.norm(positions[-1, :2] - positions[rest, :2])) > FLUNG_M


def _where_it_ended(spec: TraceObject, positions: np.ndarray, gaps: np.ndarray, rest: int = 0) -> str:
    drop = positions[rest, 2] - positions[-1, 2]
    text = (f"{spec.name} ended at {_fmt(positions[-1])}, {np.linalg.norm(positions[-1] - positions[rest]):.3f} m from where "
            f"it started and {gaps[-1]:.3f} m from the gripper")
    if _flung(positions, rest):
        text += (f": it was flung, not dropped (a fall off the table or out of a bin lands within {FLUNG_M:g} m): a "
                 "finger linkage that broke under a held close, or a contact that blew up, threw it")
    elif drop > FELL_M:
        text += f", {drop:.2f} m below its start: it fell (off the table or out of its bin)"
    return text


def _stall(values: np.ndarray, start: int) -> int | None:
    """First step from which a series stays within a small band of its last value to the end; None if it kept changing."""
    window = values[start:]
    if window.size < STALL_MIN_STEPS:
        return None
    band = max(STALL_BAND, STALL_FRACTION * float(np.ptp(values)))
    moving = np.flatnonzero(np.abs(window - window[-1]) > band)
    first = int(moving[-1]) + 1 if moving.size else 0
    if window.size - first < STALL_MIN_STEPS:
        return None
    return start + first


def _progress_note(trace: Trace, spec: TraceObject, start: int) -> str:
    """The object's progress probes from `start` on: their value there, where they stalled, their value at the end."""
    parts = []
    for name in spec.probes:
        values = trace.probes.get(name)
        if values is None or values.size <= start:
            continue
        text = f"{name} {values[start]:.3f} at step {start}"
        stalled = _stall(values, start)
        if stalled is not None and stalled > start:
            text += f", then stuck at {values[-1]:.3f} from step {stalled} to the end"
        elif stalled == start:
            text += " and unchanged to the end"
        else:
            text += f", {values[-1]:.3f} at the end"
        parts.append(text)
    return "; ".join(parts)


def _nearest_hand_gaps(trace: Trace, positions: np.ndarray, spec) -> np.ndarray:
    """grasp_gaps of the nearer hand at each step: a two-arm trace has a second end effector (eef1_pos)."""
    gaps = grasp_gaps(trace.eef_pos, positions, spec)
    if trace.eef1_pos is not None:
        gaps = np.minimum(gaps, grasp_gaps(trace.eef1_pos, positions, spec))
    return gaps


def _eef_stall_note(trace: Trace, start: int) -> str:
    eef = trace.eef_pos
    if eef.shape[0] <= start:
        return ""
    drift = np.linalg.norm(eef[start:] - eef[-1], axis=1)
    moving = np.flatnonzero(drift > STALL_BAND)
    first = start + (int(moving[-1]) + 1 if moving.size else 0)
    if eef.shape[0] - first < STALL_MIN_STEPS:
        return ""
    commanded = float(np.linalg.norm(trace.actions[first:, :3], axis=1).mean()) if trace.actions.shape[1] >= 3 else 0.0
    text = f"the gripper stopped moving at step {first} at {_fmt(eef[first])}"
    if commanded > COMMANDED_MOTION:
        text += f" while the policy still commanded motion (mean |(dx, dy, dz)| {commanded:.2f}): something blocks it"
    return text + _robot_note(trace, first)


def _robot_note(trace: Trace, t: int) -> str:
    """Joints at their limits at step t, once the trace records joint positions and ranges (optional columns)."""
    joints, ranges = trace.joint_pos, trace.joint_range
    if joints is None or ranges is None or joints.shape[0] <= t:
        return ""
    names = _joint_names(trace)
    low, high = np.asarray(ranges)[:, 0], np.asarray(ranges)[:, 1]
    margin = JOINT_LIMIT_FRACTION * (high - low)
    at_limit = [i for i in range(joints.shape[1]) if joints[t, i] <= low[i] + margin[i] or joints[t, i] >= high[i] - margin[i]]
    if not at_limit:
        return ""
    return "; at its limit there: " + ", ".join(f"{names[i]} {joints[t, i]:.2f} rad in [{low[i]:.2f}, {high[i]:.2f}]" for i in at_limit)


def _visit_lengths(visits: list[PhaseSpan]) -> str:
    return ", ".join(f"{v.start}-{v.end}" for v in visits[:8]) + (" ..." if len(visits) > 8 else "")


@dataclass(frozen=True)
class _Focus:
    """The failing phase's object and the series the evidence about it is read from."""

    spec: TraceObject
    about: str
    positions: np.ndarray
    gaps: np.ndarray
    held: np.ndarray | None
    rest: int = 0


def _focus(trace: Trace, card: EnvCard | None, spans: list[PhaseSpan]) -> _Focus | None:
    """The object the final phase works on (see target_object) with its series; None when no object is traced."""
    last = spans[-1]
    phased = _declares_phases(spans)
    picked = target_object(trace, card, last.name if phased else None, last.start if phased else trace.actions.shape[0] - 1)
    if picked is None:
        return None
    spec, why = picked
    positions = trace.objects[spec.name]
    return _Focus(spec=spec, about=f"{spec.name} ({why})" if why else spec.name, positions=positions,
                  gaps=_nearest_hand_gaps(trace, positions, spec),
                  held=trace.probes.get(spec.grasped_probe) if spec.grasped_probe else None,
                  rest=rest_index(trace, spec.name))


def object_ending(result: EpisodeResult, trace: Trace | None, card: EnvCard | None = None) -> str | None:
    """How the final phase's object ended, in a few words without figures ('Bread left higher than it rested'):
    the failure clusters' third key, so that one stuck phase with several causes is not one cluster. None for
    a success, a policy error or crash, and a trace without steps or objects."""
    if result.success or result.outcome in _OUTCOME_CLASS or trace is None or trace.actions.shape[0] == 0:
        return None
    focus = _focus(trace, card, phase_spans(trace))
    if focus is None:
        return None
    positions, rest, name = focus.positions, focus.rest, focus.spec.name
    rise = positions[-1, 2] - positions[rest, 2]
    moved = np.linalg.norm(positions - positions[rest], axis=1)
    held_probe = focus.held is not None and focus.held.size and focus.held[-1] > 0.5
    quats = trace.object_quats.get(name)
    # From how it rested and from how it started: knocked over in the first steps, it comes to rest lying down.
    turned = quats is not None and quats.shape[0] and max(
        object_tilt(quats, np.full(quats.shape[0], start))[-1] for start in (0, rest)) > TIPPED_DEG
    if held_probe or (focus.gaps[-1] < REACH_M and rise > LIFTED_M):
        how = "still in the hand"
    elif _flung(positions, rest):
        how = "flung far off"
    elif rise < -FELL_M:
        how = "fell off its support"
    elif turned:
        how = "turned over"
    elif moved.max() < LIFTED_M:
        # Nudged under 3 cm is one ending with never touched: the split made two clusters of one failure.
        how = "still where it rested"
    elif rise > LIFTED_M:
        how = "left higher than it rested"
    elif moved[-1] > LIFTED_M:
        how = "left elsewhere at its resting height"
    else:
        how = "back where it rested"
    return f"{name} {how}"


def _cycled_evidence(trace: Trace, spans: list[PhaseSpan], focus: _Focus, cycle: tuple[list[str], list[PhaseSpan]]) -> str:
    loop, opener = cycle
    spec, name = focus.spec, focus.spec.name
    parts = [f"the policy went round {' -> '.join(loop)} and entered {opener[0].name!r} {len(opener)} times "
             f"(steps {_visit_lengths(opener)}), working on {focus.about}"]
    for phase_name, visits in phase_visits([s for s in spans if s.start >= opener[0].start]).items():
        if len(visits) > 1 and phase_name != opener[0].name:
            parts.append(f"{phase_name!r} visits lasted {', '.join(str(v.steps) for v in visits[:8])} steps")
    if focus.held is not None:
        # A round runs from one entry into the opening phase to the next (the last one to the end of the trace).
        ends = [v.start for v in opener[1:]] + [len(focus.held)]
        caught = sum(float(focus.held[v.start:end].max(initial=0.0)) > 0.5 for v, end in zip(opener, ends))
        parts.append(f"{name} was held ({spec.grasped_probe}=1) during {caught} of the {len(opener)} rounds")
    nearest = opener[0].start + int(np.argmin(focus.gaps[opener[0].start:]))
    parts.append(f"the gripper came within {focus.gaps[nearest]:.3f} m of {_where(spec, trace, nearest)} (step {nearest})")
    parts.append(_where_it_ended(spec, focus.positions, focus.gaps, focus.rest))
    progress = _progress_note(trace, spec, opener[0].start)
    return "; ".join(parts + ([progress] if progress else []))


def _stuck_evidence(trace: Trace, last: PhaseSpan, focus: _Focus) -> str:
    spec = focus.spec
    notes = [f"stuck in phase {last.name!r} for {last.steps} steps from step {last.start}, working on {focus.about}"]
    # Where the object ended tells apart the causes behind one stuck phase (still in the hand, set down on
    # something, pushed by a missed grasp, never touched).
    end = focus.positions[-1] - focus.positions[focus.rest]
    notes.append(f"{spec.name} ended at {_fmt(focus.positions[-1])}, {float(np.linalg.norm(end)):.3f} m from where it "
                 f"rested, {float(end[2]):+.3f} m in height")
    notes += [n for n in (_progress_note(trace, spec, last.start), _eef_stall_note(trace, last.start)) if n]
    if focus.held is not None:
        notes.append(f"{spec.grasped_probe} {focus.held[last.start]:.0f} at step {last.start}, {focus.held[-1]:.0f} at the end")
    notes.append(f"the gripper was {focus.gaps[last.start]:.3f} m from {_where(spec, trace, last.start)} at step {last.start} and "
                 f"{focus.gaps[-1]:.3f} m at the end, {gap_text(trace, -1)}")
    return "; ".join(notes)


def classify(result: EpisodeResult, trace: Trace | None, horizon: int,
             card: EnvCard | None = None) -> tuple[str | None, str | None, int | None]:
    """(failure class, evidence, step) of a failed episode; (None, None, None) for a success.

    The evidence is about the object the failing phase works on (see target_object), measured to where it can
    be held (the card's grasp_z and grasp_radius), with its progress probes at the failure point. Without a
    card every traced object counts as graspable and is measured to its obs position. The robot-side causes
    the trace shows (see robot_findings) follow, after "robot:".
    """
    if result.success:
        return None, None, None
    if result.outcome in _OUTCOME_CLASS:
        evidence = result.error or result.outcome
        if result.signal:
            evidence += f" [signal {result.signal}]"
        return _OUTCOME_CLASS[result.outcome], evidence, result.failure_step
    if trace is None or trace.actions.shape[0] == 0:
        return "timed_out", "the episode ran no steps", 0
    cls, evidence, step = _classify_trace(trace, horizon, card)
    tipped = tipped_findings(trace, card)
    if tipped:
        evidence += SCENE_SEPARATOR + "; ".join(text for _, text in tipped)
    findings = robot_findings(trace)
    if findings:
        evidence += ROBOT_SEPARATOR + "; ".join(text for _, text in findings)
    return cls, evidence, step


def _classify_trace(trace: Trace, horizon: int, card: EnvCard | None) -> tuple[str, str, int]:
    spans = phase_spans(trace)
    phased = _declares_phases(spans)
    last = spans[-1]
    stuck = phased and last.steps > STUCK_FRACTION * horizon
    phase_note = f"; final phase {last.name!r} from step {last.start} ({last.steps} steps)" if phased else ""
    # Phases repeat legitimately from one object to the next: only a loop since the last object got done is a cycle.
    since = max(_done_steps(trace, _objects(trace, card)).values(), default=0)
    cycle = _cycle(spans, since) if phased else None
    focus = _focus(trace, card, spans)
    if focus is None:
        if stuck:
            return "stuck_in_phase", f"stuck in phase {last.name!r} for {last.steps} steps from step {last.start}{_probe_note(trace, last.start)}", last.start
        return "timed_out", f"reached the horizon ({horizon} steps) without success{_probe_note(trace, horizon - 1)}{phase_note}", horizon - 1
    spec, name, positions, rest = focus.spec, focus.spec.name, focus.positions, focus.rest
    gaps, held = focus.gaps, focus.held
    closest = since + int(np.argmin(gaps[since:]))
    # Measured from where the object came to rest, not from where robosuite placed it above its support.
    moved = np.linalg.norm(positions - positions[rest], axis=1)
    rise = positions[:, 2] - positions[rest, 2]
    peak = int(np.argmax(rise))
    if gaps[closest] > REACH_M and spec.graspable:
        cycle_note = f"; it went round {' -> '.join(cycle[0])}, entering {cycle[1][0].name!r} {len(cycle[1])} times" if cycle else ""
        return ("never_reached",
                f"the gripper came no closer than {gaps[closest]:.3f} m to {_where(spec, trace, closest)} (step {closest}, eef "
                f"{_fmt(trace.eef_pos[closest])}, {name} {_fmt(positions[closest])}); working on {focus.about}{cycle_note}"
                f"{phase_note}", closest)
    if cycle is not None:
        return "cycled", _cycled_evidence(trace, spans, focus, cycle), cycle[1][1].start
    if stuck:
        return "stuck_in_phase", _stuck_evidence(trace, last, focus), last.start
    # Dropped: raised LIFTED_M and fallen back that far, or held (its probe read 1) while raised HELD_RAISE_M and
    # fallen back to where it rested, out of the hand.
    slipped = (held is not None and held.size == rise.size and held[peak] > 0.5 and rise[peak] > HELD_RAISE_M
               and rise[-1] < HELD_RAISE_M / 2 and held[-1] < 0.5)
    if (rise[peak] > LIFTED_M and rise[-1] < rise[peak] - LIFTED_M or slipped) and gaps[-1] > REACH_M:
        fall = peak + int(np.argmax(rise[peak:] < rise[peak] - min(LIFTED_M, rise[peak] / 2)))
        turned = _turned_note(trace, name, rest)
        return ("dropped",
                f"{name} rose {rise[peak]:.3f} m (from where it rested) by step {peak}, then fell from step {fall} ("
                f"{gap_text(trace, fall)}, phase {trace.phase_names[trace.phase_ids[fall]]!r}); "
                f"{_where_it_ended(spec, positions, gaps, rest)}{turned}{phase_note}", fall)
    if moved.max() < MOVED_M:
        never_held = f"; {spec.grasped_probe} never read 1" if held is not None and held.max(initial=0.0) < 0.5 else ""
        return ("grasp_missed",
                f"the gripper reached {gaps[closest]:.3f} m from {_where(spec, trace, closest)} at step {closest} ("
                f"{gap_text(trace, closest)}) but {name} never moved more than {moved.max():.3f} m{never_held}; "
                f"working on {focus.about}{phase_note}", closest)
    progress = _progress_note(trace, spec, last.start if phased else 0)
    # Placed means carried there: an object pushed or knocked over along its support was never placed anywhere.
    if moved[-1] > LIFTED_M and rise[peak] > LIFTED_M and spec.goal == "place":
        return ("placed_off_target",
                f"{name} was moved {moved[-1]:.3f} m and ended at {_fmt(positions[-1])} without meeting the success "
                f"criterion{'; ' + progress if progress else _probe_note(trace, len(positions) - 1)}{phase_note}", len(positions) - 1)
    shifted = (f"; {name} was moved {moved[-1]:.3f} m from where it rested, to {_fmt(positions[-1])}, "
               f"{rise[-1]:+.3f} m in height" if moved[-1] > LIFTED_M else "")
    held_note = _held_note(trace, spec, held, last if phased else None)
    return ("timed_out", f"reached the horizon ({horizon} steps) without success, working on {focus.about}{shifted}"
            f"{_turned_note(trace, name, rest)}{held_note}"
            f"{'; ' + progress if progress else _probe_note(trace, horizon - 1)}{phase_note}", horizon - 1)


def _held_note(trace: Trace, spec: TraceObject, held: np.ndarray | None, last: PhaseSpan | None) -> str:
    """'; cube_grasped read 1 only in steps 244-246 (3 steps; finger gap 0.040 m when phase 'lift' began at step
    241)': when the object was held, if ever, against when the final phase began."""
    if held is None or not held.size:
        return ""
    runs = _runs(held > 0.5)
    began = f"; finger gap {float(trace.gripper[last.start]):.3f} m when phase {last.name!r} began at step {last.start}" \
        if last is not None and trace.gripper_unit == "m" else ""
    if not runs:
        return f"; {spec.grasped_probe} never read 1{began.replace('; ', ' (', 1) + ')' if began else ''}"
    start, length = runs[-1]
    more = f", its last of {len(runs)} holds" if len(runs) > 1 else ""
    return (f"; {spec.grasped_probe} read 1 {'last ' if len(runs) > 1 else 'only '}in steps {start}-{start + length - 1} "
            f"({length} steps{more}{began})")


def _turned_note(trace: Trace, name: str, rest: int) -> str:
    """'; it ended 90 deg from how it rested (on another face)' when the object ended turned over, held or not."""
    quats = trace.object_quats.get(name)
    if quats is None or not quats.shape[0]:
        return ""
    tilt = object_tilt(quats, np.full(quats.shape[0], rest))
    if tilt[-1] <= TIPPED_DEG:
        return ""
    return f"; it ended {tilt[-1]:.0f} deg from how it rested (turned onto another face or side)"


def gap_text(trace: Trace, t: int) -> str:
    """'finger gap 0.041 m' (or its open fraction for a gripper without finger pads) at step t."""
    value = float(trace.gripper[t])
    if trace.gripper_unit == "m":
        return f"finger gap {value:.3f} m"
    return f"finger gap {value:.3f} ({trace.gripper_unit})"


def _joint_names(trace: Trace) -> list[str]:
    n = trace.joint_pos.shape[1] if trace.joint_pos is not None else 0
    return list(trace.joint_names or [f"joint {i}" for i in range(n)])


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, length) of each run of True in a boolean series."""
    if not mask.size:
        return []
    edges = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return [(int(a), int(b - a)) for a, b in zip(starts, ends)]


def _longest(mask: np.ndarray) -> tuple[int, int] | None:
    runs = _runs(mask)
    return max(runs, key=lambda r: r[1]) if runs else None


def joint_limit_findings(trace: Trace) -> list[tuple[int, str]]:
    """'robot0_joint4 at its upper limit (-0.070 rad) for 612 steps from step 880', one per joint, longest first."""
    joints, ranges = trace.joint_pos, trace.joint_range
    if joints is None or ranges is None:
        return []
    names = _joint_names(trace)
    out = []
    for i in range(joints.shape[1]):
        low, high = float(ranges[i, 0]), float(ranges[i, 1])
        if not (np.isfinite(low) and np.isfinite(high)):
            continue
        margin = JOINT_LIMIT_FRACTION * (high - low)
        for side, limit, mask in (("lower", low, joints[:, i] <= low + margin), ("upper", high, joints[:, i] >= high - margin)):
            run = _longest(mask)
            if run and run[1] >= ROBOT_MIN_STEPS:
                start, length = run
                end = "to the end" if start + length == joints.shape[0] else f"to step {start + length}"
                out.append((length, start, f"{names[i]} at its {side} limit ({limit:.3f} rad) for {length} steps from "
                                           f"step {start} {end}"))
    return [(start, text) for _, start, text in sorted(out, key=lambda o: -o[0])]


def never_moved_findings(trace: Trace) -> list[tuple[int, str]]:
    """'robot0_right_j0 never moved (within 0.0004 rad over 500 steps)' for joints still while others moved."""
    joints = trace.joint_pos
    if joints is None or joints.shape[0] < ROBOT_MIN_STEPS:
        return []
    spread = np.ptp(joints, axis=0)
    if spread.max(initial=0.0) < OTHERS_MOVED_RAD:
        return []  # the arm barely moved at all: an idle policy, said elsewhere
    names = _joint_names(trace)
    return [(0, f"{names[i]} never moved (within {spread[i]:.4f} rad over {joints.shape[0]} steps) while other joints did")
            for i in np.flatnonzero(spread < NEVER_MOVED_RAD)]


def eef_stall_findings(trace: Trace) -> list[tuple[int, str]]:
    """'from step 120 the eef moved 0.4 mm in 80 steps while commanded 5.0 cm per step'."""
    if trace.eef_cmd is None or trace.eef_achieved is None:
        return []
    commanded = np.linalg.norm(trace.eef_cmd, axis=1)
    achieved = np.linalg.norm(trace.eef_achieved, axis=1)
    run = _longest((commanded > EEF_CMD_MIN_M) & (achieved < EEF_STALL_SHARE * commanded))
    if not run or run[1] < ROBOT_MIN_STEPS:
        return []
    start, length = run
    moved = float(np.linalg.norm(trace.eef_achieved[start:start + length].sum(axis=0)))
    mean_cmd = float(commanded[start:start + length].mean())
    text = (f"from step {start} the eef moved {moved * 1000:.1f} mm in {length} steps while commanded "
            f"{mean_cmd * 100:.1f} cm per step (mean of the action's dx, dy, dz times the controller's output_max)")
    touching = trace.contacts_at(start + length - 1)
    if touching:
        text += ", touching " + ", ".join(f"{robot}-{other}" for robot, other in touching)
    return [(start, text)]


def gripper_close_findings(trace: Trace) -> list[tuple[int, str]]:
    """'the gripper was commanded closed at step 40 but the finger gap went from 0.080 m to 0.079 m in 10 steps'."""
    if trace.gripper_cmd is None or trace.gripper_unit == LEGACY_GRIPPER_UNIT:
        return []
    closing = trace.gripper_cmd > 0
    metres = trace.gripper_unit == "m"
    shrink = GRIP_SHRINK_M if metres else GRIP_SHRINK_FRACTION
    unit = " m" if metres else f" ({trace.gripper_unit})"
    for start, length in _runs(closing):
        end = start + min(length, GRIP_WINDOW)
        if length < GRIP_WINDOW or end >= trace.gripper.size:
            continue
        before, after = float(trace.gripper[start]), float(trace.gripper[end])
        if before > shrink and after > before - shrink:
            text = (f"the gripper was commanded closed from step {start} for {length} steps but the finger gap went "
                    f"from {before:.3f}{unit} to {after:.3f}{unit} in {end - start} steps: ")
            touched = _fingers_on_something(trace, start, end)
            if touched is None:
                return [(start, text + "the fingers did not close")]
            at, geom = touched
            # A grasp already on the object (a wide box wedged between flaring fingertips) is not a gripper
            # that failed to move: say what held the fingers apart.
            splay = (" (a gap that grows under a close means the fingertips splay as they press on it)"
                     if after > before + shrink / 2 else "")
            return [(start, text + f"the fingers were on {geom} from step {at}, which held them apart{splay}")]
    return []


def _fingers_on_something(trace: Trace, start: int, end: int) -> tuple[int, str] | None:
    """The first step in [start, end] at which a gripper geom touched a scene geom other than the table, and that
    geom; None when none did (or the trace has no contacts)."""
    for t in range(start, end + 1):
        for robot, other in trace.contacts_at(t):
            if "gripper" in robot and not other.lower().startswith("table"):
                return t, other
    return None


def table_contact_findings(trace: Trace) -> list[tuple[int, str]]:
    """'the gripper touched the table from step 102 for 40 steps (phase 'close'; gripper0_right_thumb_tip_collision),
    and 2 times more': fingers pressed on the table lift the hand, or shut short of the object."""
    runs = [(a, n) for a, n in _runs(trace.gripper_touching("table")) if n >= TABLE_CONTACT_MIN_STEPS]
    if not runs:
        return []
    start, length = runs[0]
    geoms = sorted({robot for robot, other in trace.contacts_at(start) if other.lower().startswith("table")})
    phase = trace.phase_names[trace.phase_ids[start]]
    where = f"phase {phase!r}; " if phase != "-" else ""
    more = f", and {len(runs) - 1} time{'s' if len(runs) > 2 else ''} more" if len(runs) > 1 else ""
    return [(start, f"the gripper touched the table from step {start} for {length} steps ({where}{', '.join(geoms[:3])})"
                    f"{more}")]


def tipped_findings(trace: Trace, card: EnvCard | None = None) -> list[tuple[int, str]]:
    """'Milk tipped over at step 42 while not held (phase 'approach', eef 0.031 m from it, touching ...); 88 deg
    from how it started at the end', one per traced object that turned over while the gripper did not hold it.

    Tilt is measured from how the object stood at its start or, once it has been held, when it was let go (see
    trace.object_tilt), so an object turned in the hand and set down on purpose says nothing. An object counts as
    held while the grasped probe reads 1, or while the gripper touches it with the object raised HELD_RAISE_M
    above where it started (ToolHang's frame, stood up in the hand, has no probe of its own); a carton knocked
    over sinks, so it stays free.
    """
    out = []
    specs = {spec.name: spec for spec in _objects(trace, card)}
    for name, quats in trace.object_quats.items():
        steps = quats.shape[0]
        spec = specs.get(name)
        probe = trace.probes.get(spec.grasped_probe) if spec is not None and spec.grasped_probe else None
        held = probe > 0.5 if probe is not None and probe.size == steps else np.zeros(steps, dtype=bool)
        positions = trace.objects.get(name)
        if positions is not None and positions.shape[0] == steps:
            rested = positions[rest_index(trace, name), 2]
            held |= trace.gripper_touching(name)[:steps] & (positions[:, 2] > rested + HELD_RAISE_M)
        since = np.maximum.accumulate(np.where(held, np.arange(steps), 0)) if steps else np.zeros(0, dtype=int)
        tilt = object_tilt(quats, since)
        free = (tilt > TIPPED_DEG) & ~held
        run = next(((a, n) for a, n in _runs(free) if n >= TIPPED_MIN_STEPS), None)
        if run is None:
            continue
        start = run[0]
        upright = np.flatnonzero(tilt[:start] < UPRIGHT_DEG)
        began = int(upright[-1]) + 1 if upright.size else 0
        distance = f", eef {np.linalg.norm(trace.eef_pos[began] - positions[began]):.3f} m from it" if positions is not None else ""
        touching = trace.contacts_at(began)
        touch = ", touching " + ", ".join(f"{robot}-{other}" for robot, other in touching) if touching else \
            _swing_note(trace, began)
        phase = trace.phase_names[trace.phase_ids[began]]
        where = f"phase {phase!r}" if phase != "-" else f"step {began}"
        stood = "how it started" if since[-1] == 0 else f"how it was let go at step {since[-1]}"
        end = f"{tilt[-1]:.0f} deg from {stood} at the end" if tilt[-1] > TIPPED_DEG else \
            f"upright again ({tilt[-1]:.0f} deg) at the end"
        out.append((began, f"{name} tipped over from step {began} while not held ({where}{distance}{touch}), "
                           f"past {TIPPED_DEG:.0f} deg at step {start}; {end}"))
    return sorted(out)


def _swing_note(trace: Trace, t: int) -> str:
    """', touching nothing at the step's end while the finger gap closed 0.126 -> 0.066 m (...)' when the fingers
    closed by SWING_M around step t: contacts are read once a step, and a finger that struck an object inside a
    step has left it by then. Early in the episode that is robosuite's finger command starting mid-range."""
    window = trace.gripper[max(t - 1, 0): t + 2]
    if trace.gripper_unit != "m" or not window.size or window[0] - window.min() < SWING_M:
        return ""
    early = (" (in the first steps: robosuite's finger command starts mid-range, so even the open command swings "
             "them; the robot card's gap_min_opening_from_reset_m)" if t < SWING_EARLY_STEPS else "")
    return f", touching nothing at the step's end while the finger gap closed {window[0]:.3f} -> {window.min():.3f} m{early}"


def robot_findings(trace: Trace) -> list[tuple[int, str]]:
    """(step, text) of the robot-side causes a trace shows, at most MAX_ROBOT_FINDINGS, in order of step.

    Joints at a limit, joints that never moved, the eef stalled while commanded to move, a close command the
    fingers did not follow, and the gripper pressed on the table. Traces without the robot-side series give none.
    """
    found = (joint_limit_findings(trace)[:2] + never_moved_findings(trace)[:1] + eef_stall_findings(trace)
             + gripper_close_findings(trace) + table_contact_findings(trace))
    return sorted(found[:MAX_ROBOT_FINDINGS], key=lambda f: f[0])


def _fmt(vec: np.ndarray) -> str:
    return "[" + ", ".join(f"{x:.3f}" for x in vec) + "]"


def _probe_note(trace: Trace, t: int) -> str:
    """Every probe at step t and at the end."""
    if not trace.probes:
        return ""
    end = trace.actions.shape[0] - 1
    t = min(max(t, 0), end)
    at = ", ".join(f"{k}={v[t]:.3f}" for k, v in trace.probes.items() if v.size)
    if t == end:
        return f"; at the end {at}"
    return f"; at step {t} {at}; at the end " + ", ".join(f"{k}={v[-1]:.3f}" for k, v in trace.probes.items() if v.size)


def phase_statistics(results: list[EpisodeResult]) -> list[PhaseStat]:
    """How often each phase was entered and how long each visit took, overall and in successes, and where failures ended."""
    totals: dict[str, list[int]] = defaultdict(list)
    visit_counts: dict[str, list[int]] = defaultdict(list)
    visit_lengths: dict[str, list[int]] = defaultdict(list)
    success_totals: dict[str, list[int]] = defaultdict(list)
    stuck: dict[str, int] = defaultdict(int)
    order: list[str] = []
    for ep in results:
        for name, visits in phase_visits(ep.phases).items():
            if name not in order:
                order.append(name)
            steps = sum(v.steps for v in visits)
            totals[name].append(steps)
            visit_counts[name].append(len(visits))
            visit_lengths[name] += [v.steps for v in visits]
            if ep.success:
                success_totals[name].append(steps)
        if not ep.success and ep.phases:
            stuck[ep.phases[-1].name] += 1
    return [
        PhaseStat(
            name=name,
            episodes_entered=len(totals[name]),
            mean_steps=float(np.mean(totals[name])),
            mean_visits=float(np.mean(visit_counts[name])),
            mean_visit_steps=float(np.mean(visit_lengths[name])),
            success_mean_steps=float(np.mean(success_totals[name])) if success_totals[name] else None,
            failed_stuck_here=stuck[name],
        )
        for name in order
    ]


def failure_clusters(results: list[EpisodeResult]) -> list[FailureCluster]:
    """Failed episodes grouped by (failure class, final phase, how the object ended), largest first."""
    groups: dict[tuple[str, str | None, str | None], list[EpisodeResult]] = defaultdict(list)
    for ep in results:
        if not ep.success and ep.failure_class:
            groups[(ep.failure_class, ep.phases[-1].name if ep.phases else ep.final_phase, ep.object_end)].append(ep)
    clusters = [
        FailureCluster(
            failure_class=cls,
            phase=phase,
            object_end=end,
            count=len(eps),
            seeds=[e.seed for e in eps],
            episodes=[e.index for e in eps],
            evidence=eps[0].evidence or "",
        )
        for (cls, phase, end), eps in groups.items()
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
            if s.mean_visits > 1.05:
                text = f"{s.name} {s.mean_visits:.1f} visits of {s.mean_visit_steps:.0f} ({s.mean_steps:.0f} in all)"
            else:
                text = f"{s.name} {s.mean_steps:.0f}"
            if s.failed_stuck_here:
                text += f" (ended {s.failed_stuck_here} failure{'s' if s.failed_stuck_here > 1 else ''})"
            parts.append(text)
        lines.append("Phases (mean steps per episode; a phase entered again counts as another visit): " + ", ".join(parts) + ".")
    if clusters:
        lines.append("Failures:")
        for c in clusters[:6]:
            seeds = ", ".join(map(str, c.seeds[:10])) + (" ..." if len(c.seeds) > 10 else "")
            transition = ""
            # A cycled failure made that transition and came back: its evidence gives the loop instead.
            if (c.failure_class != "cycled" and sequence and c.phase in sequence
                    and sequence.index(c.phase) + 1 < len(sequence)):
                transition = f"; never made the transition {c.phase!r} -> {sequence[sequence.index(c.phase) + 1]!r}"
            ended = f", {c.object_end}" if c.object_end else ""
            lines.append(f"- {c.failure_class} x{c.count} (phase {c.phase!r}{ended}, seeds {seeds}){transition}: "
                         f"{_clip_evidence(c.evidence)}")
        first = next(ep for ep in results if not ep.success)
        lines.append(f"Frames of a failure: call show_episode(run_id={run_id!r}, episode={first.index}). Its per-step "
                     f"series (joints against their limits, finger gap, commanded vs achieved eef motion, contacts): "
                     f"call get_episode_trace(run_id={run_id!r}, episode={first.index}).")
    clipped = sum(ep.clipped_actions for ep in results)
    if clipped:
        lines.append(f"{clipped} actions were outside the action limits and were clipped to [-1, 1]; scale the command down.")
    printed = next((ep for ep in results if ep.output_chars), None)
    if printed is not None:
        lines.append(printed_output_note(printed, run_id))
    lines.append(sandbox_note)
    text = "\n".join(lines)
    if len(text) > MAX_DIAGNOSIS_CHARS:
        tail = f"\n[diagnosis cut; every episode's evidence is in roboscribe://runs/{run_id}/report]"
        text = text[: MAX_DIAGNOSIS_CHARS - len(tail)] + tail
    return text


def _clip_evidence(evidence: str) -> str:
    """Evidence cut to CLUSTER_EVIDENCE_CHARS, keeping its scene and robot-side parts (from '; scene: ' or
    '; robot: ' on) whole."""
    if len(evidence) <= CLUSTER_EVIDENCE_CHARS:
        return evidence
    cuts = [i for i in (evidence.find(SCENE_SEPARATOR), evidence.find(ROBOT_SEPARATOR)) if i >= 0]
    head, tail = (evidence[:min(cuts)], evidence[min(cuts):]) if cuts else (evidence, "")
    if not tail or len(tail) > CLUSTER_EVIDENCE_CHARS // 2:
        return _cut_at_clause(evidence, CLUSTER_EVIDENCE_CHARS)
    return _cut_at_clause(head, CLUSTER_EVIDENCE_CHARS - len(tail)) + tail


def _cut_at_clause(text: str, limit: int) -> str:
    """`text` cut to at most `limit` characters at the end of a clause ('; '), never inside a word, saying where
    the whole of it is."""
    if len(text) <= limit:
        return text
    room = max(0, limit - len(EVIDENCE_CUT))
    end = text.rfind("; ", 0, room)
    if end < room // 2:
        end = text.rfind(" ", 0, room)
    if end < room // 2:
        end = room
    return text[:end] + EVIDENCE_CUT


def printed_output_note(ep: EpisodeResult, run_id: str) -> str:
    """What the policy printed in one episode: its start, where the kept part is, and whether the rest was cut."""
    excerpt = ep.output[:OUTPUT_EXCERPT_CHARS].replace("\n", " | ")
    kept = len(ep.output)
    text = f"The policy printed {ep.output_chars} characters in episode {ep.index}"
    if ep.output_chars > kept:
        text += (f"; only the first {kept} were kept (the rest is lost: pass output_limit, up to {OUTPUT_LIMIT_MAX}, "
                 "to keep more)")
    if kept > OUTPUT_EXCERPT_CHARS:
        text += (f"; the first {OUTPUT_EXCERPT_CHARS} follow, and all {kept} kept are in the report resource "
                 f"roboscribe://runs/{run_id}/report under episodes[{ep.index}].output")
    return text + f": {excerpt}"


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
