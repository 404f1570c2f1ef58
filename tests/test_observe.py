"""What an agent can see for itself: get_episode_trace and probe_env, through the in-memory client, and a planted fault."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from mcp import Client
from typer.testing import CliRunner

from roboscribe_mcp.cli import app
from roboscribe_mcp.errors import BadTraceRequest
from roboscribe_mcp.server import ServerSettings, create_server
from roboscribe_mcp.sim import trace as traces
from roboscribe_mcp.sim.trace import Trace

pytestmark = pytest.mark.anyio

# The planted fault: pulling the eef back without end folds the Panda's elbow (robot0_joint4) into its lower limit.
PULL_BACK = """import numpy as np

PHASE = "reach"


def reset():
    pass


def get_action(obs):
    return np.array([-1.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0])
"""


@pytest.fixture(scope="module")
def anyio_backend() -> str:
    return "asyncio"


@pytest.fixture(scope="module")
async def client(tmp_path_factory: pytest.TempPathFactory, anyio_backend: str):
    root = tmp_path_factory.mktemp("observe")
    settings = ServerSettings(workers=1, runs_dir=root / "runs", submissions_dir=root / "submissions")
    async with Client(create_server(settings)) as connected:
        yield connected


@pytest.fixture(scope="module")
async def planted(client: Client) -> dict:
    """test_policy on the planted fault: its structured report."""
    result = await client.call_tool("test_policy", {"code": PULL_BACK, "env": "Lift", "episodes": 1, "horizon": 150})
    assert not result.is_error, result.content
    return result.structured_content


def _text(result) -> str:
    return "\n".join(block.text for block in result.content if block.type == "text")


def _long_trace(n: int = 1000) -> Trace:
    joints = ["robot0_joint1", "robot0_joint4"]
    return Trace(
        actions=np.zeros((n, 7)), eef_pos=np.zeros((n, 3)), eef_quat=np.zeros((n, 4)), gripper=np.full(n, 0.04),
        reward=np.zeros(n), phase_ids=np.zeros(n, dtype=np.int16), phase_names=["reach"], objects={"cube": np.zeros((n, 3))},
        probes={}, joint_names=joints, joint_range=np.array([[-2.9, 2.9], [np.nan, np.nan]]),
        joint_pos=np.tile([0.1, -1.0], (n, 1)), joint_vel=np.zeros((n, 2)), eef_cmd=np.zeros((n, 3)),
        eef_achieved=np.zeros((n, 3)), gripper_cmd=np.full(n, -1.0), contact_count=np.zeros(n, dtype=np.int16),
        contact_steps=np.array([0, 7], dtype=np.int32), contact_pairs=np.array([[[-1, -1]], [[0, 1]]], dtype=np.int16),
        contact_geoms=["gripper0_right_finger1_collision", "table_collision"],
    )


# --- pure: the stored columns and their pages ---

def test_robot_side_columns_survive_the_trip_through_traces_npz(tmp_path: Path) -> None:
    trace = _long_trace(20)
    np.savez_compressed(tmp_path / "t.npz", **trace.to_arrays("ep0/"))
    with np.load(tmp_path / "t.npz", allow_pickle=False) as arrays:
        back = Trace.from_arrays({k: arrays[k] for k in arrays.files}, "ep0/")
    np.testing.assert_array_equal(back.joint_pos, trace.joint_pos)
    np.testing.assert_array_equal(back.joint_range, trace.joint_range)
    assert back.joint_names == trace.joint_names and back.gripper_unit == "m"
    assert back.contacts_at(9) == [("gripper0_right_finger1_collision", "table_collision")] and back.contacts_at(3) == []


def test_a_page_over_the_size_bound_is_cut_and_says_where_to_go_on() -> None:
    page = traces.trace_page(_long_trace(3000), "r", 0, fields=["joint_pos", "joint_vel", "eef_pos", "eef_cmd"])
    assert len(page.steps_shown) == traces.MAX_TRACE_VALUES // 10 and page.next_start == 2000
    assert "call again with start=2000" in page.note
    assert page.joints[1].low is None  # an unlimited joint, not NaN in JSON


def test_a_page_shows_contact_changes_and_every_nth_step() -> None:
    page = traces.trace_page(_long_trace(100), "r", 0, fields=["contacts", "phase"], start=5, end=50, every=5)
    assert page.steps_shown == list(range(5, 50, 5))
    assert [(c.step, c.pairs) for c in page.contacts] == [(5, []), (7, [("gripper0_right_finger1_collision", "table_collision")])]


def test_a_page_of_flickering_contacts_is_cut_at_the_contact_bound() -> None:
    trace = _long_trace(1000)
    trace.contact_steps = np.arange(1000, dtype=np.int32)
    trace.contact_pairs = np.tile(np.array([[[0, 1]], [[-1, -1]]], dtype=np.int16), (500, 1, 1))
    page = traces.trace_page(trace, "r", 0, fields=["contacts"], start=10)
    assert len(page.contacts) == traces.MAX_CONTACT_CHANGES + 1 and page.next_start == 10 + traces.MAX_CONTACT_CHANGES + 1
    assert page.contacts[-1].step < page.next_start


def test_an_unknown_field_or_step_names_the_valid_choices() -> None:
    trace = _long_trace(100)
    with pytest.raises(BadTraceRequest, match=r"no field 'joint_angles'; choose from eef_pos, .*joint_pos"):
        traces.trace_page(trace, "r", 0, fields=["joint_angles"])
    with pytest.raises(BadTraceRequest, match=r"ran 100 steps: start must be in 0-99 .*got start=100"):
        traces.trace_page(trace, "r", 0, start=100)


def test_the_probe_command_refuses_actions_that_are_not_json() -> None:
    result = CliRunner().invoke(app, ["probe", "Lift", "--actions", "up"])
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert "--actions must be a JSON list of action vectors, e.g. '[[0,0,0,0,0,0,1]]'; got 'up'" in " ".join(result.stderr.split())


# --- through the client ---

@pytest.mark.slow
async def test_a_client_with_only_the_tools_finds_the_elbow_at_its_limit(client: Client, planted: dict) -> None:
    report = planted["report"]
    diagnosis = report["diagnosis"]
    assert "robot0_joint4 at its lower limit (-3.072 rad)" in diagnosis
    call = re.search(r"get_episode_trace\(run_id='([^']+)', episode=(\d+)\)", diagnosis)
    assert call, diagnosis
    # The scripted client reads the joints from the trace alone and finds the one pinned at a limit.
    result = await client.call_tool("get_episode_trace", {"run_id": call[1], "episode": int(call[2]), "fields": ["joint_pos"]})
    assert not result.is_error, result.content
    page = result.structured_content
    positions = np.array(page["columns"][0]["values"])
    low = np.array([j["low"] for j in page["joints"]])
    steps_at_low = (positions <= low + 0.05).sum(axis=0)
    worst = int(np.argmax(steps_at_low))
    assert page["joints"][worst]["name"] == "robot0_joint4" and steps_at_low[worst] > 100
    assert "Joint limits (rad): robot0_joint1 [-2.8973, 2.8973]" in _text(result)


@pytest.mark.slow
async def test_bad_trace_requests_get_errors_naming_the_choices_and_the_server_keeps_serving(client: Client, planted: dict) -> None:
    run_id = planted["job_id"]
    cases = [
        ({"run_id": "20990101-000000-abcdef", "episode": 0}, "no run '20990101-000000-abcdef' is stored"),
        ({"run_id": run_id, "episode": 3}, f"run {run_id} has episodes 0-0; episode 3 does not exist"),
        ({"run_id": run_id, "episode": 0, "fields": ["elbow"]}, "has no field 'elbow'; choose from eef_pos"),
        ({"run_id": run_id, "episode": 0, "start": 400}, "ran 150 steps: start must be in 0-149"),
    ]
    for args, message in cases:
        result = await client.call_tool("get_episode_trace", args)
        assert result.is_error and message in _text(result), (args, _text(result))
    assert not (await client.call_tool("list_envs", {})).is_error


@pytest.mark.slow
async def test_probe_says_how_far_the_gripper_closes_in_the_air(client: Client) -> None:
    close = [[0, 0, 0, 0, 0, 0, 1.0]] * 15
    result = await client.call_tool("probe_env", {"env": "Lift", "seed": 0, "actions": close, "joint_limits": True,
                                                  "jacobian": True, "fields": ["robot0_eef_pos", "cube_pos"]})
    assert not result.is_error, result.content
    probe = result.structured_content
    gaps = [s["finger_gap"] for s in probe["steps"]]
    assert probe["gripper_unit"] == "m" and len(gaps) == 16 and probe["ended"] == "done"
    assert gaps[0] > 0.03 and gaps[-1] < 0.003  # the Panda's pads meet: it closes fully on nothing
    assert set(probe["steps"][0]["obs"]) == {"robot0_eef_pos", "cube_pos"}
    assert np.array(probe["steps"][0]["jacobian"]).shape == (6, 7)
    assert [j["name"] for j in probe["joints"]][3] == "robot0_joint4"


@pytest.mark.slow
async def test_bad_probes_get_errors_naming_the_choices(client: Client) -> None:
    cases = [
        ({"env": "Lift", "actions": [[0.0] * 6]}, "each 7 values for Panda with OSC_POSE; got an array of shape 1x6. "
                                                  "Call inspect_env for the env's observation keys and action layout."),
        ({"env": "Lift", "actions": [[0.0] * 7], "fields": ["elbow"]}, "observation 'elbow' is not in Lift with Panda; "
                                                                        "choose from robot0_joint_pos"),
        ({"env": "Lift"}, "give exactly one of actions"),
        ({"env": "Lift", "actions": [[0.0] * 7] * 2, "steps": 5}, "steps=5 but 2 actions were given"),
        ({"env": "Lfit", "actions": [[0.0] * 7]}, "'Lift'"),
    ]
    for args, message in cases:
        result = await client.call_tool("probe_env", args)
        assert result.is_error and message in _text(result), (args, _text(result))


@pytest.mark.slow
async def test_a_hostile_policy_in_a_probe_is_contained_and_the_server_keeps_serving(client: Client) -> None:
    crash = "import ctypes\n\ndef reset():\n    pass\n\ndef get_action(obs):\n    return ctypes.string_at(0)\n"
    result = await client.call_tool("probe_env", {"env": "Lift", "code": crash, "steps": 5})
    assert not result.is_error, result.content
    assert result.structured_content["ended"].startswith("crash: step 0")
    hang = "def reset():\n    pass\n\ndef get_action(obs):\n    while True:\n        pass\n"
    result = await client.call_tool("probe_env", {"env": "Lift", "code": hang, "steps": 5})
    assert result.structured_content["ended"].startswith("step_timeout: step 0: get_action did not return")
    nan = "import numpy as np\n\ndef reset():\n    pass\n\ndef get_action(obs):\n    return np.full(7, np.nan)\n"
    result = await client.call_tool("probe_env", {"env": "Lift", "code": nan, "steps": 5})
    probe = result.structured_content
    assert probe["ended"].startswith("invalid_action: step 0: get_action returned a non-finite value (nan) at index 0")
    assert [s["step"] for s in probe["steps"]] == [0]
    again = await client.call_tool("probe_env", {"env": "Lift", "actions": [[0.0] * 7]})
    assert not again.is_error and again.structured_content["ended"] == "done"


@pytest.mark.slow
async def test_the_trace_of_a_run_still_going_says_so_and_how_to_wait(client: Client) -> None:
    started = await client.call_tool("test_policy", {"code": PULL_BACK, "env": "Lift", "episodes": 2, "horizon": 400,
                                                     "wait_s": 0})
    job_id = started.structured_content["job_id"]
    try:
        result = await client.call_tool("get_episode_trace", {"run_id": job_id, "episode": 0})
        assert result.is_error and f"run {job_id} has no report yet" in _text(result)
        assert "Call get_test_result to wait for it." in _text(result)
    finally:
        await client.call_tool("cancel_test", {"job_id": job_id})


@pytest.mark.slow
def test_every_robot_and_controller_records_its_robot_side_series(tmp_path: Path) -> None:
    from roboscribe_mcp.models.common import ARM_CONTROLLERS, SUPPORTED_ROBOTS, EnvConfig
    from roboscribe_mcp.sim.worker import robot_signals
    from roboscribe_mcp.sim.robot_cards import load_robot_card
    from roboscribe_mcp.sim.worker.envs import make_env, reset_with_seed

    configs = [EnvConfig(env="Lift", robot=r, horizon=20) for r in SUPPORTED_ROBOTS]
    configs += [EnvConfig(env="Lift", controller=c, horizon=20) for c in ARM_CONTROLLERS if c != "OSC_POSE"]
    for cfg in configs:
        env = make_env(cfg)
        try:
            reset_with_seed(env, 0)
            tables = robot_signals.build_tables(env)
            # The trace's gap is the robot card's: between the nearest pad faces (the Jaco's thumb faces two pads).
            card = load_robot_card(cfg.robot)
            assert robot_signals.finger_gap(tables, env) == pytest.approx(card.gripper.gap_at_reset_m, abs=0.001), cfg
            command = np.zeros(env.action_dim)
            gaps = []
            # Some grippers start half closed (Jaco): open them first, then close in the air.
            for grip in (-1.0, 1.0):
                command[tables.gripper_action_idx] = grip
                for _ in range(25):
                    env.step(command)
                gaps.append(robot_signals.finger_gap(tables, env))
            opened, closed = gaps
        finally:
            env.close()
        assert tables.gap_unit == "m" and len(tables.joint_names) >= 6, cfg
        assert 0.0 <= closed < opened - 0.002, (cfg, opened, closed)  # every gripper closes in the air
        assert (tables.cmd_scale is not None) == cfg.controller.startswith("OSC"), cfg


def test_an_unnamed_geom_is_named_by_its_body_in_contacts() -> None:
    """robosuite's bins are unnamed boxes: a contact with a bin floor said "#7", which an agent had to guess."""
    from roboscribe_mcp.models.common import EnvConfig
    from roboscribe_mcp.sim.worker import robot_signals
    from roboscribe_mcp.sim.worker.envs import make_env

    env = make_env(EnvConfig(env="PickPlaceBread", horizon=20))
    try:
        names = robot_signals.build_tables(env).geom_names
    finally:
        env.close()
    assert not [n for n in names if n.startswith("#")]
    assert any(n.startswith("bin1 geom #") for n in names) and any(n.startswith("bin2 geom #") for n in names)
