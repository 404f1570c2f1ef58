"""`python -m roboscribe_mcp.sim.worker IN_FD OUT_FD CANCEL_FD`: a simulation worker, started by the engine's pool."""

import os
import sys

# Nothing a worker (robosuite, MuJoCo, a renderer) prints may reach the MCP stdio stream.
os.dup2(2, 1)
os.environ.setdefault("MUJOCO_GL", "egl")

from roboscribe_mcp.sim.worker import warmup  # noqa: E402

# The default robot's meshes compile on the other core while this process imports the rest.
meshes = warmup.begin()

# Imported by its real name, so what the worker pickles (EpisodeRun) unpickles in the engine.
from roboscribe_mcp.sim.worker.process import main  # noqa: E402

main(sys.argv[1:], meshes)
