"""with_scene_facts: a policy that reads scene facts runs in a plain robosuite loop and scores what the engine scored."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

import roboscribe_mcp
from roboscribe_mcp.errors import UnknownSceneFact
from roboscribe_mcp.sim.engine import Engine
from roboscribe_mcp.sim.policy_files import load_policy_file
from roboscribe_mcp.sim.requests import build_request, env_config
from roboscribe_mcp.sim.worker.envs import make_env, reset_with_seed

DOOR = Path(__file__).parents[1] / "resources" / "policies" / "door.py"
SEEDS = [0, 1, 2]
HORIZON = 180


def _module(path: Path):
    spec = importlib.util.spec_from_file_location("door_policy", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _plain_loop(policy, env, seed: int, horizon: int) -> int | None:
    """The loop a user writes: reset, ask the policy, step; the step it first succeeded at, or None."""
    obs = reset_with_seed(env, seed)
    policy.reset()
    low, high = env.action_spec
    for t in range(horizon):
        obs, _, _, _ = env.step(np.clip(policy.get_action(obs), low, high))
        if env._check_success():
            return t + 1
    return None


@pytest.mark.slow
def test_a_door_policy_reading_scene_facts_scores_in_a_plain_robosuite_loop_what_the_engine_scored():
    request = build_request("Door", horizon=HORIZON, seeds=SEEDS)
    with Engine(workers=1) as engine:
        report = engine.evaluate(load_policy_file(DOOR), request)
    assert report.extra_obs == ["door_hinge_pos", "door_hinge_axis", "door_latch_axis", "door_latch_pos"]
    env = roboscribe_mcp.with_scene_facts(make_env(env_config("Door", horizon=HORIZON)), _module(DOOR))
    plain = [_plain_loop(_module(DOOR), env, seed, HORIZON) for seed in SEEDS]
    assert plain == [e.steps_to_success for e in report.episodes]
    assert report.succeeded >= 2


def test_without_the_wrapper_the_facts_are_missing_and_with_it_every_observation_has_them():
    env = make_env(env_config("Door", horizon=5))
    assert "door_latch_pos" not in reset_with_seed(env, 0)
    wrapped = roboscribe_mcp.with_scene_facts(env, ["door_latch_pos"])
    obs = reset_with_seed(wrapped, 0)
    assert obs["door_latch_pos"].shape == (3,)
    obs, _, _, _ = wrapped.step(np.zeros(wrapped.action_spec[0].size))
    assert np.allclose(obs["door_latch_pos"], env.sim.data.xanchor[env.sim.model.joint_name2id("Door_latch_joint")])


def test_asking_for_a_fact_the_env_does_not_have_names_the_ones_it_has():
    env = make_env(env_config("Lift", horizon=5))
    with pytest.raises(UnknownSceneFact, match="EXTRA_OBS asks for 'peg1_pos', which Lift does not provide; available: robot0_eef_jacobian"):
        roboscribe_mcp.with_scene_facts(env, ["peg1_pos"])


def test_the_eef_jacobian_fact_predicts_how_the_grip_site_moves_for_a_small_joint_change():
    import mujoco

    from roboscribe_mcp.models.common import EnvConfig
    from roboscribe_mcp.sim import scene

    env = make_env(EnvConfig(env="Lift", robot="Jaco", controller="JOINT_POSITION"))
    try:
        reset_with_seed(env, 0)
        (fact,) = scene.resolve_extra_obs("Lift", ["robot0_eef_jacobian"])
        robot = env.robots[0]
        jacobian = np.reshape(fact.compute(env), (6, -1))
        assert jacobian.shape == (6, len(robot.robot_joints))
        model, data = env.sim.model._model, env.sim.data._data
        site = robot.eef_site_id["right"]
        before = data.site_xpos[site].copy()
        dq = np.linspace(-1e-4, 1e-4, jacobian.shape[1])
        data.qpos[robot._ref_joint_pos_indexes] += dq
        mujoco.mj_forward(model, data)
        moved = data.site_xpos[site] - before
        assert np.abs(moved - jacobian[:3] @ dq).max() < 1e-7 < np.abs(moved).max()
    finally:
        env.close()
