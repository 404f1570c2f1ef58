"""Scene facts and probes: fixed or hidden geometry read from the live simulator by the trusted worker.

A scene fact is an extra observation a policy asks for by name (module-level `EXTRA_OBS = [...]`);
the worker computes it each step and adds it to the obs dict, so a policy never needs the simulator.
A probe is a scalar the worker records in every trace step for diagnostics (latch angle, nut-to-peg
distance, grasp state). Both are declared per env here, next to its card in resources/envs/.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SceneFact:
    """An extra observation: name, unit, meaning, and how the worker computes it from the env."""

    name: str
    unit: str
    description: str
    compute: Callable[[object], np.ndarray]


@dataclass(frozen=True)
class Probe:
    """A scalar recorded each step for diagnostics."""

    name: str
    unit: str
    description: str
    compute: Callable[[object], float]


def _body_pos(body: str) -> Callable[[object], np.ndarray]:
    return lambda env: np.array(env.sim.data.body_xpos[env.sim.model.body_name2id(body)])


def _site_pos(site: str) -> Callable[[object], np.ndarray]:
    return lambda env: np.array(env.sim.data.site_xpos[env.sim.model.site_name2id(site)])


def _joint_anchor(joint: str) -> Callable[[object], np.ndarray]:
    return lambda env: np.array(env.sim.data.xanchor[env.sim.model.joint_name2id(joint)])


def _joint_axis(joint: str) -> Callable[[object], np.ndarray]:
    return lambda env: np.array(env.sim.data.xaxis[env.sim.model.joint_name2id(joint)])


_PEGS = (
    SceneFact("peg1_pos", "m", "world position of peg1 (square nut's peg), base of the peg", _body_pos("peg1")),
    SceneFact("peg2_pos", "m", "world position of peg2 (round nut's peg), base of the peg", _body_pos("peg2")),
)
_SQUARE_NUT = (
    SceneFact("SquareNut_handle_pos", "m", "world position of the square nut's handle (grasp here)", _site_pos("SquareNut_handle_site")),
)
_ROUND_NUT = (
    SceneFact("RoundNut_handle_pos", "m", "world position of the round nut's handle (grasp here)", _site_pos("RoundNut_handle_site")),
)
_DOOR = (
    SceneFact("door_hinge_pos", "m", "world position of a point on the door's hinge axis", _joint_anchor("Door_hinge")),
    SceneFact("door_hinge_axis", "unit vector", "world direction of the door's hinge axis", _joint_axis("Door_hinge")),
    SceneFact("door_latch_axis", "unit vector", "world direction of the latch (handle) rotation axis", _joint_axis("Door_latch_joint")),
)

SCENE_FACTS: dict[str, tuple[SceneFact, ...]] = {
    "NutAssembly": _PEGS + _SQUARE_NUT + _ROUND_NUT,
    "NutAssemblySingle": _PEGS + _SQUARE_NUT + _ROUND_NUT,
    "NutAssemblySquare": _PEGS + _SQUARE_NUT,
    "NutAssemblyRound": _PEGS + _ROUND_NUT,
    "Door": _DOOR,
}

PROBES: dict[str, tuple[Probe, ...]] = {}


class UnknownSceneFact(KeyError):
    """Raised when a policy's EXTRA_OBS names a fact its env does not provide."""


def scene_facts(env_name: str) -> tuple[SceneFact, ...]:
    """The extra observations `env_name` offers, in declaration order."""
    return SCENE_FACTS.get(env_name, ())


def probes(env_name: str) -> tuple[Probe, ...]:
    """The diagnostic probes recorded for `env_name`."""
    return PROBES.get(env_name, ())


def resolve_extra_obs(env_name: str, names: list[str]) -> tuple[SceneFact, ...]:
    """Check a policy's EXTRA_OBS request against what `env_name` offers."""
    offered = {fact.name: fact for fact in scene_facts(env_name)}
    missing = [name for name in names if name not in offered]
    if missing:
        available = ", ".join(offered) or "none"
        raise UnknownSceneFact(
            f"EXTRA_OBS asks for {', '.join(map(repr, missing))}, which {env_name} does not provide; available: {available}"
        )
    return tuple(offered[name] for name in names)


def compute_extra_obs(env, facts: tuple[SceneFact, ...]) -> dict[str, np.ndarray]:
    """The requested scene facts for the env's current state."""
    return {fact.name: fact.compute(env) for fact in facts}
