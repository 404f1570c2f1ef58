"""Images for people and models: an annotated contact sheet of an episode's key frames or chosen steps."""

from __future__ import annotations

import math

import numpy as np

from roboscribe_mcp.errors import BadFrameRequest
from roboscribe_mcp.models.eval import EpisodeResult
from roboscribe_mcp.sim.trace import Trace

MIN_SIZE, MAX_SIZE = 32, 512
MAX_FRAMES = 12
# One sheet stays a few MB of PNG at most: four frames at the largest size, nine key frames at 341.
MAX_SHEET_PIXELS = 4 * MAX_SIZE * MAX_SIZE


def check_frames(steps: list[int], last_step: int, size: int) -> list[int]:
    """`steps` sorted without repeats, if they and `size` fit one sheet of an episode with steps 0..last_step."""
    if not MIN_SIZE <= size <= MAX_SIZE:
        raise BadFrameRequest(f"size {size} is not a frame size; choose {MIN_SIZE} to {MAX_SIZE} pixels (the side of each square frame)")
    if not steps:
        raise BadFrameRequest(f"steps is empty; choose steps from 0 to {last_step}, or leave steps out for the key frames")
    outside = [s for s in steps if not 0 <= s <= last_step]
    if outside:
        raise BadFrameRequest(f"step {outside[0]} is not in this episode; choose steps from 0 (the start) to {last_step} "
                              f"(the state after the last action)")
    unique = sorted(set(steps))
    if len(unique) > MAX_FRAMES:
        raise BadFrameRequest(f"{len(unique)} steps is more than one sheet shows; choose at most {MAX_FRAMES}")
    if len(unique) * size * size > MAX_SHEET_PIXELS:
        fit_size = math.isqrt(MAX_SHEET_PIXELS // len(unique))
        fit_count = MAX_SHEET_PIXELS // (size * size)
        raise BadFrameRequest(f"{len(unique)} frames of {size}x{size} is over one sheet's bound of {MAX_SHEET_PIXELS} "
                              f"pixels; choose size {fit_size} or less for {len(unique)} frames, or at most "
                              f"{fit_count} steps at size {size}")
    return unique


def step_caption(trace: Trace, result: EpisodeResult, step: int) -> str:
    """What a frame at `step` shows: the policy's phase then, or how the episode ended for the final state."""
    if step >= len(trace.phase_ids):
        return "success" if result.success else f"end: {result.outcome}"
    return trace.phase_names[int(trace.phase_ids[step])]


def contact_sheet(frames: list[tuple[np.ndarray, str]], title: str, columns: int = 3) -> bytes:
    """A PNG grid of RGB frames, each captioned, under a title line."""
    import cv2

    if not frames:
        raise ValueError("no frames to put on a contact sheet")
    h, w = frames[0][0].shape[:2]
    caption_h, title_h, pad = 22, 26, 4
    columns = min(columns, len(frames))
    rows = math.ceil(len(frames) / columns)
    sheet = np.full((title_h + rows * (h + caption_h + pad) + pad, columns * (w + pad) + pad, 3), 255, np.uint8)
    # Shorten the title until it fits the sheet, which is only two frames wide at the smallest sizes.
    while title and cv2.getTextSize(title, cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1)[0][0] > sheet.shape[1] - 2 * pad:
        title = title[:-1]
    cv2.putText(sheet, title, (pad, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    for i, (image, caption) in enumerate(frames):
        r, c = divmod(i, columns)
        y = title_h + r * (h + caption_h + pad)
        x = pad + c * (w + pad)
        sheet[y:y + h, x:x + w] = image[:, :, :3]
        cv2.putText(sheet, caption[: max(10, w // 7)], (x + 2, y + h + 15), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (20, 20, 120), 1, cv2.LINE_AA)
    ok, png = cv2.imencode(".png", cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9])
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return png.tobytes()
