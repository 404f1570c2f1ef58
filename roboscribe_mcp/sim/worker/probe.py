"""Probes in a worker: a few steps from a seed, of given actions or a sandboxed policy, observed step by step."""

from __future__ import annotations

import numpy as np

from roboscribe_mcp.models.common import EnvConfig
from roboscribe_mcp.models.trace import JointLimit, ProbeResult, ProbeStep
from roboscribe_mcp.sim.worker import robot_signals
from roboscribe_mcp.sim.worker.episode import Ending, Episode

PROBE_CONTACTS_KEPT = 8
# A probe's reply holds at most this many numbers.
MAX_PROBE_VALUES = 50_000


def default_fields(episode: Episode) -> list[str]:
    """The eef position and finger joints of every arm (robot0_, robot1_ or robot0_right_, robot0_left_)."""
    keys = [a.prefix + k for a in episode.arms for k in ("eef_pos", "gripper_qpos")]
    return [k for k in keys if k in episode.obs]


class ScriptedActions:
    """Stands in for the sandbox in a probe with an action list: hands out the actions in order."""

    warmed = True

    def __init__(self, actions: np.ndarray) -> None:
        self.actions = actions
        self.given = 0

    def reset(self, timeout: float) -> None:
        self.given = 0

    def send_obs(self, obs: dict) -> None:
        pass

    def receive_action(self, timeout: float) -> tuple[np.ndarray, None]:
        self.given += 1
        return self.actions[self.given - 1], None


def probe_refusal(episode: Episode, actions: np.ndarray | None, fields: list[str] | None, jacobian: bool,
                   cfg: EnvConfig) -> str | None:
    """Why a probe cannot run as asked, naming the valid choices; None when it can."""
    obs = episode.obs
    unknown = [f for f in fields or [] if f not in obs]
    if unknown:
        return f"observation {unknown[0]!r} is not in {cfg.env} with {cfg.robot}; choose from {', '.join(obs)}"
    adim = episode.low.size
    if actions is not None and (actions.ndim != 2 or actions.shape[1] != adim):
        shape = "x".join(str(d) for d in actions.shape)
        layout = f" ({robot_signals.action_layout(episode.arms)})" if len(episode.arms) > 1 else ""
        return (f"actions must be a list of steps, each {adim} values for {cfg.robot} with {cfg.controller}{layout}; got "
                f"an array of shape {shape}")
    keys = fields or default_fields(episode)
    n = len(episode.tables.joint_names)
    per_step = sum(int(np.size(obs[k])) for k in keys) + 1 + n + adim + 2 * PROBE_CONTACTS_KEPT + (6 * n if jacobian else 0)
    total = per_step * (cfg.horizon + 1)
    if total > MAX_PROBE_VALUES:
        return (f"this probe would return {total} numbers, over the bound of {MAX_PROBE_VALUES}; ask for at most "
                f"{MAX_PROBE_VALUES // per_step - 1} steps, fewer fields, or no jacobian")
    return None


def probe_step(t: int, obs: dict, keys: list[str], episode: Episode, jacobian: bool) -> ProbeStep:
    tables, env = episode.tables, episode.env
    data = env.sim.data._data
    pairs = robot_signals.robot_contacts(tables, env)[:PROBE_CONTACTS_KEPT]
    return ProbeStep(
        step=t,
        obs={k: np.round(np.atleast_1d(np.asarray(obs[k], dtype=float)), 5).tolist() for k in keys},
        finger_gap=round(robot_signals.finger_gap(tables, env), 5),
        joint_pos=np.round(data.qpos[tables.qpos_idx], 5).tolist(),
        contacts=[(tables.geom_names[a], tables.geom_names[b]) for a, b in pairs],
        jacobian=np.round(robot_signals.eef_jacobian(tables, env), 5).tolist() if jacobian else None,
        phase=episode.phase,
    )


def ended_text(ending: Ending) -> str:
    return f"{ending.outcome}: {ending.error}" if ending.error else ending.outcome


def probe_result(cfg: EnvConfig, seed: int, tables: robot_signals.RobotTables | None, steps: list[ProbeStep],
                  ended: str, success: bool, gap_unit: str | None) -> ProbeResult:
    joints = []
    if tables is not None:
        joints = [JointLimit(name=n, low=None if np.isnan(lo) else float(lo), high=None if np.isnan(hi) else float(hi))
                  for n, (lo, hi) in zip(tables.joint_names, tables.joint_range)]
    return ProbeResult(env=cfg.env, robot=cfg.robot, controller=cfg.controller, seed=seed,
                       gripper_unit=gap_unit or robot_signals.GAP_UNIT_M, joints=joints, steps=steps, ended=ended,
                       success=success)
