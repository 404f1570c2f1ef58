"""Introspection: run on a simulation worker, cached on disk, errors that say what to do next."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import roboscribe_mcp
from roboscribe_mcp.sim.robot_cards import load_robot_card
from roboscribe_mcp.errors import ConfigError, IntrospectionError, UnknownEnv
from roboscribe_mcp.models.common import EnvConfig
from roboscribe_mcp.sim import introspect as introspect_module
from roboscribe_mcp.sim.introspect import cache_key, introspect
from roboscribe_mcp.sim.pool import WorkerPool
from roboscribe_mcp.sim.registry import get_card
from roboscribe_mcp.sim.sandbox.handle import SandboxLimits

REPO = Path(roboscribe_mcp.__file__).resolve().parent.parent
# A fresh interpreter, so "mujoco was never imported" means something (pytest may have imported it).
FIRST_CALL = (
    "import json, sys\n"
    "from roboscribe_mcp.sim.introspect import introspect\n"
    "introspect('Lift')\n"
    "print(json.dumps({'mujoco': 'mujoco' in sys.modules, 'robosuite': 'robosuite' in sys.modules}))\n"
)


def _no_spawn(*args, **kwargs):
    raise AssertionError("introspect asked a simulation worker")


@pytest.fixture(scope="module")
def lift_cache(tmp_path_factory) -> tuple[Path, dict]:
    """A cache dir holding a Lift introspection made by a fresh process, and what that process imported."""
    root = tmp_path_factory.mktemp("cache")
    env = {**os.environ, "ROBOSCRIBE_CACHE_DIR": str(root), "PYTHONPATH": str(REPO)}
    done = subprocess.run([sys.executable, "-c", FIRST_CALL], env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    return root, json.loads(done.stdout.strip().splitlines()[-1])


@pytest.fixture
def lift(lift_cache, monkeypatch):
    root, _ = lift_cache
    monkeypatch.setenv("ROBOSCRIBE_CACHE_DIR", str(root))
    monkeypatch.setattr(introspect_module, "run_on_worker", _no_spawn)
    return introspect("Lift")


@pytest.fixture
def cache(tmp_path, monkeypatch) -> Path:
    monkeypatch.setenv("ROBOSCRIBE_CACHE_DIR", str(tmp_path))
    return tmp_path


def test_the_caller_never_imports_mujoco(lift_cache):
    _, imported = lift_cache
    assert imported == {"mujoco": False, "robosuite": False}


def test_second_call_is_served_from_the_cache_without_spawning(lift_cache, lift):
    root, _ = lift_cache
    files = list((root / "introspect").glob("Lift-Panda-OSC_POSE-*.json"))
    assert len(files) == 1
    assert lift.env == "Lift" and lift.horizon == get_card("Lift").default_horizon


def test_lift_introspection_reports_cube_pos_with_shape_3(lift):
    obs = {o.key: o for o in lift.observations}
    assert obs["cube_pos"].shape == [3]
    assert not obs["cube_pos"].scalar
    assert len(obs["cube_pos"].sample) == 3
    assert obs["cube_pos"].meaning  # merged from the env card


def test_lift_introspection_gives_the_cube_where_it_rests_as_well_as_where_reset_placed_it(lift):
    from roboscribe_mcp.server import text

    obs = {o.key: o for o in lift.observations}
    assert obs["cube_pos"].sample[2] == pytest.approx(0.830, abs=0.002)
    assert obs["cube_pos"].sample_at_rest[2] == pytest.approx(0.820, abs=0.002)
    assert obs["robot0_eef_pos"].sample_at_rest is None
    height = {p.name: p for p in lift.probes}["cube_height"]
    assert height.value == pytest.approx(0.030, abs=0.002) and height.at_rest == pytest.approx(0.020, abs=0.002)
    line = next(x for x in text.introspection(lift).splitlines() if x.startswith("At rest"))
    assert "cube_height 0.03" in line and "-> 0.02 m" in line


def test_lift_action_has_seven_components_with_their_meanings(lift):
    action = lift.action
    assert action.dim == 7 and len(action.components) == 7
    assert [c.name for c in action.components] == ["dx", "dy", "dz", "dax", "day", "daz", "gripper"]
    assert action.low == [-1.0] * 7 and action.high == [1.0] * 7
    dx = action.components[0].meaning
    assert "0.05" in dx and "base frame" in dx
    assert "0.5" in action.components[3].meaning
    assert action.components[6].meaning.startswith("The gripper action is -1 open, +1 close for the PandaGripper; only its sign counts")
    assert "0 holds the command where it stands" in action.components[6].meaning
    assert "A close on nothing takes 13 steps" in action.components[6].meaning


def test_lift_introspection_includes_the_success_source(lift):
    source = {s.name: s for s in lift.source}
    assert "def _check_success" in source["_check_success"].source
    assert "def reward" in source["reward"].source
    assert source["_check_success"].defined_in.endswith("lift.Lift")


def test_lift_introspection_names_robot_gripper_and_probes(lift):
    assert lift.robots[0].name == "Panda"
    assert lift.robots[0].grippers == {"right": "PandaGripper"}
    assert {p.name for p in lift.probes} == {"cube_height", "cube_grasped", "gripper_to_cube"}
    assert lift.geometry == get_card("Lift").geometry


@pytest.mark.slow
def test_door_introspection_flags_hinge_qpos_as_scalar(cache):
    result = introspect("door")
    obs = {o.key: o for o in result.observations}
    assert obs["hinge_qpos"].shape == [] and obs["hinge_qpos"].scalar
    assert obs["handle_qpos"].scalar
    assert isinstance(obs["hinge_qpos"].sample, float)
    facts = {f.name for f in result.scene_facts}
    assert {"door_hinge_pos", "door_hinge_axis"} <= facts


def test_unknown_env_raises_before_spawning(cache, monkeypatch):
    monkeypatch.setattr(introspect_module, "run_on_worker", _no_spawn)
    with pytest.raises(UnknownEnv, match="did you mean 'Lift'"):
        introspect("Lfit")


def test_bad_robot_or_controller_raises_config_error_before_spawning(cache, monkeypatch):
    monkeypatch.setattr(introspect_module, "run_on_worker", _no_spawn)
    with pytest.raises(ConfigError, match="unsupported robot 'Bender'"):
        introspect("Lift", robot="Bender")
    with pytest.raises(ConfigError, match="unsupported controller 'OSC'"):
        introspect("Lift", controller="OSC")


def test_a_crash_on_the_worker_becomes_an_introspection_error_with_its_message():
    # A config the worker rejects before building an env, so the crash costs only a worker start.
    bad = {**EnvConfig(env="Lift").model_dump(), "horizon": 0}
    with WorkerPool(1, SandboxLimits()) as pool, pytest.raises(IntrospectionError, match="horizon"):
        introspect_module.run_on_worker(pool, bad, two_arm=False)


def test_cache_key_depends_on_horizon_and_controller():
    card = get_card("Lift")
    base = cache_key(EnvConfig(env="Lift", horizon=300), card)
    assert base == cache_key(EnvConfig(env="Lift", horizon=300), card)
    assert base != cache_key(EnvConfig(env="Lift", horizon=301), card)
    assert base != cache_key(EnvConfig(env="Lift", horizon=300, controller="OSC_POSITION"), card)


@pytest.mark.slow
def test_inspecting_for_another_robot_describes_its_gripper_and_nothing_of_the_panda(cache):
    info = introspect("Lift", "UR5e")
    qpos = {o.key: o for o in info.observations}["robot0_gripper_qpos"]
    assert qpos.shape == [6] and qpos.unit == "rad"
    assert qpos.meaning.startswith("finger joint positions of the UR5e's Robotiq85Gripper: 6 values (hinge joints, radians)")
    gripper = info.action.components[-1].meaning
    assert gripper.startswith("The gripper action is -1 open, +1 close for the Robotiq85Gripper; only its sign counts")
    steps = load_robot_card("UR5e").gripper.steps_to_close
    assert f"A close on nothing takes {steps} steps" in gripper
    assert "Panda" not in info.model_dump_json()
