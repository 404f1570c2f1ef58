"""A non-editable install must ship resources/ inside the package."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
pytestmark = pytest.mark.slow  # builds a wheel


def test_the_wheel_ships_the_env_cards_and_resources_inside_the_package(tmp_path):
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "-w", str(tmp_path), str(REPO)],
                   check=True, capture_output=True, timeout=300)
    wheel = next(tmp_path.glob("roboscribe_mcp-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    cards = {Path(n).name for n in names if n.startswith("roboscribe_mcp/resources/envs/")}
    assert {"Lift.json", "Door.json", "NutAssemblySquare.json"} <= cards
    assert "roboscribe_mcp/sim/sandbox/child.py" in names
    assert "roboscribe_mcp/agent/prompts/system.md" in names
    assert any(n.startswith("roboscribe_mcp/resources/policies/") for n in names)
