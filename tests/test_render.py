"""Frames from a warm worker are the frames of a fresh process, whatever the worker rendered before."""

from __future__ import annotations

import gc
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from roboscribe_mcp.models.common import EnvConfig
from roboscribe_mcp.sim.worker import envs
from roboscribe_mcp.sim.worker.process import MAX_WARM_ENVS, Worker

pytestmark = pytest.mark.slow

# The sequence of issue 8: with an episode env and a render env per config, the warm envs overflow
# MAX_WARM_ENVS and renderers are evicted while others are still in use. Wipe hard-resets on every reset,
# so each of its renders replaces its renderer.
CONFIGS = [
    EnvConfig(env="Lift", robot="Panda", horizon=5),
    EnvConfig(env="Stack", robot="UR5e", horizon=5),
    EnvConfig(env="Lift", robot="Sawyer", horizon=5),
    EnvConfig(env="PickPlaceCan", robot="Panda", horizon=5),
    EnvConfig(env="Wipe", robot="Panda", horizon=5),
]
SEED, STEPS, SIZE = 3, [0, 5], 96

_FRESH = """
import sys
import numpy as np
from roboscribe_mcp.models.common import EnvConfig
from roboscribe_mcp.sim.worker.process import Worker
from tests.test_render import actions_for
cfg = EnvConfig.model_validate_json(sys.argv[1])
worker = Worker(None)
reply = worker.render(cfg, {seed}, actions_for(worker, cfg), {steps}, "frontview", {size}, None, 20)
np.savez(sys.argv[2], **{{str(t): image for t, image in reply["frames"].items()}})
""".format(seed=SEED, steps=STEPS, size=SIZE)


def actions_for(worker: Worker, cfg: EnvConfig) -> np.ndarray:
    """Five fixed random actions of the config's action size (the same in every process)."""
    dim = worker.env_for(cfg).action_dim
    return np.random.default_rng(1).uniform(-0.5, 0.5, (cfg.horizon, dim))


def _fresh_frames(tmp_path: Path) -> list[dict[int, np.ndarray]]:
    """Each config rendered by its own new process, two at a time."""
    repo = Path(__file__).resolve().parents[1]
    outputs = [tmp_path / f"fresh_{i}.npz" for i in range(len(CONFIGS))]
    for start in range(0, len(CONFIGS), 2):
        running = [
            subprocess.Popen([sys.executable, "-c", _FRESH, cfg.model_dump_json(), str(out)], cwd=repo,
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
            for cfg, out in zip(CONFIGS[start:start + 2], outputs[start:start + 2])
        ]
        for process in running:
            _, err = process.communicate(timeout=300)
            assert process.returncode == 0, err.decode(errors="replace")[-2000:]
    loaded = []
    for out in outputs:
        with np.load(out) as arrays:
            loaded.append({int(k): arrays[k] for k in arrays.files})
    return loaded


def _assert_same_picture(image: np.ndarray, reference: np.ndarray, what: str) -> None:
    diff = np.abs(image.astype(np.int16) - reference.astype(np.int16))
    off = float((diff.max(axis=-1) > 8).mean())
    assert diff.mean() < 1.0 and off < 0.01, f"{what}: mean difference {diff.mean():.1f}, {off:.1%} of pixels off"


def test_frames_match_a_fresh_process_while_configs_alternate_and_renderers_are_evicted(tmp_path, monkeypatch) -> None:
    assert 2 * len(CONFIGS) > MAX_WARM_ENVS
    references = _fresh_frames(tmp_path)
    reset = envs.reset_with_seed

    def reset_then_collect(env, seed: int):
        # A renderer dropped by a hard reset is freed whenever the garbage collector runs; make that the
        # worst moment, right after the new renderer is made, every time.
        obs = reset(env, seed)
        gc.collect()
        return obs

    monkeypatch.setattr(envs, "reset_with_seed", reset_then_collect)
    worker = Worker(None)
    for round_ in range(2):
        for cfg, reference in zip(CONFIGS, references):
            # As after a test_policy of this config: its episode env is warm beside the render envs.
            actions = actions_for(worker, cfg)
            reply = worker.render(cfg, SEED, actions, STEPS, "frontview", SIZE, None, 20)
            assert sorted(reply["frames"]) == STEPS
            for step in STEPS:
                _assert_same_picture(reply["frames"][step], reference[step],
                                     f"round {round_}, {cfg.env} {cfg.robot}, step {step}")
