"""Which joint or body blew up when the simulation went unstable: a pure function over MuJoCo's tables and state.

Its own module, with no imports from the worker, so the worker can call it where it detects instability
(diagnostics imports the worker's Trace).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

_WARNING_WORDS = {
    "mjWARN_BADQACC": "a non-finite or huge acceleration",
    "mjWARN_BADQVEL": "a non-finite or huge velocity",
    "mjWARN_BADQPOS": "a non-finite or huge position",
}


# Joints of the supported arms and grippers stay well below this (Panda: 2.6 rad/s, fingers 0.2 m/s); a joint
# above it at the start of the failing step was running away.
RUNAWAY_SPEED = 20.0


def _joint_of_qpos(jnt_qposadr: np.ndarray, index: int) -> int:
    return int(np.searchsorted(jnt_qposadr, index, side="right")) - 1


def unstable_joint(
    step: int,
    *,
    joint_names: Sequence[str],
    joint_bodies: Sequence[str],
    jnt_qposadr: np.ndarray,
    dof_jntid: np.ndarray,
    warnings: dict[str, int] | None = None,
    qpos: np.ndarray | None = None,
    qvel_before: np.ndarray | None = None,
) -> str:
    """Which joint and body went unstable at `step`, from MuJoCo's model tables and state.

    `qvel_before` is qvel at the start of the step: a joint far faster than any arm or gripper moves was running
    away, and names the cause. `warnings` maps each MuJoCo warning whose count rose during the step
    (mjWARN_BADQACC, _BADQVEL, _BADQPOS) to its `lastinfo`, the first DOF (or qpos index) MuJoCo found bad; DOFs
    coupled to a failing one fail with it, so that is only where it showed. MuJoCo resets the state when one
    fires, so `qpos` after the step locates a non-finite position only when no warning fired.
    """
    speeds = None
    if qvel_before is not None:
        speeds = np.zeros(len(joint_names))
        np.maximum.at(speeds, np.asarray(dof_jntid, dtype=int), np.nan_to_num(np.abs(qvel_before), nan=np.inf))
    if speeds is not None and speeds.max() > RUNAWAY_SPEED:
        order = np.argsort(speeds)[::-1]
        joint = int(order[0])
        text = (f"step {step}: the simulation went unstable; joint {joint_names[joint]!r} (body {joint_bodies[joint]!r}) "
                f"was running away, at {speeds[joint]:.3g} per s at the start of the step")
        if len(order) > 1:
            text += f" (next fastest {joint_names[int(order[1])]!r} at {speeds[int(order[1])]:.3g})"
        return text
    for kind, index in (warnings or {}).items():
        joint = _joint_of_qpos(jnt_qposadr, index) if kind == "mjWARN_BADQPOS" else (
            int(dof_jntid[index]) if 0 <= index < len(dof_jntid) else -1)
        if 0 <= joint < len(joint_names):
            text = (f"step {step}: the simulation went unstable; MuJoCo first found {_WARNING_WORDS.get(kind, kind)} at "
                    f"joint {joint_names[joint]!r} (body {joint_bodies[joint]!r}) and reset the state (joints coupled "
                    "to a failing one fail with it, so the cause may be a neighbour)")
            if speeds is not None:
                fastest = int(np.argmax(speeds))
                text += f"; at the start of the step the fastest joint was {joint_names[fastest]!r} at {speeds[fastest]:.3g} per s"
            return text
    if qpos is not None and not np.isfinite(qpos).all():
        joint = _joint_of_qpos(jnt_qposadr, int(np.flatnonzero(~np.isfinite(qpos))[0]))
        return (f"step {step}: the simulation went unstable; the position of joint {joint_names[joint]!r} "
                f"(body {joint_bodies[joint]!r}) became non-finite")
    return f"step {step}: the simulation went unstable, and no single joint could be named"
