"""Every reference policy in resources/policies/ over 50 seeds, through the evaluation engine.

Prints a Markdown table: success rate, Wilson 95% interval, mean steps to success, seconds per episode
(wall time of the evaluation divided by its episodes, with the given number of workers).

    python bench/reference_policies.py [--seeds 50] [--workers 2] [--only door,lift]
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from roboscribe_mcp.models import EnvConfig  # noqa: E402
from roboscribe_mcp.models.eval import EvalRequest  # noqa: E402
from roboscribe_mcp.paths import resources_dir  # noqa: E402
from roboscribe_mcp.sim.engine import Engine  # noqa: E402
from roboscribe_mcp.sim.policy_files import load_policy_file, policy_constants  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=50)
    parser.add_argument("--seed-start", type=int, default=0)
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--only", default="", help="comma-separated policy file stems")
    args = parser.parse_args()
    wanted = {s.strip() for s in args.only.split(",") if s.strip()}
    paths = sorted((resources_dir() / "policies").glob("*.py"))
    if wanted:
        paths = [p for p in paths if p.stem in wanted]
    print(f"machine: {platform.node()}, {os.cpu_count()} cores; seeds {args.seed_start}-{args.seed_start + args.seeds - 1}")
    print()
    print("| policy | env | success | Wilson 95% | mean steps to success | s / episode |")
    print("|---|---|---|---|---|---|")
    with Engine(workers=args.workers) as engine:
        for path in paths:
            consts = policy_constants(path.read_text(encoding="utf-8"))
            if "ENV" not in consts:
                continue
            cfg = EnvConfig(env=str(consts["ENV"]), robot=str(consts.get("ROBOT", "Panda")),
                            controller=str(consts.get("CONTROLLER", "OSC_POSE")), horizon=int(consts.get("HORIZON", 500)),
                            configuration=consts.get("CONFIGURATION"))
            request = EvalRequest(config=cfg, episodes=args.seeds, seed_start=args.seed_start)
            started = time.perf_counter()
            report = engine.evaluate(load_policy_file(path), request)
            per_episode = (time.perf_counter() - started) / args.seeds
            steps = f"{report.mean_steps_to_success:.0f}" if report.mean_steps_to_success else "-"
            print(f"| {path.stem} | {cfg.env} | {report.succeeded}/{report.requested} ({report.success_rate:.0%}) | "
                  f"{report.wilson_low:.0%}-{report.wilson_high:.0%} | {steps} | {per_episode:.2f} |", flush=True)
            if report.failed:
                for cluster in report.failure_clusters[:3]:
                    print(f"|  | failures: {cluster.failure_class} x{cluster.count} seeds {cluster.seeds[:8]} | | | | |", flush=True)


if __name__ == "__main__":
    main()
