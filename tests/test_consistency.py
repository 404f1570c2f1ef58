"""Every figure and instruction the server hands out is stated one way: env cards, constraints and templates agree.

Each fact has one canonical source (an env card's measured geometry, a robot card); every mention found by its
pattern must state the canonical value. The measured sources are checked against the live model (slow tests).
"""

from __future__ import annotations

import functools
import json
import re
from dataclasses import dataclass

import numpy as np
import pytest

from roboscribe_mcp.models.common import SUPPORTED_ROBOTS
from roboscribe_mcp.server import prompting
from roboscribe_mcp.sim import registry
from roboscribe_mcp.sim.robot_cards import load_robot_card

PICK_PLACE_OBJECTS = ("Milk", "Bread", "Cereal", "Can")
# Geometry that rightly differs between envs (each env places its table, robot and objects its own way).
PER_ENV_GEOMETRY = {"table_top_z", "robot_base_pos", "cube_spawn_x_range", "cube_spawn_y_range",
                    *(f"{layout}_robot{i}_base_pos" for layout in ("opposed", "parallel") for i in (0, 1))}
# Conflicts known and not yet fixed (none now): a new entry here needs a reason, and the test below fails once it is fixed.
KNOWN_ELSEWHERE: set[str] = set()


def _geometry(env: str, name: str):
    return next(g.value for g in registry.get_card(env).geometry if g.name == name)


@dataclass(frozen=True)
class Fact:
    """A figure with one canonical value; `pattern`'s first group is a mention of it, `scale` turns it into value's unit."""

    name: str
    value: float
    source: str
    pattern: str
    scale: float = 1.0


def facts() -> list[Fact]:
    out = []
    for obj in PICK_PLACE_OBJECTS:
        env = f"PickPlace{obj}"
        out.append(Fact(f"{obj} height", _geometry(env, f"{obj}_height"), f"{env} card {obj}_height",
                        rf'(?i)\b{obj}\b[^;"]{{0,60}}?(\d+(?:\.\d+)?) cm tall', 0.01))
        out.append(Fact(f"{obj} origin above its bottom", _geometry(env, f"{obj}_centre_above_bottom"),
                        f"{env} card {obj}_centre_above_bottom", rf"\b{obj} (\d\.\d+) /"))
    out.append(Fact("latch unlock angle", _geometry("Door", "latch_unlock_angle")[1], "Door card latch_unlock_angle",
                    r"\|handle_qpos\| (?:>|is|passes) (?:about |~)(\d\.\d+)"))
    out.append(Fact("latch unlock angle", _geometry("Door", "latch_unlock_angle")[1], "Door card latch_unlock_angle",
                    r"catch(?:es)?(?: the frame)? below ~?(\d\.\d+)"))
    panda = load_robot_card("Panda").gripper
    out.append(Fact("Panda close time", panda.steps_to_close, "Panda robot card gripper.steps_to_close",
                    r"clos(?:e|ing)(?: on nothing)? takes (?:~|about )?(\d+) steps"))
    return out


# Instructions that were stated two ways; the one way is in the comment.
FORBIDDEN = {
    r"prefer robot0_eef_quat_site": "use robot0_eef_quat: the robot card and the reference policies give axes in its frame",
    r"resources/policies/": "a client reads roboscribe://reference/<name>",
    r"several steps": "the close time is the robot card's steps_to_close",
    r"(?i)turn the lever down": "either sign unlatches; the wrist's room decides the direction",
}


@functools.cache
def texts() -> dict[str, str]:
    """What the Panda's user reads (the templates are written for it), whitespace folded to single spaces."""
    out = {f"env card {e.name}": registry.get_card(e.name, "Panda").model_dump_json() for e in registry.list_envs()}
    out["constraints"] = prompting.constraints_text("Panda")
    for stem, path in prompting.py_files("templates").items():
        out[f"template {stem}"] = path.read_text(encoding="utf-8")
    return {where: re.sub(r"\s+", " ", text) for where, text in out.items()}


def conflicts() -> set[str]:
    found = set()
    for fact in facts():
        for where, text in texts().items():
            for match in re.finditer(fact.pattern, text):
                if not np.isclose(float(match.group(1)) * fact.scale, fact.value):
                    found.add(f"{fact.name}: {where} says {match.group(0)!r}; the {fact.source} is {fact.value:g}")
    for pattern, why in FORBIDDEN.items():
        for where, text in texts().items():
            for match in re.finditer(pattern, text):
                found.add(f"{where} says {match.group(0)!r}: {why}")
    values: dict[str, dict[str, str]] = {}
    for env in registry.list_envs():
        for g in registry.get_card(env.name).geometry:
            if g.name not in PER_ENV_GEOMETRY:
                values.setdefault(g.name, {})[env.name] = json.dumps(g.value)
    for name, by_env in values.items():
        if len(set(by_env.values())) > 1:
            (a, va), (b, vb) = sorted(by_env.items())[:2]
            found.add(f"geometry {name}: {a} says {va}, {b} says {vb}")
    return found


def test_every_fact_is_stated_one_way() -> None:
    assert conflicts() - KNOWN_ELSEWHERE == set()


def test_the_known_conflicts_in_files_owned_elsewhere_are_still_there() -> None:
    # When the owner fixes one, remove it from KNOWN_ELSEWHERE, so a new conflict there is not hidden.
    assert KNOWN_ELSEWHERE - conflicts() == set()


