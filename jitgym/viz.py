"""Drawing boxes on frames, writing MP4 videos, and flight plots (one place for all of it)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

ROLE_COLORS = {  # RGB
    "target": (40, 220, 40),
    "distractor": (230, 40, 40),
    "bystander": (240, 200, 40),
    "locked": (40, 160, 255),
    "track": (255, 255, 255),
}


def _text(rgb: np.ndarray, text: str, org: tuple[int, int], color, font_scale: float) -> None:
    """``text`` with its baseline's left end at ``org``, over a dark outline so that it reads on
    sky and sand alike."""
    for c, thickness in (((0, 0, 0), 2), (tuple(int(v) for v in color), 1)):
        cv2.putText(rgb, text, org, cv2.FONT_HERSHEY_SIMPLEX, font_scale, c, thickness, cv2.LINE_AA)


Rect = tuple[int, int, int, int]
"""A text's pixel rectangle: left, top, right, bottom (exclusive)."""


def _text_rect(text: str, org: tuple[int, int], font_scale: float) -> Rect:
    """The pixels ``text`` covers with its baseline's left end at ``org`` (outline included)."""
    (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, font_scale, 2)
    return (org[0], org[1] - th, org[0] + tw, org[1] + base)


def rects_overlap(a: Rect, b: Rect) -> bool:
    """Whether two rectangles share a pixel."""
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def box_label_layout(
    box_xywh: np.ndarray,
    frame_shape: tuple[int, ...],
    label: str | None,
    label_below: str | None,
    scale: int = 1,
) -> dict[str, tuple[tuple[int, int], Rect]]:
    """Where :func:`draw_box` writes a box's labels: ``{"label" | "label_below": (origin,
    rectangle)}`` for those given, on a frame of ``frame_shape`` (H·scale, W·scale, ...).

    ``label`` goes above the box's top-left corner and ``label_below`` under its bottom-left
    corner, each moved inside the frame where the box touches its edge; where the two would
    still share a pixel (a short box at the top or bottom edge), ``label_below`` moves to the
    right of ``label`` on its baseline."""
    x, y, w, h = (float(v) * scale for v in box_xywh)
    left, top = int(round(x)), int(round(y))
    bottom = int(round(y + h)) - 1
    font_scale = 0.3 * scale
    height = frame_shape[0]
    out: dict[str, tuple[tuple[int, int], Rect]] = {}
    if label:
        (_, th), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, font_scale, 1)
        org = (left, max(top - 3, th + 2))
        out["label"] = (org, _text_rect(label, org, font_scale))
    if label_below:
        (_, th), base = cv2.getTextSize(label_below, cv2.FONT_HERSHEY_SIMPLEX, font_scale, 1)
        org = (left, min(bottom + 3 + th, height - base - 1))
        rect = _text_rect(label_below, org, font_scale)
        if "label" in out and rects_overlap(rect, out["label"][1]):
            above_org, above = out["label"]
            org = (above[2] + 3 * scale, above_org[1])
            rect = _text_rect(label_below, org, font_scale)
        out["label_below"] = (org, rect)
    return out


def draw_box(
    rgb: np.ndarray,
    box_xywh: np.ndarray,
    color=(255, 255, 255),
    label: str | None = None,
    thickness: int = 1,
    scale: int = 1,
    label_below: str | None = None,
) -> None:
    """Draw ``box_xywh`` (pixels of the unscaled frame) on ``rgb`` (H·scale, W·scale, 3), with
    ``label`` above it and ``label_below`` under it where :func:`box_label_layout` places them
    (the two never overprint each other)."""
    x, y, w, h = (float(v) * scale for v in box_xywh)
    p0 = (int(round(x)), int(round(y)))
    p1 = (int(round(x + w)) - 1, int(round(y + h)) - 1)
    cv2.rectangle(rgb, p0, p1, tuple(int(c) for c in color), thickness)
    layout = box_label_layout(box_xywh, rgb.shape, label, label_below, scale)
    for key, text in (("label", label), ("label_below", label_below)):
        if key in layout:
            _text(rgb, text, layout[key][0], color, 0.3 * scale)


