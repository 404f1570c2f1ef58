"""The MCP server through the in-memory client: tools, schemas, jobs, progress, resources and prompts."""

from __future__ import annotations

import base64
import json
import os
import subprocess
import sys
from pathlib import Path

import anyio
import pytest
from mcp import Client, MCPError

from roboscribe_mcp.sim.robot_cards import load_robot_card
from roboscribe_mcp.server import ServerSettings, create_server
from roboscribe_mcp.errors import BadPolicyFile, PathNotAllowed
from roboscribe_mcp.sim.policy_files import load_policy_file

pytestmark = pytest.mark.anyio

REPO = Path(__file__).resolve().parents[1]
POLICIES = Path(__file__).resolve().parent / "policies"
LIFT_BASIC = (POLICIES / "lift_basic.py").read_text(encoding="utf-8")
IDLE = (POLICIES / "idle.py").read_text(encoding="utf-8")

DATA_TOOLS = {"list_envs", "detect_env", "inspect_env", "read_robosuite_source", "search_robosuite_source",
              "list_robosuite_source",
              "test_policy", "get_test_result", "cancel_test", "submit_policy", "get_episode_trace", "probe_env",
              "record_demos"}
READ_ONLY_TOOLS = {"list_envs", "detect_env", "inspect_env", "read_robosuite_source", "search_robosuite_source",
                   "list_robosuite_source",
                   "show_episode", "get_test_result", "get_episode_trace"}


@pytest.fixture(scope="session")
def anyio_backend() -> str:
    return "asyncio"


@pytest.fixture(scope="session")
def server_dirs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("server")
    return {"runs": root / "runs", "submissions": root / "submissions", "recordings": root / "recordings"}


# Module scope, not session: while an async fixture lives, anyio's plugin keeps its runner and marks the thread as
# running asyncio, so a later module's anyio.run (the agent's tests) would fail with "Already running asyncio".
@pytest.fixture(scope="module")
async def client(server_dirs: dict[str, Path], anyio_backend: str):
    settings = ServerSettings(workers=1, runs_dir=server_dirs["runs"], submissions_dir=server_dirs["submissions"],
                              recordings_dir=server_dirs["recordings"], allow_paths=True, path_root=REPO)
    async with Client(create_server(settings)) as connected:
        yield connected


@pytest.fixture(scope="module")
async def idle_run(client: Client) -> str:
    """A short failed run (the idle policy never lifts the cube), shared by the frame and video tests."""
    result = await client.call_tool("test_policy", {"code": IDLE, "env": "Lift", "episodes": 1, "horizon": 30})
    assert not result.is_error, result.content
    return result.structured_content["job_id"]


def text_of(result) -> str:
    return "\n".join(block.text for block in result.content if block.type == "text")


# --- tool list ---

async def test_every_tool_is_listed_and_data_tools_have_an_output_schema(client: Client) -> None:
    tools = {tool.name: tool for tool in (await client.list_tools()).tools}
    assert set(tools) == DATA_TOOLS | {"show_episode"}
    for name in DATA_TOOLS:
        assert tools[name].output_schema is not None, name
        assert tools[name].output_schema["type"] == "object"
    assert tools["show_episode"].output_schema is None
    assert "diagnosis" in json.dumps(tools["test_policy"].output_schema)


async def test_tool_arguments_carry_descriptions(client: Client) -> None:
    for tool in (await client.list_tools()).tools:
        for name, prop in tool.input_schema.get("properties", {}).items():
            assert prop.get("description"), f"{tool.name}.{name} has no description"
        assert tool.description and "{budget}" not in tool.description


async def test_annotations_mark_read_only_tools_and_seeded_tests(client: Client) -> None:
    tools = {tool.name: tool for tool in (await client.list_tools()).tools}
    for name, tool in tools.items():
        assert tool.annotations.open_world_hint is False, name
        assert tool.annotations.read_only_hint is (name in READ_ONLY_TOOLS), name
    assert tools["test_policy"].annotations.destructive_hint is False
    assert tools["test_policy"].annotations.idempotent_hint is True
    assert tools["submit_policy"].annotations.destructive_hint is True


async def test_test_policy_description_states_the_wait_budget_and_handle_lifetime(client: Client) -> None:
    tools = {tool.name: tool for tool in (await client.list_tools()).tools}
    description = tools["test_policy"].description
    assert "40 s" in description and "3600 s" in description and "get_test_result" in description


async def test_test_policy_description_states_the_printed_output_cap_and_where_the_rest_is(client: Client) -> None:
    tools = {tool.name: tool for tool in (await client.list_tools()).tools}
    description = tools["test_policy"].description
    assert "output_limit characters per episode (default 8192, at most 65536)" in description
    assert "roboscribe://runs/<run_id>/report holds all that was kept" in description
    assert tools["test_policy"].input_schema["properties"]["output_limit"]["maximum"] == 65536


async def test_instructions_walk_through_the_workflow(client: Client) -> None:
    order = ["detect_env", "inspect_env", "constraints", "test_policy", "show_episode", "submit_policy"]
    positions = [client.instructions.index(word) for word in order]
    assert positions == sorted(positions)


# --- env tools ---

