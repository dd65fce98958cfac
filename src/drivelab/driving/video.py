"""Video files (H.264 MP4) and the dashboard frame (cameras, top-down map, telemetry) shown in them."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from drivelab._draw import put_label


class VideoWriter:
    """H.264 MP4 writer for RGB frames (PyAV's bundled FFmpeg, playable in browsers); complete once closed."""

    def __init__(self, path: str | os.PathLike[str], fps: float = 30.0, crf: int = 23) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fps, self.crf = fps, crf
        self._tmp = self.path.with_name(f".{self.path.stem}.tmp{self.path.suffix or '.mp4'}")
        self._container = None
        self._stream = None
        self.frames = 0

    def write(self, frame_rgb: np.ndarray) -> None:
        import av

        h, w = frame_rgb.shape[:2]
        if self._container is None:
            if h % 2 or w % 2:
                raise ValueError(f"video frames need even sizes for H.264, got {w}x{h} for {self.path}")
            from fractions import Fraction

            self._container = av.open(str(self._tmp), mode="w", format="mp4")
            self._stream = self._container.add_stream("libx264", rate=Fraction(self.fps).limit_denominator(1000))
            self._stream.width, self._stream.height, self._stream.pix_fmt = w, h, "yuv420p"
            self._stream.options = {"crf": str(self.crf), "preset": "veryfast"}
            self._size = (w, h)
        if (w, h) != self._size:
            raise ValueError(f"video frame size changed from {self._size} to {(w, h)} in {self.path}")
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(frame_rgb), format="rgb24")
        for packet in self._stream.encode(frame):
            self._container.mux(packet)
        self.frames += 1

    def close(self) -> None:
        if self._container is not None:
            for packet in self._stream.encode():
                self._container.mux(packet)
            self._container.close()
            self._container = None
            os.replace(self._tmp, self.path)  # the final name only ever holds a complete file

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def put_lines(
    img: np.ndarray,
    lines: list[str],
    origin: tuple[int, int] = (8, 20),
    scale: float = 0.5,
    color: tuple[int, int, int] = (235, 235, 235),
    step: int = 20,
) -> None:
    x, y = origin
    for line in lines:
        put_label(img, line, (x, y), scale, color, box=None)  # the panel is dark already
        y += step


def steering_bar(img: np.ndarray, value: float, y: int, label: str, color: tuple[int, int, int]) -> None:
    """A horizontal gauge of a steering value in [-1, 1] (right = positive)."""
    h, w = img.shape[:2]
    x0, x1 = 90, w - 12
    mid = (x0 + x1) // 2
    cv2.rectangle(img, (x0, y - 8), (x1, y + 8), (70, 70, 70), 1)
    cv2.line(img, (mid, y - 10), (mid, y + 10), (160, 160, 160), 1)
    px = int(mid + np.clip(value, -1, 1) * (x1 - x0) / 2)
    cv2.rectangle(img, (min(mid, px), y - 6), (max(mid, px), y + 6), color, -1)
    put_lines(img, [f"{label} {value:+.3f}"], (8, y + 5), 0.42, color)


def dashboard(
    cameras: list[np.ndarray],
    topdown: np.ndarray,
    minimap: np.ndarray,
    lines: list[str],
    steering: dict[str, tuple[float, tuple[int, int, int]]] | None = None,
) -> np.ndarray:
    """Cameras side by side on top; below them the top-down view, the track map and telemetry."""
    top = np.hstack(cameras)
    width = top.shape[1]
    panel_h = topdown.shape[0]
    bottom = np.full((panel_h, width, 3), 24, np.uint8)
    bottom[:, : topdown.shape[1]] = topdown
    mm = cv2.resize(minimap, (panel_h, panel_h), interpolation=cv2.INTER_AREA)
    x_mm = topdown.shape[1]
    if x_mm + panel_h <= width:
        bottom[:, x_mm : x_mm + panel_h] = mm
        x_text = x_mm + panel_h
    else:
        x_text = x_mm
    text = bottom[:, x_text:]
    put_lines(text, lines)
    if steering:
        y = 20 * len(lines) + 24
        for label, (value, color) in steering.items():
            if y < panel_h - 8:
                steering_bar(text, value, y, label, color)
            y += 26
    frame = np.vstack([top, bottom])
    # even dimensions for video codecs
    return frame[: frame.shape[0] // 2 * 2, : frame.shape[1] // 2 * 2]
