"""Contact-sheet requests and close-up aiming, without a simulator."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from roboscribe_mcp.errors import BadFrameRequest
from roboscribe_mcp.models.eval import EpisodeResult
from roboscribe_mcp.sim.media import MAX_FRAMES, check_frames, contact_sheet, step_caption
from roboscribe_mcp.sim.trace import Trace
from roboscribe_mcp.sim.worker.render import FOCUS_DISTANCE_M, FOCUS_MIN_DOWN_DEG, aim


def test_chosen_steps_are_sorted_without_repeats() -> None:
    assert check_frames([30, 0, 30, 12], last_step=30, size=128) == [0, 12, 30]


def test_a_step_past_the_end_names_the_episode_s_steps() -> None:
    with pytest.raises(BadFrameRequest, match=r"step 31 is not in this episode; choose steps from 0 \(the start\) to 30"):
        check_frames([0, 31], last_step=30, size=128)


def test_a_negative_step_is_refused_the_same_way() -> None:
    with pytest.raises(BadFrameRequest, match="step -1 is not in this episode; choose steps from 0"):
        check_frames([-1], last_step=30, size=128)


def test_empty_steps_say_how_to_get_the_key_frames() -> None:
    with pytest.raises(BadFrameRequest, match="steps is empty; choose steps from 0 to 30, or leave steps out"):
        check_frames([], last_step=30, size=128)


@pytest.mark.parametrize("size", [16, 31, 513, 2048])
def test_a_size_outside_the_bound_names_the_bound(size: int) -> None:
    with pytest.raises(BadFrameRequest, match=f"size {size} is not a frame size; choose 32 to 512 pixels"):
        check_frames([0], last_step=30, size=size)


def test_too_many_steps_are_refused_with_the_limit() -> None:
    with pytest.raises(BadFrameRequest, match=f"choose at most {MAX_FRAMES}"):
        check_frames(list(range(MAX_FRAMES + 1)), last_step=100, size=64)


def test_a_sheet_over_the_pixel_bound_says_which_size_or_count_fits() -> None:
    with pytest.raises(BadFrameRequest, match="9 frames of 512x512 .* choose size 341 or less for 9 frames, or at most 4 steps at size 512"):
        check_frames(list(range(9)), last_step=100, size=512)
    assert check_frames(list(range(9)), last_step=100, size=341) == list(range(9))


def _trace(phases: list[str], ids: list[int]) -> Trace:
    n = len(ids)
    return Trace(actions=np.zeros((n, 7)), eef_pos=np.zeros((n, 3)), eef_quat=np.zeros((n, 4)), gripper=np.zeros(n),
                 reward=np.zeros(n), phase_ids=np.array(ids, dtype=np.int16), phase_names=phases, objects={}, probes={})


def test_a_chosen_step_is_captioned_with_the_policy_s_phase_and_the_final_state_with_the_outcome() -> None:
    trace = _trace(["reach", "grasp"], [0, 0, 1])
    result = EpisodeResult(index=0, seed=4, success=False, outcome="horizon", steps=3)
    assert [step_caption(trace, result, s) for s in (0, 2, 3)] == ["reach", "grasp", "end: horizon"]


def test_a_contact_sheet_is_a_png_of_every_frame() -> None:
    frames = [(np.full((40, 40, 3), 200, np.uint8), "t=0 start"), (np.zeros((40, 40, 3), np.uint8), "t=5 end")]
    png = contact_sheet(frames, "Lift run x episode 0")
    assert png.startswith(b"\x89PNG")


@pytest.mark.parametrize("forward", [(0.0, -0.8, -0.6), (0.9, 0.0, -0.436), (0.0, 0.0, -1.0)])
def test_a_close_up_looks_at_the_target_the_way_the_chosen_camera_looks_and_down_over_walls(forward) -> None:
    import mujoco

    forward = np.array(forward) / np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0]) if abs(forward[2]) < 0.99 else np.array([0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    # MuJoCo cameras look along their frame's -z, with +y up.
    xmat = np.column_stack([right, up, -forward])
    sim = SimpleNamespace(data=SimpleNamespace(cam_xmat=xmat.reshape(1, 9)),
                          model=SimpleNamespace(camera_name2id=lambda name: 0))
    cam = mujoco.MjvCamera()
    target = np.array([0.1, -0.2, 0.85])
    aim(cam, sim, "frontview", target)
    az = np.radians(cam.azimuth)
    assert cam.type == mujoco.mjtCamera.mjCAMERA_FREE
    assert np.allclose(cam.lookat, target) and cam.distance == FOCUS_DISTANCE_M
    # Heading the camera's way, and looking down at least FOCUS_MIN_DOWN_DEG, over a bin's wall (the front camera
    # looks down 26 deg).
    assert cam.elevation == pytest.approx(min(np.degrees(np.arcsin(forward[2])), -FOCUS_MIN_DOWN_DEG))
    if abs(forward[2]) < 0.99:
        assert np.allclose([np.cos(az), np.sin(az)], forward[:2] / np.linalg.norm(forward[:2]), atol=1e-6)
    else:
        # Looking straight down, the picture's top stays where the camera's top was.
        assert np.allclose([np.cos(az), np.sin(az)], up[:2], atol=1e-6)


def test_a_long_title_is_cut_to_fit_a_narrow_sheet() -> None:
    import cv2

    png = contact_sheet([(np.zeros((32, 32, 3), np.uint8), "t=0")], "PickPlaceCan Panda ep 0 seed 0: horizon | frontview")
    sheet = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    title_line = sheet[:26]
    assert (title_line[:, -4:] == 255).all() and (title_line < 128).any()
