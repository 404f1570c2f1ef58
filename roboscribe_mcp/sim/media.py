"""Images for people and models: an annotated contact sheet of an episode's key frames."""

from __future__ import annotations

import math

import numpy as np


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
    cv2.putText(sheet, title[:90], (pad, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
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
