"""Denoising queries: motion-inspired (MIDT) and Gaussian (DTS / DN-DETR style), and the
self-attention mask of the joint query set ``[dn groups…, detection, track]``.

Geometry of the motion perturbations (boxes normalised cxcywh, image ``W × H`` pixels):

* yaw   ``x' = x + (1 + ε) λ₁ w``                               (horizontal camera rotation)
* pitch ``y' = y + (1 + ε) λ₂ h``                               (vertical camera rotation)
* roll  ``[x', y']ᵀ = R(θ) [x - W/2, y - H/2]ᵀ + [W/2, H/2]ᵀ + ε`` in **pixels** (the centre
  is rotated about the image centre using the true aspect ratio, then normalised again);
  ``R(θ) = [[cos θ, -sin θ], [sin θ, cos θ]]`` with image y pointing down, so θ > 0 turns +x
  towards +y (clockwise on screen).

Sampling (our reading of the paper, which fixes only ε = 0.1 and Θ = π/30): each denoising group
simulates one camera jitter shared by all its boxes — λ₁, λ₂ ~ U[-λ_max, λ_max], θ ~ U[-Θ, Θ] —
and each box draws its own ε_i ~ U[-ε, ε] for the yaw / pitch ratio and a roll residual
``ε·(w, h)·U[-1, 1]²``. Roll is applied first, then the yaw and pitch shifts. Sizes are kept.

Attention mask (``True`` = blocked): detection and track queries see no denoising query; a
denoising group sees no other group; denoising queries see the matching (detection and track)
queries and their own group.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from .config import DenoisingConfig


def yaw_shift(boxes: Tensor, lam1: Tensor | float, eps: Tensor | float = 0.0) -> Tensor:
    """B_yaw = (x + (1 + ε) λ₁ w, y, w, h); boxes (N, 4) cxcywh, λ₁ and ε scalars or (N,)."""
    out = boxes.clone()
    out[:, 0] = boxes[:, 0] + (1.0 + torch.as_tensor(eps, dtype=boxes.dtype)) * lam1 * boxes[:, 2]
    return out


def pitch_shift(boxes: Tensor, lam2: Tensor | float, eps: Tensor | float = 0.0) -> Tensor:
    """B_pitch = (x, y + (1 + ε) λ₂ h, w, h); boxes (N, 4) cxcywh, λ₂ and ε scalars or (N,)."""
    out = boxes.clone()
    out[:, 1] = boxes[:, 1] + (1.0 + torch.as_tensor(eps, dtype=boxes.dtype)) * lam2 * boxes[:, 3]
    return out


def roll_rotate(
    boxes: Tensor,
    theta: Tensor | float,
    image_wh: tuple[int, int],
    residual_px: Tensor | None = None,
) -> Tensor:
    """Rotate box centres about the image centre by θ (radians) in pixel space.

    boxes (N, 4) normalised cxcywh; θ scalar or (N,); image_wh (W, H) pixels; residual_px
    (N, 2) pixels added after the rotation (the paper's "+ ε") or None. Returns (N, 4).
    """
    width, height = image_wh
    theta = torch.as_tensor(theta, dtype=boxes.dtype, device=boxes.device)
    x = boxes[:, 0] * width - width / 2.0
    y = boxes[:, 1] * height - height / 2.0
    c, s = torch.cos(theta), torch.sin(theta)
    xr = c * x - s * y + width / 2.0
    yr = s * x + c * y + height / 2.0
    if residual_px is not None:
        xr = xr + residual_px[:, 0]
        yr = yr + residual_px[:, 1]
    out = boxes.clone()
    out[:, 0] = xr / width
    out[:, 1] = yr / height
    return out


def _uniform(shape: tuple[int, ...], bound: float, generator: torch.Generator | None) -> Tensor:
    """U[-bound, bound] samples drawn on the CPU (device-independent streams)."""
    return (torch.rand(shape, generator=generator) * 2.0 - 1.0) * bound


def _sanitise(boxes: Tensor) -> Tensor:
    centre = boxes[..., :2].clamp(1e-4, 1 - 1e-4)
    size = boxes[..., 2:].clamp(1e-3, 1.0)
    return torch.cat((centre, size), dim=-1)


def motion_noise(
    boxes: Tensor,
    cfg: DenoisingConfig,
    image_wh: tuple[int, int],
    generator: torch.Generator | None = None,
) -> Tensor:
    """MIDT: ``cfg.num_groups`` camera-motion perturbed copies of boxes (N, 4) → (G, N, 4)."""
    g, n = cfg.num_groups, boxes.shape[0]
    lam1 = _uniform((g, 1), cfg.motion_shift_max, generator)
    lam2 = _uniform((g, 1), cfg.motion_shift_max, generator)
    theta = _uniform((g, 1), cfg.roll_max_rad, generator)
    eps_yaw = _uniform((g, n), cfg.epsilon, generator)
    eps_pitch = _uniform((g, n), cfg.epsilon, generator)
    residual = _uniform((g, n, 2), cfg.epsilon, generator)
    dev, dt = boxes.device, boxes.dtype
    width, height = image_wh
    out = []
    for k in range(g):
        size_px = boxes[:, 2:] * boxes.new_tensor([width, height])
        b = roll_rotate(boxes, theta[k, 0].to(dev, dt), image_wh, residual[k].to(dev, dt) * size_px)
        b = yaw_shift(b, lam1[k, 0].to(dev, dt), eps_yaw[k].to(dev, dt))
        b = pitch_shift(b, lam2[k, 0].to(dev, dt), eps_pitch[k].to(dev, dt))
        out.append(b)
    return _sanitise(torch.stack(out))


def gaussian_noise(
    boxes: Tensor, cfg: DenoisingConfig, generator: torch.Generator | None = None
) -> Tensor:
    """DTS: independent Gaussian centre / log-size noise per box, boxes (N, 4) → (G, N, 4)."""
    g, n = cfg.num_groups, boxes.shape[0]
    z = torch.randn((g, n, 4), generator=generator).to(boxes.device, boxes.dtype)
    centre = boxes[None, :, :2] + z[..., :2] * cfg.gaussian_center_std * boxes[None, :, 2:]
    size = boxes[None, :, 2:] * torch.exp(z[..., 2:] * cfg.gaussian_size_std)
    return _sanitise(torch.cat((centre, size), dim=-1))


def build_attention_mask(
    num_groups: int, group_size: int, num_matching: int, device: torch.device | None = None
) -> Tensor:
    """Self-attention mask of ``[G groups × group_size dn queries, num_matching queries]``.

    Returns a bool (L, L) tensor, L = G·group_size + num_matching, ``True`` = row query may
    not attend to column query.
    """
    n_dn = num_groups * group_size
    total = n_dn + num_matching
    blocked = torch.zeros(total, total, dtype=torch.bool, device=device)
    blocked[n_dn:, :n_dn] = True  # matching queries never see ground-truth-derived queries
    for g in range(num_groups):
        lo, hi = g * group_size, (g + 1) * group_size
        blocked[lo:hi, :lo] = True
        blocked[lo:hi, hi:n_dn] = True
    return blocked


@dataclass
class DenoisingQueries:
    """Denoising queries of one frame.

    boxes: (G·N, 4) noised reference boxes, group-major; targets: (G·N, 4) their ground truth
    (normalised cxcywh); num_groups G and group_size N.
    """

    boxes: Tensor
    targets: Tensor
    num_groups: int
    group_size: int

    @property
    def num_queries(self) -> int:
        return self.num_groups * self.group_size


def make_denoising_queries(
    gt_boxes: Tensor,
    kind: str,
    cfg: DenoisingConfig,
    image_wh: tuple[int, int],
    generator: torch.Generator | None = None,
) -> DenoisingQueries | None:
    """Noised copies of the frame's ground truth (N, 4), or None for ``kind="none"`` or N = 0."""
    if kind == "none" or gt_boxes.shape[0] == 0:
        return None
    if kind == "motion":
        noised = motion_noise(gt_boxes, cfg, image_wh, generator)
    elif kind == "gaussian":
        noised = gaussian_noise(gt_boxes, cfg, generator)
    else:
        raise ValueError(f"denoising kind {kind!r} is not one of none, gaussian, motion")
    g, n = noised.shape[:2]
    return DenoisingQueries(
        boxes=noised.reshape(g * n, 4),
        targets=gt_boxes[None].expand(g, n, 4).reshape(g * n, 4),
        num_groups=g,
        group_size=n,
    )


def denoising_loss_sum(pred_boxes: Tensor, targets: Tensor) -> Tensor:
    """Σ_i ‖b_i - b_i^gt‖²₂ over denoising queries; pred, targets (K, 4) → scalar.

    The caller divides by the number of denoising queries (L_dn = 1/N Σ_i ‖·‖²)."""
    return ((pred_boxes - targets) ** 2).sum()
