"""Measured geometry of the two-arm env cards (resources/envs/TwoArm*.json), read from the live models.

`python -m roboscribe_mcp.sim.two_arm_cards` prints what it measures; with `--write` it replaces each card's
`geometry` and `probes` with the measurement (every other field of the card is left as it is). Object sizes that
robosuite draws at make time (the hammer, the peg radius) are the ones of make seed 0, which every worker uses.
"""

from __future__ import annotations

import argparse
import json
import re
from collections.abc import Callable

import numpy as np

from roboscribe_mcp.models.common import EnvConfig
from roboscribe_mcp.models.env import GeometryFact
from roboscribe_mcp.paths import resources_dir

TWO_ARM_ENVS = ("TwoArmLift", "TwoArmHandover", "TwoArmPegInHole", "TwoArmTransport")
# The two-robot layouts measured for the robot bases (the Panda's; other robots sit at their own offsets).
LAYOUTS = ("opposed", "parallel")
_ROUND = 4


def _fact(name: str, value, unit: str, description: str) -> GeometryFact:
    array = np.round(np.asarray(value, dtype=float), _ROUND)
    return GeometryFact(name=name, value=float(array) if array.ndim == 0 else array.tolist(), unit=unit,
                        description=description)


def _geom_size(env, geom: str) -> np.ndarray:
    return np.array(env.sim.model.geom_size[env.sim.model.geom_name2id(geom)])


def _subtree_mass(env, body: str) -> float:
    model = env.sim.model._model
    return float(model.body_subtreemass[env.sim.model.body_name2id(body)])


def _bases(env_name: str) -> list[GeometryFact]:
    from roboscribe_mcp.sim.worker.envs import make_env, reset_with_seed

    facts = []
    for layout in LAYOUTS:
        env = make_env(EnvConfig(env=env_name, robot="Panda", configuration=layout))
        try:
            reset_with_seed(env, 0)
            for i, robot in enumerate(env.robots):
                pos, rot = robot.composite_controller.get_controller_base_pose("right")
                yaw = np.degrees(np.arctan2(rot[1, 0], rot[0, 0]))
                facts.append(_fact(f"{layout}_robot{i}_base_pos", pos, "m", f"world position of robot{i}'s base (Panda) in "
                                   f"the '{layout}' layout"))
                facts.append(_fact(f"{layout}_robot{i}_base_yaw", yaw, "deg", (
                    f"rotation of robot{i}'s base frame about world z in the '{layout}' layout: its OSC deltas are in "
                    "that frame, so a world-frame delta d is sent as Rz(-yaw) @ d")))
        finally:
            env.close()
    return facts


def _lift(env) -> list[GeometryFact]:
    pot = env.pot
    d = env.sim.data
    centre = d.site_xpos[env.pot_center_id]
    radial = [np.linalg.norm((d.site_xpos[h] - centre)[:2]) for h in (env.handle0_site_id, env.handle1_site_id)]
    return [
        _fact("table_top_z", d.site_xpos[env.table_top_id][2], "m", "world z of the table surface"),
        _fact("pot_half_size", pot.body_half_size, "m", "half extents of the pot's body (x, y, z in the pot frame)"),
        _fact("pot_mass", _subtree_mass(env, pot.root_body), "kg", "mass of the pot with its handles"),
        _fact("handle_site_from_pot_centre", float(np.mean(radial)), "m", (
            "horizontal distance from the pot centre to each handle site (handle0_xpos, handle1_xpos: the middle of "
            "the bar the fingers close on), on opposite sides of the pot")),
        _fact("handle_site_above_pot_centre", float(d.site_xpos[env.handle0_site_id][2] - centre[2]), "m",
              "height of the handle sites above the pot centre (pot_pos)"),
        _fact("handle_bar_radius", pot.handle_radius, "m", "radius of each handle's bar; the fingers close across it"),
        _fact("handle_bar_length", pot.handle_width, "m", "length of each handle's bar (tangent to the pot)"),
        _fact("handle_reach", pot.handle_length, "m", "how far each handle sticks out from the pot's side"),
        _fact("success_lift", 0.10, "m", "the pot's bottom must be this far above the table top (_check_success)"),
    ]


def _handover(env) -> list[GeometryFact]:
    hammer = env.hammer
    d = env.sim.data
    handle = _geom_size(env, "hammer_handle")
    head_from_handle = d.geom_xpos[env.sim.model.geom_name2id("hammer_head")] - d.geom_xpos[env.hammer_handle_geom_id]
    sampler = env.placement_initializer
    return [
        _fact("table_top_z", d.site_xpos[env.table_top_id][2], "m", "world z of the table surface"),
        _fact("handle_half_size", handle, "m", (
            "half extents of the handle box: its cross-section, then half its length along the hammer's axis (the "
            "third column of the hammer_quat rotation, pointing toward the head)")),
        _fact("handle_length", hammer.handle_length, "m", "length of the handle (drawn once per make; make seed 0)"),
        _fact("head_half_size", _geom_size(env, "hammer_head"), "m", "half extents of the head box"),
        _fact("head_from_handle_centre", float(np.linalg.norm(head_from_handle)), "m",
              "distance from the handle's middle (hammer_pos, handle_xpos) to the head's centre along the axis"),
        _fact("hammer_mass", _subtree_mass(env, hammer.root_body), "kg", "mass of the hammer (the head is denser)"),
        _fact("start_x_range", np.add(sampler.x_range, sampler.reference_pos[0]), "m",
              "world x range of the hammer's start; it lies flat on the table at a random yaw"),
        _fact("start_y_range", np.add(sampler.y_range, sampler.reference_pos[1]), "m",
              "world y range of the hammer's start (robot0's half of the table)"),
        _fact("success_height", env.height_threshold, "m", (
            "hammer height above the table needed for success: handle z - top offset - (handle_length/2 + 2 * head "
            "half size) * sin(hammer tilt)")),
    ]