async def test_list_envs_returns_every_card_with_a_text_summary(client: Client) -> None:
    result = await client.call_tool("list_envs", {})
    names = [env["name"] for env in result.structured_content["envs"]]
    assert "Lift" in names and "TwoArmLift" in names
    assert "Lift" in text_of(result) and "inspect_env" in text_of(result)


async def test_detect_env_ranks_lift_first_for_lifting_a_cube(client: Client) -> None:
    result = await client.call_tool("detect_env", {"description": "pick up the red cube and lift it"})
    assert result.structured_content["candidates"][0]["name"] == "Lift"
    assert "inspect_env(env='Lift')" in text_of(result)


async def test_detect_env_with_no_match_points_to_list_envs(client: Client) -> None:
    result = await client.call_tool("detect_env", {"description": "zzzz qqqq"})
    assert not result.is_error
    assert result.structured_content["candidates"] == []
    assert "list_envs" in text_of(result)


async def test_unknown_env_error_names_the_closest_env(client: Client) -> None:
    result = await client.call_tool("inspect_env", {"env": "Lfit"})
    assert result.is_error
    assert "did you mean 'Lift'? Call list_envs for all." in text_of(result)


async def test_unsupported_robot_is_refused_with_the_allowed_names(client: Client) -> None:
    result = await client.call_tool("inspect_env", {"env": "Lift", "robot": "Baxter"})
    assert result.is_error
    assert "Panda" in text_of(result)


async def test_inspect_env_reports_the_action_layout_and_observations(client: Client) -> None:
    result = await client.call_tool("inspect_env", {"env": "lift"})
    assert not result.is_error, text_of(result)
    info = result.structured_content
    assert info["env"] == "Lift" and info["action"]["dim"] == 7
    assert any(o["key"] == "cube_pos" for o in info["observations"])
    assert "gripper" in text_of(result) and "cube_pos" in text_of(result)


# --- source tools ---

async def test_read_robosuite_source_returns_numbered_lines_of_an_object(client: Client) -> None:
    result = await client.call_tool(
        "read_robosuite_source", {"target": "robosuite.environments.manipulation.lift.Lift._check_success"}
    )
    chunk = result.structured_content
    assert chunk["kind"] == "function" and chunk["path"] == "environments/manipulation/lift.py"
    assert "def _check_success" in text_of(result)


async def test_read_robosuite_source_refuses_paths_outside_the_package(client: Client) -> None:
    result = await client.call_tool("read_robosuite_source", {"target": "../../../../etc/passwd"})
    assert result.is_error
    assert "'../../../../etc/passwd' is outside the robosuite package ('..' is not allowed)" in text_of(result)


async def test_search_robosuite_source_finds_where_success_is_defined(client: Client) -> None:
    result = await client.call_tool(
        "search_robosuite_source", {"pattern": "def _check_success", "path_glob": "environments/manipulation/*.py"}
    )
    paths = {hit["path"] for hit in result.structured_content["hits"]}
    assert "environments/manipulation/lift.py" in paths
    assert "lift.py" in text_of(result)


async def test_invalid_regex_is_a_tool_error(client: Client) -> None:
    result = await client.call_tool("search_robosuite_source", {"pattern": "(unclosed", "regex": True})
    assert result.is_error
    assert "invalid regex '(unclosed': missing ) at position 9" in text_of(result)


async def test_search_robosuite_source_text_shows_the_context_asked_for(client: Client) -> None:
    result = await client.call_tool("search_robosuite_source", {
        "pattern": "def _check_success", "path_glob": "environments/manipulation/lift.py", "context": 2})
    (hit,) = result.structured_content["hits"]
    assert text_of(result).splitlines()[1:] == [
        f"{hit['path']}:{hit['line']}", *hit["before"], f"{hit['line']:>5}> {hit['text']}", *hit["after"]]


async def test_list_robosuite_source_lists_a_gripper_folder_in_one_call(client: Client) -> None:
    result = await client.call_tool("list_robosuite_source", {"folder": "models/assets/grippers"})
    paths = [entry["path"] for entry in result.structured_content["entries"]]
    assert "models/assets/grippers/panda_gripper.xml" in paths
    assert "models/assets/grippers/panda_gripper.xml" in text_of(result)
    refused = await client.call_tool("list_robosuite_source", {"folder": "../.."})
    assert refused.is_error and "outside the robosuite package" in text_of(refused)


# --- test_policy, jobs and progress ---

async def test_test_policy_returns_a_report_and_sends_progress(client: Client) -> None:
    progress: list[tuple[float, float | None, str | None]] = []

    async def on_progress(done: float, total: float | None, message: str | None) -> None:
        progress.append((done, total, message))

    result = await client.call_tool(
        "test_policy", {"code": LIFT_BASIC, "env": "Lift", "episodes": 2, "horizon": 150}, progress_callback=on_progress
    )
    assert not result.is_error, text_of(result)
    status = result.structured_content
    assert status["status"] == "done" and status["kind"] == "test"
    report = status["report"]
    assert report["succeeded"] == 2 and report["seeds"] == [0, 1] and report["run_id"] == status["job_id"]
    assert report["wilson_low"] < 1.0 <= report["wilson_high"] + 1e-9
    assert [line["summary"].startswith("episode") for line in report["episodes"]] == [True, True]
    assert "2/2 succeeded" in text_of(result)
    assert progress[-1][:2] == (2, 2) and "2 succeeded" in progress[-1][2]
    assert [p[0] for p in progress] == sorted(p[0] for p in progress)


