"""Rendering in a worker: each env's own GL context made current, renderers freed in their own context, close-ups."""

from __future__ import annotations

import numpy as np

# Cameras carried by the robot: a close-up cannot start from their pose.
MOVING_CAMERAS = frozenset({"robot0_eye_in_hand"})
FOCUS_DISTANCE_M = 0.45
# A close-up looks down at least this steeply, over the bins' walls and the table's edge (level with the hand, the
# front camera's view into a bin is the wall).
FOCUS_MIN_DOWN_DEG = 45.0


def aim(cam, sim, camera: str, target: np.ndarray) -> None:
    """Point MuJoCo's free camera at `target` from FOCUS_DISTANCE_M away, heading the way `camera` looks and
    looking down at least FOCUS_MIN_DOWN_DEG."""
    import mujoco

    xmat = sim.data.cam_xmat[sim.model.camera_name2id(camera)].reshape(3, 3)
    forward, up = -xmat[:, 2], xmat[:, 1]
    # Looking straight down (birdview) the heading comes from the camera's up vector instead.
    heading = forward if np.hypot(forward[0], forward[1]) > 1e-3 else up
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = target
    cam.distance = FOCUS_DISTANCE_M
    cam.azimuth = float(np.degrees(np.arctan2(heading[1], heading[0])))
    cam.elevation = min(float(np.degrees(np.arcsin(np.clip(forward[2], -1.0, 1.0)))), -FOCUS_MIN_DOWN_DEG)


def release_renderer(sim) -> None:
    """Free `sim`'s offscreen renderer inside its own GL context, so no other env's GL objects are deleted."""
    renderer = getattr(sim, "_render_context_offscreen", None)
    if renderer is None:
        return
    # mjr_freeContext deletes textures and buffers by id in the *current* context; ids repeat across contexts.
    renderer.gl_ctx.make_current()
    renderer.con.free()
    renderer.gl_ctx.free()
    sim._render_context_offscreen = None


def close_env(env) -> None:
    """Close an evicted env, freeing its renderer (if any) in its own GL context first."""
    if env.sim is not None:
        release_renderer(env.sim)
    try:
        env.close()
    except Exception:  # noqa: BLE001 - closing an evicted env is best effort
        pass
