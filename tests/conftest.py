"""Shared test fixtures: real robosuite, kept small."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

POLICIES = Path(__file__).parent / "policies"


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path_factory, monkeypatch):
    """Keep every test's cache (introspection, runs) away from the user's."""
    monkeypatch.setenv("ROBOSCRIBE_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "cache"))


def policy_code(name: str) -> str:
    return (POLICIES / name).read_text(encoding="utf-8")
