"""The per-step record of one episode, shared by the worker that fills it, the run store and diagnostics."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# Robot-side series (absent from traces stored before they were recorded): name -> what one row holds.
# Traces stored before the finger gap was recorded hold this in `gripper` instead.
LEGACY_GRIPPER_UNIT = "sum of |finger joint positions|"
ROBOT_SERIES = ("joint_pos", "joint_vel", "eef_cmd", "eef_achieved", "gripper_cmd", "contact_count")


@dataclass
class Trace:
    """Per-step record of one episode; row t is the state the policy acted on at step t.

    `gripper` is the finger gap: metres between the finger pads, or a 0 (closed) to 1 (open) fraction of the
    finger joints' range when the gripper has no pads (`gripper_unit` says which). `eef_cmd` is the position
    change the action commanded at step t (the OSC delta scaled to metres, base frame) and `eef_achieved` the
    eef's actual displacement over step t. Robot-scene contacts are stored where they change: at
    `contact_steps[i]` the first pairs were `contact_pairs[i]` (indices into `contact_geoms`, -1 for none).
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
        for name in (*ROBOT_SERIES, "joint_range", "contact_steps", "contact_pairs"):
            value = getattr(self, name)
            if value is not None:
                out[f"{prefix}{name}"] = value
        if self.joint_names is not None:
            out[f"{prefix}joint_names"] = np.array(self.joint_names, dtype=str)
        if self.contact_geoms:
            out[f"{prefix}contact_geoms"] = np.array(self.contact_geoms, dtype=str)
        out.update({f"{prefix}obj/{k}": v for k, v in self.objects.items()})
        out.update({f"{prefix}probe/{k}": v for k, v in self.probes.items()})
        return out

    @classmethod
    def from_arrays(cls, arrays, prefix: str) -> "Trace":
        objects = {k[len(prefix) + 4:]: arrays[k] for k in arrays if k.startswith(f"{prefix}obj/")}
        probes = {k[len(prefix) + 6:]: arrays[k] for k in arrays if k.startswith(f"{prefix}probe/")}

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
            probes=probes,
            gripper_unit=str(unit) if unit is not None else LEGACY_GRIPPER_UNIT,
            joint_names=[str(n) for n in names] if names is not None else None,
            contact_geoms=[str(g) for g in geoms] if geoms is not None else [],
            **{name: optional(name) for name in (*ROBOT_SERIES, "joint_range", "contact_steps", "contact_pairs")},
        )
