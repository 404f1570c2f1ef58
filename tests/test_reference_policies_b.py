"""Reference policies for the geometry-heavy tasks succeed in real simulation, run exactly as the spec runs them."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(importlib.util.find_spec("robosuite") is None, reason="robosuite not installed")

RESOURCES = Path(__file__).resolve().parent.parent / "resources"
SEEDS = (3, 17)


def load_policy(path: Path):
    spec = importlib.util.spec_from_file_location(f"policy_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def steps_to_success(path: Path, seeds=SEEDS) -> dict[int, int | None]:
    """Run the policy file over `seeds` in one env, the spec's loop; steps to success per seed (None: failed)."""
    from roboscribe_mcp.models import EnvConfig
    from roboscribe_mcp.sim import scene
    from roboscribe_mcp.sim.envs import make_env, reset_with_seed

    policy = load_policy(path)
    env = make_env(EnvConfig(env=policy.ENV, robot=policy.ROBOT, controller=policy.CONTROLLER, horizon=policy.HORIZON))
    try:
        facts = scene.resolve_extra_obs(policy.ENV, getattr(policy, "EXTRA_OBS", []))
        result = {}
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


def assert_all_succeed(result: dict[int, int | None]) -> None:
    failed = [seed for seed, steps in result.items() if steps is None]
    assert not failed, f"failed seeds {failed} (steps to success: {result})"


def test_square_nut_policy_puts_the_square_nut_on_its_peg() -> None:
    assert_all_succeed(steps_to_success(RESOURCES / "policies" / "nut_assembly_square.py"))


def test_door_policy_turns_the_latch_and_pulls_the_door_open() -> None:
    assert_all_succeed(steps_to_success(RESOURCES / "policies" / "door.py"))


def test_round_nut_policy_puts_the_round_nut_on_its_peg() -> None:
    assert_all_succeed(steps_to_success(RESOURCES / "policies" / "nut_assembly_round.py"))


def test_nut_assembly_policy_puts_both_nuts_on_their_pegs() -> None:
    assert_all_succeed(steps_to_success(RESOURCES / "policies" / "nut_assembly.py"))


def test_nut_on_peg_template_runs_as_a_working_square_nut_policy() -> None:
    assert_all_succeed(steps_to_success(RESOURCES / "templates" / "nut_on_peg.py", seeds=SEEDS[:1]))


def test_door_latch_pull_template_runs_as_a_working_door_policy() -> None:
    assert_all_succeed(steps_to_success(RESOURCES / "templates" / "door_latch_pull.py", seeds=SEEDS[:1]))
