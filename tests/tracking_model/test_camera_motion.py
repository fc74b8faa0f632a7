"""Camera-motion compensation: the box warp against hand geometry, the estimate against known
image motions."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from jitgym.tracking.model.camera_motion import IDENTITY, CameraMotion, warp_boxes

W, H = 256, 144


def textured(seed: int = 0) -> np.ndarray:
    """A smooth random texture (like the sand ground of the synthetic scenes), uint8 RGB."""
    rng = np.random.default_rng(seed)
    noise = rng.uniform(0, 255, size=(H // 4, W // 4)).astype(np.float32)
    gray = cv2.resize(noise, (W, H), interpolation=cv2.INTER_CUBIC).clip(0, 255).astype(np.uint8)
    return np.repeat(gray[:, :, None], 3, axis=2)


def similarity(angle_deg: float, scale: float, tx: float, ty: float) -> np.ndarray:
    """Rotation by angle about the image centre, uniform scale, then a shift (pixels)."""
    m = cv2.getRotationMatrix2D((W / 2, H / 2), angle_deg, scale)
    m[:, 2] += (tx, ty)
    return m


def test_warp_translation_moves_centres_and_keeps_sizes() -> None:
    boxes = np.array([[0.5, 0.5, 0.1, 0.2], [0.25, 0.75, 0.05, 0.1]])
    out = warp_boxes(boxes, similarity(0.0, 1.0, 12.8, -7.2), W, H)
    np.testing.assert_allclose(out[:, 0], boxes[:, 0] + 12.8 / W)
    np.testing.assert_allclose(out[:, 1], boxes[:, 1] - 7.2 / H)
    np.testing.assert_allclose(out[:, 2:], boxes[:, 2:])


def test_warp_roll_rotates_a_centre_about_the_image_centre_and_scale_scales_sizes() -> None:
    # A centre 64 px right of the image centre, rolled by 90° (OpenCV: counter-clockwise on
    # screen, y down) lands 64 px above it; a scale of 2 doubles the box.
    boxes = np.array([[(W / 2 + 64) / W, 0.5, 0.1, 0.2]])
    out = warp_boxes(boxes, similarity(90.0, 2.0, 0.0, 0.0), W, H)
    np.testing.assert_allclose(out[0, :2], [0.5, (H / 2 - 128) / H], atol=1e-9)
    np.testing.assert_allclose(out[0, 2:], [0.2, 0.4])
    np.testing.assert_allclose(warp_boxes(boxes, IDENTITY, W, H), boxes)


@pytest.mark.parametrize(
    "motion",
    [(0.0, 1.0, 9.0, -5.0), (3.0, 1.0, 0.0, 0.0), (-2.0, 1.02, 4.0, 6.0)],
    ids=["shift", "roll", "roll-zoom-shift"],
)
def test_estimate_recovers_a_known_image_motion(motion) -> None:
    truth = similarity(*motion)
    first = textured()
    second = cv2.warpAffine(first, truth, (W, H), borderMode=cv2.BORDER_REFLECT)
    cmc = CameraMotion()
    np.testing.assert_array_equal(cmc.update(first), IDENTITY)  # nothing to compare with yet
    est = cmc.update(second)
    # Compare where the two transforms send points spread over the image: within 0.5 px.
    grid = np.array([[x, y, 1.0] for x in (32, 128, 224) for y in (24, 72, 120)])
    np.testing.assert_allclose(grid @ est.T, grid @ truth.T, atol=0.5)
    angle = math.degrees(math.atan2(est[1, 0], est[0, 0]))
    assert abs(angle - (-motion[0])) < 0.2  # OpenCV's positive angle is a negative y-down one


def test_flat_images_and_resets_give_the_identity() -> None:
    cmc = CameraMotion()
    flat = np.full((H, W, 3), 128, np.uint8)
    cmc.update(flat)
    np.testing.assert_array_equal(cmc.update(flat), IDENTITY)  # no corners to track
    cmc.update(textured())
    cmc.reset()
    np.testing.assert_array_equal(cmc.update(textured(1)), IDENTITY)


def test_bad_settings_are_rejected() -> None:
    with pytest.raises(ValueError, match="max_corners"):
        CameraMotion(max_corners=2)
    with pytest.raises(ValueError, match="min_inliers"):
        CameraMotion(min_inliers=1)
