"""roboscribe-mcp: plain-language tasks to tested robosuite scripted policies."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("roboscribe-mcp")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0"
