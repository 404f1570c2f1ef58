"""The worker's fast step reproduces robosuite's step bit for bit: physics, actuator commands, observations, rewards."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

from roboscribe_mcp.models import EnvConfig  # noqa: E402
from roboscribe_mcp.models.common import SUPPORTED_ROBOTS  # noqa: E402
from roboscribe_mcp.sim.worker.envs import make_env  # noqa: E402
from roboscribe_mcp.sim.worker.fast_step import accelerate, compare_with_robosuite  # noqa: E402


def test_fast_step_matches_robosuite_on_a_short_panda_lift():
    assert compare_with_robosuite(EnvConfig(env="Lift", robot="Panda"), steps=60).worst == 0.0


@pytest.mark.slow
@pytest.mark.parametrize("robot", SUPPORTED_ROBOTS)
def test_fast_step_matches_robosuite_over_500_steps_for_every_robot(robot):
    assert compare_with_robosuite(EnvConfig(env="Lift", robot=robot), steps=500, seeds=(3,)).worst == 0.0


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["OSC_POSITION", "IK_POSE", "JOINT_POSITION", "JOINT_TORQUE"])
def test_fast_step_matches_robosuite_for_every_arm_controller(controller):
    assert compare_with_robosuite(EnvConfig(env="Lift", robot="Sawyer", controller=controller), steps=150).worst == 0.0


@pytest.mark.slow
@pytest.mark.parametrize("cfg", [
    EnvConfig(env="Door", robot="Jaco"),
    EnvConfig(env="NutAssemblySquare", robot="UR5e"),
    EnvConfig(env="TwoArmLift", robot="Baxter", configuration="single-robot"),
    EnvConfig(env="TwoArmHandover", robot="Kinova3", configuration="opposed"),
    # Reset hard every time (a new sim, new robots and controllers): the fast step must follow them.
    EnvConfig(env="Wipe", robot="Panda"),
], ids=lambda cfg: f"{cfg.env}-{cfg.robot}")
def test_fast_step_matches_robosuite_across_envs(cfg):
    assert compare_with_robosuite(cfg, steps=120, seeds=(0, 1)).worst == 0.0


def test_fast_step_is_left_off_when_asked_and_where_it_was_not_proven(monkeypatch):
    env = make_env(EnvConfig(env="Lift", robot="Panda"))
    try:
        monkeypatch.setenv("ROBOSCRIBE_FAST_STEP", "0")
        assert not accelerate(env)
        monkeypatch.delenv("ROBOSCRIBE_FAST_STEP")
        env.lite_physics = False
        assert not accelerate(env)
        assert "step" not in vars(env)
    finally:
        env.close()


def test_a_worker_steps_its_envs_with_the_fast_step():
    from roboscribe_mcp.sim.worker.process import PipeFlag, Worker

    read_fd, write_fd = os.pipe()
    worker = Worker(PipeFlag(read_fd))
    try:
        env = worker.env_for(EnvConfig(env="Lift", robot="Panda"))
        assert "step" in vars(env)
        assert env.step.__func__.__module__ == "roboscribe_mcp.sim.worker.fast_step"
    finally:
        worker.end_eval(None)
        worker.close_spare()
        for env in worker.envs.values():
            env.close()
        os.close(read_fd)
        os.close(write_fd)