def upscale(rgb: np.ndarray, scale: int) -> np.ndarray:
    if scale == 1:
        return rgb.copy()
    return cv2.resize(rgb, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)


def put_text(rgb: np.ndarray, text: str, row: int = 0) -> None:
    """A white status line (``row`` 0 at the top) on a darkened band, readable on the sky."""
    org = (4, 12 + 14 * row)
    (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.4, 1)
    y0, y1 = max(org[1] - th - 2, 0), min(org[1] + base + 1, rgb.shape[0])
    x0, x1 = max(org[0] - 2, 0), min(org[0] + tw + 2, rgb.shape[1])
    band = rgb[y0:y1, x0:x1]
    band[...] = (band.astype(np.uint16) * 2 // 5).astype(np.uint8)
    cv2.putText(rgb, text, org, cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)


class VideoWriter:
    """MP4 (MPEG-4 part 2, ``mp4v``: the codec OpenCV's wheels can always write) from RGB frames."""

    def __init__(self, path: str | Path, fps: float) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fps = fps
        self._writer: cv2.VideoWriter | None = None
        self.frames = 0

    def write(self, rgb: np.ndarray) -> None:
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"frames must be uint8 (H, W, 3), got {rgb.dtype} {rgb.shape}")
        if self._writer is None:
            h, w = rgb.shape[:2]
            self._writer = cv2.VideoWriter(
                str(self.path), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, (w, h)
            )
            if not self._writer.isOpened():
                raise RuntimeError(f"OpenCV could not open {self.path} for writing")
        self._writer.write(np.ascontiguousarray(rgb[:, :, ::-1]))
        self.frames += 1

    def close(self) -> None:
        if self._writer is not None:
            self._writer.release()
            self._writer = None

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def draw_obstacles(ax, obstacles: Sequence) -> None:
    """Obstacle footprints on a top-view matplotlib axis (world ENU, metres)."""
    from matplotlib.patches import Circle, Rectangle

    for o in obstacles:
        if o.kind == "box":
            ax.add_patch(
                Rectangle(
                    (o.x - o.size[0] / 2, o.y - o.size[1] / 2),
                    o.size[0],
                    o.size[1],
                    angle=np.degrees(o.yaw),
                    rotation_point="center",
                    color="0.6",
                )
            )
        else:
            ax.add_patch(
                Circle(
                    (o.x, o.y),
                    o.footprint_radius,
                    color="0.6" if o.kind == "pillar" else "tab:olive",
                )
            )


def plot_flight(
    path: str | Path,
    times: np.ndarray,
    drone_xyz: np.ndarray,
    people_xy: dict[str, np.ndarray],
    obstacles: Sequence = (),
    series: dict[str, np.ndarray] | None = None,
    title: str = "",
) -> None:
    """Top-down trajectories (left) and time series (right) to a PNG.

    ``drone_xyz``: (T, 3) world ENU; ``people_xy``: label → (T, 2); ``series``: label → (T,).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    series = series or {}
    n = max(1, len(series))
    fig = plt.figure(figsize=(12, 6))
    ax = fig.add_subplot(1, 2, 1)
    draw_obstacles(ax, obstacles)
    colors = {"target": "tab:green", "distractor": "tab:red"}
    for label, xy in people_xy.items():
        ax.plot(
            xy[:, 0], xy[:, 1], "-", color=colors.get(label.split()[0], "tab:orange"), label=label
        )
    ax.plot(drone_xyz[:, 0], drone_xyz[:, 1], "-", color="tab:blue", label="drone")
    ax.plot(drone_xyz[0, 0], drone_xyz[0, 1], "o", color="tab:blue")
    ax.set_aspect("equal")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title or "flight (top view)")
    for k, (label, values) in enumerate(series.items()):
        a = fig.add_subplot(n, 2, 2 * (k + 1))
        a.plot(times, values, lw=1)
        a.set_ylabel(label, fontsize=8)
        a.grid(alpha=0.3)
        if k == n - 1:
            a.set_xlabel("time (s)")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
