"""The worker's fast step against robosuite's own step, per robot: speed and the largest difference.

For each robot, two envs made alike step through the same random actions from the same initial state, one with
robosuite's step and one with the fast step (roboscribe_mcp/sim/worker/fast_step.py), interleaved step by step so
both see the same machine load. Prints robosuite's ms per step, the fast step's, their ratio, and the largest
difference in qpos, qvel, actuator commands, observations and reward over all the steps (0 means bit for bit).

    python bench/fast_step.py [--robots all|Panda,Sawyer] [--env Lift] [--controller OSC_POSE] [--steps 1000]
"""

from __future__ import annotations

import argparse
import os
import platform

os.environ.setdefault("MUJOCO_GL", "egl")

from roboscribe_mcp.models import EnvConfig  # noqa: E402
from roboscribe_mcp.models.common import SUPPORTED_ROBOTS  # noqa: E402
from roboscribe_mcp.sim.worker.fast_step import compare_with_robosuite  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--robots", default="all")
    parser.add_argument("--env", default="Lift")
    parser.add_argument("--controller", default="OSC_POSE")
    parser.add_argument("--steps", type=int, default=1000)
    args = parser.parse_args()
    robots = SUPPORTED_ROBOTS if args.robots == "all" else tuple(args.robots.split(","))
    print(f"machine: {platform.node()} {os.cpu_count()} cores, {platform.processor() or platform.machine()}, "
          f"load {os.getloadavg()[0]:.1f}; {args.env}, {args.controller}, {args.steps} steps per robot")
    for robot in robots:
        result = compare_with_robosuite(EnvConfig(env=args.env, robot=robot, controller=args.controller), steps=args.steps)
        plain, fast = result.plain_s / result.steps * 1e3, result.fast_s / result.steps * 1e3
        print(f"{robot:8s} robosuite {plain:6.2f} ms/step   fast {fast:6.2f} ms/step   {plain / fast:5.2f}x   "
              f"largest difference {result.worst:.3g}")


if __name__ == "__main__":
    main()