async def test_failed_episodes_come_with_a_diagnosis_and_one_liners(client: Client, idle_run: str) -> None:
    result = await client.call_tool("get_test_result", {"job_id": idle_run, "wait_s": 0})
    report = result.structured_content["report"]
    assert report["succeeded"] == 0 and report["outcomes"] == {"horizon": 1}
    assert report["failure_clusters"] and report["diagnosis"]
    assert "show_episode" in text_of(result)
    assert "horizon after 30 steps" in report["episodes"][0]["summary"]


async def test_test_policy_reads_a_path_inside_the_working_tree(client: Client) -> None:
    result = await client.call_tool(
        "test_policy", {"path": "tests/policies/lift_basic.py", "env": "Lift", "episodes": 1, "horizon": 120}
    )
    assert not result.is_error, text_of(result)
    assert result.structured_content["report"]["succeeded"] == 1


async def test_test_policy_needs_exactly_one_of_code_or_path(client: Client) -> None:
    neither = await client.call_tool("test_policy", {"env": "Lift"})
    both = await client.call_tool("test_policy", {"env": "Lift", "code": IDLE, "path": "tests/policies/idle.py"})
    for result in (neither, both):
        assert result.is_error and "exactly one of code" in text_of(result)


async def test_test_policy_refuses_a_path_outside_the_working_tree(client: Client, tmp_path: Path) -> None:
    outside = tmp_path / "policy.py"
    outside.write_text(IDLE, encoding="utf-8")
    result = await client.call_tool("test_policy", {"path": str(outside), "env": "Lift"})
    assert result.is_error and "outside the server's working directory" in text_of(result)


async def test_test_policy_with_an_unknown_env_runs_nothing(client: Client) -> None:
    result = await client.call_tool("test_policy", {"code": IDLE, "env": "Stak"})
    assert result.is_error and "did you mean 'Stack'?" in text_of(result)


async def test_a_bimanual_robot_in_a_two_robot_configuration_is_refused_naming_what_works(client: Client) -> None:
    result = await client.call_tool("test_policy", {"code": IDLE, "env": "TwoArmLift", "robot": "Baxter",
                                                    "configuration": "parallel"})
    assert result.is_error
    assert text_of(result).endswith("Baxter is one bimanual robot, so TwoArmLift takes it only in configuration "
                                    "'single-robot', not 'parallel'; for 'parallel' use a single-arm robot (Panda, "
                                    "Sawyer, IIWA, UR5e, Kinova3, Jaco), two of which robosuite places")


@pytest.mark.parametrize(("arguments", "expected"), [
    ({"seeds": [3, 3]}, "seeds must be distinct; repeated: 3"),
    ({"seeds": []}, "seeds is empty; leave it out to use seed_start, seed_start+1, ..."),
    ({"episodes": 500}, "500 episodes is more than this server runs in one call (200); ask for fewer"),
    ({"code": "  "}, "code is empty; pass the policy module's source with reset() and get_action(obs)"),
])
async def test_test_policy_refuses_bad_requests_saying_what_to_change(client: Client, arguments: dict, expected: str) -> None:
    result = await client.call_tool("test_policy", {"code": IDLE, "env": "Lift", **arguments})
    assert result.is_error and text_of(result).endswith(expected)


async def test_unknown_job_id_says_how_to_recover(client: Client) -> None:
    result = await client.call_tool("get_test_result", {"job_id": "20000101-000000-abcdef"})
    assert result.is_error and "test_policy" in text_of(result)


@pytest.mark.slow
async def test_cancelled_job_stops_its_episodes(client: Client) -> None:
    started = await client.call_tool(
        "test_policy", {"code": IDLE, "env": "Lift", "episodes": 20, "horizon": 200, "wait_s": 0}
    )
    assert started.structured_content["status"] in ("queued", "running")
    job_id = started.structured_content["job_id"]
    result = await client.call_tool("cancel_test", {"job_id": job_id})
    status = result.structured_content
    assert status["status"] == "cancelled", status["message"]
    report = status["report"]
    assert report["requested"] == 20 and report["outcomes"].get("cancelled", 0) >= 15
    assert sum(report["outcomes"].values()) == 20


async def test_a_job_behind_another_says_it_is_queued_and_a_running_runs_report_says_how_far_it_is(client: Client) -> None:
    first = await client.call_tool("test_policy", {"code": IDLE, "env": "Lift", "episodes": 4, "horizon": 400, "wait_s": 0})
    second = await client.call_tool("test_policy", {"code": IDLE, "env": "Lift", "episodes": 1, "horizon": 20, "wait_s": 0})
    first_id, second_id = first.structured_content["job_id"], second.structured_content["job_id"]
    try:
        # One worker, busy with the first job's 400-step episode: the second waits for it.
        queued = second.structured_content
        assert queued["status"] == "queued" and queued["queue_place"] in (1, 2), queued
        assert f"job {second_id} is queued: the simulation worker is busy" in text_of(second)
        with pytest.raises(MCPError, match=f"run {first_id} has no report yet: it is still (queued|running)"):
            await client.read_resource(f"roboscribe://runs/{first_id}/report")
    finally:
        for job_id in (first_id, second_id):
            await client.call_tool("cancel_test", {"job_id": job_id})


