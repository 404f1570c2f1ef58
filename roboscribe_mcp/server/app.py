"""The app factory: one MCPServer with the tools, resources and prompts, its state built by the lifespan."""

from __future__ import annotations

from mcp.server.mcpserver import MCPServer
from mcp.types import Resource as MCPResource

from roboscribe_mcp import __version__
from roboscribe_mcp.server import prompting
from roboscribe_mcp.server.content import concrete_resources, register_prompts, register_resources
from roboscribe_mcp.server.settings import ServerSettings
from roboscribe_mcp.server.state import make_lifespan
from roboscribe_mcp.server.tools import register_tools

SERVER_NAME = "roboscribe-mcp"


class RoboscribeServer(MCPServer):
    """MCPServer whose resource list also names the files behind its templates, as they are at the time of listing."""

    def __init__(self, settings: ServerSettings, **kwargs) -> None:
        super().__init__(**kwargs)
        self.roboscribe_settings = settings

    async def list_resources(self) -> list[MCPResource]:
        return [*await super().list_resources(), *concrete_resources(self.roboscribe_settings)]


def create_server(settings: ServerSettings | None = None) -> MCPServer:
    """A roboscribe MCP server; folders in `settings` are resolved against the working directory now."""
    settings = (settings or ServerSettings()).resolved()
    server = RoboscribeServer(
        settings,
        name=SERVER_NAME,
        title="roboscribe",
        version=__version__,
        instructions=prompting.instructions(),
        lifespan=make_lifespan(settings),
    )
    register_tools(server, settings)
    register_resources(server)
    register_prompts(server)
    return server
