"""Every reference policy in resources/policies/ over 50 seeds, through the evaluation engine.

Prints a Markdown table: success rate, Wilson 95% interval, mean steps to success, seconds per episode
(wall time of the evaluation divided by its episodes, with the given number of workers).

    python bench/reference_policies.py [--seeds 50] [--workers 2] [--only door,lift]
    python bench/reference_policies.py --robots all [--only lift,stack]

With --robots, each robot-generic policy (the ones with a robot-constants block; by default the matrix tasks
Lift, Stack, PickPlaceCan, NutAssemblySquare and Door) is rendered for every robot from its card, as
roboscribe://reference/{name}/{robot} serves it, and the table has a row per policy and a column per robot.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from datetime import date
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from roboscribe_mcp.models import EnvConfig  # noqa: E402
from roboscribe_mcp.models.common import SUPPORTED_ROBOTS  # noqa: E402
from roboscribe_mcp.models.eval import EvalReport, EvalRequest, FailureCluster, PolicySource  # noqa: E402
from roboscribe_mcp.paths import resources_dir  # noqa: E402
from roboscribe_mcp.sim.engine import Engine  # noqa: E402
from roboscribe_mcp.sim.policy_files import load_policy_file, policy_constants  # noqa: E402
from roboscribe_mcp.sim.robot_cards import ROBOT_BLOCK_START, load_robot_card, resolve_robot, with_robot_constants  # noqa: E402

MATRIX_POLICIES = ("lift", "stack", "pick_place_can", "nut_assembly_square", "door")


def _evaluate(engine: Engine, source: PolicySource, seeds: int, seed_start: int) -> tuple[EnvConfig, EvalReport, float]:
    consts = policy_constants(source.code)
    cfg = EnvConfig(env=str(consts["ENV"]), robot=str(consts.get("ROBOT", "Panda")),
                    controller=str(consts.get("CONTROLLER", "OSC_POSE")), horizon=int(consts.get("HORIZON", 500)),
                    configuration=consts.get("CONFIGURATION"))
    started = time.perf_counter()
    report = engine.evaluate(source, EvalRequest(config=cfg, episodes=seeds, seed_start=seed_start))
    return cfg, report, (time.perf_counter() - started) / seeds


def _cluster(c: FailureCluster) -> str:
    ended = f" ({c.object_end})" if c.object_end else ""
    return f"{c.failure_class} x{c.count}{ended} seeds {c.seeds[:8]}"


def _failures(report: EvalReport) -> str:
    return "; ".join(_cluster(c) for c in report.failure_clusters[:3])


def per_policy(engine: Engine, paths: list[Path], args: argparse.Namespace) -> None:
    print("| policy | env | success | Wilson 95% | mean steps to success | s / episode |")
    print("|---|---|---|---|---|---|")
    for path in paths:
        if "ENV" not in policy_constants(path.read_text(encoding="utf-8")):
            continue
        cfg, report, per_episode = _evaluate(engine, load_policy_file(path), args.seeds, args.seed_start)
        steps = f"{report.mean_steps_to_success:.0f}" if report.mean_steps_to_success else "-"
        print(f"| {path.stem} | {cfg.env} | {report.succeeded}/{report.requested} ({report.success_rate:.0%}) | "
              f"{report.wilson_low:.0%}-{report.wilson_high:.0%} | {steps} | {per_episode:.2f} |", flush=True)
        if report.failed:
            for cluster in report.failure_clusters[:3]:
                print(f"|  | failures: {_cluster(cluster)} | | | | |", flush=True)


def across_robots(engine: Engine, paths: list[Path], robots: list[str], args: argparse.Namespace) -> None:
    cells: dict[tuple[str, str], str] = {}
    envs: dict[str, str] = {}
    for robot in robots:
        card = load_robot_card(robot)
        for path in paths:
            code = path.read_text(encoding="utf-8")
            if ROBOT_BLOCK_START not in code:
                continue
            source = PolicySource(code=with_robot_constants(code, card), filename=f"{path.stem}_{robot}.py")
            cfg, report, per_episode = _evaluate(engine, source, args.seeds, args.seed_start)
            envs[path.stem] = cfg.env
            cells[path.stem, robot] = (f"{report.succeeded}/{report.requested} "
                                       f"({report.wilson_low:.0%}-{report.wilson_high:.0%})")
            # progress on stderr, so stdout stays the table
            print(f"{cfg.env} {robot}: {cells[path.stem, robot]}, {per_episode:.2f} s/episode"
                  + (f"; {_failures(report)}" if report.failed else ""), file=sys.stderr, flush=True)
    stems = [p.stem for p in paths if p.stem in envs]
    print("| env | " + " | ".join(robots) + " |")
    print("|---|" + "---|" * len(robots))
    for stem in stems:
        print(f"| {envs[stem]} | " + " | ".join(cells.get((stem, r), "-") for r in robots) + " |")
    print()
    print(f"Success over seeds {args.seed_start}-{args.seed_start + args.seeds - 1} (Wilson 95% interval), "
          f"OSC_POSE, control_freq 20; {date.today().isoformat()}.")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=50)
    parser.add_argument("--seed-start", type=int, default=0)
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--only", default="", help="comma-separated policy file stems")
    parser.add_argument("--robots", default="", help="'all' or comma-separated robots: the table across robots")
    args = parser.parse_args()
    wanted = {s.strip() for s in args.only.split(",") if s.strip()}
    robots = ([] if not args.robots else list(SUPPORTED_ROBOTS) if args.robots.strip().lower() == "all"
              else [resolve_robot(r) for r in args.robots.split(",") if r.strip()])
    if robots and not wanted:
        wanted = set(MATRIX_POLICIES)
    paths = sorted((resources_dir() / "policies").glob("*.py"))
    if wanted:
        paths = [p for p in paths if p.stem in wanted]
    if robots:
        paths.sort(key=lambda p: MATRIX_POLICIES.index(p.stem) if p.stem in MATRIX_POLICIES else len(MATRIX_POLICIES))
    print(f"machine: {platform.node()}, {os.cpu_count()} cores, {platform.machine()}; "
          f"seeds {args.seed_start}-{args.seed_start + args.seeds - 1}")
    print()
    with Engine(workers=args.workers) as engine:
        if robots:
            across_robots(engine, paths, robots, args)
        else:
            per_policy(engine, paths, args)


if __name__ == "__main__":
    main()