@pytest.mark.slow
async def test_concurrent_tests_queue_and_each_gets_its_own_report(client: Client) -> None:
    results: dict[str, dict] = {}

    async def run(key: str, code: str, episodes: int) -> None:
        result = await client.call_tool(
            "test_policy", {"code": code, "env": "Lift", "episodes": episodes, "horizon": 120}
        )
        results[key] = result.structured_content

    async with anyio.create_task_group() as group:
        group.start_soon(run, "lift", LIFT_BASIC, 2)
        group.start_soon(run, "idle", IDLE, 1)
    assert results["lift"]["job_id"] != results["idle"]["job_id"]
    assert results["lift"]["report"]["succeeded"] == 2 and results["lift"]["report"]["requested"] == 2
    assert results["idle"]["report"]["succeeded"] == 0 and results["idle"]["report"]["requested"] == 1


async def poll(client: Client, job_id: str) -> dict:
    """get_test_result until the job is no longer queued or running; each call waits at most the server's budget."""
    for _ in range(600):
        polled = await client.call_tool("get_test_result", {"job_id": job_id, "wait_s": 30})
        assert not polled.is_error, text_of(polled)
        if polled.structured_content["status"] not in ("queued", "running"):
            return polled.structured_content
    raise AssertionError(f"job {job_id} still running after 600 polls")


@pytest.mark.slow
async def test_a_job_that_outlives_the_wait_budget_returns_a_handle_to_poll(tmp_path: Path) -> None:
    settings = ServerSettings(workers=1, runs_dir=tmp_path / "runs", submissions_dir=tmp_path / "subs",
                              wait_budget_s=0.2, warm_start=False)
    async with Client(create_server(settings)) as tiny:
        first = await tiny.call_tool("test_policy", {"code": IDLE, "env": "Lift", "episodes": 1, "horizon": 20})
        status = first.structured_content
        assert status["status"] in ("queued", "running") and status["expires_in_s"] is None and status["report"] is None
        assert "get_test_result(job_id=" in text_of(first)
        done = await poll(tiny, status["job_id"])
        assert done["status"] == "done" and done["report"]["run_id"] == status["job_id"]
        assert done["expires_in_s"] > 0

        submitted = await tiny.call_tool(
            "submit_policy", {"code": IDLE, "env": "Lift", "name": "idle", "episodes": 1, "horizon": 20, "wait_s": 0}
        )
        assert submitted.structured_content["status"] in ("queued", "running")
        assert not (tmp_path / "subs" / "idle.py").exists()
        finished = await poll(tiny, submitted.structured_content["job_id"])
        assert finished["kind"] == "submit" and finished["submission"]["seeds"] == [10000]
        assert (tmp_path / "subs" / "idle.py").is_file() and (tmp_path / "subs" / "idle.report.json").is_file()


# --- record_demos ---

@pytest.mark.slow
async def test_record_demos_runs_as_a_job_and_reports_the_file_demos_and_failures(
        client: Client, server_dirs: dict[str, Path]) -> None:
    progress: list[tuple[float, float | None, str | None]] = []

    async def on_progress(done: float, total: float | None, message: str | None) -> None:
        progress.append((done, total, message))

    started = await client.call_tool("record_demos", {"code": LIFT_BASIC, "env": "Lift", "demos": 2, "horizon": 150,
                                                      "output": "lift/two.hdf5", "cameras": ["agentview"], "size": 32})
    assert not started.is_error, text_of(started)
    status = started.structured_content
    assert status["kind"] == "record" and status["status"] in ("queued", "running")
    assert "get_test_result(job_id=" in text_of(started) and "cancel_test" in text_of(started)
    job_id = status["job_id"]
    for _ in range(100):
        polled = await client.call_tool("get_test_result", {"job_id": job_id, "wait_s": 30}, progress_callback=on_progress)
        if polled.structured_content["status"] not in ("queued", "running"):
            break
    done = polled.structured_content
    target = server_dirs["recordings"] / "lift" / "two.hdf5"
    assert done["status"] == "done", done["message"]
    assert done["recording"]["path"] == str(target) and target.is_file()
    assert (done["recording"]["demos_in_file"], done["recording"]["demos_kept"], done["recording"]["tried"]) == (2, 2, 2)
    assert done["recording"]["failures"] == [] and done["report"] is None
    assert text_of(polled).startswith(f"job {job_id} finished: {target} holds 2 demos (2 new, 2 tried, ")
    assert all(block.type == "text" for block in polled.content)
    assert progress and progress[-1][:2] == (2, 2) and "2/2 demos kept, 2 tried" in progress[-1][2]
    import h5py
    with h5py.File(target) as f:
        assert sorted(f["data"]) == ["demo_0", "demo_1"] and f["data/demo_0/obs/agentview_image"].shape[1:] == (32, 32, 3)

    again = await client.call_tool("record_demos", {"code": LIFT_BASIC, "env": "Lift", "demos": 2,
                                                    "output": "lift/two.hdf5"})
    assert again.is_error and f"the output file exists at {target}" in text_of(again)
    assert text_of(again).endswith("Call record_demos again with resume=true to continue it, or choose another output "
                                   "file (or delete it).")


