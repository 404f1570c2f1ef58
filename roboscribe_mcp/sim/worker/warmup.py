"""A fresh worker's one-time costs, paid before its first episode and as far as possible on the other core.

A worker's first env pays for:
- its robot's meshes and the scene's images: MuJoCo processes each mesh and image file on its first compile in a
  process (about 1.2 s of one core for the Panda, its hand, its mount and the table) and reuses the result in the
  process's later compiles;
- numba's first calls (loading its compiled functions, about 0.3 s);
- an import of mujoco.viewer and glfw, which a worker without a window never uses;
- an import of all of scipy.spatial (k-d trees, qhull, distances: about 0.37 s of robosuite's 0.8 s import) for
  the one name robosuite's OSC controller takes from it, `Rotation`, called only for absolute-input actions.

`begin()` defers the viewer's and `Rotation`'s imports to their first use and compiles the default env's files
in a thread while the worker imports robosuite (MuJoCo's compiler releases the GIL; on 2 cores a second thread
from the start measured slower, as it competes with the imports, and whole models faster than one small model per
file). `finish()` makes numba's first calls, then compiles what the thread has not yet taken, and waits for it.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import sys
import threading
import types
from pathlib import Path

# What the default env (EnvConfig: Lift, the Panda) loads from files, by robosuite asset path: the robot, its
# default gripper and mount, the table arena, and the cube's texture (robosuite names it in Python).
DEFAULT_ENV_ASSETS = ("robots/panda/robot.xml", "grippers/panda_gripper.xml", "bases/rethink_mount.xml",
                      "arenas/table_arena.xml", "textures/red-wood.png")


class Warming:
    """The default env's assets, compiled in order by a thread and, once the worker's imports are done, by the
    worker's own thread too (`help`): each takes the next asset not yet taken."""

    def __init__(self, relative_paths: tuple[str, ...]) -> None:
        self._left = list(relative_paths)
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self.help, daemon=True, name="roboscribe-warm-assets")

    def start(self) -> Warming:
        self._thread.start()
        return self

    def help(self) -> None:
        """Compile assets until none is left to take."""
        while True:
            with self._lock:
                if not self._left:
                    return
                relative = self._left.pop(0)
            _compile_asset(relative)

    def join(self) -> None:
        self._thread.join()

    def is_alive(self) -> bool:
        return self._thread.is_alive()


def begin() -> Warming:
    """Defer mujoco.viewer and scipy's Rotation, and start compiling the default env's asset files in a thread."""
    defer_viewer()
    defer_rotation()
    return Warming(DEFAULT_ENV_ASSETS).start()


def finish(meshes: Warming | None) -> None:
    """After robosuite is imported: numba's first calls (the OSC controller's functions with the array layouts it
    passes them), then help `begin`'s thread with the assets it has not yet taken, and wait for it."""
    import numpy as np

    try:
        from robosuite.utils import control_utils, transform_utils

        transform_utils.mat2quat(np.eye(3))
        # The controller's goal step passes a 3x3 slice of a pose matrix (neither C- nor F-contiguous) and a
        # quaternion.
        transform_utils.mat2quat(np.eye(4)[:3, :3])
        transform_utils.quat2mat(np.array([0.0, 0.0, 0.0, 1.0]))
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
        meshes.help()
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


def defer_rotation() -> None:
    """Let `from scipy.spatial.transform import Rotation` (robosuite's OSC controller, at import) bind a stand-in
    that imports scipy.spatial on its first use. Nothing changes where scipy.spatial is already imported."""
    name = "scipy.spatial.transform"
    if "scipy.spatial" in sys.modules or name in sys.modules:
        return
    try:
        spec = importlib.util.find_spec("scipy")
    except (ImportError, ValueError):
        return
    if spec is None:
        return
    stub = _Deferred(name)
    stub.__spec__ = importlib.machinery.ModuleSpec(name, None, is_package=True)
    stub.__dict__["Rotation"] = _DeferredName(name, "Rotation")
    sys.modules[name] = stub


class _DeferredName:
    """A module-level name bound before its module is imported: the first attribute read or call imports the module
    and forwards to the real object."""

    def __init__(self, module: str, name: str) -> None:
        self.__dict__["_where"] = (module, name)

    def _real(self):
        real = self.__dict__.get("_object")
        if real is None:
            module, name = self._where
            stub = sys.modules.get(module)
            loaded = stub.load() if isinstance(stub, _Deferred) else importlib.import_module(module)
            real = self.__dict__["_object"] = getattr(loaded, name)
        return real

    def __getattr__(self, attribute: str):
        return getattr(self._real(), attribute)

    def __call__(self, *args, **kwargs):
        return self._real()(*args, **kwargs)

    def __repr__(self) -> str:
        return f"<deferred {'.'.join(self._where)}>"


class _Deferred(types.ModuleType):
    """A stand-in that the import system accepts as the module (it has a spec) and that imports the real module
    the first time one of its attributes is read, then forwards to it."""

    def load(self) -> types.ModuleType:
        real = self.__dict__.get("_real")
        if real is None:
            if sys.modules.get(self.__name__) is self:
                del sys.modules[self.__name__]
            real = importlib.import_module(self.__name__)
            parent, _, child = self.__name__.rpartition(".")
            if parent in sys.modules:
                setattr(sys.modules[parent], child, real)
            self.__dict__["_real"] = real
        return real

    def __getattr__(self, name: str):
        if "_real" not in self.__dict__ and name.startswith("__"):
            # The import system probes dunders (`__path__` for a from-import): they must not load the module.
            raise AttributeError(name)
        return getattr(self.load(), name)


def _compile_asset(relative: str) -> None:
    """Compile one asset (an XML model whole, an image in a one-texture model): MuJoCo keeps what it processed of
    each mesh and image file for the process's later compiles."""
    import mujoco

    spec = importlib.util.find_spec("robosuite")
    if spec is None or spec.origin is None:
        return
    path = Path(spec.origin).parent / "models" / "assets" / relative
    try:
        if path.suffix == ".xml":
            mujoco.MjModel.from_xml_path(str(path))
        else:
            mujoco.MjModel.from_xml_string(
                f'<mujoco><asset><texture name="t" type="2d" file="{path}"/><material name="m" texture="t"/>'
                '</asset><worldbody><geom size="0.1" material="m"/></worldbody></mujoco>')
    except Exception:  # noqa: BLE001 - only a warm-up: the env's own compile reports any real problem
        pass
