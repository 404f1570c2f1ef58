"""The simulation worker process: owns robosuite and MuJoCo, keeps environments warm, runs and renders episodes.

Started by the engine's pool as `python -m roboscribe_mcp.sim.worker`; nothing outside this package (and
the introspection and robot-card collectors that run inside a worker) imports robosuite or MuJoCo.
"""
