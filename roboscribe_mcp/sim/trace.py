"""The per-step record of one episode, shared by the worker that fills it, the run store and diagnostics."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Trace:
    """Per-step record of one episode; row t is the state the policy acted on at step t."""

    actions: np.ndarray
    eef_pos: np.ndarray
    eef_quat: np.ndarray
    gripper: np.ndarray
    reward: np.ndarray
    phase_ids: np.ndarray
    phase_names: list[str]
    objects: dict[str, np.ndarray]
    probes: dict[str, np.ndarray]

    def to_arrays(self, prefix: str) -> dict[str, np.ndarray]:
        out = {
            f"{prefix}actions": self.actions,
            f"{prefix}eef_pos": self.eef_pos,
            f"{prefix}eef_quat": self.eef_quat,
            f"{prefix}gripper": self.gripper,
            f"{prefix}reward": self.reward,
            f"{prefix}phase_ids": self.phase_ids,
            f"{prefix}phase_names": np.array(self.phase_names, dtype=str),
        }
        out.update({f"{prefix}obj/{k}": v for k, v in self.objects.items()})
        out.update({f"{prefix}probe/{k}": v for k, v in self.probes.items()})
        return out

    @classmethod
    def from_arrays(cls, arrays, prefix: str) -> "Trace":
        objects = {k[len(prefix) + 4:]: arrays[k] for k in arrays if k.startswith(f"{prefix}obj/")}
        probes = {k[len(prefix) + 6:]: arrays[k] for k in arrays if k.startswith(f"{prefix}probe/")}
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
        )
