"""The `roboscribe-mcp` command through Typer's runner: every command, its bad inputs, its messages and exit codes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from roboscribe_mcp import __version__
from roboscribe_mcp.cli import app

REPO = Path(__file__).resolve().parents[1]
IDLE = Path(__file__).resolve().parent / "policies" / "idle.py"
runner = CliRunner()


def run(*args: str):
    return runner.invoke(app, list(args))


def flat(text: str) -> str:
    """Text with line wraps and the border of click's error panel taken out, so a message reads as one line."""
    return " ".join(text.replace("│", " ").split())


def refused(result) -> str:
    """The one-line error of a refused command: exit code 2, no traceback, the message on stderr."""
    assert result.exit_code == 2, (result.exit_code, result.output, result.exception)
    assert "Traceback" not in result.output
    return flat(result.stderr)


def test_version_prints_the_package_version() -> None:
    result = run("--version")
    assert result.exit_code == 0 and result.stdout.strip() == f"roboscribe-mcp {__version__}"


def test_no_arguments_shows_the_commands() -> None:
    result = run()
    for command in ("envs", "detect", "inspect", "source", "test", "stdio", "http"):
        assert command in result.output


def test_envs_lists_every_env_with_its_arms() -> None:
    listed = json.loads(run("envs", "--json").stdout)
    by_name = {e["name"]: e for e in listed}
    assert by_name["Lift"]["two_arm"] is False and by_name["TwoArmLift"]["two_arm"] is True
    table = run("envs")
    assert table.exit_code == 0 and "Lift" in table.stdout and "two" in table.stdout


def test_detect_ranks_lift_first_for_lifting_a_cube() -> None:
    result = run("detect", "lift the red cube", "--json")
    assert result.exit_code == 0
    assert json.loads(result.stdout)[0]["name"] == "Lift"
    assert "Lift" in run("detect", "lift the red cube").stdout


def test_detect_with_no_match_exits_1_and_points_to_envs() -> None:
    result = run("detect", "zzzz qqqq")
    assert result.exit_code == 1
    assert "run `roboscribe-mcp envs` to see them all" in flat(result.stderr)


def test_inspect_of_an_unknown_env_names_the_closest_and_the_envs_command() -> None:
    message = refused(run("inspect", "Lfit"))
    assert message == "error: unknown env 'Lfit'; did you mean 'Lift'? Run `roboscribe-mcp envs` for all."


def test_inspect_refuses_an_unsupported_robot_naming_the_choices() -> None:
    result = run("inspect", "Lift", "--robot", "Fetch")
    assert result.exit_code == 2
    assert "'Fetch' is not one of 'Panda', 'Sawyer'" in flat(result.stderr)


def test_inspect_refuses_a_bimanual_robot_in_a_single_arm_task_naming_the_robots_it_takes() -> None:
    message = refused(run("inspect", "Lift", "--robot", "Baxter"))
    assert message == ("error: Baxter is a bimanual robot, which robosuite puts only in the two-arm tasks; Lift takes "
                       "one single-arm robot: Panda, Sawyer, IIWA, UR5e, Kinova3, Jaco")


def test_test_refuses_a_configuration_the_task_does_not_take(tmp_path) -> None:
    policy = tmp_path / "p.py"
    policy.write_text("def reset():\n    pass\n\ndef get_action(obs):\n    return [0.0] * 14\n", encoding="utf-8")
    message = refused(run("test", str(policy), "--env", "TwoArmLift", "--configuration", "single-robot"))
    assert message == ("error: configuration 'single-robot' needs one bimanual robot (Baxter); Panda has one arm, so "
                       "TwoArmLift takes two of it in 'opposed' (the default) or 'parallel'")


def test_inspect_prints_the_observations_and_the_action_layout() -> None:
    result = run("inspect", "Lift", "--json")
    assert result.exit_code == 0, result.output
    info = json.loads(result.stdout)
    assert info["env"] == "Lift" and info["action"]["dim"] == 7
    table = run("inspect", "Lift")  # cached now
    assert "cube_pos" in table.stdout and "gripper" in table.stdout


def test_source_prints_an_object_with_line_numbers() -> None:
    result = run("source", "robosuite.environments.manipulation.lift.Lift._check_success")
    assert result.exit_code == 0
    assert "def _check_success" in result.stdout and "| " in result.stdout


def test_source_search_finds_where_success_is_defined_within_a_glob() -> None:
    result = run("source", "--search", "def _check_success", "--path-glob", "environments/manipulation/*.py")
    assert result.exit_code == 0
    assert "environments/manipulation/lift.py:" in result.stdout
    assert "hit(s) in 14 file(s) searched" in result.stderr
    assert "Read around a hit with `roboscribe-mcp source PATH --start LINE`." in result.stderr


def test_source_without_a_target_or_search_says_what_to_give() -> None:
    assert refused(run("source")) == "error: give a dotted name or a path, --list [FOLDER], or --search PATTERN"


