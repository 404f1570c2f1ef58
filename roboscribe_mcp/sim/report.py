"""Report assembly: from the episodes of an evaluation to its EvalReport, using the diagnostics.

Pure functions, like diagnostics: nothing here touches the simulator or the disk.
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

import numpy as np

from roboscribe_mcp import __version__
from roboscribe_mcp.models.env import EnvCard
from roboscribe_mcp.models.eval import EpisodeResult, EvalReport, EvalRequest, PolicySource, SandboxLevel
from roboscribe_mcp.sim import diagnostics
from roboscribe_mcp.sim.sandbox.handle import level_note
from roboscribe_mcp.sim.trace import Trace


def annotate_episode(result: EpisodeResult, trace: Trace | None, horizon: int, card: EnvCard | None = None) -> EpisodeResult:
    """The episode with its phase spans, failure class and evidence filled in from its trace (and its env's card)."""
    if trace is not None:
        result.phases = diagnostics.phase_spans(trace)
    failure_class, evidence, step = diagnostics.classify(result, trace, horizon, card=card)
    result.failure_class, result.evidence = failure_class, evidence
    result.object_end = diagnostics.object_ending(result, trace, card)
    if step is not None and result.failure_step is None:
        result.failure_step = step
    return result


def build_report(run_id: str, request: EvalRequest, policy: PolicySource, seeds: list[int], results: list[EpisodeResult],
                 sandbox: SandboxLevel | None, extra_obs: list[str], wall_seconds: float, workers: int) -> EvalReport:
    """The report of a finished evaluation: counts, interval, phase statistics, clusters and the diagnosis."""
    succeeded = sum(r.success for r in results)
    interval = diagnostics.wilson_interval(succeeded, len(results))
    steps = [r.steps_to_success for r in results if r.success and r.steps_to_success]
    outcomes: dict[str, int] = {}
    for r in results:
        outcomes[r.outcome] = outcomes.get(r.outcome, 0) + 1
    stats = diagnostics.phase_statistics(results)
    clusters = diagnostics.failure_clusters(results)
    # No episode reached a sandbox (all cancelled before starting): the defaults say what would have applied.
    level = sandbox or SandboxLevel()
    report = EvalReport(
        run_id=run_id,
        config=request.config,
        settings=request.settings(),
        policy_sha256=policy.sha256,
        policy_filename=policy.filename,
        seeds=seeds,
        requested=len(results),
        succeeded=succeeded,
        failed=len(results) - succeeded,
        success_rate=succeeded / len(results),
        wilson_low=interval[0],
        wilson_high=interval[1],
        mean_steps_to_success=float(np.mean(steps)) if steps else None,
        outcomes=outcomes,
        episodes=results,
        phase_stats=stats,
        failure_clusters=clusters,
        sandbox=level,
        extra_obs=extra_obs,
        wall_seconds=wall_seconds,
        sim_steps=sum(r.steps for r in results),
        workers=workers,
        package_version=__version__,
        robosuite_version=_robosuite_version(),
    )
    report.diagnosis = diagnostics.diagnosis_text(
        env=request.config.env, run_id=run_id, results=results, succeeded=succeeded, interval=interval,
        stats=stats, clusters=clusters, sandbox_note=level_note(level),
    )
    return report


def _robosuite_version() -> str:
    try:
        return version("robosuite")
    except PackageNotFoundError:
        return "unknown"
