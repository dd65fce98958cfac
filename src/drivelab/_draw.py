"""Text on images (plots, dashboards): one pass of the glyphs over a dark box, so small labels stay legible."""

from __future__ import annotations

import cv2
import numpy as np

FONT = cv2.FONT_HERSHEY_SIMPLEX


def put_label(
    img: np.ndarray,
    text: str,
    origin: tuple[int, int],
    scale: float = 0.45,
    color: tuple[int, int, int] = (255, 255, 255),
    box: tuple[int, int, int] | None = (0, 0, 0),
) -> None:
    """``text`` with its baseline at ``origin`` (x, y px), drawn once; ``box``: the colour of a backing rectangle (None: none).

    An outline made by drawing the glyphs twice (thick dark, then thin light) smears at small
    scales into doubled letters; a backing box keeps them crisp on any background.
    """
    (w, h), base = cv2.getTextSize(text, FONT, scale, 1)
    x, y = origin
    if box is not None:
        x0, y0 = max(x - 2, 0), max(y - h - 3, 0)
        x1, y1 = min(x + w + 2, img.shape[1]), min(y + base + 1, img.shape[0])
        roi = img[y0:y1, x0:x1]
        roi[:] = (roi.astype(np.uint16) * 2 // 5 + np.array(box, np.uint16) * 3 // 5).astype(np.uint8)
    cv2.putText(img, text, (x, y), FONT, scale, color, 1, cv2.LINE_AA)
