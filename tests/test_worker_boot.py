"""A fresh worker's warm-up: what it defers and what it pays ahead stays correct."""

from __future__ import annotations

import subprocess
import sys
import textwrap


# What a worker does before its first request (__main__ and serve): the warm-up around robosuite's import.
WORKER_START = """
import sys
from roboscribe_mcp.sim.worker import warmup
meshes = warmup.begin()
from roboscribe_mcp.sim.worker.envs import quiet_robosuite
quiet_robosuite()
import robosuite
"""


def run_python(code: str) -> str:
    """Run `code` in a fresh interpreter after WORKER_START; its stdout."""
    done = subprocess.run([sys.executable, "-c", WORKER_START + textwrap.dedent(code)], capture_output=True, text=True,
                          timeout=120, env={"MUJOCO_GL": "egl", "PATH": "/usr/bin:/bin"})
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_the_deferred_viewer_is_imported_on_first_use_and_robosuite_still_imports():
    out = run_python("""
        warmup.finish(meshes)  # an interpreter that exits while the asset thread compiles can crash
        print("glfw before", "glfw" in sys.modules)
        from mujoco import viewer
        print("has launch_passive", callable(viewer.launch_passive))
        print("glfw after", "glfw" in sys.modules)
    """)
    assert "glfw before False" in out
    assert "has launch_passive True" in out
    assert "glfw after True" in out


def test_scipy_spatial_is_imported_only_when_robosuite_calls_rotation():
    out = run_python("""
        import numpy as np
        from robosuite.controllers.parts.arm import osc
        warmup.finish(meshes)
        print("spatial before", "scipy.spatial" in sys.modules)
        print("turn", osc.Rotation.from_rotvec(np.array([0.0, 0.0, np.pi / 2])).as_matrix().round(6)[0].tolist())
        print("spatial after", "scipy.spatial" in sys.modules)
        from scipy.spatial.transform import Rotation
        import scipy.spatial
        print("real", Rotation.__module__, scipy.spatial.transform.Rotation is Rotation)
    """)
    assert "spatial before False" in out
    assert "turn [0.0, -1.0, 0.0]" in out
    assert "spatial after True" in out
    assert "real scipy.spatial.transform._rotation True" in out


def test_the_warm_up_compiles_the_assets_and_leaves_numba_nothing_to_compile_in_the_first_steps():
    out = run_python("""
        import numpy as np
        from roboscribe_mcp.sim.worker.envs import make_env, reset_with_seed
        from roboscribe_mcp.models import EnvConfig
        warmup.finish(meshes)
        from robosuite.utils import control_utils, transform_utils
        functions = [transform_utils.mat2quat, transform_utils.quat2mat, control_utils.opspace_matrices,
                     control_utils.nullspace_torques, control_utils.orientation_error]
        before = [len(f.signatures) for f in functions]
        print("alive", meshes.is_alive())
        print("signatures", before[2], before[3])
        env = make_env(EnvConfig(env="Lift"))
        reset_with_seed(env, 0)
        for _ in range(3):
            env.step(np.zeros(env.action_dim))
        print("new signatures", [len(f.signatures) for f in functions] == before, before)
    """)
    assert "alive False" in out
    assert "signatures 1 1" in out
    assert "new signatures True" in out, out
