"""Pydantic data contracts shared by every layer."""

from roboscribe_mcp.models.common import EnvConfig

__all__ = ["EnvConfig"]
