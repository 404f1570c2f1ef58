"""Where the shipped resources and the user's cache live."""

from __future__ import annotations

import os
from pathlib import Path

_PACKAGE_DIR = Path(__file__).resolve().parent


def resources_dir() -> Path:
    """The `resources/` tree: inside the wheel when installed, at the repo root in a source checkout."""
    installed = _PACKAGE_DIR / "resources"
    if installed.is_dir():
        return installed
    return _PACKAGE_DIR.parent / "resources"


def cache_dir() -> Path:
    """Per-user cache (introspection results, run artifacts); override with ROBOSCRIBE_CACHE_DIR."""
    root = os.environ.get("ROBOSCRIBE_CACHE_DIR")
    if root:
        path = Path(root)
    else:
        base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
        path = Path(base) / "roboscribe-mcp"
    path.mkdir(parents=True, exist_ok=True)
    return path
