"""Reading policy files and their constants, without running them."""

from __future__ import annotations

from roboscribe_mcp.sim.policy_files import policy_constants


def test_policy_constants_reads_literal_module_assignments_only():
    code = 'ENV = "Door"\nHORIZON = 500\nEXTRA_OBS = ["door_hinge_pos"]\nTARGET = "x"\nBUILT = [TARGET]\ndef f():\n    INNER = 1\n'
    assert policy_constants(code) == {"ENV": "Door", "HORIZON": 500, "EXTRA_OBS": ["door_hinge_pos"], "TARGET": "x"}


def test_policy_constants_of_a_file_that_does_not_parse_are_empty():
    assert policy_constants("def broken(:\n") == {}
