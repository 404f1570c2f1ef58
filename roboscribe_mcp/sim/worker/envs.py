"""Making and seeding robosuite environments the same way everywhere (worker, introspection, benchmarks)."""

from __future__ import annotations

import copy
import logging
import os
import sys
from typing import Any

import numpy as np

from roboscribe_mcp.models.common import EnvConfig

# These envs randomize scene geometry in _load_model (Wipe: table height), so only a hard reset
# gives every seed its own scene and makes a seed's scene independent of the worker's history.
HARD_RESET_ENVS = frozenset({"Wipe"})


def quiet_robosuite() -> None:
    """Import robosuite without its import-time warnings (macros, optional robot packages) on stdout or stderr."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    if "robosuite" not in sys.modules:
        sys.stdout.flush()
        sys.stderr.flush()
        saved = os.dup(1), os.dup(2)
        devnull = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(devnull, 1)
            os.dup2(devnull, 2)
            import robosuite  # noqa: F401
        finally:
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in (*saved, devnull):
                os.close(fd)
    from robosuite.utils.log_utils import ROBOSUITE_DEFAULT_LOGGER

    ROBOSUITE_DEFAULT_LOGGER.setLevel(logging.ERROR)
    logging.getLogger("robosuite").setLevel(logging.ERROR)


def controller_config(robot: str, controller: str) -> dict[str, Any]:
    """robosuite's BASIC composite config for `robot`, with the arm part(s) set to `controller`.

    The names are checked by EnvConfig (its Literal types) before any of this runs.
    """
    quiet_robosuite()
    from robosuite.controllers import load_composite_controller_config, load_part_controller_config

    config = load_composite_controller_config(controller="BASIC", robot=robot)
    if controller != "OSC_POSE":
        part = load_part_controller_config(default_controller=controller)
        for side in ("right", "left"):
            if side in config["body_parts"]:
                gripper = config["body_parts"][side].get("gripper")
                config["body_parts"][side] = copy.deepcopy(part)
                if gripper is not None:
                    config["body_parts"][side]["gripper"] = gripper
    return config


def make_env(cfg: EnvConfig, *, offscreen: bool = False):
    """A robosuite env for `cfg`: no onscreen renderer, horizon enforced by us (ignore_done), soft resets.

    With `offscreen` it has an offscreen renderer; the camera and the frame size are chosen per render.
    """
    quiet_robosuite()
    import robosuite

    kwargs = env_kwargs(cfg)
    kwargs.update(has_offscreen_renderer=offscreen)
    return robosuite.make(**kwargs)


def env_kwargs(cfg: EnvConfig, cameras: tuple[str, ...] = (), size: int = 84, depth: bool = False) -> dict[str, Any]:
    """The robosuite.make keyword arguments for `cfg` (also what a recorded dataset stores as env_kwargs).

    With `cameras`, the env's observations hold those cameras' images (and depth), `size` pixels square: what a
    dataset recorded with them says to recreate its env.
    """
    config = controller_config(cfg.robot, cfg.controller)
    kwargs = dict(
        env_name=cfg.env,
        robots=cfg.robots,
        controller_configs=[config, copy.deepcopy(config)] if isinstance(cfg.robots, list) else config,
        has_renderer=False,
        has_offscreen_renderer=False,
        use_camera_obs=False,
        use_object_obs=True,
        reward_shaping=True,
        control_freq=cfg.control_freq,
        horizon=cfg.horizon,
        ignore_done=True,
        hard_reset=False,
        # Some envs draw scene constants at make time (Lift's cube size): a fixed make seed keeps them
        # the same in every worker, so a seed means one initial state everywhere.
        seed=0,
    )
    if cfg.configuration is not None:
        kwargs["env_configuration"] = cfg.configuration
    if cameras:
        kwargs.update(has_offscreen_renderer=True, use_camera_obs=True, camera_names=list(cameras),
                      camera_heights=size, camera_widths=size, camera_depths=depth)
    return kwargs


def reset_with_seed(env, seed: int) -> dict[str, np.ndarray]:
    """Reset `env` so that its initial state depends on `seed` alone, not on what ran in it before."""
    # Placement samplers hold a reference to env.rng, so reseed the generator in place.
    env.rng.bit_generator.state = np.random.default_rng(seed).bit_generator.state
    np.random.seed(seed % 2**32)
    name = type(env).__name__
    env.hard_reset = name in HARD_RESET_ENVS
    try:
        return env.reset()
    finally:
        env.hard_reset = False
