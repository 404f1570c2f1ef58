"""A fresh worker's one-time costs, paid before its first episode and as far as possible on the other core.

A worker's first env pays for its robot's meshes (MuJoCo processes every mesh on its first compile in a process,
about 1 s for the Panda and its hand; later compiles reuse them), numba's first call (loading its compiled
functions, about 0.3 s) and an import of mujoco.viewer and glfw that a worker without a window never uses.
`begin()` compiles the default robot's model in a thread while the worker imports robosuite (MuJoCo's compiler
releases the GIL) and defers the viewer's import to its first use; `finish()` makes numba's first call and waits
for the meshes.
"""

from __future__ import annotations

import importlib.util
import sys
import threading
import types
from pathlib import Path

# The default robot (EnvConfig.robot) and its default gripper, by their robosuite asset paths.
DEFAULT_ROBOT_ASSETS = ("robots/panda/robot.xml", "grippers/panda_gripper.xml")


def begin() -> threading.Thread:
    """Defer mujoco.viewer, and start compiling the default robot's meshes in a thread; returns the thread."""
    defer_viewer()
    thread = threading.Thread(target=_compile_assets, args=(DEFAULT_ROBOT_ASSETS,), daemon=True,
                              name="roboscribe-warm-meshes")
    thread.start()
    return thread


def finish(meshes: threading.Thread | None) -> None:
    """After robosuite is imported: numba's first calls (the OSC controller's functions with the array layouts it
    passes them), then wait for the meshes."""
    import numpy as np
    from robosuite.utils import control_utils, transform_utils

    transform_utils.mat2quat(np.eye(3))
    try:
        # The controller's mass matrix is Fortran-ordered (robosuite indexes it in two steps), the rest C-ordered.
        mass = np.asfortranarray(np.eye(7))
        jacobian = np.ascontiguousarray(np.eye(6, 7))
        _, _, _, nullspace = control_utils.opspace_matrices(mass, jacobian, np.ascontiguousarray(jacobian[:3]),
                                                            np.ascontiguousarray(jacobian[3:]))
        control_utils.nullspace_torques(mass, nullspace, np.zeros(7), np.zeros(7), np.zeros(7))
        control_utils.orientation_error(np.eye(3), np.eye(3))
    except Exception:  # noqa: BLE001 - only a warm-up: a robosuite that differs pays these calls in its first step
        pass
    if meshes is not None:
        meshes.join()


def defer_viewer() -> None:
    """Import mujoco.viewer (and glfw with it) on its first use instead of with robosuite, which imports it twice
    (`from mujoco import viewer`, `import mujoco.viewer`) only to launch a window a worker never opens."""
    if "mujoco.viewer" in sys.modules:
        return
    import mujoco

    spec = importlib.util.find_spec("mujoco.viewer")
    if spec is None:
        return
    stub = _Deferred(spec.name)
    stub.__spec__ = spec
    sys.modules[spec.name] = stub
    mujoco.viewer = stub


class _Deferred(types.ModuleType):
    """A stand-in that the import system accepts as the module (it has a spec) and that imports the real module
    the first time one of its attributes is read, then forwards to it."""

    def __getattr__(self, name: str):
        real = self.__dict__.get("_real")
        if real is None:
            import mujoco

            if sys.modules.get(self.__name__) is self:
                del sys.modules[self.__name__]
            real = importlib.import_module(self.__name__)
            mujoco.viewer = real
            self.__dict__["_real"] = real
        return getattr(real, name)


def _compile_assets(relative_paths: tuple[str, ...]) -> None:
    import mujoco

    spec = importlib.util.find_spec("robosuite")
    if spec is None or spec.origin is None:
        return
    assets = Path(spec.origin).parent / "models" / "assets"
    for relative in relative_paths:
        try:
            mujoco.MjModel.from_xml_path(str(assets / relative))
        except Exception:  # noqa: BLE001 - only a warm-up: the env's own compile reports any real problem
            pass
