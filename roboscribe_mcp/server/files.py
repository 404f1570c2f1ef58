"""Files on disk: reading a `path` argument safely, writing verified submissions atomically, placing recordings.

Plain functions with no MCP in them; their errors are RoboscribeErrors, which each surface words for itself.
"""

from __future__ import annotations

import ast
import re
import sys
from datetime import datetime, timezone
from pathlib import Path

from roboscribe_mcp import __version__
from roboscribe_mcp.models.eval import EvalReport, PolicySource
from roboscribe_mcp.models.server import Submission
from roboscribe_mcp.errors import BadPolicyFile, BadRecordingPath, BadSubmissionName, NextStep, SubmissionExists
from roboscribe_mcp.sim.runs import write_atomic

NAME_RE = re.compile(r"^[a-z0-9][a-z0-9_-]{0,63}$")
HEADER_END = "# --- end of roboscribe-mcp header ---"
# One folder or file name of a recording's output path: no leading dot (hidden, '..', or a partial file's name).
PART_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,127}$")
RECORDING_SUFFIXES = (".hdf5", ".h5")
MAX_RECORDING_DEPTH = 4


def check_submission_name(name: str) -> str:
    """`name` if it can be used as a submission file name."""
    if not NAME_RE.fullmatch(name or ""):
        raise BadSubmissionName(
            f"invalid submission name {name!r}: use 1-64 characters of a-z, 0-9, '_' and '-', starting with a letter "
            "or digit, e.g. 'lift_topdown'"
        )
    return name


def submission_paths(folder: Path, name: str) -> tuple[Path, Path]:
    """The policy file and its report beside it."""
    return folder / f"{name}.py", folder / f"{name}.report.json"


def check_free(folder: Path, name: str, overwrite: bool) -> None:
    """Refuse early (before any simulation) when a submission of that name exists and may not be replaced."""
    target, _ = submission_paths(folder, check_submission_name(name))
    if target.exists() and not overwrite:
        raise SubmissionExists(
            f"a submitted policy named {name!r} already exists at {target}; pick another name or pass overwrite=true"
        )


def _seed_text(seeds: list[int]) -> str:
    if seeds and seeds == list(range(seeds[0], seeds[0] + len(seeds))):
        return f"{seeds[0]}-{seeds[-1]}" if len(seeds) > 1 else str(seeds[0])
    return ", ".join(map(str, seeds))


def _settings_lines(report: EvalReport) -> list[str]:
    settings = report.settings
    if settings is None:
        return []
    return [
        f"# Evaluation settings: success counted once held {settings.success_hold} step(s) in a row; get_action timeout "
        f"{settings.step_timeout_s:g} s per step, import timeout {settings.import_timeout_s:g} s, episode budget "
        f"{settings.episode_timeout_s:g} s; printed output kept up to {settings.output_limit} characters per episode",
    ]


def third_party_imports(code: str) -> list[str]:
    """Top-level packages the code imports beyond the standard library, robosuite and numpy, sorted."""
    try:
        tree = ast.parse(code)
    except SyntaxError:
        return []
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return sorted(names - set(sys.stdlib_module_names) - {"robosuite", "numpy", "__future__"})


def _needs_lines(name: str, report: EvalReport, code: str) -> list[str]:
    """What the file needs to run elsewhere, and for scene facts the three lines that provide them."""
    needs = ["robosuite", "numpy", *third_party_imports(code)]
    if report.extra_obs:
        needs.append("roboscribe-mcp (for its scene facts)")
    listed = ", ".join(needs[:-1]) + " and " + needs[-1]
    only = "only " if len(needs) == 2 else ""
    lines = [f"# Full report: {name}.report.json. Needs {only}{listed}: reset() and get_action(obs)."]
    if report.extra_obs:
        cfg = report.config
        # A name with '-' is a file name but not an identifier: import it by name then.
        module = name if name.isidentifier() else name.replace("-", "_")
        load = f"import robosuite, {name}" if module == name else f"import importlib, robosuite; {module} = importlib.import_module({name!r})"
        lines += [
            f"# It reads scene facts (EXTRA_OBS: {', '.join(report.extra_obs)}), which roboscribe-mcp test/record compute; "
            "in your own robosuite loop, add them to every observation:",
            f"#   {load}",
            "#   from roboscribe_mcp import with_scene_facts",
            f"#   env = with_scene_facts(robosuite.make({cfg.env!r}, robots={cfg.robots!r}, ...), {module})",
        ]
    return lines