def test_a_conflicting_mention_is_found() -> None:
    fact = next(f for f in facts() if f.name == "Milk height")
    assert re.search(fact.pattern, "a milk carton, 16 cm tall").group(1) == "16" and not np.isclose(0.16, fact.value)


@pytest.mark.parametrize("robot", SUPPORTED_ROBOTS)
def test_every_cards_robot_base_is_the_robot_cards(robot: str) -> None:
    card = load_robot_card(robot)
    wrong = []
    for fam in card.workspace:
        for env in fam.envs:
            base = next(g.value for g in registry.get_card(env, robot).geometry if g.name == "robot_base_pos")
            if not np.allclose(base, fam.base_pos_m):
                wrong.append(f"{env}: card {base}, robot card {fam.base_pos_m}")
    assert wrong == []


# --- the canonical sources against the live model ---

def _collision_extents(env, body: str) -> tuple[np.ndarray, np.ndarray]:
    """[min], [max] of a body's collision geoms in the body's own frame."""
    import mujoco

    m, d = env.sim.model._model, env.sim.data._data
    bid = m.body(body).id
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
    points = []
    for g in range(m.ngeom):
        if m.geom_bodyid[g] != bid or not (m.geom_contype[g] or m.geom_conaffinity[g]):
            continue
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
            mesh = m.geom_dataid[g]
            local = m.mesh_vert[m.mesh_vertadr[mesh]:m.mesh_vertadr[mesh] + m.mesh_vertnum[mesh]]
        else:
            local = m.geom_aabb[g][:3] + corners * m.geom_aabb[g][3:]
        points.append(d.geom_xpos[g] + local @ d.geom_xmat[g].reshape(3, 3).T)
    rot = d.xmat[bid].reshape(3, 3)
    in_body = (np.concatenate(points) - d.xpos[bid]) @ rot
    return in_body.min(axis=0), in_body.max(axis=0)


@pytest.mark.slow
def test_pick_place_object_sizes_on_the_cards_are_the_models() -> None:
    from roboscribe_mcp.models.common import EnvConfig
    from roboscribe_mcp.sim.worker.envs import make_env, reset_with_seed

    env = make_env(EnvConfig(env="PickPlace"))
    try:
        reset_with_seed(env, 0)
        measured, shipped = {}, {}
        for obj in env.objects:
            low, high = _collision_extents(env, obj.root_body)
            measured[obj.name] = [round(float(high[2] - low[2]), 3), round(float(-low[2]), 3),
                                  [round(float(v), 3) for v in high[:2] - low[:2]]]
            card = f"PickPlace{obj.name}"
            shipped[obj.name] = [_geometry(card, f"{obj.name}_height"), _geometry(card, f"{obj.name}_centre_above_bottom"),
                                 _geometry(card, f"{obj.name}_footprint_xy")]
    finally:
        env.close()
    assert measured == shipped


@pytest.mark.slow
@pytest.mark.parametrize("robot", SUPPORTED_ROBOTS)
def test_the_grip_site_frame_is_the_hand_frame_turned_90_degrees(robot: str) -> None:
    # What the constraints and the cards say: site x = -eef y, site y = eef x, same z.
    from roboscribe_mcp.models.common import EnvConfig
    from roboscribe_mcp.sim.worker.envs import make_env, reset_with_seed

    def mat(q):
        x, y, z, w = q
        return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                         [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                         [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])

    env = make_env(EnvConfig(env="Lift", robot=robot))
    try:
        obs = reset_with_seed(env, 0)
    finally:
        env.close()
    site_in_hand = mat(obs["robot0_eef_quat"]).T @ mat(obs["robot0_eef_quat_site"])
    assert np.allclose(site_in_hand, [[0, 1, 0], [-1, 0, 0], [0, 0, 1]], atol=0.02)


@pytest.mark.slow
def test_either_sign_of_the_latch_beyond_the_cards_unlock_angle_lets_the_door_swing() -> None:
    # What the card, the constraints and the pitfalls say: |handle_qpos| past latch_unlock_angle unlatches, either sign.
    from roboscribe_mcp.models.common import EnvConfig
    from roboscribe_mcp.sim.worker.envs import make_env, reset_with_seed

    unlock = _geometry("Door", "latch_unlock_angle")[1]
    env = make_env(EnvConfig(env="Door"))
    try:
        m, d = env.sim.model._model, env.sim.data._data
        latch, hinge = m.joint("Door_latch_joint"), m.joint("Door_hinge")
        substeps = int(round(env.control_timestep / env.model_timestep))
        swung = {}
        for angle in (-unlock - 0.1, -unlock + 0.1, unlock - 0.1, unlock + 0.1):
            reset_with_seed(env, 0)
            for _ in range(10 * substeps):  # 0.5 s: hold the latch at the angle, push the door open with 5 N m
                d.qpos[latch.qposadr[0]], d.qvel[latch.dofadr[0]] = angle, 0.0
                d.qfrc_applied[hinge.dofadr[0]] = 5.0
                env.sim.step()
            swung[round(angle, 2)] = float(d.qpos[hinge.qposadr[0]]) > 0.3
    finally:
        env.close()
    past, short = round(unlock + 0.1, 2), round(unlock - 0.1, 2)
    assert swung == {-past: True, -short: False, short: False, past: True}
