"""show_episode through the in-memory client: chosen steps, cameras, sizes and close-ups, and its refusals."""

from __future__ import annotations

import base64
from pathlib import Path

import cv2
import numpy as np
import pytest
from mcp import Client

from roboscribe_mcp.server import ServerSettings, create_server

pytestmark = [pytest.mark.anyio, pytest.mark.slow]

IDLE = (Path(__file__).resolve().parent / "policies" / "idle.py").read_text(encoding="utf-8")
HORIZON = 10
LIFT_CAMERAS = "frontview, birdview, agentview, sideview, robot0_robotview, robot0_eye_in_hand"


@pytest.fixture(scope="module")
def anyio_backend() -> str:
    return "asyncio"


@pytest.fixture(scope="module")
async def client(tmp_path_factory: pytest.TempPathFactory, anyio_backend: str):
    root = tmp_path_factory.mktemp("show")
    settings = ServerSettings(workers=1, runs_dir=root / "runs", submissions_dir=root / "submissions")
    async with Client(create_server(settings)) as connected:
        yield connected


@pytest.fixture(scope="module")
async def run_id(client: Client) -> str:
    """One short Lift episode in which the idle arm holds still above the cube."""
    result = await client.call_tool("test_policy", {"code": IDLE, "env": "Lift", "episodes": 1, "horizon": HORIZON})
    assert not result.is_error, result.content
    return result.structured_content["job_id"]


def text_of(result) -> str:
    return "\n".join(block.text for block in result.content if block.type == "text")


def sheet_of(result) -> np.ndarray:
    image = next(block for block in result.content if block.type == "image")
    png = np.frombuffer(base64.b64decode(image.data), np.uint8)
    return cv2.cvtColor(cv2.imdecode(png, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def first_frame(sheet: np.ndarray, size: int) -> np.ndarray:
    # media.contact_sheet: a 26-pixel title line, then frames 4 pixels in from the left.
    return sheet[26:26 + size, 4:4 + size]


async def show(client: Client, run_id: str, **arguments):
    return await client.call_tool("show_episode", {"run_id": run_id, "episode": 0, **arguments})


async def test_chosen_steps_camera_and_size_make_the_sheet(client: Client, run_id: str) -> None:
    result = await show(client, run_id, steps=[HORIZON, 0], camera="birdview", size=64)
    assert not result.is_error, text_of(result)
    assert result.structured_content is None
    caption = text_of(result)
    assert "birdview" in caption and f"frames at steps 0, {HORIZON}" in caption
    sheet = sheet_of(result)
    assert sheet.shape[1] == 2 * (64 + 4) + 4


async def test_a_close_up_on_the_cube_has_the_red_cube_in_the_middle(client: Client, run_id: str) -> None:
    result = await show(client, run_id, steps=[0], size=64, focus="cube")
    assert not result.is_error, text_of(result)
    assert "close-up on cube" in text_of(result)
    middle = first_frame(sheet_of(result), 64)[28:36, 28:36].astype(int)
    red, green, blue = middle[..., 0].mean(), middle[..., 1].mean(), middle[..., 2].mean()
    assert red > green + 60 and red > blue + 60, (red, green, blue)
    wide = first_frame(sheet_of(await show(client, run_id, steps=[0], size=64)), 64)[28:36, 28:36].astype(int)
    assert not wide[..., 0].mean() > wide[..., 1].mean() + 60, "the front view alone should not be filled by the cube"


async def test_the_eye_in_hand_camera_and_a_gripper_close_up_render(client: Client, run_id: str) -> None:
    for arguments in ({"camera": "robot0_eye_in_hand"}, {"camera": "sideview", "focus": "gripper"}):
        result = await show(client, run_id, steps=[HORIZON], size=48, **arguments)
        assert not result.is_error, (arguments, text_of(result))


async def test_an_unknown_camera_names_the_scene_s_cameras(client: Client, run_id: str) -> None:
    result = await show(client, run_id, camera="eye_in_hand")
    assert result.is_error
    assert f"camera 'eye_in_hand' is not in the Lift scene with Panda; choose one of {LIFT_CAMERAS}" in text_of(result)


async def test_an_unknown_focus_names_the_gripper_and_the_traced_objects(client: Client, run_id: str) -> None:
    result = await show(client, run_id, focus="can")
    assert result.is_error and "focus 'can' is not in the Lift scene; choose one of gripper, cube" in text_of(result)


async def test_a_close_up_from_the_eye_in_hand_camera_names_the_scene_cameras(client: Client, run_id: str) -> None:
    result = await show(client, run_id, camera="robot0_eye_in_hand", focus="cube")
    assert result.is_error
    assert "robot0_eye_in_hand is carried by the robot; choose one of frontview, birdview" in text_of(result)


async def test_a_step_out_of_range_names_the_episode_s_steps(client: Client, run_id: str) -> None:
    result = await show(client, run_id, steps=[0, HORIZON + 1])
    assert result.is_error
    assert f"step {HORIZON + 1} is not in this episode; choose steps from 0 (the start) to {HORIZON}" in text_of(result)


async def test_a_size_over_the_bound_is_refused_before_any_rendering(client: Client, run_id: str) -> None:
    result = await show(client, run_id, size=1024)
    assert result.is_error and "512" in text_of(result) and "size" in text_of(result)
    result = await show(client, run_id, steps=[0, 1, 2, 3, 4], size=512)
    assert result.is_error and "choose size 457 or less for 5 frames, or at most 4 steps at size 512" in text_of(result)


async def test_the_server_keeps_serving_after_refusals(client: Client, run_id: str) -> None:
    for arguments in ({"camera": "nope"}, {"focus": "nope"}, {"steps": [99]}, {"size": 4}):
        assert (await show(client, run_id, **arguments)).is_error
    result = await show(client, run_id, steps=[1], size=32)
    assert not result.is_error, text_of(result)


async def test_the_schema_states_the_bounds_and_the_video_description_points_to_single_frames(client: Client) -> None:
    tool = next(t for t in (await client.list_tools()).tools if t.name == "show_episode")
    properties = tool.input_schema["properties"]
    assert properties["size"]["minimum"] == 32 and properties["size"]["maximum"] == 512
    assert "robot0_eye_in_hand" in properties["camera"]["description"]
    assert "a frame at step N" in tool.description
    templates = (await client.list_resource_templates()).resource_templates
    video = next(t for t in templates if t.uri_template.endswith("/videos/{episode}"))
    assert "show_episode with steps=[N]" in video.description and "\n" not in video.description
