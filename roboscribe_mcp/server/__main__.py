"""`python -m roboscribe_mcp.server stdio|http`: run the server without the CLI (tests, the MCP Inspector)."""

from __future__ import annotations

import argparse
from pathlib import Path

from roboscribe_mcp.server.settings import ServerSettings
from roboscribe_mcp.server.transport import run_http, run_stdio


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m roboscribe_mcp.server", description=__doc__)
    parser.add_argument("transport", choices=("stdio", "http"))
    parser.add_argument("--host", default="127.0.0.1", help="HTTP: address to bind (default loopback only)")
    parser.add_argument("--port", type=int, default=8000, help="HTTP: port")
    parser.add_argument("--token", default=None, help="HTTP: bearer token; default a fresh one, printed to stderr")
    parser.add_argument("--workers", type=int, default=None, help="simulation worker processes (default one per core)")
    parser.add_argument("--runs-dir", type=Path, default=None, help="where runs are stored")
    parser.add_argument("--runs-max-gb", type=float, default=2.0, help="prune stored runs, oldest first, beyond this size")
    parser.add_argument("--runs-max-days", type=float, default=14.0, help="prune stored runs older than this")
    parser.add_argument("--submissions-dir", type=Path, default=Path("policies"), help="where submit_policy writes")
    parser.add_argument("--wait-budget", type=float, default=40.0, help="seconds a call waits before returning a job")
    parser.add_argument("--no-warm", action="store_true", help="start simulation workers at the first evaluation")
    args = parser.parse_args(argv)
    settings = ServerSettings(
        workers=args.workers,
        runs_dir=args.runs_dir,
        runs_max_gb=args.runs_max_gb,
        runs_max_age_days=args.runs_max_days,
        submissions_dir=args.submissions_dir,
        wait_budget_s=args.wait_budget,
        warm_start=not args.no_warm,
    )
    if args.transport == "stdio":
        run_stdio(settings)
    else:
        run_http(settings, host=args.host, port=args.port, token=args.token)


# The guard matters: multiprocessing's spawn re-imports the main module in its children.
if __name__ == "__main__":
    main()
