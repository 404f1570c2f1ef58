"""The env registry: cards, name resolution, detect_env, and cards checked against live envs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from roboscribe_mcp.models.common import EnvConfig
from roboscribe_mcp.models.env import EnvCard
from roboscribe_mcp.paths import resources_dir
from roboscribe_mcp.sim import scene
from roboscribe_mcp.sim.registry import UnknownEnv, detect_env, get_card, list_envs, resolve_env

CARD_FILES = sorted((resources_dir() / "envs").glob("*.json"))
NAMES = [path.stem for path in CARD_FILES]
EXPECTED = {
    "Lift", "Stack", "PickPlace", "PickPlaceCan", "PickPlaceMilk", "PickPlaceBread", "PickPlaceCereal",
    "NutAssembly", "NutAssemblySquare", "NutAssemblyRound", "Door", "Wipe", "ToolHang",
    "TwoArmLift", "TwoArmPegInHole", "TwoArmHandover", "TwoArmTransport",
}
# Made for real below; kept to a few because each make costs about a second.
LIVE = ["Lift", "Door", "NutAssemblySquare", "Wipe"]


def test_every_listed_task_has_a_card():
    assert set(NAMES) == EXPECTED


@pytest.mark.parametrize("path", CARD_FILES, ids=NAMES)
def test_card_parses_and_is_named_after_its_file(path):
    card = EnvCard.model_validate_json(path.read_text(encoding="utf-8"))
    assert card.name == path.stem
    assert card.keywords and card.objects and card.success and card.obs_keys


@pytest.mark.parametrize("name", NAMES)
def test_card_scalar_flags_agree_with_shapes(name):
    for spec in get_card(name).obs_keys:
        assert spec.scalar == (spec.shape == []), spec.key


@pytest.mark.parametrize("name", NAMES)
def test_card_trace_objects_name_keys_the_card_describes(name):
    card = get_card(name)
    keys = {spec.key for spec in card.obs_keys}
    for obj in card.trace_objects:
        assert obj.pos_key in keys
        assert obj.quat_key is None or obj.quat_key in keys


@pytest.mark.parametrize("name", NAMES)
def test_card_probes_are_the_ones_the_worker_records(name):
    assert get_card(name).probes == [p.name for p in scene.probes(name)]


@pytest.mark.parametrize("name", NAMES)
def test_card_scene_facts_are_offered_by_the_worker(name):
    offered = {f.name for f in scene.scene_facts(name)}
    assert set(get_card(name).scene_facts) <= offered


def test_list_envs_marks_the_two_arm_tasks():
    two_arm = {e.name for e in list_envs() if e.two_arm}
    assert two_arm == {"TwoArmLift", "TwoArmPegInHole", "TwoArmHandover", "TwoArmTransport"}
    assert [e.two_arm for e in list_envs()] == sorted(e.two_arm for e in list_envs())


def test_resolve_env_ignores_case_spaces_and_punctuation():
    assert resolve_env("lift") == "Lift"
    assert resolve_env("pick place can") == "PickPlaceCan"
    assert resolve_env("nut-assembly-square") == "NutAssemblySquare"


def test_unknown_env_error_names_the_closest_env():
    with pytest.raises(UnknownEnv) as info:
        resolve_env("Lfit")
    assert str(info.value) == "unknown env 'Lfit'; did you mean 'Lift'? Call list_envs for all."
    assert info.value.describe("cli") == "unknown env 'Lfit'; did you mean 'Lift'? Run `roboscribe-mcp envs` for all."


def test_unknown_env_error_without_a_close_match_still_points_to_list_envs():
    with pytest.raises(UnknownEnv, match=r"^unknown env 'qqqq'\. Call list_envs for all\.$"):
        get_card("qqqq")


@pytest.mark.parametrize(
    ("description", "expected"),
    [
        ("open the door", "Door"),
        ("put the can in the bin", "PickPlaceCan"),
        ("place the square nut on its peg", "NutAssemblySquare"),
        ("stack the red cube on the green cube", "Stack"),
        ("pick up the cube", "Lift"),
        ("lift the block", "Lift"),
        ("wipe the table", "Wipe"),
        ("hang the tool", "ToolHang"),
        ("put the milk carton in the bin", "PickPlaceMilk"),
        ("fit the round nut onto the peg", "NutAssemblyRound"),
        ("put both nuts on their pegs", "NutAssembly"),
        ("two robots lift the pot", "TwoArmLift"),
        ("sort all the groceries into the bins", "PickPlace"),
        ("hand the hammer to the other arm", "TwoArmHandover"),
    ],
)
def test_detect_env_ranks_the_intended_env_first(description, expected):
    ranked = detect_env(description)
    assert ranked[0].name == expected, [(c.name, c.score) for c in ranked]
    assert ranked[0].reasons


def test_detect_env_returns_at_most_top_k_in_score_order():
    ranked = detect_env("put the can in the bin", top_k=2)
    assert len(ranked) == 2
    assert ranked[0].score >= ranked[1].score


def test_detect_env_returns_nothing_for_an_unrelated_request():
    assert detect_env("write a haiku about autumn") == []


@pytest.fixture(scope="module")
def live():
    """Envs made on demand and kept for the module, since each make costs about a second."""
    from roboscribe_mcp.sim.worker.envs import make_env, reset_with_seed

    made = {}

    def get(name):
        if name not in made:
            env = make_env(EnvConfig(env=name))
            made[name] = (env, reset_with_seed(env, 0))
        return made[name]

    yield get
    for env, _ in made.values():
        env.close()


@pytest.mark.parametrize("name", LIVE)
def test_card_obs_keys_exist_in_the_live_env_with_their_shapes(live, name):
    _, obs = live(name)
    for spec in get_card(name).obs_keys:
        assert spec.key in obs, spec.key
        assert list(np.shape(obs[spec.key])) == spec.shape, spec.key


@pytest.mark.parametrize("name", LIVE)
def test_probes_and_scene_facts_compute_finite_values_on_the_live_env(live, name):
    env, _ = live(name)
    for probe in scene.probes(name):
        value = probe.compute(env)
        assert isinstance(value, float) and math.isfinite(value), probe.name
    for fact in scene.scene_facts(name):
        assert np.all(np.isfinite(fact.compute(env))), fact.name


def test_card_nut_handle_offset_rotated_by_yaw_lands_on_the_handle(live):
    env, obs = live("NutAssemblySquare")
    offset = next(g.value for g in get_card("NutAssemblySquare").geometry if g.name == "SquareNut_handle_offset")
    x, y, z, w = obs["SquareNut_quat"]
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    rot = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
    handle = scene.compute_extra_obs(env, scene.resolve_extra_obs("NutAssemblySquare", ["SquareNut_handle_pos"]))
    assert np.allclose(obs["SquareNut_pos"] + rot @ np.array(offset), handle["SquareNut_handle_pos"], atol=1e-3)


def test_door_card_hinge_keys_are_zero_dimensional(live):
    _, obs = live("Door")
    assert np.ndim(obs["hinge_qpos"]) == 0 and np.ndim(obs["handle_qpos"]) == 0
    specs = {s.key: s for s in get_card("Door").obs_keys}
    assert specs["hinge_qpos"].scalar and specs["handle_qpos"].scalar


def test_every_card_lists_exactly_the_scene_facts_and_probes_the_worker_provides():
    from roboscribe_mcp.sim import scene
    from roboscribe_mcp.sim.registry import get_card, list_envs

    for summary in list_envs():
        card = get_card(summary.name)
        # Besides its own, every env offers the robot's facts (the constraints describe them once for all envs).
        offered = [f.name for f in scene.scene_facts(card.name)]
        assert offered[len(offered) - len(scene.ROBOT_FACTS):] == [f.name for f in scene.ROBOT_FACTS], card.name
        assert card.scene_facts == offered[: len(offered) - len(scene.ROBOT_FACTS)], card.name
        assert card.probes == [p.name for p in scene.probes(card.name)], card.name


def _geometry(card: str) -> dict:
    return {g.name: g.value for g in get_card(card).geometry}


def test_tool_hang_card_cavity_hook_and_hole_figures_match_the_live_model(live):
    env, _ = live("ToolHang")
    m, d = env.sim.model, env.sim.data
    geo = _geometry("ToolHang")
    facts = scene.compute_extra_obs(env, scene.scene_facts("ToolHang"))
    assert np.allclose(facts["stand_cavity_pos"], geo["stand_cavity_pos"], atol=1e-3)
    assert np.allclose(facts["stand_cavity_pos"] - facts["stand_mount_pos"], [0.0, 0.045, 0.0], atol=1e-4)
    walls = [m.geom_name2id(f"stand_wall{i}") for i in range(4)]
    spacing = d.geom_xpos[walls[2]][1] - d.geom_xpos[walls[0]][1]
    thickness = 2 * m.geom_size[walls[0]][0]
    assert math.isclose(spacing - thickness, geo["stand_cavity_opening"], abs_tol=2e-4)
    assert math.isclose(spacing + thickness, geo["stand_mount_width"], abs_tol=2e-4)
    nub = m.geom_name2id("frame_hook_frame")
    assert math.isclose(2 * m.geom_size[nub][2], geo["hook_nub_height"], abs_tol=2e-4)
    hole = d.site_xpos[m.site_name2id("tool_hole1_center")]
    flats = []
    for i in range(8):
        g = m.geom_name2id(f"tool_hole1_hc_{i}")
        radial = d.geom_xpos[g] - hole
        radial /= np.linalg.norm(radial)
        flats.append(np.linalg.norm(d.geom_xpos[g] - hole) - np.abs(d.geom_xmat[g].reshape(3, 3).T @ radial) @ m.geom_size[g])
    assert math.isclose(2 * min(flats), geo["tool_hole_across_flats"], abs_tol=2e-4)
    lo, hi = env.sim.model.jnt_range[m.joint_name2id("robot0_joint6")]
    pitfall = next(p for p in get_card("ToolHang", "Panda").pitfalls if "joint 6" in p)
    assert f"[{lo:.4f}, {hi:.4f}]" in pitfall


def test_four_object_pick_place_offers_bin1_pos_at_the_source_bin(live):
    env, _ = live("PickPlace")
    facts = scene.compute_extra_obs(env, scene.resolve_extra_obs("PickPlace", ["bin1_pos"]))
    assert np.allclose(facts["bin1_pos"], _geometry("PickPlace")["bin1_pos"], atol=1e-3)


def test_pick_place_cards_place_bin2s_dividers_where_the_live_model_has_them(live):
    """An agent's bread came to rest on a divider the card did not mention (trial 3): the figures are the model's."""
    env, _ = live("PickPlaceCan")
    m, d = env.sim.model._model, env.sim.data._data
    bin2 = m.body("bin2").id
    # The dividers are bin2's collision boxes that stand inside its walls, one thin in x and one thin in y.
    boxes = [g for g in range(m.ngeom) if m.geom_bodyid[g] == bin2 and m.geom_contype[g] and m.geom_size[g][2] > 0.03]
    half = np.asarray(env.bin_size[:2]) / 2
    inner = [g for g in boxes if np.all(np.abs(d.geom_xpos[g][:2] - d.xpos[bin2][:2]) < half - 0.05)]
    across_x = [g for g in inner if m.geom_size[g][0] < m.geom_size[g][1]]  # thin in x: runs along y
    across_y = [g for g in inner if m.geom_size[g][1] < m.geom_size[g][0]]
    assert len(across_x) == len(across_y) == 1
    for name in ("PickPlace", "PickPlaceBread", "PickPlaceCan", "PickPlaceCereal", "PickPlaceMilk"):
        geo = _geometry(name)
        assert np.allclose(geo["bin2_dividers_xy"], [d.geom_xpos[across_x[0]][0], d.geom_xpos[across_y[0]][1]], atol=1e-3)
        assert math.isclose(geo["bin_divider_thickness"], 2 * m.geom_size[across_x[0]][0], abs_tol=1e-4)
        assert math.isclose(geo["bin_wall_top_z"], d.geom_xpos[across_x[0]][2] + m.geom_size[across_x[0]][2], abs_tol=1e-3)


def test_a_served_card_says_which_robot_it_is_worded_for_and_where_to_get_another():
    assert get_card("PickPlaceCereal", "UR5e").worded_for.startswith("UR5e (its gripper's keys")
    assert "roboscribe://envs/PickPlaceCereal/<robot>" in get_card("PickPlaceCereal").worded_for
    # A two-arm task's card is worded for that robot on each of its arms.
    assert get_card("TwoArmLift", "Kinova3").worded_for.startswith("Kinova3 on each arm (")
