"""The sandbox's wire format: the policy gets its observation as the simulator made it, whatever travels."""

from __future__ import annotations

import numpy as np
import pytest

from roboscribe_mcp.sim.sandbox.handle import Sandbox, SandboxLimits

POLICY = """import numpy as np
def get_action(obs):
    obs["pos"] += 1.0  # the arrays are the policy's own: writable
    return [float(obs["pos"].sum()), obs["quat"].dtype == np.float32, obs["grid"].shape == (2, 3),
            obs["flag"].dtype == np.bool_, float(obs["count"]), "big" in obs and obs["big"].dtype == np.int64]
"""


@pytest.fixture()
def sandbox():
    box = Sandbox.spawn(SandboxLimits())
    box.load(POLICY, "wire.py", import_timeout=10.0)
    yield box
    box.close()


def _obs(**extra: np.ndarray) -> dict:
    return {"pos": np.arange(3.0), "quat": np.ones(4, dtype=np.float32), "grid": np.zeros((2, 3)),
            "flag": np.array([True]), "count": np.array(7, dtype=np.int32)} | extra


def test_the_policy_gets_dtypes_shapes_and_values_as_sent_and_may_change_them(sandbox):
    for _ in range(2):  # the second step travels without a layout frame
        sandbox.send_obs(_obs())
        action, _ = sandbox.receive_action(5.0)
        assert action.tolist() == [6.0, 1.0, 1.0, 1.0, 7.0, 0.0]


def test_an_observation_a_float64_cannot_carry_exactly_still_arrives_whole(sandbox):
    sandbox.send_obs(_obs(big=np.array([2**60], dtype=np.int64)))
    assert sandbox.receive_action(5.0)[0].tolist()[-1] == 1.0
    sandbox.send_obs(_obs())
    assert sandbox.receive_action(5.0)[0].tolist() == [6.0, 1.0, 1.0, 1.0, 7.0, 0.0]


def test_a_reply_asked_for_after_the_episode_ended_is_dropped_before_the_next_message(sandbox):
    sandbox.send_obs(_obs())  # the worker asks ahead; the episode then ends without this action
    sandbox.collect_output()
    sandbox.send_obs(_obs())
    sandbox.reset(5.0)
    sandbox.send_obs(_obs(pos=np.full(3, 10.0)))
    assert sandbox.receive_action(5.0)[0].tolist() == [33.0, 1.0, 1.0, 1.0, 7.0, 0.0]
