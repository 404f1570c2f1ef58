"""The standalone agent on scripted runs: iterations to the threshold and wall time per iteration.

A scripted model (tests/fake_model.py, on loopback, through the real openai SDK) drives `roboscribe-mcp run`'s loop
on Lift: it writes a policy whose gripper opens instead of closing (0 successes), reads the diagnosis, fixes the
sign with one edit_policy block, tests again and submits. So the figures are the loop's and the simulator's, with
no model latency: what a run costs beyond the model's own time.

    PYTHONPATH=. python bench/agent_scripted.py [--episodes 10] [--verify 10] [--horizon 150] [--rounds 2]
"""

from __future__ import annotations

import argparse
import logging
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

import anyio

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OPENAI_API_KEY", "sk-bench-not-a-real-key-000000")

from roboscribe_mcp.agent.config import AgentConfig  # noqa: E402
from roboscribe_mcp.agent.run import execute, prepare  # noqa: E402
from roboscribe_mcp.models.plan import PhasePlan  # noqa: E402
from roboscribe_mcp.server import ServerSettings  # noqa: E402
from tests.fake_model import Call, FakeModel, reply  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
GOOD = (REPO / "tests" / "policies" / "lift_basic.py").read_text(encoding="utf-8")
CLOSE, OPEN = "tgt = cube.copy(); a[6] = 1", "tgt = cube.copy(); a[6] = -1"
BROKEN = GOOD.replace(CLOSE, OPEN)
PLAN = PhasePlan(task="lift the cube", env="Lift", phases=[
    {"name": "reach", "goal": "above the cube", "strategy": "servo to cube_pos + 8 cm", "exit_condition": "within 1 cm"},
    {"name": "descend", "goal": "around the cube", "strategy": "servo down", "exit_condition": "within 8 mm"},
    {"name": "grasp", "goal": "fingers closed", "strategy": "close for 15 steps", "exit_condition": "15 steps"},
    {"name": "lift", "goal": "cube up", "strategy": "servo up, gripper closed", "exit_condition": "success"}])


def one_run(args: argparse.Namespace, folder: Path) -> dict:
    script = [reply(Call("write_policy", {"code": BROKEN})), reply(Call("test_policy", {})),
              reply(Call("edit_policy", {"edits": [{"search": OPEN, "replace": CLOSE}]})),
              reply(Call("test_policy", {})), reply(Call("submit_policy", {}))]
    settings = ServerSettings(submissions_dir=folder / "policies", submit_episodes=args.verify)
    with FakeModel(script) as fake:
        config = AgentConfig(task="lift the cube", model="openai:gpt-4o", base_url=fake.url + "/v1",
                             test_episodes=args.episodes, horizon=args.horizon, report_video=False)
        prep = prepare(config, settings, folder / "run", PLAN)
        start = time.perf_counter()
        state = anyio.run(execute, prep, None, None, False)
        wall = time.perf_counter() - start
    return {"iterations": len(state.iterations), "success": [it.success_rate for it in state.iterations],
            "verified": state.submission["success_rate"], "wall": wall,
            "per_iteration": [it.seconds for it in state.iterations]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--verify", type=int, default=10)
    parser.add_argument("--horizon", type=int, default=150)
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    print(f"{platform.node()}: {os.cpu_count()} cores, {platform.processor() or platform.machine()}, "
          f"python {platform.python_version()}")
    results = []
    for r in range(args.rounds):
        with tempfile.TemporaryDirectory() as tmp:
            out = one_run(args, Path(tmp))
        results.append(out)
        print(f"round {r + 1}: {out['iterations']} iterations to threshold, success {out['success']}, verified "
              f"{out['verified']:.2f}, test wall per iteration {[f'{s:.1f}' for s in out['per_iteration']]} s, "
              f"whole run {out['wall']:.1f} s")
    per_it = [s for out in results for s in out["per_iteration"]]
    print(f"median test wall per iteration {statistics.median(per_it):.1f} s; median whole run "
          f"{statistics.median(o['wall'] for o in results):.1f} s ({args.episodes} test episodes, {args.verify} "
          f"verification episodes, horizon {args.horizon})")


if __name__ == "__main__":
    main()
