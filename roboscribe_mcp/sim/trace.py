"""The per-step record of one episode, shared by the worker that fills it, the run store and diagnostics."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from roboscribe_mcp.errors import BadTraceRequest
from roboscribe_mcp.models.trace import ContactChange, EpisodeTrace, JointLimit, TraceColumn

# Robot-side series (absent from traces stored before they were recorded): name -> what one row holds.
# Traces stored before the finger gap was recorded hold this in `gripper` instead.
LEGACY_GRIPPER_UNIT = "sum of |finger joint positions|"
ROBOT_SERIES = ("joint_pos", "joint_vel", "eef_cmd", "eef_achieved", "gripper_cmd", "contact_count")
# The second end effector of a two-arm scene (robot1's, or a bimanual robot's left arm); absent with one arm.
SECOND_EEF_SERIES = ("eef1_pos", "eef1_quat")


@dataclass
class Trace:
    """Per-step record of one episode; row t is the state the policy acted on at step t.

    `gripper` is the finger gap: metres between the finger pads, or a 0 (closed) to 1 (open) fraction of the
    finger joints' range when the gripper has no pads (`gripper_unit` says which). `eef_cmd` is the position
    change the action commanded at step t (the OSC delta scaled to metres, base frame) and `eef_achieved` the
    eef's actual displacement over step t. Robot-scene contacts are stored where they change: at
    `contact_steps[i]` the first pairs were `contact_pairs[i]` (indices into `contact_geoms`, -1 for none).
    `object_quats` holds the xyzw orientation of the traced objects that have one (absent from older traces).
    In a two-arm scene `eef_pos`/`eef_quat` and the robot-side series are the first arm's (robot0, or a bimanual
    robot's right arm) and `eef1_pos`/`eef1_quat` the second arm's end effector.
    """

    actions: np.ndarray
    eef_pos: np.ndarray
    eef_quat: np.ndarray
    gripper: np.ndarray
    reward: np.ndarray
    phase_ids: np.ndarray
    phase_names: list[str]
    objects: dict[str, np.ndarray]
    probes: dict[str, np.ndarray]
    object_quats: dict[str, np.ndarray] = field(default_factory=dict)
    gripper_unit: str = "m"
    joint_names: list[str] | None = None
    joint_range: np.ndarray | None = None
    joint_pos: np.ndarray | None = None
    joint_vel: np.ndarray | None = None
    eef_cmd: np.ndarray | None = None
    eef_achieved: np.ndarray | None = None
    gripper_cmd: np.ndarray | None = None
    contact_count: np.ndarray | None = None
    contact_steps: np.ndarray | None = None
    contact_pairs: np.ndarray | None = None
    contact_geoms: list[str] = field(default_factory=list)
    eef1_pos: np.ndarray | None = None
    eef1_quat: np.ndarray | None = None

    @property
    def steps(self) -> int:
        return int(self.actions.shape[0])

    def contacts_at(self, t: int) -> list[tuple[str, str]]:
        """The robot-scene contact pairs recorded as current at step t (the first few of them)."""
        if self.contact_steps is None or self.contact_pairs is None or not self.contact_steps.size:
            return []
        i = int(np.searchsorted(self.contact_steps, t, side="right")) - 1
        if i < 0:
            return []
        return [(self.contact_geoms[a], self.contact_geoms[b]) for a, b in self.contact_pairs[i] if a >= 0]

    def gripper_touching(self, obj: str) -> np.ndarray:
        """Per step, whether a recorded contact joins a gripper geom to a geom of `obj` (named with its prefix)."""
        out = np.zeros(self.steps, dtype=bool)
        if self.contact_steps is None or self.contact_pairs is None or not self.contact_steps.size:
            return out
        prefix = obj.lower()
        ends = [*self.contact_steps[1:].tolist(), self.steps]
        for start, end, pairs in zip(self.contact_steps.tolist(), ends, self.contact_pairs):
            if any(a >= 0 and "gripper" in self.contact_geoms[a] and self.contact_geoms[b].lower().startswith(prefix)
                   for a, b in pairs):
                out[int(start):int(end)] = True
        return out

    def to_arrays(self, prefix: str) -> dict[str, np.ndarray]:
        out = {
            f"{prefix}actions": self.actions,
            f"{prefix}eef_pos": self.eef_pos,
            f"{prefix}eef_quat": self.eef_quat,
            f"{prefix}gripper": self.gripper,
            f"{prefix}gripper_unit": np.array(self.gripper_unit),
            f"{prefix}reward": self.reward,
            f"{prefix}phase_ids": self.phase_ids,
            f"{prefix}phase_names": np.array(self.phase_names, dtype=str),
        }
        for name in (*ROBOT_SERIES, *SECOND_EEF_SERIES, "joint_range", "contact_steps", "contact_pairs"):
            value = getattr(self, name)
            if value is not None:
                out[f"{prefix}{name}"] = value
        if self.joint_names is not None:
            out[f"{prefix}joint_names"] = np.array(self.joint_names, dtype=str)
        if self.contact_geoms:
            out[f"{prefix}contact_geoms"] = np.array(self.contact_geoms, dtype=str)
        out.update({f"{prefix}obj/{k}": v for k, v in self.objects.items()})
        out.update({f"{prefix}obj_quat/{k}": v for k, v in self.object_quats.items()})
        out.update({f"{prefix}probe/{k}": v for k, v in self.probes.items()})
        return out

    @classmethod
    def from_arrays(cls, arrays, prefix: str) -> "Trace":
        objects = {k[len(prefix) + 4:]: arrays[k] for k in arrays if k.startswith(f"{prefix}obj/")}
        probes = {k[len(prefix) + 6:]: arrays[k] for k in arrays if k.startswith(f"{prefix}probe/")}
        quats = {k[len(prefix) + 9:]: arrays[k] for k in arrays if k.startswith(f"{prefix}obj_quat/")}

        def optional(name: str):
            return arrays[f"{prefix}{name}"] if f"{prefix}{name}" in arrays else None

        names = optional("joint_names")
        geoms = optional("contact_geoms")
        unit = optional("gripper_unit")
        return cls(
            actions=arrays[f"{prefix}actions"],
            eef_pos=arrays[f"{prefix}eef_pos"],
            eef_quat=arrays[f"{prefix}eef_quat"],
            gripper=arrays[f"{prefix}gripper"],
            reward=arrays[f"{prefix}reward"],
            phase_ids=arrays[f"{prefix}phase_ids"],
            phase_names=[str(p) for p in arrays[f"{prefix}phase_names"]],
            objects=objects,
            object_quats=quats,
            probes=probes,
            gripper_unit=str(unit) if unit is not None else LEGACY_GRIPPER_UNIT,
            joint_names=[str(n) for n in names] if names is not None else None,
            contact_geoms=[str(g) for g in geoms] if geoms is not None else [],
            **{name: optional(name) for name in (*ROBOT_SERIES, *SECOND_EEF_SERIES, "joint_range", "contact_steps",
                                                 "contact_pairs")},
        )


def object_tilt(quats: np.ndarray, since: np.ndarray | None = None) -> np.ndarray:
    """Degrees between an object's axis that pointed up at step 0 (or at step since[t]) and its direction at each
    step t (0 while upright as it started, 90 once on its side), from xyzw quaternions; 0 for an empty series."""
    q = np.asarray(quats, dtype=float)
    if not q.shape[0]:
        return np.zeros(0)
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    # Row 2 of each rotation matrix: the world z axis in the object's frame is R^T z, its up direction.
    rz = np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=1)
    norms = np.linalg.norm(q, axis=1)
    rz /= np.maximum(norms, 1e-12)[:, None] ** 2
    rz /= np.maximum(np.linalg.norm(rz, axis=1), 1e-12)[:, None]
    up = rz[np.zeros(q.shape[0], dtype=int) if since is None else np.asarray(since, dtype=int)]
    cos = np.clip(np.einsum("ij,ij->i", rz, up), -1.0, 1.0)
    return np.degrees(np.arccos(cos))


# A page of get_episode_trace holds at most this many numbers and contact changes; longer requests are cut and
# say where to go on.
MAX_TRACE_VALUES = 20_000
MAX_CONTACT_CHANGES = 200
_ROUND = 5


def _series(trace: Trace) -> dict[str, tuple[np.ndarray, str, list[str]]]:
    """Every stored per-step series as (array, unit, component names), under the names get_episode_trace takes."""
    xyz = ["x", "y", "z"]
    joints = list(trace.joint_names or [])
    out: dict[str, tuple[np.ndarray, str, list[str]]] = {
        "eef_pos": (trace.eef_pos, "m", xyz),
        "eef_quat": (trace.eef_quat, "", ["x", "y", "z", "w"]),
        "finger_gap": (trace.gripper, trace.gripper_unit, []),
        "action": (trace.actions, "action units", [f"a{i}" for i in range(trace.actions.shape[1])]),
        "reward": (trace.reward, "", []),
    }
    optional = {
        "gripper_cmd": (trace.gripper_cmd, "-1 open .. +1 close", []),
        "eef_cmd": (trace.eef_cmd, "m (base frame)", xyz),
        "eef_achieved": (trace.eef_achieved, "m", xyz),
        "joint_pos": (trace.joint_pos, "rad", joints),
        "joint_vel": (trace.joint_vel, "rad/s", joints),
        "contact_count": (trace.contact_count, "robot-scene geom pairs", []),
        "eef1_pos": (trace.eef1_pos, "m", xyz),
        "eef1_quat": (trace.eef1_quat, "", ["x", "y", "z", "w"]),
    }
    out.update({k: v for k, v in optional.items() if v[0] is not None})
    out.update({f"object.{k}": (v, "m", xyz) for k, v in trace.objects.items()})
    out.update({f"object_quat.{k}": (v, "", ["x", "y", "z", "w"]) for k, v in trace.object_quats.items()})
    out.update({f"object_tilt.{k}": (object_tilt(v), "deg from its start", []) for k, v in trace.object_quats.items()})
    out.update({f"probe.{k}": (v, "", []) for k, v in trace.probes.items()})
    return out


def trace_fields(trace: Trace) -> list[str]:
    """The field names get_episode_trace accepts for this trace."""
    extra = ["phase"] + (["contacts"] if trace.contact_steps is not None else [])
    return list(_series(trace)) + extra


def _plain(values: np.ndarray) -> list:
    """Rounded values as lists, None where not finite (JSON has no NaN or Inf)."""
    rounded = np.round(np.asarray(values, dtype=float), _ROUND)
    out = rounded.astype(object)
    out[~np.isfinite(rounded)] = None
    return out.tolist()


def trace_page(trace: Trace, run_id: str, episode: int, fields: list[str] | None = None, start: int = 0,
               end: int | None = None, every: int = 1) -> EpisodeTrace:
    """A page of the trace's series, bounded to MAX_TRACE_VALUES numbers and MAX_CONTACT_CHANGES contact changes."""
    steps = trace.steps
    available = trace_fields(trace)
    chosen = list(dict.fromkeys(fields)) if fields else available
    unknown = [f for f in chosen if f not in available]
    if unknown:
        raise BadTraceRequest(f"episode {episode} of run {run_id} has no field {unknown[0]!r}; choose from "
                              f"{', '.join(available)}")
    end = steps if end is None else end
    if not 0 <= start < steps or not start < end <= steps:
        raise BadTraceRequest(f"episode {episode} of run {run_id} ran {steps} steps: start must be in 0-{steps - 1} and "
                              f"end in start+1-{steps} (got start={start}, end={end})")
    if every < 1:
        raise BadTraceRequest(f"every must be 1 or more (got {every})")
    series = _series(trace)
    width = sum(int(np.prod(series[f][0].shape[1:])) if f in series else int(f == "phase") for f in chosen)
    rows = list(range(start, end, every))
    fit = max(1, MAX_TRACE_VALUES // max(width, 1))
    if "contacts" in chosen and trace.contact_steps is not None:
        changes = trace.contact_steps[(trace.contact_steps > start) & (trace.contact_steps < end)]
        if changes.size > MAX_CONTACT_CHANGES:
            # Cut the page where the contact list would outgrow its bound.
            fit = min(fit, sum(r < int(changes[MAX_CONTACT_CHANGES]) for r in rows))
    next_start = rows[fit] if len(rows) > fit else None
    rows = rows[:fit]
    columns = []
    for name in chosen:
        if name == "phase":
            columns.append(TraceColumn(name=name, unit="", values=[trace.phase_names[trace.phase_ids[t]] for t in rows]))
        elif name in series:
            values, unit, components = series[name]
            columns.append(TraceColumn(name=name, unit=unit, components=components, values=_plain(values[rows])))
    contacts = None
    if "contacts" in chosen and trace.contact_steps is not None:
        last = rows[-1]
        # The contacts in force at the page's first step, then every change inside the page.
        inside = [int(s) for s in trace.contact_steps if start < s <= last]
        contacts = [ContactChange(step=s, pairs=trace.contacts_at(s)) for s in [start, *inside]]
    joints = []
    if trace.joint_names is not None and trace.joint_range is not None:
        joints = [JointLimit(name=n, low=lo, high=hi) for n, (lo, hi) in zip(trace.joint_names, _plain(trace.joint_range))]
    note = ""
    if next_start is not None:
        note = (f"cut at {len(rows)} steps ({MAX_TRACE_VALUES} numbers and {MAX_CONTACT_CHANGES} contact changes a "
                f"page): call again with start={next_start}, or ask for fewer fields or a larger every")
    return EpisodeTrace(run_id=run_id, episode=episode, steps=steps, fields=chosen, available=available,
                        steps_shown=rows, columns=columns, joints=joints, contacts=contacts, next_start=next_start, note=note)
