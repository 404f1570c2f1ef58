"""The MCP surface of roboscribe: thin tool, resource and prompt wrappers over sim."""

from roboscribe_mcp.server.app import create_server
from roboscribe_mcp.server.settings import ServerSettings
from roboscribe_mcp.server.transport import create_http_app, run_http, run_stdio

__all__ = ["ServerSettings", "create_server", "create_http_app", "run_http", "run_stdio"]
