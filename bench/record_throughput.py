"""Recording throughput: `record` with 1 and 2 workers against a bare robosuite loop writing the same data.

(a) bare loop: the policy imported in this process, one env made beforehand (with camera observations when
--cameras is given), each successful episode's states, actions, rewards, dones and obs written to HDF5 with the
same compression; no sandbox, no verification replay. (b) `record` with 1 worker, (c) with 2 workers, each with
--verify none (the single pass: the episode collects the arrays, nothing is replayed) and --verify all (each kept
demo also replayed from its initial state and its states compared): each a fresh call, so its worker start and env
make are in its time (the figure a user sees). Without cameras always, with --cameras (arrays from the replay, so
verify makes no difference there: --verify all only) when given; rounds interleaved. The figures are demos per
second, medians over the rounds, and the ratios b/a and c/a (goal for c/a without cameras: >= 1.7). Without
cameras (a2) also runs two bare loops at once in two processes, half the demos each: a2/a is what two processes
gain on this machine at the time, the ceiling of c/a. Each recording also prints when its first demo arrived, its
rate after that one (the rate that a long recording, -n 100, approaches) and its worker time per kept step.

    python bench/record_throughput.py [--demos 100] [--horizon 150] [--rounds 1] [--cameras agentview] [--size 84]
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

import h5py  # noqa: E402
import numpy as np  # noqa: E402

from roboscribe_mcp.sim.policy_files import load_policy_file  # noqa: E402
from roboscribe_mcp.sim.record import COMPRESSION, RecordOptions, record  # noqa: E402
from roboscribe_mcp.sim.requests import build_request  # noqa: E402
from roboscribe_mcp.sim.worker.envs import env_kwargs, quiet_robosuite, reset_with_seed  # noqa: E402
from roboscribe_mcp.sim.worker.recording import RecordSpec  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
POLICY = REPO / "tests" / "policies" / "lift_basic.py"


def bare_loop(env, policy, horizon: int, demos: int, out: Path) -> tuple[float, int]:
    """Seconds to write `demos` successful episodes, the way a hand-written recording script would, and its env steps."""
    started = time.perf_counter()
    kept = seed = steps = 0
    with h5py.File(out, "w") as f:
        data = f.create_group("data")
        while kept < demos:
            obs = reset_with_seed(env, seed)
            policy.reset()
            seed += 1
            states, actions, rewards, frames = [], [], [], [obs]
            success = False
            for _ in range(horizon):
                states.append(env.sim.get_state().flatten())
                action = policy.get_action(obs)
                obs, reward, _, _ = env.step(action)
                steps += 1
                actions.append(action)
                rewards.append(reward)
                frames.append(obs)
                if env._check_success():
                    success = True
                    break
            if not success:
                continue
            group = data.create_group(f"demo_{kept}")
            for name, value in (("states", states), ("actions", actions), ("rewards", rewards)):
                group.create_dataset(name, data=np.array(value), **COMPRESSION)
            dones = np.zeros(len(actions), dtype=np.int64)
            dones[-1] = 1
            group.create_dataset("dones", data=dones, **COMPRESSION)
            for key in frames[0]:
                stacked = np.stack([np.atleast_1d(o[key]) for o in frames])
                group.create_dataset(f"obs/{key}", data=stacked[:-1], **COMPRESSION)
                group.create_dataset(f"next_obs/{key}", data=stacked[1:], **COMPRESSION)
            group.attrs["num_samples"] = len(actions)
            kept += 1
    return time.perf_counter() - started, steps


def twin_main(policy, env, horizon: int) -> None:
    """The second bare loop of (a2): 'DEMOS PATH' lines on stdin, the seconds each took on stdout."""
    print("ready", flush=True)
    for line in sys.stdin:
        demos, out = line.split()
        seconds, _ = bare_loop(env, policy, horizon, int(demos), Path(out))
        print(seconds, flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--demos", type=int, default=100)
    parser.add_argument("--horizon", type=int, default=150)
    parser.add_argument("--rounds", type=int, default=1)
    parser.add_argument("--cameras", default="", help="cameras to time a recording with too, e.g. agentview")
    parser.add_argument("--size", type=int, default=84)
    parser.add_argument("--twin", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()

    quiet_robosuite()
    import robosuite

    spec = importlib.util.spec_from_file_location("bench_policy", POLICY)
    policy = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(policy)
    source = load_policy_file(POLICY)
    request = build_request("Lift", horizon=args.horizon, episodes=1)
    cameras = tuple(c for c in args.cameras.split(",") if c)
    if args.twin:
        return twin_main(policy, robosuite.make(**env_kwargs(request.config)), args.horizon)
    envs = {False: robosuite.make(**env_kwargs(request.config)),
            True: robosuite.make(**env_kwargs(request.config, cameras, args.size))}
    twin = subprocess.Popen([sys.executable, __file__, "--twin", "--horizon", str(args.horizon)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    if twin.stdout.readline().strip() != "ready":
        raise RuntimeError("the second bare loop did not start")
    rates: dict[tuple[str, bool], list[float]] = {}
    firsts: dict[tuple[str, bool], list[float]] = {}
    modes = (False, True) if cameras else (False,)
    notes: list[str] = []

    def recordings(with_cameras: bool) -> list[tuple[str, int, str]]:
        verifies = ("all",) if with_cameras else ("none", "all")
        return [(f"record {w}w verify {v}", w, v) for v in verifies for w in (1, 2)]

    load_at_start = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        for round_ in range(args.rounds):
            for with_cameras in modes:
                timings = {}
                timings["bare"], bare_steps = bare_loop(envs[with_cameras], policy, args.horizon, args.demos,
                                                        Path(tmp) / "bare.hdf5")
                if not with_cameras:
                    half = args.demos // 2
                    twin.stdin.write(f"{args.demos - half} {Path(tmp) / 'twin.hdf5'}\n")
                    twin.stdin.flush()
                    mine, _ = bare_loop(envs[False], policy, args.horizon, half, Path(tmp) / "bare.hdf5")
                    timings["bare x2"] = max(mine, float(twin.stdout.readline()))
                for name, workers, verify in recordings(with_cameras):
                    out = Path(tmp) / "rec.hdf5"
                    out.unlink(missing_ok=True)
                    spec = RecordSpec(cameras=cameras if with_cameras else (), size=args.size, verify=verify)
                    options = RecordOptions(out=out, demos=args.demos, workers=workers, spec=spec)
                    started = time.perf_counter()
                    first: list[float] = []
                    summary = record(source, request, options,
                                     lambda p: first.append(time.perf_counter() - started) if not first else None)
                    timings[name] = seconds = time.perf_counter() - started
                    with h5py.File(out) as f:
                        kept_steps = int(f["data"].attrs["total"])
                    after_first = (args.demos - 1) / max(1e-9, seconds - first[0])
                    rates.setdefault((f"{name} after first", with_cameras), []).append(after_first)
                    firsts.setdefault((name, with_cameras), []).append(first[0])
                    notes.append(f"{name} cameras={with_cameras}: first demo after {first[0]:.1f} s, then "
                                 f"{after_first:.2f} demos/s; {summary.tried} tried, {kept_steps} kept steps, "
                                 f"{1000 * (seconds - first[0]) / max(1, kept_steps) * workers:.1f} "
                                 "worker-ms per kept step after the first demo")
                for name, seconds in timings.items():
                    rates.setdefault((name, with_cameras), []).append(args.demos / seconds)
                notes.append(f"bare cameras={with_cameras}: {bare_steps} steps, "
                             f"{1000 * timings['bare'] / bare_steps:.1f} ms per step")
                print(f"round {round_} cameras={with_cameras}: " + ", ".join(f"{k} {v:.1f} s" for k, v in timings.items()),
                      flush=True)
                print("  " + "\n  ".join(notes), flush=True)
                notes.clear()
    twin.stdin.close()
    twin.wait(timeout=30)
    print(f"\n{platform.machine()}, {os.cpu_count()} cores, load average {load_at_start:.1f} at the start and "
          f"{os.getloadavg()[0]:.1f} at the end; Lift, {args.demos} demos, "
          f"horizon {args.horizon}, cameras {','.join(cameras) or 'none'} at {args.size}px; medians of {args.rounds} rounds")
    for with_cameras in modes:
        bare = statistics.median(rates[("bare", with_cameras)])
        line = [f"{'with' if with_cameras else 'without'} cameras: bare {bare:.2f} demos/s"]
        if not with_cameras:
            rate = statistics.median(rates[("bare x2", False)])
            line.append(f"two bare loops at once {rate:.2f} demos/s ({rate / bare:.2f}x)")
        print("; ".join(line))
        for name, _, _ in recordings(with_cameras):
            rate = statistics.median(rates[(name, with_cameras)])
            after = statistics.median(rates[(f"{name} after first", with_cameras)])
            print(f"  {name}: {rate:.2f} demos/s ({rate / bare:.2f}x), first demo after "
                  f"{statistics.median(firsts[(name, with_cameras)]):.1f} s, then {after:.2f} demos/s ({after / bare:.2f}x)")


if __name__ == "__main__":
    main()