def test_source_refuses_a_path_outside_the_package() -> None:
    assert "'../../etc/passwd' is outside the robosuite package" in refused(run("source", "../../etc/passwd"))


def test_source_errors_name_the_cli_command_as_the_next_step() -> None:
    missing = refused(run("source", "robosuite.environments.manipulation.lift.Lift.no_such_method"))
    assert missing.endswith("Run `roboscribe-mcp source --search PATTERN` for 'no_such_method' to find where it is written.")
    bad_regex = refused(run("source", "--search", "(unclosed", "--regex"))
    assert "invalid regex '(unclosed'" in bad_regex and "search_robosuite_source" not in bad_regex


def test_test_refuses_a_configuration_for_a_single_arm_env_before_any_simulation() -> None:
    message = refused(run("test", str(IDLE), "--env", "Lift", "--configuration", "opposed"))
    assert message == ("error: Lift is a single-arm task and takes no configuration (got 'opposed'); leave it out, or "
                       "pick a two-arm task (TwoArm*) for 'opposed', 'parallel' or 'single-robot'. Run "
                       "`roboscribe-mcp envs` for the two-arm tasks.")


@pytest.mark.parametrize(("args", "expected"), [
    (["--env", "Stak"], "unknown env 'Stak'; did you mean 'Stack'?"),
    (["--env", "Lift", "--horizon", "0"], "horizon=0: input should be greater than or equal to 1"),
    (["--env", "Lift", "-n", "0"], "episodes=0: input should be greater than or equal to 1"),
    (["--env", "Lift", "-n", "5000"], "episodes=5000: input should be less than or equal to 1000"),
    (["--env", "Lift", "--seed-start", "-1"], "seed_start=-1: input should be greater than or equal to 0"),
    (["--env", "Lift", "--step-timeout", "0"], "step_timeout_s=0.0: input should be greater than 0"),
])
def test_test_refuses_bad_settings_naming_the_setting(args: list[str], expected: str) -> None:
    assert expected in refused(run("test", str(IDLE), *args))


def test_test_refuses_a_missing_or_non_python_policy_file(tmp_path: Path) -> None:
    assert f"no file at '{tmp_path / 'gone.py'}'" in refused(run("test", str(tmp_path / "gone.py"), "--env", "Lift"))
    notes = tmp_path / "notes.txt"
    notes.write_text("x", encoding="utf-8")
    assert "is not a .py file" in refused(run("test", str(notes), "--env", "Lift"))


def test_test_refuses_an_unknown_controller_naming_the_choices() -> None:
    result = run("test", str(IDLE), "--env", "Lift", "--controller", "OSC")
    assert result.exit_code == 2 and "'OSC' is not one of 'OSC_POSE'" in flat(result.stderr)


def test_test_runs_a_policy_and_exits_1_when_an_episode_fails() -> None:
    result = run("test", str(IDLE), "--env", "Lift", "-n", "1", "--horizon", "20", "--workers", "1")
    assert result.exit_code == 1, result.output
    assert "Lift: 0/1 succeeded" in result.stdout and "horizon" in result.stdout


@pytest.mark.parametrize("command", ["stdio", "http"])
def test_server_commands_describe_their_options(command: str) -> None:
    result = run(command, "--help")
    assert result.exit_code == 0
    for option in ("--workers", "--runs-dir", "--submissions-dir", "--wait-budget", "--no-warm"):
        assert option in result.stdout


def test_http_defaults_to_port_8765_and_refuses_an_invalid_port() -> None:
    assert "8765" in run("http", "--help").stdout
    result = run("http", "--port", "0")
    assert result.exit_code == 2 and "Invalid value for '--port'" in result.stderr


def test_server_settings_out_of_range_are_refused_before_the_server_starts() -> None:
    message = refused(run("stdio", "--wait-budget", "9999"))
    assert message == "error: wait_budget_s=9999.0: input should be less than or equal to 600"


@pytest.mark.slow  # a fresh interpreter that imports the whole server
def test_python_m_server_is_the_same_command_line() -> None:
    done = subprocess.run([sys.executable, "-m", "roboscribe_mcp.server", "http", "--help"], capture_output=True,
                          text=True, timeout=60, cwd=REPO)
    assert done.returncode == 0, done.stderr
    assert "python -m roboscribe_mcp.server http" in done.stdout and "8765" in done.stdout


def test_record_refuses_a_two_arm_task_before_any_simulation(tmp_path) -> None:
    message = refused(run("record", str(IDLE), "--env", "TwoArmLift", "-o", str(tmp_path / "d.hdf5")))
    assert message == ("error: recording is built for single-arm tasks so far, and TwoArmLift is a two-arm task; "
                       "test_policy runs it. Run `roboscribe-mcp envs` for the single-arm tasks to record.")
    assert list(tmp_path.iterdir()) == []