def submission_header(name: str, task: str, report: EvalReport, written_at: datetime, code: str = "") -> str:
    """Comment lines stating what the file is and how well it was measured to work (comments keep line numbers honest).

    `code` is the policy below the header: what it imports decides what the header says it needs.
    """
    cfg = report.config
    lines = [
        f"# roboscribe-mcp submitted policy {name!r}",
        f"# Task: {' '.join(task.split())}",
        f"# Env: {cfg.env}; robot: {cfg.robot}"
        + (f" (robots={cfg.robots!r}, env_configuration={cfg.configuration!r})" if cfg.configuration else "")
        + f"; controller: {cfg.controller} arm in robosuite's BASIC composite; "
        f"horizon {cfg.horizon}; control_freq {cfg.control_freq} Hz",
        f"# Measured success: {report.succeeded}/{report.requested} = {report.success_rate:.0%} "
        f"(95% Wilson interval {report.wilson_low:.0%}-{report.wilson_high:.0%}) on seeds {_seed_text(report.seeds)}",
        f"# Verified: {written_at:%Y-%m-%d %H:%M} UTC, roboscribe-mcp {__version__}, robosuite {report.robosuite_version}, "
        f"run {report.run_id}",
        f"# Policy sha256 (of the code below this header): {report.policy_sha256}",
        *_settings_lines(report),
        *_needs_lines(name, report, code),
        HEADER_END,
    ]
    return "\n".join(lines) + "\n"


def write_submission(
    folder: Path, name: str, task: str, policy: PolicySource, report: EvalReport, overwrite: bool
) -> Submission:
    """Write `<name>.py` (header + code) and `<name>.report.json` atomically; never replace without overwrite."""
    check_submission_name(name)
    folder.mkdir(parents=True, exist_ok=True)
    target, report_path = submission_paths(folder, name)
    written_at = datetime.now(timezone.utc)
    text = submission_header(name, task, report, written_at, policy.code) + policy.code
    try:
        # Without overwrite, of two submissions racing for one name exactly one wins.
        write_atomic(target, text, replace=overwrite)
    except FileExistsError:
        raise SubmissionExists(
            f"a submitted policy named {name!r} appeared at {target} while this one was being verified; "
            f"the verification run is {report.run_id}: submit again with another name or overwrite=true"
        ) from None
    write_atomic(report_path, report.model_dump_json(indent=1))
    cfg = report.config
    return Submission(
        name=name,
        path=str(target),
        report_path=str(report_path),
        resource_uri=f"roboscribe://policies/{name}",
        task=task,
        env=cfg.env,
        robot=cfg.robot,
        controller=cfg.controller,
        horizon=cfg.horizon,
        succeeded=report.succeeded,
        episodes=report.requested,
        success_rate=report.success_rate,
        wilson_low=report.wilson_low,
        wilson_high=report.wilson_high,
        seeds=report.seeds,
        policy_sha256=report.policy_sha256,
        run_id=report.run_id,
        written_at=written_at.isoformat(timespec="seconds"),
    )


def recording_target(folder: Path, output: str) -> Path:
    """Where record_demos writes `output`: a relative .hdf5 path inside `folder`, its parent folders created there.

    Refuses absolute paths, '..', hidden names and anything that resolves (through a symlink) outside `folder`.
    """
    example = "e.g. 'lift_demos.hdf5' or 'lift/panda_100.hdf5'"
    parts = output.replace("\\", "/").split("/") if output else []
    if not parts or output.startswith(("/", "~")) or len(parts) > MAX_RECORDING_DEPTH or not all(PART_RE.fullmatch(p) for p in parts):
        raise BadRecordingPath(
            f"output {output!r} is not allowed: give a relative path of at most {MAX_RECORDING_DEPTH} parts, each of "
            f"letters, digits, '_', '-' and '.', not starting with '.', {example}; it is written inside the server's "
            f"recordings folder {folder}")
    if not parts[-1].endswith(RECORDING_SUFFIXES):
        raise BadRecordingPath(f"output {output!r} must end in .hdf5 (or .h5), {example}")
    root = folder.resolve()
    target = root.joinpath(*parts)
    # Compare by path component after resolving symlinks: a linked folder that leads out of the tree is refused.
    root.mkdir(parents=True, exist_ok=True)
    real_parent = target.parent.resolve()
    if not real_parent.is_relative_to(root) or (target.is_symlink() and not target.resolve().is_relative_to(root)):
        raise BadRecordingPath(f"output {output!r} leads outside the recordings folder {root} (through a symbolic link); "
                               f"choose another path, {example}")
    real_parent.mkdir(parents=True, exist_ok=True)
    return real_parent / target.name


def read_submission(folder: Path, name: str) -> str:
    """The text of a submitted policy."""
    check_submission_name(name)
    target, _ = submission_paths(folder, name)
    try:
        return target.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise BadPolicyFile(f"no submitted policy named {name!r}", NextStep("list_submissions", "to see the submitted ones")) from None


def list_submissions(folder: Path) -> list[str]:
    """Names of the submitted policies, sorted."""
    if not folder.is_dir():
        return []
    return sorted(p.stem for p in folder.glob("*.py") if NAME_RE.fullmatch(p.stem))
