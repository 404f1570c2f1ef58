"""Evaluation throughput against a bare robosuite loop measured in the same run.

(a) bare loop: the policy imported in this process, one env, reset_with_seed, step, _check_success;
(b) the engine with 1 worker; (c) the engine with 2 workers: same policy, same seeds, warm.
Prints steps per second for each and the ratios b/a and c/a (goals: >= 0.95 and >= 1.8 on 2 cores), and the
overhead of an evaluation beyond its episodes, cold (fresh engine: goal <= 3 s) and warm (goal <= 0.3 s).

    python bench/eval_throughput.py [--episodes 24] [--horizon 300] [--policy PATH] [--env Lift]
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import platform
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from roboscribe_mcp.models import EnvConfig  # noqa: E402
from roboscribe_mcp.models.eval import EvalRequest  # noqa: E402
from roboscribe_mcp.paths import resources_dir  # noqa: E402
from roboscribe_mcp.sim.engine import Engine  # noqa: E402
from roboscribe_mcp.sim.envs import make_env, reset_with_seed  # noqa: E402
from roboscribe_mcp.sim.policy_files import load_policy_file  # noqa: E402

REPO = Path(__file__).resolve().parent.parent


def default_policy() -> Path:
    reference = resources_dir() / "policies" / "lift.py"
    return reference if reference.is_file() else REPO / "tests" / "policies" / "lift_basic.py"


def bare_loop(policy_path: Path, cfg: EnvConfig, seeds: list[int]) -> tuple[int, float, int]:
    """(steps, seconds, successes) of the policy run in-process, the env made beforehand."""
    spec = importlib.util.spec_from_file_location("bench_policy", policy_path)
    policy = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(policy)
    env = make_env(cfg)
    reset_with_seed(env, seeds[0])
    steps = successes = 0
    started = time.perf_counter()
    for seed in seeds:
        obs = reset_with_seed(env, seed)
        policy.reset()
        for _ in range(cfg.horizon):
            obs, _, _, _ = env.step(policy.get_action(obs))
            steps += 1
            if env._check_success():
                successes += 1
                break
    elapsed = time.perf_counter() - started
    env.close()
    return steps, elapsed, successes


def engine_run(engine: Engine, source, request: EvalRequest) -> tuple[int, float, int]:
    started = time.perf_counter()
    report = engine.evaluate(source, request)
    return report.sim_steps, time.perf_counter() - started, report.succeeded


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=24)
    parser.add_argument("--horizon", type=int, default=300)
    parser.add_argument("--env", default="Lift")
    parser.add_argument("--policy", type=Path, default=None)
    args = parser.parse_args()
    policy_path = args.policy or default_policy()
    cfg = EnvConfig(env=args.env, horizon=args.horizon)
    seeds = list(range(args.episodes))
    source = load_policy_file(policy_path)
    request = EvalRequest(config=cfg, seeds=seeds, episodes=len(seeds))
    print(f"machine: {platform.node()} {os.cpu_count()} cores, {platform.processor() or platform.machine()}; "
          f"policy {policy_path.name}, {args.env}, {len(seeds)} episodes, horizon {args.horizon}")

    a_steps, a_time, a_ok = bare_loop(policy_path, cfg, seeds)
    a_sps = a_steps / a_time
    print(f"(a) bare loop      {a_steps:6d} steps {a_time:7.2f} s {a_sps:8.1f} steps/s  {a_ok}/{len(seeds)} ok")

    runs = Path(tempfile.mkdtemp(prefix="roboscribe-bench-"))
    results = {}
    for workers in (1, 2):
        with Engine(workers=workers, runs_dir=runs / str(workers)) as engine:
            cold_steps, cold_time, _ = engine_run(engine, source, request)
            steps, elapsed, ok = engine_run(engine, source, request)
            # One short episode, to see what an evaluation costs beyond its simulation when warm.
            one = EvalRequest(config=cfg, seeds=[seeds[0]], episodes=1)
            one_steps, one_time, _ = engine_run(engine, source, one)
        results[workers] = (steps, elapsed, ok, cold_steps, cold_time, one_steps, one_time)
        print(f"({'b' if workers == 1 else 'c'}) engine {workers} worker{'s' if workers > 1 else ' '} {steps:6d} steps {elapsed:7.2f} s "
              f"{steps / elapsed:8.1f} steps/s  {ok}/{len(seeds)} ok")

    b, c = results[1], results[2]
    print(f"b/a = {(b[0] / b[1]) / a_sps:.3f}   (goal >= 0.95)")
    print(f"c/a = {(c[0] / c[1]) / a_sps:.3f}   (goal >= 1.8 on 2 cores)")
    cold_overhead = b[4] - b[3] / a_sps
    warm_overhead = b[6] - b[5] / a_sps
    print(f"overhead beyond the episodes, 1 worker: cold {cold_overhead:.2f} s (goal <= 3 s), warm {warm_overhead:.3f} s (goal <= 0.3 s)")


if __name__ == "__main__":
    main()
