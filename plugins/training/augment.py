"""The paper's training augmentations (REFERENCE.md section 2), vectorised over a whole batch of sequences.

Per frame (each of the B x k crops draws its own parameters): colour jitter (brightness 0.2, contrast 0.4,
saturation 0.45, hue 0.135), rotation up to 25 degrees, Gaussian blur kernel 7 with sigma in [0.1, 0.8].
Per sequence: one random horizontal shift of the pose; LEFT and RIGHT sequences are flipped with probability
``flip`` - crops mirrored, pose x negated, **left and right joints swapped** (the research code forgot this) and the
label swapped.

Hue is turned as a rotation of the chroma plane in YIQ space, a close, differentiable-free stand-in for the HSV hue
shift of torchvision's ColorJitter, done for all crops at once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from robot_runtime.topics import CLASSES

# COCO-18 joints swapped by a horizontal flip: r/l shoulder, elbow, wrist, hip, knee, ankle, eye, ear.
_PAIRS = ((2, 5), (3, 6), (4, 7), (8, 11), (9, 12), (10, 13), (14, 15), (16, 17))
FLIP_JOINTS = list(range(18))
for _a, _b in _PAIRS:
    FLIP_JOINTS[_a], FLIP_JOINTS[_b] = _b, _a
LEFT, RIGHT = CLASSES.index("LEFT"), CLASSES.index("RIGHT")

_RGB2YIQ = torch.tensor([[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]])
_YIQ2RGB = torch.linalg.inv(_RGB2YIQ)
_GRAY = torch.tensor([0.299, 0.587, 0.114])


@dataclass(frozen=True)
class AugmentConfig:
    brightness: float = 0.2
    contrast: float = 0.4
    saturation: float = 0.45
    hue: float = 0.135  # fraction of a full turn, as torchvision
    rotation_deg: float = 25.0
    blur_kernel: int = 7
    blur_sigma: tuple[float, float] = (0.1, 0.8)
    pose_shift: float = 0.1  # largest horizontal pose shift, in the pose's [-1, 1] x units
    flip: float = 0.5  # probability of flipping a LEFT or RIGHT sequence
    enabled: bool = True


def _u(n: int, lo: float, hi: float, g: torch.Generator, device: torch.device) -> torch.Tensor:
    return torch.rand(n, generator=g, device=device) * (hi - lo) + lo


def colour_jitter(x: torch.Tensor, c: AugmentConfig, g: torch.Generator) -> torch.Tensor:
    """x: (N, 3, H, W) in [0, 1]; each image gets its own factors (applied in a fixed order)."""
    n, dev = x.shape[0], x.device
    gray_w = _GRAY.to(dev).view(1, 3, 1, 1)
    b = _u(n, 1 - c.brightness, 1 + c.brightness, g, dev).view(n, 1, 1, 1)
    x = (x * b).clamp(0, 1)
    ct = _u(n, max(0.0, 1 - c.contrast), 1 + c.contrast, g, dev).view(n, 1, 1, 1)
    mean = (x * gray_w).sum(1, keepdim=True).mean((2, 3), keepdim=True)
    x = (ct * x + (1 - ct) * mean).clamp(0, 1)
    s = _u(n, max(0.0, 1 - c.saturation), 1 + c.saturation, g, dev).view(n, 1, 1, 1)
    gray = (x * gray_w).sum(1, keepdim=True)
    x = (s * x + (1 - s) * gray).clamp(0, 1)
    if c.hue > 0:
        a = _u(n, -c.hue, c.hue, g, dev) * 2 * math.pi
        yiq = torch.einsum("ij,njhw->nihw", _RGB2YIQ.to(dev), x)
        i, q = yiq[:, 1], yiq[:, 2]
        cos, sin = torch.cos(a).view(n, 1, 1), torch.sin(a).view(n, 1, 1)
        yiq = torch.stack([yiq[:, 0], cos * i - sin * q, sin * i + cos * q], 1)
        x = torch.einsum("ij,njhw->nihw", _YIQ2RGB.to(dev), yiq).clamp(0, 1)
    return x


def rotate(x: torch.Tensor, max_deg: float, g: torch.Generator) -> torch.Tensor:
    """Each image turned by its own angle in [-max_deg, max_deg] about the centre (bilinear, zeros outside)."""
    n = x.shape[0]
    a = _u(n, -max_deg, max_deg, g, x.device) * math.pi / 180
    cos, sin, zero = torch.cos(a), torch.sin(a), torch.zeros_like(a)
    theta = torch.stack([torch.stack([cos, -sin, zero], 1), torch.stack([sin, cos, zero], 1)], 1)
    grid = F.affine_grid(theta, list(x.shape), align_corners=False)
    return F.grid_sample(x, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


def blur(x: torch.Tensor, kernel: int, sigma: tuple[float, float], g: torch.Generator) -> torch.Tensor:
    """Separable Gaussian blur, each image with its own sigma, reflect padding."""
    n, ch, h, w = x.shape
    s = _u(n, sigma[0], sigma[1], g, x.device).view(n, 1)
    r = torch.arange(kernel, device=x.device, dtype=x.dtype) - (kernel - 1) / 2
    k = torch.exp(-(r.view(1, -1) ** 2) / (2 * s**2))
    k = (k / k.sum(1, keepdim=True)).repeat_interleave(ch, 0)  # (n*ch, kernel)
    p = kernel // 2
    y = F.pad(x.reshape(1, n * ch, h, w), (p, p, p, p), mode="reflect")
    y = F.conv2d(y, k.view(n * ch, 1, 1, kernel), groups=n * ch)
    y = F.conv2d(y, k.view(n * ch, 1, kernel, 1), groups=n * ch)
    return y.view(n, ch, h, w)


def flip_pose(poses: torch.Tensor) -> torch.Tensor:
    """Mirror (..., 54) poses: x -> -x for present joints and left/right joints swapped."""
    j = poses.reshape(*poses.shape[:-1], 18, 3)[..., FLIP_JOINTS, :].clone()
    present = j[..., 2] > 0
    j[..., 0] = torch.where(present, -j[..., 0], j[..., 0])
    return j.reshape(poses.shape)


def flip_labels(labels: torch.Tensor) -> torch.Tensor:
    out = labels.clone()
    out[labels == LEFT], out[labels == RIGHT] = RIGHT, LEFT
    return out


def augment(faces: torch.Tensor, poses: torch.Tensor, labels: torch.Tensor, c: AugmentConfig,
            g: torch.Generator) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """faces (B, k, 3, H, W) in [0, 1] (before normalisation), poses (B, k, 54), labels (B,) -> augmented copies."""
    if not c.enabled:
        return faces, poses, labels
    b, k = faces.shape[:2]
    dev = faces.device
    flip = ((labels == LEFT) | (labels == RIGHT)) & (torch.rand(b, generator=g, device=dev) < c.flip)
    if flip.any():
        faces = torch.where(flip.view(b, 1, 1, 1, 1), faces.flip(-1), faces)
        poses = torch.where(flip.view(b, 1, 1), flip_pose(poses), poses)
        labels = torch.where(flip, flip_labels(labels), labels)
    x = faces.reshape(b * k, *faces.shape[2:])
    x = colour_jitter(x, c, g)
    if c.rotation_deg > 0:
        x = rotate(x, c.rotation_deg, g)
    if c.blur_kernel > 1:
        x = blur(x, c.blur_kernel, c.blur_sigma, g)
    faces = x.reshape(faces.shape)
    if c.pose_shift > 0:
        dx = _u(b, -c.pose_shift, c.pose_shift, g, dev).view(b, 1, 1)
        j = poses.reshape(b, k, 18, 3).clone()
        present = j[..., 2] > 0
        j[..., 0] = torch.where(present, j[..., 0] + dx, j[..., 0])
        poses = j.reshape(b, k, 54)
    return faces, poses, labels
