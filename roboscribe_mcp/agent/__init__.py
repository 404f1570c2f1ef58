"""The standalone agent: an MCP client of our own server (in memory) driving a model to a verified policy."""
