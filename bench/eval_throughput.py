"""Evaluation throughput against a bare robosuite loop measured in the same run.

(a) bare loop: the policy imported in this process, one env, reset_with_seed, step, _check_success;
(b) the engine with 1 worker; (c) the engine with 2 workers: same policy, same seeds, warm;
(a2) two bare loops in two processes at once, each on half the seeds: what this machine's cores give in parallel.
The four run interleaved, --rounds times (default 5), and the ratios are the medians over the rounds:
b/a (goal >= 1.0: per worker at least parity with the bare loop), c/a (goal >= 1.9 on 2 cores), and a2/a, the
ceiling that c/a is held to on this machine (two vCPUs that share a physical core give much less than 2).
Then the overhead of an evaluation beyond its episodes: warm (one episode on a warm engine, goal <= 0.2 s)
and cold (the first evaluation of a fresh engine in a fresh process, goal <= 2 s), and the first evaluation on an
engine whose workers are up (the MCP server starts them at launch, so this is what its first call pays).
Timings are wall clock: on a machine that others load, run it several times and read the spread.

    python bench/eval_throughput.py [--episodes 24] [--horizon 300] [--rounds 5] [--policy PATH] [--env Lift]
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from roboscribe_mcp.models import EnvConfig  # noqa: E402
from roboscribe_mcp.models.eval import EvalRequest  # noqa: E402
from roboscribe_mcp.paths import resources_dir  # noqa: E402
from roboscribe_mcp.sim.engine import Engine  # noqa: E402
from roboscribe_mcp.sim.worker.envs import make_env, reset_with_seed  # noqa: E402
from roboscribe_mcp.sim.policy_files import load_policy_file  # noqa: E402

REPO = Path(__file__).resolve().parent.parent


def default_policy() -> Path:
    reference = resources_dir() / "policies" / "lift.py"
    return reference if reference.is_file() else REPO / "tests" / "policies" / "lift_basic.py"


class BareLoop:
    """The policy run in-process on one env made beforehand: what the engine is measured against."""

    def __init__(self, policy_path: Path, cfg: EnvConfig) -> None:
        spec = importlib.util.spec_from_file_location("bench_policy", policy_path)
        self.policy = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(self.policy)
        self.cfg = cfg
        self.env = make_env(cfg)

    def run(self, seeds: list[int]) -> tuple[int, float, int]:
        """(steps, seconds, successes) over `seeds`."""
        steps = successes = 0
        started = time.perf_counter()
        for seed in seeds:
            obs = reset_with_seed(self.env, seed)
            self.policy.reset()
            for _ in range(self.cfg.horizon):
                obs, _, _, _ = self.env.step(self.policy.get_action(obs))
                steps += 1
                if self.env._check_success():
                    successes += 1
                    break
        return steps, time.perf_counter() - started, successes


class BareTwin:
    """A second bare loop in its own process, its env made beforehand, started on a line of seeds from stdin."""

    def __init__(self, policy_path: Path, cfg: EnvConfig) -> None:
        self.process = subprocess.Popen(
            [sys.executable, __file__, "--twin", "--env", cfg.env, "--horizon", str(cfg.horizon), "--policy", str(policy_path)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        if self.process.stdout.readline().strip() != "ready":
            raise RuntimeError("the second bare loop did not start")

    def start(self, seeds: list[int]) -> None:
        self.process.stdin.write(" ".join(map(str, seeds)) + "\n")
        self.process.stdin.flush()

    def result(self) -> tuple[int, float, int]:
        steps, seconds, successes = self.process.stdout.readline().split()
        return int(steps), float(seconds), int(successes)

    def close(self) -> None:
        self.process.stdin.close()
        self.process.wait(timeout=30)


def twin_main(policy_path: Path, cfg: EnvConfig) -> None:
    bare = BareLoop(policy_path, cfg)
    bare.run([0])
    print("ready", flush=True)
    for line in sys.stdin:
        steps, seconds, successes = bare.run([int(seed) for seed in line.split()])
        print(steps, seconds, successes, flush=True)


def parallel_bare(bare: BareLoop, twin: BareTwin, seeds: list[int]) -> tuple[int, float]:
    """(steps, seconds) of two bare loops run at once on the two halves of `seeds`: seconds is the slower one's."""
    half = len(seeds) // 2
    twin.start(seeds[half:])
    steps, seconds, _ = bare.run(seeds[:half])
    twin_steps, twin_seconds, _ = twin.result()
    return steps + twin_steps, max(seconds, twin_seconds)


