"""The header of a submitted policy file states how it was measured: pure, no simulator."""

from __future__ import annotations

from datetime import datetime, timezone

from roboscribe_mcp.models.common import EnvConfig
from roboscribe_mcp.models.eval import EvalReport, EvalRequest
from roboscribe_mcp.server.files import HEADER_END, submission_header


def _report(**kw) -> EvalReport:
    return EvalReport(run_id="r1", config=EnvConfig(env="Lift"), policy_sha256="ab" * 32, policy_filename="p.py",
                      seeds=[100, 101], requested=2, succeeded=2, failed=0, success_rate=1.0, wilson_low=0.34,
                      wilson_high=1.0, mean_steps_to_success=80.0, outcomes={"success": 2}, episodes=[], **kw)


def test_the_header_states_success_hold_and_the_other_evaluation_settings():
    request = EvalRequest(config=EnvConfig(env="Lift"), success_hold=10, step_timeout_s=1.5, output_limit=20000)
    header = submission_header("lift_a", "lift the cube", _report(settings=request.settings()), datetime.now(timezone.utc))
    assert ("# Evaluation settings: success counted once held 10 step(s) in a row; get_action timeout 1.5 s per step, "
            "import timeout 30 s, episode budget 300 s; printed output kept up to 20000 characters per episode") in header
    assert header.rstrip().endswith(HEADER_END)


def test_a_report_without_settings_writes_no_settings_line():
    header = submission_header("lift_a", "lift the cube", _report(), datetime.now(timezone.utc))
    assert "Evaluation settings" not in header


def test_a_policy_without_scene_facts_or_other_imports_needs_only_robosuite_and_numpy():
    code = "import math\nimport numpy as np\nfrom robosuite.utils import transform_utils\n"
    header = submission_header("lift_a", "lift the cube", _report(), datetime.now(timezone.utc), code)
    assert "Needs only robosuite and numpy: reset() and get_action(obs)." in header
    assert "with_scene_facts" not in header


def test_a_policy_importing_another_package_says_it_needs_it():
    header = submission_header("lift_a", "lift the cube", _report(), datetime.now(timezone.utc), "import scipy.spatial\n")
    assert "Needs robosuite, numpy and scipy: reset()" in header
    assert "Needs only" not in header


def test_a_policy_reading_scene_facts_gets_the_three_lines_that_provide_them():
    report = _report(extra_obs=["peg1_pos", "SquareNut_handle_pos"])
    report.config = EnvConfig(env="NutAssemblySquare")
    header = submission_header("nut-sq", "nut on peg", report, datetime.now(timezone.utc), "import numpy as np\n")
    assert "Needs robosuite, numpy and roboscribe-mcp (for its scene facts)" in header
    assert "#   import importlib, robosuite; nut_sq = importlib.import_module('nut-sq')\n" in header
    assert "#   from roboscribe_mcp import with_scene_facts\n" in header
    assert "#   env = with_scene_facts(robosuite.make('NutAssemblySquare', robots='Panda', ...), nut_sq)\n" in header