@pytest.mark.slow
async def test_record_demos_with_verify_none_writes_demos_marked_unverified(client: Client, server_dirs: dict[str, Path]) -> None:
    started = await client.call_tool("record_demos", {"code": IDLE, "env": "Lift", "demos": 1, "horizon": 20, "keep_all": True,
                                                      "verify": "none", "output": "unverified.hdf5"})
    done = await poll(client, started.structured_content["job_id"])
    assert done["status"] == "done", done["message"]
    import h5py
    with h5py.File(server_dirs["recordings"] / "unverified.hdf5") as f:
        assert f["data"].attrs["verify"] == "not verified: no demo was replayed"
        assert not f["data/demo_0"].attrs["verified"] and "replay_max_state_error" not in f["data/demo_0"].attrs


@pytest.mark.slow
async def test_a_recording_that_fails_every_attempt_reports_the_failures_by_class(client: Client) -> None:
    started = await client.call_tool("record_demos", {"code": IDLE, "env": "Lift", "demos": 1, "horizon": 20,
                                                      "max_attempts": 2, "output": "idle.hdf5"})
    done = await poll(client, started.structured_content["job_id"])
    assert done["status"] == "failed"
    assert done["message"].startswith(f"job {done['job_id']} failed: no demo recorded: all 2 attempts (the cap) failed")
    assert done["message"].endswith("Call test_policy to see why its episodes fail.")


@pytest.mark.slow
async def test_a_cancelled_recording_leaves_no_file_and_resume_finishes_it(client: Client, server_dirs: dict[str, Path]) -> None:
    arguments = {"code": LIFT_BASIC, "env": "Lift", "horizon": 150, "output": "cancelled.hdf5"}
    started = await client.call_tool("record_demos", {**arguments, "demos": 50})
    job_id = started.structured_content["job_id"]
    for _ in range(60):
        polled = await client.call_tool("get_test_result", {"job_id": job_id, "wait_s": 1})
        if polled.structured_content["successes"] >= 1:
            break
    cancelled = (await client.call_tool("cancel_test", {"job_id": job_id})).structured_content
    target = server_dirs["recordings"] / "cancelled.hdf5"
    assert cancelled["status"] == "cancelled", cancelled["message"]
    assert f"{target} was not written or changed" in cancelled["message"]
    assert cancelled["message"].endswith("Call record_demos again with resume=true to continue it.")
    assert not target.exists() and (server_dirs["recordings"] / ".partial-cancelled.hdf5").is_file()

    resumed = await client.call_tool("record_demos", {**arguments, "demos": 2, "resume": True})
    done = await poll(client, resumed.structured_content["job_id"])
    assert done["status"] == "done" and done["recording"]["demos_in_file"] == 2, done["message"]
    assert done["recording"]["demos_kept"] < 2 and target.is_file()


@pytest.mark.parametrize(("output", "expected"), [
    ("../escape.hdf5", "output '../escape.hdf5' is not allowed: give a relative path"),
    ("/etc/demos.hdf5", "output '/etc/demos.hdf5' is not allowed: give a relative path"),
    ("~/demos.hdf5", "output '~/demos.hdf5' is not allowed"),
    (".partial-demos.hdf5", "not starting with '.'"),
    ("demos.txt", "output 'demos.txt' must end in .hdf5 (or .h5)"),
    ("a/b/c/d/e.hdf5", "of at most 4 parts"),
])
async def test_record_demos_refuses_an_output_outside_its_folder_before_any_simulation(
        client: Client, output: str, expected: str) -> None:
    result = await client.call_tool("record_demos", {"code": IDLE, "env": "Lift", "output": output})
    assert result.is_error and expected in text_of(result)


async def test_record_demos_refuses_an_output_through_a_link_out_of_its_folder(
        client: Client, server_dirs: dict[str, Path], tmp_path: Path) -> None:
    server_dirs["recordings"].mkdir(parents=True, exist_ok=True)
    (server_dirs["recordings"] / "out").symlink_to(tmp_path, target_is_directory=True)
    result = await client.call_tool("record_demos", {"code": IDLE, "env": "Lift", "output": "out/demos.hdf5"})
    assert result.is_error and "leads outside the recordings folder" in text_of(result)
    assert list(tmp_path.iterdir()) == []


async def test_record_demos_refuses_an_unknown_env_and_a_two_arm_env(client: Client) -> None:
    unknown = await client.call_tool("record_demos", {"code": IDLE, "env": "Lfit", "output": "x.hdf5"})
    assert unknown.is_error and "did you mean 'Lift'?" in text_of(unknown)
    two_arm = await client.call_tool("record_demos", {"code": IDLE, "env": "TwoArmLift", "output": "x.hdf5"})
    assert two_arm.is_error
    assert text_of(two_arm).endswith("recording is built for single-arm tasks so far, and TwoArmLift is a two-arm task; "
                                     "test_policy runs it. Call list_envs for the single-arm tasks to record.")