def engine_run(engine: Engine, source, request: EvalRequest) -> tuple[int, float, int]:
    started = time.perf_counter()
    report = engine.evaluate(source, request)
    return report.sim_steps, time.perf_counter() - started, report.succeeded


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=24)
    parser.add_argument("--horizon", type=int, default=300)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--env", default="Lift")
    parser.add_argument("--policy", type=Path, default=None)
    parser.add_argument("--twin", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    policy_path = args.policy or default_policy()
    cfg = EnvConfig(env=args.env, horizon=args.horizon)
    if args.twin:
        return twin_main(policy_path, cfg)
    seeds = list(range(args.episodes))
    source = load_policy_file(policy_path)
    request = EvalRequest(config=cfg, seeds=seeds, episodes=len(seeds))
    one = EvalRequest(config=cfg, seeds=[seeds[0]], episodes=1)
    print(f"machine: {platform.node()} {os.cpu_count()} cores, {platform.processor() or platform.machine()}, "
          f"load {os.getloadavg()[0]:.1f}; policy {policy_path.name}, {args.env}, {len(seeds)} episodes, horizon {args.horizon}")

    runs = Path(tempfile.mkdtemp(prefix="roboscribe-bench-"))
    # The first evaluation of this process: a fresh engine, its workers and sandboxes started by it.
    started = time.perf_counter()
    engine_1 = Engine(workers=1, runs_dir=runs / "1")
    cold_steps, cold_time, _ = engine_run(engine_1, source, one)
    cold_wall = time.perf_counter() - started

    # The MCP server starts its workers at launch, so its first call finds them up: a fresh engine, started, its
    # worker's first answer awaited (a request that makes no env), then the first evaluation.
    engine_s = Engine(workers=1, runs_dir=runs / "s")
    engine_s.start()
    engine_s.pool.call({"op": "env_kwargs", "args": {"cfg": cfg}})
    started = time.perf_counter()
    started_steps, _, _ = engine_run(engine_s, source, one)
    started_wall = time.perf_counter() - started
    engine_s.close()

    bare = BareLoop(policy_path, cfg)
    bare.run(seeds[:1])
    twin = BareTwin(policy_path, cfg)
    engine_2 = Engine(workers=2, runs_dir=runs / "2")
    engine_run(engine_2, source, one)
    rates: dict[str, list[float]] = {"a": [], "b": [], "c": [], "a2": []}
    warm: list[float] = []
    try:
        for round_index in range(args.rounds):
            a_steps, a_time, a_ok = bare.run(seeds)
            b_steps, b_time, b_ok = engine_run(engine_1, source, request)
            c_steps, c_time, c_ok = engine_run(engine_2, source, request)
            a2_steps, a2_time = parallel_bare(bare, twin, seeds)
            one_steps, one_time, _ = engine_run(engine_1, source, one)
            warm.append(one_time - one_steps * a_time / a_steps)
            for key, steps, seconds in (("a", a_steps, a_time), ("b", b_steps, b_time), ("c", c_steps, c_time), ("a2", a2_steps, a2_time)):
                rates[key].append(steps / seconds)
            print(f"round {round_index + 1}: (a) {a_steps / a_time:7.1f} steps/s {a_ok}/{len(seeds)} ok   "
                  f"(b) {b_steps / b_time:7.1f} {b_ok}/{len(seeds)}   (c) {c_steps / c_time:7.1f} {c_ok}/{len(seeds)}   "
                  f"b/a {b_steps / b_time / (a_steps / a_time):.3f}  c/a {c_steps / c_time / (a_steps / a_time):.3f}  "
                  f"a2/a {a2_steps / a2_time / (a_steps / a_time):.3f}   "
                  f"load {os.getloadavg()[0]:.1f}")
    finally:
        engine_1.close()
        engine_2.close()
        twin.close()
        bare.env.close()

    b_over_a = statistics.median(b / a for a, b in zip(rates["a"], rates["b"]))
    c_over_a = statistics.median(c / a for a, c in zip(rates["a"], rates["c"]))
    a_rate = statistics.median(rates["a"])
    print(f"b/a = {b_over_a:.3f}   (median of {args.rounds}; goal >= 1.0)")
    a2_over_a = statistics.median(a2 / a for a, a2 in zip(rates["a"], rates["a2"]))
    print(f"c/a = {c_over_a:.3f}   (median of {args.rounds}; goal >= 1.9 on 2 cores)")
    print(f"a2/a = {a2_over_a:.3f}  (two bare loops at once: the most 2 workers can reach here; c/a2 = {c_over_a / a2_over_a:.3f})")
    print(f"overhead beyond the episodes, 1 worker: warm {statistics.median(warm):.3f} s (goal <= 0.2 s), "
          f"cold {cold_wall - cold_steps / a_rate:.2f} s (first evaluation of this process, its worker started by it; goal <= 2 s), "
          f"first evaluation on a started engine (the server's first call) {started_wall - started_steps / a_rate:.2f} s")


if __name__ == "__main__":
    main()
