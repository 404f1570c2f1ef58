"""Fair scheduling across jobs: a short check submitted behind a long run, against the same check alone.

On one warm engine: (a) the short job alone; (b) the long job submitted first, the short one as soon as
the long one is running; the short job's time from submission to report is compared with (a), then the
long job is cancelled. Rounds alternate a and b so machine load hits both alike. Prints each time and
the ratio b/a (goal: under 2; a FIFO queue makes it about long/short, here 10).

    python bench/scheduling_fairness.py [--workers 2] [--long 40] [--short 4] [--horizon 150] [--rounds 2]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from roboscribe_mcp.models import EnvConfig  # noqa: E402
from roboscribe_mcp.models.eval import EvalRequest, PolicySource  # noqa: E402
from roboscribe_mcp.sim.engine import Engine  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
# Runs every step to the horizon, so each episode costs the same and the ratio is about scheduling only.
POLICY = REPO / "tests" / "policies" / "idle.py"


def timed(engine: Engine, source: PolicySource, request: EvalRequest) -> float:
    started = time.perf_counter()
    engine.evaluate(source, request)
    return time.perf_counter() - started


def behind_long(engine: Engine, source: PolicySource, short: EvalRequest, long: EvalRequest) -> float:
    running = threading.Event()
    job = engine.submit(source, long, on_progress=lambda p: p.state == "running" and running.set())
    try:
        running.wait(120)
        return timed(engine, source, short)
    finally:
        engine.cancel(job)
        engine.wait(job, None)
        engine.release(job)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--long", type=int, default=40, help="episodes of the job already running")
    parser.add_argument("--short", type=int, default=4, help="episodes of the check submitted after it")
    parser.add_argument("--horizon", type=int, default=150)
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    source = PolicySource(code=POLICY.read_text(encoding="utf-8"), filename=POLICY.name)
    config = EnvConfig(env="Lift", horizon=args.horizon)
    short = EvalRequest(config=config, episodes=args.short)
    long = EvalRequest(config=config, episodes=args.long, seed_start=1000)
    alone, shared = [], []
    with tempfile.TemporaryDirectory() as runs, Engine(workers=args.workers, runs_dir=Path(runs)) as engine:
        timed(engine, source, EvalRequest(config=config, episodes=args.workers))  # warm: envs made, sandboxes spare
        for _ in range(args.rounds):
            alone.append(timed(engine, source, short))
            shared.append(behind_long(engine, source, short, long))
    a, b = statistics.median(alone), statistics.median(shared)
    print(f"{args.short}-episode job alone:                 {', '.join(f'{t:.2f}' for t in alone)} s (median {a:.2f})")
    print(f"same job behind a {args.long}-episode job:       {', '.join(f'{t:.2f}' for t in shared)} s (median {b:.2f})")
    print(f"ratio behind/alone: {b / a:.2f} (goal < 2) on {args.workers} workers, horizon {args.horizon}")


if __name__ == "__main__":
    main()
