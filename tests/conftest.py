"""Shared test fixtures: real robosuite, kept small."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

POLICIES = Path(__file__).parent / "policies"


# The longest scopes first (about 2-4 minutes each in CI): `--dist loadscope` hands scopes out in collection order,
# and collected last, the two card drift tests ran on alone for the last minutes while the other process sat idle.
LONG_SCOPES_FIRST = (
    "tests/test_robot_cards.py::TestSawyerCardDrift",
    "tests/test_robot_cards.py::TestPandaCardDrift",
    "tests/test_record.py",
    "tests/test_web.py",
    "tests/test_render.py",
)


def pytest_collection_modifyitems(items) -> None:
    def rank(item) -> int:
        return next((i for i, scope in enumerate(LONG_SCOPES_FIRST) if item.nodeid.startswith(scope)),
                    len(LONG_SCOPES_FIRST))

    items.sort(key=rank)  # stable: each scope keeps its own order


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path_factory, monkeypatch):
    """Keep every test's cache (introspection, runs) away from the user's."""
    monkeypatch.setenv("ROBOSCRIBE_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "cache"))


def policy_code(name: str) -> str:
    return (POLICIES / name).read_text(encoding="utf-8")
