"""`python -m roboscribe_mcp.server stdio|http`: the `roboscribe-mcp` command, for where the script is not on PATH.

The MCP Inspector and the subprocess tests start the server this way; the options are the command's own.
"""

from __future__ import annotations

from roboscribe_mcp.cli import app

# The guard matters: multiprocessing's spawn re-imports the main module in its children.
if __name__ == "__main__":
    app(prog_name="python -m roboscribe_mcp.server")