# --- show_episode ---

async def test_show_episode_returns_an_image_and_a_caption_without_structured_output(client: Client, idle_run: str) -> None:
    result = await client.call_tool("show_episode", {"run_id": idle_run, "episode": 0})
    assert not result.is_error, text_of(result)
    assert result.structured_content is None
    image = next(block for block in result.content if block.type == "image")
    assert image.mime_type == "image/png" and base64.b64decode(image.data)[:8] == b"\x89PNG\r\n\x1a\n"
    assert f"run {idle_run} episode 0" in text_of(result)


async def test_show_episode_of_an_unknown_run_says_where_run_ids_come_from(client: Client) -> None:
    result = await client.call_tool("show_episode", {"run_id": "20000101-000000-abcdef", "episode": 0})
    assert result.is_error and "test_policy" in text_of(result)


async def test_show_episode_out_of_range_names_the_valid_episodes(client: Client, idle_run: str) -> None:
    result = await client.call_tool("show_episode", {"run_id": idle_run, "episode": 5})
    assert result.is_error and "episodes 0-0" in text_of(result)


# --- submit_policy ---

async def test_submit_policy_writes_a_standalone_file_and_its_report(client: Client, server_dirs: dict[str, Path]) -> None:
    result = await client.call_tool(
        "submit_policy", {"code": LIFT_BASIC, "env": "Lift", "name": "lift_basic", "episodes": 2, "horizon": 150,
                          "task": "lift the red cube"}
    )
    assert not result.is_error, text_of(result)
    status = result.structured_content
    assert status["status"] == "done" and status["kind"] == "submit"
    submission = status["submission"]
    assert submission["seeds"] == [10000, 10001] and submission["succeeded"] == 2
    path = Path(submission["path"])
    assert path == server_dirs["submissions"] / "lift_basic.py"
    header = path.read_text(encoding="utf-8").split("# --- end of roboscribe-mcp header ---\n")
    assert header[1] == LIFT_BASIC
    for needle in ("Task: lift the red cube", "Env: Lift", "robot: Panda", "controller: OSC_POSE",
                   "2/2 = 100%", "seeds 10000-10001", "roboscribe-mcp ", submission["policy_sha256"]):
        assert needle in header[0], needle
    report = json.loads(Path(submission["report_path"]).read_text(encoding="utf-8"))
    assert report["run_id"] == submission["run_id"] and report["seeds"] == [10000, 10001]
    read = await client.read_resource("roboscribe://policies/lift_basic")
    assert read.contents[0].text == path.read_text(encoding="utf-8")
    listed = {str(r.uri) for r in (await client.list_resources()).resources}
    assert "roboscribe://policies/lift_basic" in listed

    again = await client.call_tool("submit_policy", {"code": LIFT_BASIC, "env": "Lift", "name": "lift_basic"})
    assert again.is_error and "overwrite=true" in text_of(again)


@pytest.mark.parametrize("name", ["Lift", "../escape", "-dash", "with space", ""])
async def test_submit_policy_rejects_names_that_are_not_simple_file_names(client: Client, name: str) -> None:
    result = await client.call_tool("submit_policy", {"code": IDLE, "env": "Lift", "name": name})
    assert result.is_error
    assert text_of(result).endswith(f"invalid submission name {name!r}: use 1-64 characters of a-z, 0-9, '_' and '-', "
                                    "starting with a letter or digit, e.g. 'lift_topdown'")


async def test_submit_policy_refuses_a_name_over_64_characters_in_its_arguments(client: Client) -> None:
    result = await client.call_tool("submit_policy", {"code": IDLE, "env": "Lift", "name": "a" * 65})
    assert result.is_error and "String should have at most 64 characters" in text_of(result)


# --- resources ---

async def test_resources_list_env_cards_reference_policies_and_templates(client: Client) -> None:
    listed = {str(r.uri) for r in (await client.list_resources()).resources}
    assert {"roboscribe://envs", "roboscribe://envs/Lift", "roboscribe://constraints"} <= listed
    templates = {t.uri_template for t in (await client.list_resource_templates()).resource_templates}
    assert {"roboscribe://envs/{env}", "roboscribe://policies/{name}", "roboscribe://reference/{name}",
            "roboscribe://templates/{name}", "roboscribe://runs/{run_id}/videos/{episode}"} <= templates
    shipped = sorted(p.stem for p in (REPO / "resources" / "policies").glob("*.py"))
    for stem in shipped:
        assert f"roboscribe://reference/{stem}" in listed
    if shipped:
        read = await client.read_resource(f"roboscribe://reference/{shipped[0]}")
        assert read.contents[0].mime_type == "text/x-python"


async def test_env_card_resource_is_the_card_as_json(client: Client) -> None:
    read = await client.read_resource("roboscribe://envs/Lift")
    card = json.loads(read.contents[0].text)
    assert card["name"] == "Lift" and card["obs_keys"]


async def test_unknown_env_card_resource_names_the_closest_env(client: Client) -> None:
    with pytest.raises(MCPError) as caught:
        await client.read_resource("roboscribe://envs/Lfit")
    assert caught.value.error.message == "unknown env 'Lfit'; did you mean 'Lift'? Call list_envs for all."


