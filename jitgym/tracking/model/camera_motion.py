"""Frame-to-frame camera motion compensation for the track references (BoT-SORT's sparse CMC).

Under attitude jitter the whole image moves between frames: a yaw / pitch step shifts every
object by tens of pixels and a roll rotates them about the image centre. A track query's
reference box is where the object *was*; the decoder then has to find it far from there.
:class:`CameraMotion` estimates the image motion from the previous frame to the current one as a
similarity transform (corners tracked with pyramidal Lucas-Kanade, RANSAC fit of rotation,
uniform scale and translation, so walking people are outliers), and :func:`warp_boxes` moves the
reference boxes with it before the frame is decoded.

This is not in the JitTrack paper (its motion-aware query rectification learns a bias from the
current frame instead); it is the camera-motion compensation of BoT-SORT (Aharon et al. 2022)
applied to the query references, switchable with ``DetectionRuleConfig.camera_motion``.
"""

from __future__ import annotations

import cv2
import numpy as np

IDENTITY = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], dtype=np.float64)


class CameraMotion:
    """Estimates the 2×3 similarity that maps pixels of the previous frame to the current one.

    max_corners: corners tracked per frame; min_inliers: RANSAC inliers below which the motion
    is unknown (identity returned); ransac_px: RANSAC reprojection threshold in pixels.
    """

    def __init__(self, max_corners: int = 200, min_inliers: int = 12, ransac_px: float = 2.0):
        if max_corners < 4:
            raise ValueError(f"max_corners must be >= 4, got {max_corners}")
        if min_inliers < 3:
            raise ValueError(f"min_inliers must be >= 3, got {min_inliers}")
        self.max_corners = int(max_corners)
        self.min_inliers = int(min_inliers)
        self.ransac_px = float(ransac_px)
        self._prev: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the previous frame (the next :meth:`update` returns the identity)."""
        self._prev = None

    def update(self, rgb: np.ndarray) -> np.ndarray:
        """Motion (2, 3) from the previous frame passed here to ``rgb`` (uint8 H×W×3); the
        identity for the first frame, after a size change, or when too few corners agree."""
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        prev, self._prev = self._prev, gray
        if prev is None or prev.shape != gray.shape:
            return IDENTITY.copy()
        pts = cv2.goodFeaturesToTrack(
            prev, maxCorners=self.max_corners, qualityLevel=0.01, minDistance=4, blockSize=3
        )
        if pts is None or len(pts) < self.min_inliers:
            return IDENTITY.copy()
        nxt, status, _ = cv2.calcOpticalFlowPyrLK(
            prev, gray, pts, None, winSize=(21, 21), maxLevel=3
        )
        good = status.ravel() == 1
        if good.sum() < self.min_inliers:
            return IDENTITY.copy()
        matrix, inliers = cv2.estimateAffinePartial2D(
            pts[good], nxt[good], method=cv2.RANSAC, ransacReprojThreshold=self.ransac_px
        )
        if matrix is None or inliers is None or int(inliers.sum()) < self.min_inliers:
            return IDENTITY.copy()
        return matrix.astype(np.float64)


def warp_boxes(boxes: np.ndarray, matrix: np.ndarray, width: int, height: int) -> np.ndarray:
    """Normalised cxcywh boxes (N, 4) moved by the pixel similarity ``matrix`` (2, 3) of an image
    ``width`` × ``height``: centres mapped, sizes scaled by the transform's scale factor."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    size = np.array([width, height], dtype=np.float64)
    centres = boxes[:, :2] * size
    mapped = centres @ matrix[:, :2].T + matrix[:, 2]
    scale = float(np.sqrt(abs(np.linalg.det(matrix[:, :2]))))
    out = boxes.copy()
    out[:, :2] = mapped / size
    out[:, 2:] = boxes[:, 2:] * scale
    return out