def _peg(env) -> list[GeometryFact]:
    peg = _geom_size(env, env.peg.contact_geoms[0])
    return [
        _fact("peg_radius", peg[0], "m", "radius of the peg (drawn once per make from 0.015-0.03; make seed 0)"),
        _fact("peg_half_length", peg[1], "m", "half the peg's length; the peg is fixed to robot0's hand"),
        *[fact for g in env.hole.contact_geoms for fact in (
            _fact(f"{g}_half_size", _geom_size(env, g), "m", (
                f"half extents of {g}, one of the four boxes of the plate fixed to robot1's hand; the hole is the gap "
                "they leave")),
            _fact(f"{g}_pos_in_plate", env.sim.model.geom_pos[env.sim.model.geom_name2id(g)], "m",
                  f"centre of {g} in the plate's frame (hole_pos, hole_quat)"))],
        _fact("hole_centre_in_hole_frame", [0.1, 0.0, 0.0], "m", (
            "the hole's centre in the frame of hole_pos/hole_quat, as _compute_orientation takes it")),
        _fact("success_d", 0.06, "m", "the peg's axis must pass within this of the hole's centre"),
        _fact("success_t", [-0.12, 0.14], "m", "range of the peg's position along its axis relative to the hole's centre"),
        _fact("success_cos", 0.95, "", "|cos| of the angle between the peg's axis and the hole's normal must exceed this"),
    ]


def _transport(env) -> list[GeometryFact]:
    t = env.transport
    return [
        *[_fact(f"table{i}_top_centre", offset, "m", f"world centre of the top of table {i} (robot{i}'s side)")
          for i, offset in enumerate(env.table_offsets)],
        _fact("each_table_size", env.table_full_size, "m", "size of each of the two tables"),
        _fact("transport_bin_size", env.bin_size, "m", "outer size of each of the bins"),
        _fact("target_bin_pos", t.target_bin_pos, "m", (
            "world position of the bin the payload goes into, after reset with seed 0 (the target_bin_pos observation "
            "gives it every step)")),
        _fact("trash_bin_pos", t.trash_bin_pos, "m", (
            "world position of the trash bin after reset with seed 0 (the trash_bin_pos observation gives it every step)")),
        _fact("payload_mass", _subtree_mass(env, t.payload.root_body), "kg", "mass of the payload (a hammer)"),
        _fact("trash_half_size", _geom_size(env, t.trash.contact_geoms[0]), "m",
              "half extents of the trash cube"),
    ]


_MEASURE: dict[str, Callable[[object], list[GeometryFact]]] = {
    "TwoArmLift": _lift,
    "TwoArmHandover": _handover,
    "TwoArmPegInHole": _peg,
    "TwoArmTransport": _transport,
}


def measure(env_name: str) -> list[GeometryFact]:
    """The geometry facts of `env_name`: its objects in the default layout, then the robot bases per layout."""
    from roboscribe_mcp.sim.worker.envs import make_env, reset_with_seed

    env = make_env(EnvConfig(env=env_name, robot="Panda", configuration="opposed"))
    try:
        reset_with_seed(env, 0)
        facts = _MEASURE[env_name](env)
    finally:
        env.close()
    return facts + _bases(env_name)


def write(env_name: str, facts: list[GeometryFact]) -> None:
    """Replace the card's geometry and probes (the probe names scene.py records for it)."""
    from roboscribe_mcp.sim import scene

    path = resources_dir() / "envs" / f"{env_name}.json"
    card = json.loads(path.read_text(encoding="utf-8"))
    card["geometry"] = [f.model_dump() for f in facts]
    card["probes"] = [p.name for p in scene.probes(env_name)]
    text = json.dumps(card, indent=2, ensure_ascii=False)
    # Lists of numbers on one line, as the other cards have them.
    text = re.sub(r"\[\s+([-0-9.e,\s]+?)\s+\]", lambda m: "[" + ", ".join(x.strip() for x in m.group(1).split(",")) + "]", text)
    path.write_text(text + "\n", encoding="utf-8")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", action="store_true", help="update the cards in resources/envs/")
    args = parser.parse_args()
    for env_name in TWO_ARM_ENVS:
        facts = measure(env_name)
        for f in facts:
            print(f"{env_name}: {f.name} = {f.value} {f.unit}")
        if args.write:
            write(env_name, facts)


if __name__ == "__main__":
    main()
