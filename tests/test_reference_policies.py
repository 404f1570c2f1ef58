"""Every shipped reference policy and template succeeds on a few fixed seeds, through the engine as a user runs it."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from roboscribe_mcp.models import EnvConfig
from roboscribe_mcp.models.eval import EvalRequest
from roboscribe_mcp.paths import resources_dir
from roboscribe_mcp.sim.engine import Engine
from roboscribe_mcp.sim.policy_files import load_policy_file, policy_constants
from roboscribe_mcp.sim.registry import get_card

# Measured 50/50 on seeds 0-49 for every policy (PickPlaceBread: all but seed 6), so any two of those will do.
SEEDS = [3, 7]
FILES = sorted((resources_dir() / "policies").glob("*.py")) + sorted((resources_dir() / "templates").glob("*.py"))


@pytest.fixture(scope="module")
def engine(tmp_path_factory):
    with Engine(workers=2, runs_dir=tmp_path_factory.mktemp("runs")) as eng:
        yield eng


def test_every_env_with_a_card_and_a_reference_policy_is_covered():
    stems = {p.stem for p in FILES}
    for required in ("lift", "stack", "pick_place_can", "pick_place_milk", "pick_place_bread", "pick_place_cereal",
                     "nut_assembly_square", "nut_assembly_round", "nut_assembly", "door", "wipe", "pick_place",
                     "two_arm_lift", "two_arm_handover", "tool_hang"):
        assert required in stems


@pytest.mark.slow
@pytest.mark.parametrize("path", FILES, ids=lambda p: f"{p.parent.name}/{p.stem}")
def test_shipped_policy_states_its_measured_success_and_succeeds_on_fixed_seeds(engine, path):
    consts = policy_constants(path.read_text(encoding="utf-8"))
    card = get_card(str(consts["ENV"]))
    if path.parent.name == "policies":
        assert "Measured:" in (ast.get_docstring(ast.parse(path.read_text(encoding="utf-8"))) or "")
    seeds = SEEDS if path.parent.name == "policies" else SEEDS[:1]
    cfg = EnvConfig(env=card.name, robot=str(consts.get("ROBOT", "Panda")), controller=str(consts.get("CONTROLLER", "OSC_POSE")),
                    horizon=int(consts.get("HORIZON", card.default_horizon)), configuration=consts.get("CONFIGURATION"))
    report = engine.evaluate(load_policy_file(path), EvalRequest(config=cfg, seeds=seeds, episodes=len(seeds)))
    assert report.succeeded == len(seeds), report.diagnosis
    if "EXTRA_OBS" in consts:  # a literal list; templates may build theirs from named tunables
        assert report.extra_obs == list(consts["EXTRA_OBS"])
    assert set(report.extra_obs) <= set(card.scene_facts)
    assert all(e.phases and e.phases[0].name != "-" for e in report.episodes), "reference policies name their phases"


@pytest.mark.parametrize("path", FILES, ids=lambda p: f"{p.parent.name}/{p.stem}")
def test_no_arm_action_is_bounded_by_the_gripper_command(path):
    """The arm's action is clipped to [-1, 1]. Bounded by `_holding()` (the gripper command, which counts its easing
    steps each call), an arm whose fingers are eased to -1 or 0 could never step in +x, +y or +z (the Jaco stuck in
    reach in two templates)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for function in (n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef) and n.name == "action"):
        calls = [c for c in ast.walk(function) if isinstance(c, ast.Call) and isinstance(c.func, ast.Name)
                 and c.func.id == "_holding"]
        assert not calls, f"{path.name}: action() calls _holding() at line {calls[0].lineno}"
