"""A fresh worker's warm-up: what it defers and what it pays ahead stays correct."""

from __future__ import annotations

import subprocess
import sys
import textwrap


def run_python(code: str) -> str:
    done = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, timeout=120,
                          env={"MUJOCO_GL": "egl", "PATH": "/usr/bin:/bin"})
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_the_deferred_viewer_is_imported_on_first_use_and_robosuite_still_imports():
    out = run_python("""
        import sys
        from roboscribe_mcp.sim.worker import warmup
        warmup.defer_viewer()
        from roboscribe_mcp.sim.worker.envs import quiet_robosuite
        quiet_robosuite()
        import robosuite
        print("glfw before", "glfw" in sys.modules)
        from mujoco import viewer
        print("has launch_passive", callable(viewer.launch_passive))
        print("glfw after", "glfw" in sys.modules)
    """)
    assert "glfw before False" in out
    assert "has launch_passive True" in out
    assert "glfw after True" in out


def test_the_warm_up_compiles_the_default_robot_and_makes_numba_first_calls_without_error():
    out = run_python("""
        from roboscribe_mcp.sim.worker import warmup
        meshes = warmup.begin()
        from roboscribe_mcp.sim.worker.envs import quiet_robosuite
        quiet_robosuite()
        warmup.finish(meshes)
        import robosuite.utils.control_utils as cu
        print("alive", meshes.is_alive())
        print("signatures", len(cu.opspace_matrices.signatures), len(cu.nullspace_torques.signatures))
    """)
    assert "alive False" in out
    assert "signatures 1 1" in out