async def test_missing_run_and_submission_resources_say_where_they_come_from(client: Client) -> None:
    with pytest.raises(MCPError) as run:
        await client.read_resource("roboscribe://runs/20000101-000000-abcdef/report")
    assert run.value.error.message == ("no run '20000101-000000-abcdef' is stored (never run here, or pruned after "
                                       "14 days). Call test_policy and use the run_id of its report.")
    with pytest.raises(MCPError) as submission:
        await client.read_resource("roboscribe://policies/never_submitted")
    assert submission.value.error.message == ("no submitted policy named 'never_submitted'. List the server's resources "
                                              "to see the submitted ones.")


async def test_traversal_in_a_resource_name_is_refused(client: Client) -> None:
    with pytest.raises(MCPError):
        await client.read_resource("roboscribe://reference/..%2F..%2Fpyproject")


async def test_constraints_resource_serves_every_section_for_the_default_robot(client: Client) -> None:
    whole = (await client.read_resource("roboscribe://constraints")).contents[0].text
    assert whole.startswith("# Domain constraints for robosuite policies")
    assert "## The Panda with its PandaGripper" in whole and "## Door" in whole and "## Wipe" in whole


async def test_a_constraints_section_is_served_for_the_robot_it_names(client: Client) -> None:
    door = (await client.read_resource("roboscribe://constraints/door/Jaco")).contents[0].text
    assert door.startswith("## Door") and "robot0_j2s7s300_joint_7" in door
    assert "Panda" not in door and "## Wipe" not in door


async def test_an_unknown_constraints_section_names_the_sections(client: Client) -> None:
    with pytest.raises(MCPError) as caught:
        await client.read_resource("roboscribe://constraints/doors")
    assert caught.value.error.message == ("no constraints section 'doors'; sections: general, robot, lift, stack, "
                                          "pick_place, nut, door, wipe, tool_hang, two_arm, all.")


@pytest.mark.slow
async def test_episode_video_resource_is_an_mp4_blob(client: Client, idle_run: str) -> None:
    read = await client.read_resource(f"roboscribe://runs/{idle_run}/videos/0")
    content = read.contents[0]
    assert content.mime_type == "video/mp4"
    assert base64.b64decode(content.blob)[4:8] == b"ftyp"


async def test_run_report_resource_has_every_episode_in_full(client: Client, idle_run: str) -> None:
    read = await client.read_resource(f"roboscribe://runs/{idle_run}/report")
    report = json.loads(read.contents[0].text)
    assert report["run_id"] == idle_run and report["episodes"][0]["outcome"] == "horizon"


# --- prompts ---

async def test_prompts_are_listed_with_their_arguments(client: Client) -> None:
    prompts = {p.name: p for p in (await client.list_prompts()).prompts}
    assert set(prompts) == {"design_phases", "write_policy", "revise_policy"}
    assert {a.name: a.required for a in prompts["write_policy"].arguments}["plan"] is False


async def test_design_phases_asks_for_exit_conditions_and_includes_the_card(client: Client) -> None:
    prompt = await client.get_prompt("design_phases", {"task": "stack the red cube on the green one", "env": "Stack"})
    body = prompt.messages[0].content.text
    assert "exit condition" in body and "cubeA_pos" in body and "stack the red cube" in body


async def test_write_policy_includes_the_plan_and_points_to_the_reference(client: Client) -> None:
    prompt = await client.get_prompt("write_policy", {"task": "lift the cube", "env": "Lift", "plan": "1. reach 2. lift"})
    body = prompt.messages[0].content.text
    assert "1. reach 2. lift" in body and "cube_pos" in body and "get_action(obs)" in body
    if (REPO / "resources" / "policies" / "lift.py").is_file():
        assert "roboscribe://reference/lift" in body


async def test_revise_policy_from_a_run_id_attaches_its_diagnosis_and_code(client: Client, idle_run: str) -> None:
    prompt = await client.get_prompt("revise_policy", {"report": idle_run})
    body = prompt.messages[0].content.text
    assert "0/1 succeeded" in body and "def get_action" in body and "keep" in body.lower()


async def test_prompt_with_an_unknown_env_is_an_error_naming_the_closest(client: Client) -> None:
    with pytest.raises(MCPError) as caught:
        await client.get_prompt("write_policy", {"task": "lift", "env": "Lfit"})
    assert caught.value.error.message == "unknown env 'Lfit'; did you mean 'Lift'? Call list_envs for all."


async def test_a_prompt_argument_it_does_not_take_is_named_with_the_ones_it_does(client: Client) -> None:
    with pytest.raises(MCPError) as caught:
        await client.get_prompt("design_phases", {"task": "lift the cube", "controller": "OSC_POSE"})
    assert caught.value.error.message == ("design_phases takes no argument 'controller'; its arguments are: "
                                          "task (required), env, robot")


async def test_a_prompt_without_its_required_argument_says_which(client: Client) -> None:
    with pytest.raises(MCPError) as caught:
        await client.get_prompt("write_policy", {"task": "lift the cube"})
    assert caught.value.error.message == ("write_policy needs 'env'; its arguments are: task (required), env (required), "
                                          "plan, robot, controller")


