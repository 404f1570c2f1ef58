"""Reference policies for the pick, place and wipe tasks succeed in real simulation, run exactly as the spec runs them."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(importlib.util.find_spec("robosuite") is None, reason="robosuite not installed")

RESOURCES = Path(__file__).resolve().parent.parent / "resources"
SEEDS = (4, 7)


def _load(path: Path):
    spec = importlib.util.spec_from_file_location(f"policy_a_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _steps_to_success(path: Path, seeds=SEEDS) -> dict[int, int | None]:
    """The spec's loop over `seeds` in one env: steps to success per seed (None: not within the horizon)."""
    from roboscribe_mcp.models import EnvConfig
    from roboscribe_mcp.sim import scene
    from roboscribe_mcp.sim.envs import make_env, reset_with_seed

    policy = _load(path)
    env = make_env(EnvConfig(env=policy.ENV, robot=policy.ROBOT, controller=policy.CONTROLLER, horizon=policy.HORIZON))
    try:
        facts = scene.resolve_extra_obs(policy.ENV, getattr(policy, "EXTRA_OBS", []))
        result: dict[int, int | None] = {}
        for seed in seeds:
            obs = reset_with_seed(env, seed)
            policy.reset()
            result[seed] = None
            for t in range(policy.HORIZON):
                obs.update(scene.compute_extra_obs(env, facts))
                obs, _, _, _ = env.step(policy.get_action(obs))
                if env._check_success():
                    result[seed] = t + 1
                    break
        return result
    finally:
        env.close()


def _assert_all_succeed(result: dict[int, int | None]) -> None:
    failed = [seed for seed, steps in result.items() if steps is None]
    assert not failed, f"failed seeds {failed} (steps to success: {result})"


def test_lift_policy_picks_up_the_cube() -> None:
    _assert_all_succeed(_steps_to_success(RESOURCES / "policies" / "lift.py"))


def test_stack_policy_puts_the_red_cube_on_the_green_one() -> None:
    _assert_all_succeed(_steps_to_success(RESOURCES / "policies" / "stack.py"))


def test_can_policy_puts_the_can_in_its_bin_quadrant() -> None:
    _assert_all_succeed(_steps_to_success(RESOURCES / "policies" / "pick_place_can.py"))


def test_milk_policy_puts_the_carton_in_its_bin_quadrant() -> None:
    _assert_all_succeed(_steps_to_success(RESOURCES / "policies" / "pick_place_milk.py"))


def test_bread_policy_puts_the_bread_in_its_bin_quadrant() -> None:
    _assert_all_succeed(_steps_to_success(RESOURCES / "policies" / "pick_place_bread.py"))


def test_cereal_policy_puts_the_box_in_its_bin_quadrant() -> None:
    _assert_all_succeed(_steps_to_success(RESOURCES / "policies" / "pick_place_cereal.py"))


def test_wipe_policy_wipes_every_marker_off_the_table() -> None:
    _assert_all_succeed(_steps_to_success(RESOURCES / "policies" / "wipe.py"))


def test_reach_grasp_lift_template_runs_as_a_working_lift_policy() -> None:
    _assert_all_succeed(_steps_to_success(RESOURCES / "templates" / "reach_grasp_lift.py", seeds=SEEDS[:1]))


def test_place_on_target_template_runs_as_a_working_stack_policy() -> None:
    _assert_all_succeed(_steps_to_success(RESOURCES / "templates" / "place_on_target.py", seeds=SEEDS[:1]))
