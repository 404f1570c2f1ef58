"""The simulation layer, laid out by the process each part runs in.

- `roboscribe_mcp.sim` (this folder): the caller's process, the CLI's or the MCP server's. It never imports MuJoCo:
  the engine, the worker pool and its fair scheduler, the run store, report assembly and diagnostics, the env
  registry and cards, robosuite source reading, request building and policy files.
- `roboscribe_mcp.sim.worker`: the simulation worker processes, which own robosuite environments.
- `roboscribe_mcp.sim.sandbox`: the untrusted policy process (`child`) and the worker's handle on it.
"""