@pytest.mark.parametrize("prompt", ["design_phases", "write_policy"])
async def test_a_prompt_with_an_unsupported_robot_names_the_six(client: Client, prompt: str) -> None:
    with pytest.raises(MCPError) as caught:
        await client.get_prompt(prompt, {"task": "lift", "env": "Lift", "robot": "Baxter"})
    message = caught.value.error.message
    assert message.startswith(f"{prompt}: unsupported robot 'Baxter'; use one of 'Panda'")
    assert all(f"'{robot}'" in message for robot in ("Panda", "Sawyer", "IIWA", "UR5e", "Kinova3", "Jaco"))


async def test_design_phases_for_a_robot_speaks_of_its_gripper(client: Client) -> None:
    prompt = await client.get_prompt("design_phases", {"task": "stack the cubes", "env": "Stack", "robot": "UR5e"})
    body = prompt.messages[0].content.text
    steps = load_robot_card("UR5e").gripper.steps_to_close
    assert "Robot: UR5e" in body and "Robotiq85Gripper" in body and f"A close on nothing takes {steps} steps" in body
    assert "## Stack" in body and "## Door" not in body and "roboscribe://constraints/door/UR5e" in body


async def test_revise_policy_of_an_unknown_run_says_where_run_ids_come_from(client: Client) -> None:
    with pytest.raises(MCPError) as caught:
        await client.get_prompt("revise_policy", {"report": "20000101-000000-abcdef"})
    assert caught.value.error.message.endswith("Call test_policy and use the run_id of its report.")


# --- paths and process hygiene ---

async def test_path_arguments_are_refused_when_paths_are_off(tmp_path: Path) -> None:
    settings = ServerSettings(workers=1, runs_dir=tmp_path / "runs", warm_start=False, allow_paths=False)
    async with Client(create_server(settings)) as closed:
        result = await closed.call_tool("test_policy", {"path": "tests/policies/idle.py", "env": "Lift"})
    assert result.is_error and "pass the file's contents as code" in text_of(result)


def test_policy_path_must_be_a_py_file_inside_the_root(tmp_path: Path) -> None:
    root = tmp_path / "work"
    (root / "sub").mkdir(parents=True)
    (root / "ok.py").write_text("x = 1\n", encoding="utf-8")
    (root / "notes.txt").write_text("x", encoding="utf-8")
    (root / "big.py").write_bytes(b"#" * 2000)
    (root / "bad.py").write_bytes(b"\xff\xfe")
    (root / "dir.py").mkdir()
    sibling = tmp_path / "work2"
    sibling.mkdir()
    (sibling / "evil.py").write_text("x = 1\n", encoding="utf-8")
    os.symlink(sibling / "evil.py", root / "link_out.py")
    os.symlink(root / "ok.py", root / "sub" / "link_in.py")

    assert load_policy_file("ok.py", root, 1000).filename == "ok.py"
    assert load_policy_file(str(root / "sub" / "link_in.py"), root, 1000).code == "x = 1\n"
    for path, error in [("link_out.py", PathNotAllowed), (str(sibling / "evil.py"), PathNotAllowed),
                        ("../work2/evil.py", PathNotAllowed), ("notes.txt", BadPolicyFile), ("dir.py", BadPolicyFile),
                        ("sub", BadPolicyFile), ("big.py", BadPolicyFile), ("bad.py", BadPolicyFile),
                        ("missing.py", BadPolicyFile)]:
        with pytest.raises(error):
            load_policy_file(path, root, 1000)
    assert load_policy_file(str(sibling / "evil.py"), None, 1000).code == "x = 1\n"  # the CLI reads any path it is given


@pytest.mark.slow  # a whole server with its workers in a subprocess
def test_server_process_never_imports_robosuite_or_mujoco(tmp_path: Path) -> None:
    script = f"""
import json, sys
from pathlib import Path
import anyio
from mcp import Client
from roboscribe_mcp.server import ServerSettings, create_server

async def main():
    settings = ServerSettings(workers=1, runs_dir=Path({str(tmp_path / 'runs')!r}))
    async with Client(create_server(settings)) as client:
        await client.call_tool("list_envs", {{}})
        await client.call_tool("detect_env", {{"description": "open the door"}})
        await client.call_tool("inspect_env", {{"env": "Lift"}})
        await client.call_tool("read_robosuite_source", {{"target": "environments/manipulation/lift.py"}})
        await client.call_tool("search_robosuite_source", {{"pattern": "_check_success"}})
        result = await client.call_tool("test_policy", {{"code": {IDLE!r}, "env": "Lift", "episodes": 1, "horizon": 10}})
        assert result.structured_content["status"] == "done", result.content
        await client.call_tool("show_episode", {{"run_id": result.structured_content["job_id"], "episode": 0}})
    print(json.dumps(sorted(m for m in sys.modules if m.split(".")[0] in ("robosuite", "mujoco"))))

anyio.run(main)
"""
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300, cwd=REPO)
    assert done.returncode == 0, done.stderr[-3000:]
    assert json.loads(done.stdout.strip().splitlines()[-1]) == []
