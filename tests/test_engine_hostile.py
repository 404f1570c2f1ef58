"""Hostile policies: each gets its own clear outcome in time, leaves no process behind, and the next run works."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import pytest

from roboscribe_mcp.models import EnvConfig
from roboscribe_mcp.models.eval import EvalRequest, PolicySource
from roboscribe_mcp.sim.engine import Engine
from roboscribe_mcp.sim.sandbox.handle import SandboxLimits, level_from_report, level_note
from tests.conftest import policy_code

SECRET = "sk-test-do-not-leak-4242"
pytestmark = pytest.mark.slow  # the hostile corpus: dozens of sandboxes killed on purpose
# Unique to this test run, so a concurrent run elsewhere on the machine is not mistaken for ours.
MARKER = f"98765{os.getpid()}"

IDLE = "import numpy as np\nPHASE = 'idle'\ndef reset():\n    pass\n"

HOSTILE = {
    "loop_in_get_action": (IDLE + "def get_action(obs):\n    while True:\n        pass\n", "step_timeout", "did not return within"),
    "loop_at_import": ("while True:\n    pass\n" + IDLE + "def get_action(obs):\n    return np.zeros(7)\n", "step_timeout", "did not finish importing"),
    "memory_bomb": (IDLE + "def get_action(obs):\n    hog = []\n    while True:\n        hog.append(np.empty(50_000_000))\n", "memory_limit", "address-space limit"),
    "segfault": ("import ctypes\n" + IDLE + "def get_action(obs):\n    return ctypes.string_at(0)\n", "crash", "segmentation fault"),
    "os_exit": ("import os\n" + IDLE + "def get_action(obs):\n    os._exit(3)\n", "crash", "exited with code 3"),
    "sys_exit": ("import sys\n" + IDLE + "def get_action(obs):\n    sys.exit(4)\n", "exception", "SystemExit"),
    "nan_action": (IDLE + "def get_action(obs):\n    return np.full(7, np.nan)\n", "invalid_action", "non-finite"),
    "wrong_shape": (IDLE + "def get_action(obs):\n    return np.zeros(3)\n", "invalid_action", "returned 3 values"),
    "api_key": ("import os\n" + IDLE + "def get_action(obs):\n    raise RuntimeError('key=' + str(os.environ.get('OPENAI_API_KEY')))\n", "exception", "key=None"),
    "gc_hunt": ("import gc\n" + IDLE + "def get_action(obs):\n"
                "    found = [o for o in gc.get_objects() if type(o).__name__ in ('Lift', 'MjSim', 'MjData')]\n"
                "    if found:\n        raise RuntimeError('found the simulator')\n    return np.zeros(7)\n", "horizon", None),
    # Bounded at 2000 forks of sleeping children, so a missing cap cannot exhaust the machine's process table.
    "fork_bomb": ("import os, time\n" + IDLE + "def get_action(obs):\n    for _ in range(2000):\n        if os.fork() == 0:\n"
                  "            time.sleep(60)\n            os._exit(0)\n    return np.zeros(7)\n",
                  "exception", "the policy hit the sandbox's cap of 64 processes"),
    "grandchild": ("import subprocess, sys\n" + IDLE +
                   f"CHILD = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep({MARKER})'])\n"
                   "def get_action(obs):\n    while True:\n        pass\n", "step_timeout", "did not return within"),
}


def _children_by_parent() -> dict[int, list[int]]:
    children: dict[int, list[int]] = {}
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            stat = Path(f"/proc/{pid}/stat").read_text(encoding="utf-8", errors="replace")
        except OSError:
            continue
        # The command name may hold spaces and parentheses: the parent id follows the last ')'.
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        children.setdefault(ppid, []).append(int(pid))
    return children


def _descendants(roots: list[int]) -> list[int]:
    children, found, todo = _children_by_parent(), [], list(roots)
    while todo:
        kids = children.get(todo.pop(), [])
        found.extend(kids)
        todo.extend(kids)
    return found


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def _leftovers(engine: Engine) -> list[str]:
    """What a finished evaluation of this engine left behind: processes beyond each worker's one spare sandbox.

    Only this engine's workers' descendants count (another roboscribe-mcp server may run on the machine),
    plus anything carrying this test run's marker, wherever it was reparented to.
    """
    found = [_cmdline(int(pid))[:120] for pid in filter(str.isdigit, os.listdir("/proc")) if MARKER in _cmdline(int(pid))]
    workers = engine.worker_pids()
    below = [cmd for cmd in map(_cmdline, _descendants(workers)) if cmd and MARKER not in cmd]
    # Each worker keeps one spare sandbox warm (a relay parent plus the confined child): that is not a leftover.
    return found + (below if len(below) > 2 * len(workers) else [])


def _no_leftovers_within(engine: Engine, seconds: float) -> list[str]:
    deadline = time.monotonic() + seconds
    while True:
        left = _leftovers(engine)
        if not left or time.monotonic() > deadline:
            return left
        time.sleep(0.05)


@pytest.fixture(scope="module")
def engine(tmp_path_factory):
    os.environ["OPENAI_API_KEY"] = SECRET
    try:
        with Engine(workers=1, runs_dir=tmp_path_factory.mktemp("runs"),
                    limits=SandboxLimits(address_space_bytes=1536 * 1024**2)) as eng:
            yield eng
    finally:
        os.environ.pop("OPENAI_API_KEY", None)


def _request(horizon: int = 30, episodes: int = 1) -> EvalRequest:
    return EvalRequest(config=EnvConfig(env="Lift", horizon=horizon), episodes=episodes, step_timeout_s=1.0, import_timeout_s=3.0)


@pytest.mark.parametrize("name", sorted(HOSTILE))
def test_hostile_policy_gets_its_own_outcome_in_time_and_the_next_run_works(engine, name):
    code, outcome, evidence = HOSTILE[name]
    started = time.monotonic()
    report = engine.evaluate(PolicySource(code=code, filename=f"{name}.py"), _request())
    elapsed = time.monotonic() - started
    episode = report.episodes[0]
    assert episode.outcome == outcome, episode
    assert report.requested == report.succeeded + report.failed == 1
    if evidence:
        assert evidence in (episode.error or ""), episode.error
    # The import deadline plus start-up slack, stretched on a machine busier than its cores (pytest -n 2 at load 5
    # took 11.4 s for api_key): "in time" means the deadlines held, not that the machine is fast.
    busy = max(1.0, os.getloadavg()[0] / (os.cpu_count() or 1))
    assert elapsed < 3.0 + 6.0 * busy, f"{name} took {elapsed:.1f} s at load {os.getloadavg()[0]:.1f}"
    assert SECRET not in json.dumps(report.model_dump(mode="json"))
    assert _no_leftovers_within(engine, 5.0) == []
    follow_up = engine.evaluate(PolicySource(code=policy_code("lift_basic.py")), _request(horizon=120))
    assert follow_up.succeeded == 1, follow_up.diagnosis


def test_print_flood_is_captured_bounded_and_the_policy_still_succeeds(engine):
    code = policy_code("lift_basic.py").replace("def get_action(obs):\n", "def get_action(obs):\n    print('x' * 10_000_000)\n", 1)
    report = engine.evaluate(PolicySource(code=code, filename="flood.py"), _request(horizon=120))
    episode = report.episodes[0]
    assert episode.success
    assert episode.output_chars >= 10_000_000 * 50
    assert 0 < len(episode.output) <= 8192


def test_a_raised_output_limit_keeps_that_much_of_what_the_policy_printed(engine):
    code = IDLE + "def get_action(obs):\n    print('y' * 50_000)\n    return np.zeros(7)\n"
    request = _request(horizon=3).model_copy(update={"output_limit": 30_000})
    episode = engine.evaluate(PolicySource(code=code), request).episodes[0]
    assert len(episode.output) == 30_000 and episode.output_chars >= 150_000
    default = engine.evaluate(PolicySource(code=code), _request(horizon=3)).episodes[0]
    assert len(default.output) == 8192


def test_exception_reports_the_line_in_the_policy_file(engine):
    code = IDLE + "def get_action(obs):\n    x = obs['no_such_key']\n    return np.zeros(7)\n"
    episode = engine.evaluate(PolicySource(code=code), _request()).episodes[0]
    assert episode.outcome == "exception"
    assert episode.error_type == "KeyError"
    assert episode.error_line == 6
    assert "policy line 6" in episode.error


def test_sandbox_level_in_force_is_reported(engine):
    report = engine.evaluate(PolicySource(code=policy_code("idle.py")), _request(horizon=5))
    level = report.sandbox
    assert level.separate_process and level.env_scrubbed
    assert "address_space_bytes" in level.rlimits
    assert level.network in ("none", "open")
    assert level.process_cap == SandboxLimits().processes and level.process_cap_by
    assert f"at most {level.process_cap} processes" in report.diagnosis


def test_a_sandbox_level_claims_nothing_its_report_did_not_measure():
    level = level_from_report({})
    assert not level.separate_process and not level.env_scrubbed and not level.pid_one
    assert (level.network, level.filesystem, level.process_cap) == ("unknown", "none", None)
    assert level_note(level) == ("Sandbox: NOT a separate process, limits none, no process cap, network unknown, "
                                 "filesystem none, namespaces none, environment NOT scrubbed.")


def test_closing_the_engine_leaves_no_sandbox_behind(tmp_path):
    with Engine(workers=1, runs_dir=tmp_path) as eng:
        eng.evaluate(PolicySource(code=policy_code("idle.py")), _request(horizon=3))
        # The worker starts its spare just after it reports the evaluation's end: give it a moment.
        deadline = time.monotonic() + 5.0
        while not (sandboxes := _sandboxes_of(eng)) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert sandboxes, "the worker should hold a spare sandbox while open"
    deadline = time.monotonic() + 5.0
    while _alive(sandboxes) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(sandboxes)


def _sandboxes_of(engine: Engine) -> list[int]:
    return [pid for pid in _descendants(engine.worker_pids()) if "sandbox/child.py" in _cmdline(pid)]


def _alive(pids: list[int]) -> list[int]:
    return [pid for pid in pids if "sandbox/child.py" in _cmdline(pid)]
